//! A fixed-size log-linear latency histogram (HdrHistogram-like), allocation-free after `new`.
//!
//! Layout: values below 64 ns each have their own bucket (exact). Above, every power of two
//! `[2^e, 2^(e+1))` is split into 64 equal buckets of width `2^(e−6)`, so a bucket's width is at
//! most 1/64 (1.56 %) of any value in it. Octaves run up to 2^34 ns (≈ 17.2 s), which covers
//! 100 ns … 10 s with room; 64 + 28·64 = 1856 buckets of `u64` (≈ 15 KiB). Larger values are
//! counted in the top bucket ([`clamped`](LatencyHistogram::clamped) says how many), and the
//! exact min, max and sum are kept beside the buckets.
//!
//! [`percentile`](LatencyHistogram::percentile) reports the highest value of the bucket that
//! holds the requested rank, capped at the exact maximum: it never under-reports a latency, and
//! over-reports by less than 1/64 of the true value.

const SUB_BITS: u32 = 6;
const SUB: usize = 1 << SUB_BITS;
/// Values at or above 2^TOP_EXP ns are clamped into the top bucket.
const TOP_EXP: u32 = 34;
const BUCKETS: usize = SUB + (TOP_EXP - SUB_BITS) as usize * SUB;

/// Relative precision of a bucket: its width is at most this fraction of any value in it.
pub const RELATIVE_PRECISION: f64 = 1.0 / SUB as f64;

/// Largest value recorded without clamping (2^34 − 1 ns ≈ 17.2 s).
pub const MAX_TRACKABLE_NS: u64 = (1 << TOP_EXP) - 1;

#[inline]
fn bucket_index(v: u64) -> usize {
    if v < SUB as u64 {
        return v as usize;
    }
    let v = v.min(MAX_TRACKABLE_NS);
    let exp = 63 - v.leading_zeros(); // SUB_BITS ..= TOP_EXP - 1
    let shift = exp - SUB_BITS;
    // The top SUB_BITS + 1 bits are 1mmmmmm: the mantissa picks the bucket in the octave.
    let mantissa = (v >> shift) as usize - SUB;
    SUB + shift as usize * SUB + mantissa
}

/// The highest value that lands in bucket `i`.
fn bucket_high(i: usize) -> u64 {
    if i < SUB {
        return i as u64;
    }
    let shift = ((i - SUB) / SUB) as u32;
    let mantissa = ((i - SUB) % SUB) as u64;
    (((SUB as u64 + mantissa) << shift) + (1 << shift)) - 1
}

/// Latency histogram in nanoseconds; `record` is O(1) and never allocates.
#[derive(Clone)]
pub struct LatencyHistogram {
    counts: Box<[u64; BUCKETS]>,
    count: u64,
    clamped: u64,
    min: u64,
    max: u64,
    sum: u128,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for LatencyHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatencyHistogram")
            .field("count", &self.count)
            .field("min", &self.min())
            .field("p50", &self.percentile(50.0))
            .field("p99", &self.percentile(99.0))
            .field("max", &self.max)
            .field("clamped", &self.clamped)
            .finish()
    }
}

impl LatencyHistogram {
    /// Allocates the buckets once (≈ 15 KiB); nothing allocates afterwards.
    pub fn new() -> Self {
        Self {
            counts: Box::new([0; BUCKETS]),
            count: 0,
            clamped: 0,
            min: u64::MAX,
            max: 0,
            sum: 0,
        }
    }

    /// Records one value in nanoseconds. O(1), no allocation, no branch on history.
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.counts[bucket_index(ns)] += 1;
        self.count += 1;
        self.clamped += (ns > MAX_TRACKABLE_NS) as u64;
        self.min = self.min.min(ns);
        self.max = self.max.max(ns);
        self.sum += ns as u128;
    }

    /// Number of values recorded (clamped ones included).
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Number of values above [`MAX_TRACKABLE_NS`] that were counted in the top bucket.
    pub fn clamped(&self) -> u64 {
        self.clamped
    }

    /// Exact smallest value; 0 when empty.
    pub fn min(&self) -> u64 {
        if self.count == 0 { 0 } else { self.min }
    }

    /// Exact largest value (even beyond the clamp); 0 when empty.
    pub fn max(&self) -> u64 {
        self.max
    }

    /// Exact arithmetic mean; 0.0 when empty.
    pub fn mean(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum as f64 / self.count as f64
        }
    }

    /// The value at percentile `p` (0 ..= 100; out-of-range and NaN are clamped into it):
    /// the value of rank `max(1, ⌈p·n/100⌉)` in sorted order, reported as the top of its bucket
    /// capped at the exact maximum. 0 when empty. O(buckets): not for the per-tick path.
    pub fn percentile(&self, p: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let p = if p.is_nan() { 0.0 } else { p.clamp(0.0, 100.0) };
        let rank = ((p * self.count as f64 / 100.0).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                // The top bucket also holds clamped values: its honest upper end is the max.
                let high = if i == BUCKETS - 1 {
                    self.max
                } else {
                    bucket_high(i)
                };
                return high.min(self.max);
            }
        }
        self.max
    }

    /// The non-empty buckets, lowest first: (highest value of the bucket capped at the exact
    /// maximum, count). Their counts sum to [`count`](Self::count). For export, not the tick.
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, &c)| {
                let high = if i == BUCKETS - 1 {
                    self.max
                } else {
                    bucket_high(i).min(self.max)
                };
                (high, c)
            })
    }

    /// Forgets everything, keeping the buckets' memory.
    pub fn reset(&mut self) {
        self.counts.fill(0);
        self.count = 0;
        self.clamped = 0;
        self.min = u64::MAX;
        self.max = 0;
        self.sum = 0;
    }

    /// Adds `other`'s values to this histogram (e.g. per-window histograms into a total).
    pub fn merge(&mut self, other: &LatencyHistogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts.iter()) {
            *a += b;
        }
        self.count += other.count;
        self.clamped += other.clamped;
        self.min = self.min.min(other.min);
        self.max = self.max.max(other.max);
        self.sum += other.sum;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_hold_every_value_in_order_and_agree_with_the_percentiles() {
        let mut h = LatencyHistogram::new();
        let values: Vec<u64> = (0..5000u64)
            .map(|i| (i * 7919) % 250_000 + i % 13)
            .collect();
        for &v in &values {
            h.record(v);
        }
        let b: Vec<(u64, u64)> = h.buckets().collect();
        assert_eq!(b.iter().map(|x| x.1).sum::<u64>(), h.count());
        assert!(
            b.windows(2).all(|w| w[0].0 < w[1].0),
            "strictly increasing bucket tops"
        );
        assert_eq!(b.last().unwrap().0, h.max());
        // The percentile is the top of the bucket where the cumulative count reaches the rank.
        for p in [50.0, 99.0, 99.9] {
            let rank = (p * h.count() as f64 / 100.0).ceil() as u64;
            let mut acc = 0;
            let top = b.iter().find(|(_, c)| {
                acc += c;
                acc >= rank
            });
            assert_eq!(top.unwrap().0, h.percentile(p), "p{p}");
        }
    }

    /// The reference: exact value at the same rank definition, from a sorted vector.
    fn exact(sorted: &[u64], p: f64) -> u64 {
        let n = sorted.len() as u64;
        let rank = ((p * n as f64 / 100.0).ceil() as u64).clamp(1, n);
        sorted[(rank - 1) as usize]
    }

    fn check_against_exact(values: &[u64]) {
        let mut h = LatencyHistogram::new();
        for &v in values {
            h.record(v);
        }
        let mut sorted = values.to_vec();
        sorted.sort_unstable();
        for p in [
            0.0, 1.0, 10.0, 25.0, 50.0, 75.0, 90.0, 99.0, 99.9, 99.99, 100.0,
        ] {
            let want = exact(&sorted, p);
            let got = h.percentile(p);
            // Never below the truth, above it by less than one bucket's width.
            assert!(got >= want, "p{p}: got {got} < exact {want}");
            let bound = want + (want as f64 * RELATIVE_PRECISION) as u64;
            assert!(got <= bound, "p{p}: got {got} > exact {want} + 1/64");
        }
        assert_eq!(h.count(), values.len() as u64);
        assert_eq!(h.min(), sorted[0]);
        assert_eq!(h.max(), sorted[sorted.len() - 1]);
        let mean = values.iter().map(|&v| v as f64).sum::<f64>() / values.len() as f64;
        assert!((h.mean() - mean).abs() <= mean.abs() * 1e-12 + 1e-9);
    }

    /// Deterministic pseudo-random values (xorshift), log-uniform over 1 ns .. ~10 s.
    fn log_uniform(n: usize, seed: u64) -> Vec<u64> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let exp = (x % 34) as u32;
                let mant = x >> 30;
                (1u64 << exp) | (mant & ((1u64 << exp) - 1))
            })
            .collect()
    }

    #[test]
    fn bucket_layout_is_contiguous_and_within_precision() {
        // Every bucket's low end is the previous bucket's high end + 1, and its width is
        // within 1/64 of its low end.
        let mut prev_high: i128 = -1;
        for i in 0..BUCKETS {
            let low = (prev_high + 1) as u64;
            let high = bucket_high(i);
            assert_eq!(bucket_index(low), i);
            assert_eq!(bucket_index(high), i);
            assert!((high - low) as f64 <= low as f64 * RELATIVE_PRECISION);
            prev_high = high as i128;
        }
        assert_eq!(bucket_high(BUCKETS - 1), MAX_TRACKABLE_NS);
    }

    #[test]
    fn empty_histogram_reports_zeros() {
        let h = LatencyHistogram::new();
        assert_eq!(h.count(), 0);
        assert_eq!(h.percentile(50.0), 0);
        assert_eq!(h.min(), 0);
        assert_eq!(h.max(), 0);
        assert_eq!(h.mean(), 0.0);
    }

    #[test]
    fn one_value_is_every_percentile() {
        for v in [0, 1, 63, 64, 100, 12_345, 99_999_999] {
            let mut h = LatencyHistogram::new();
            h.record(v);
            for p in [0.0, 50.0, 100.0] {
                assert_eq!(h.percentile(p), v, "value {v} p{p}");
            }
            assert_eq!((h.min(), h.max(), h.mean()), (v, v, v as f64));
        }
    }

    #[test]
    fn small_values_are_exact() {
        let values: Vec<u64> = (0..64).chain(0..64).collect();
        let mut h = LatencyHistogram::new();
        values.iter().for_each(|&v| h.record(v));
        let mut sorted = values.clone();
        sorted.sort_unstable();
        for p in [1.0, 33.0, 50.0, 77.0, 100.0] {
            assert_eq!(h.percentile(p), exact(&sorted, p));
        }
    }

    #[test]
    fn matches_exact_percentiles_on_log_uniform_data() {
        check_against_exact(&log_uniform(100_000, 0x9E37_79B9_7F4A_7C15));
    }

    #[test]
    fn matches_exact_percentiles_on_jitter_like_data() {
        // Tight cluster around 20 µs with a tail, as a tick loop produces.
        let values: Vec<u64> = log_uniform(50_000, 7)
            .into_iter()
            .map(|r| 20_000 + r % 3_000 + if r % 997 == 0 { r % 2_000_000 } else { 0 })
            .collect();
        check_against_exact(&values);
    }

    #[test]
    fn huge_values_clamp_to_the_top_bucket_and_are_counted() {
        let mut h = LatencyHistogram::new();
        h.record(100);
        h.record(u64::MAX);
        h.record(60 * 1_000_000_000);
        assert_eq!(h.count(), 3);
        assert_eq!(h.clamped(), 2);
        assert_eq!(h.max(), u64::MAX);
        assert_eq!(h.percentile(100.0), u64::MAX);
        assert_eq!(h.percentile(50.0), u64::MAX); // rank 2 lies in the top bucket
        assert_eq!(h.percentile(10.0), 100);
        assert_eq!(h.counts[BUCKETS - 1], 2);
    }

    #[test]
    fn reset_and_merge() {
        let a_vals = log_uniform(5_000, 1);
        let b_vals = log_uniform(7_000, 2);
        let mut a = LatencyHistogram::new();
        let mut b = LatencyHistogram::new();
        a_vals.iter().for_each(|&v| a.record(v));
        b_vals.iter().for_each(|&v| b.record(v));
        a.merge(&b);
        let mut all = LatencyHistogram::new();
        a_vals.iter().chain(&b_vals).for_each(|&v| all.record(v));
        assert_eq!(a.count(), all.count());
        assert_eq!(
            (a.min(), a.max(), a.mean()),
            (all.min(), all.max(), all.mean())
        );
        for p in [0.0, 50.0, 99.0, 100.0] {
            assert_eq!(a.percentile(p), all.percentile(p));
        }
        // Merging an empty histogram changes nothing, in either direction.
        let mut e = LatencyHistogram::new();
        a.merge(&LatencyHistogram::new());
        assert_eq!(a.min(), all.min());
        e.merge(&all);
        assert_eq!(
            (e.count(), e.min(), e.max()),
            (all.count(), all.min(), all.max())
        );

        a.reset();
        assert_eq!((a.count(), a.min(), a.max(), a.clamped()), (0, 0, 0, 0));
        assert_eq!(a.percentile(99.0), 0);
        a.record(5);
        assert_eq!((a.min(), a.max(), a.percentile(50.0)), (5, 5, 5));
    }

    #[test]
    fn nan_and_out_of_range_percentiles_are_clamped() {
        let mut h = LatencyHistogram::new();
        (1..=100).for_each(|v| h.record(v));
        assert_eq!(h.percentile(f64::NAN), 1);
        assert_eq!(h.percentile(-5.0), 1);
        assert_eq!(h.percentile(250.0), 100);
    }
}

//! The 3×3 Cholesky factorisation, solve and inverse, unrolled: the same operations in the same
//! order as nalgebra's `Cholesky` (left-looking, column by column; forward substitution, then
//! the transposed one), so every result is bit for bit nalgebra's, without its loops over
//! dynamically sized views (which cost more than the arithmetic at this size). The simulator's
//! dynamics, forward kinematics and H each factor a 3×3 matrix on every call.

use nalgebra::{Matrix3, Vector3};

/// The lower factor L of A = L Lᵀ, by rows: l[0] = L₀₀; l[1], l[2] = L₁₀, L₁₁; l[3..6] =
/// L₂₀, L₂₁, L₂₂.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cholesky3 {
    l: [f64; 6],
}

/// √v for a pivot that is positive: nalgebra's zero check, then its `try_sqrt` (v ≥ 0), so None
/// for zero (either sign), a negative and NaN.
#[inline(always)]
fn pivot(v: f64) -> Option<f64> {
    (v > 0.0).then(|| v.sqrt())
}

impl Cholesky3 {
    /// Factors the lower triangle of `a` (the upper one is not read); None where nalgebra's
    /// `Matrix3::cholesky` is None (a pivot zero, negative or NaN).
    #[inline]
    pub fn new(a: &Matrix3<f64>) -> Option<Cholesky3> {
        // column 0
        let l00 = pivot(a[(0, 0)])?;
        let l10 = a[(1, 0)] / l00;
        let l20 = a[(2, 0)] / l00;
        // column 1: a[1.., 1] += −L₁₀·L[1.., 0]
        let a11 = -l10 * l10 + a[(1, 1)];
        let a21 = -l10 * l20 + a[(2, 1)];
        let l11 = pivot(a11)?;
        let l21 = a21 / l11;
        // column 2: a[2, 2] += −L₂₀·L₂₀, then −L₂₁·L₂₁
        let a22 = -l20 * l20 + a[(2, 2)];
        let a22 = -l21 * l21 + a22;
        let l22 = pivot(a22)?;
        Some(Cholesky3 {
            l: [l00, l10, l11, l20, l21, l22],
        })
    }

    /// x with A x = b: L y = b, then Lᵀ x = y.
    #[inline]
    pub fn solve(&self, b: &Vector3<f64>) -> Vector3<f64> {
        let [l00, l10, l11, l20, l21, l22] = self.l;
        // forward: y_i = b_i / L_ii, then b[i+1..] += −y_i·L[i+1.., i]
        let y0 = b[0] / l00;
        let b1 = -y0 * l10 + b[1];
        let b2 = -y0 * l20 + b[2];
        let y1 = b1 / l11;
        let b2 = -y1 * l21 + b2;
        let y2 = b2 / l22;
        // backward: x_i = (y_i − L[i+1.., i]·x[i+1..]) / L_ii, the dot product summed from 0
        let x2 = (y2 - 0.0) / l22;
        let x1 = (y1 - (0.0 + l21 * x2)) / l11;
        let x0 = (y0 - (0.0 + l10 * x1 + l20 * x2)) / l00;
        Vector3::new(x0, x1, x2)
    }

    /// A⁻¹, column by column as the solve of each column of the identity.
    #[inline]
    pub fn inverse(&self) -> Matrix3<f64> {
        Matrix3::from_columns(&[
            self.solve(&Vector3::x()),
            self.solve(&Vector3::y()),
            self.solve(&Vector3::z()),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (xorshift64*), values in [−1, 1).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let u = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11;
            u as f64 / (1u64 << 52) as f64 - 1.0
        }
    }

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// Symmetric positive definite matrices of many conditionings (BᵀB + εI, with ε from 1e-12
    /// to 10), the kind the model factors (MI + I·J_mᵀJ_m, J_mᵀJ_m, the FK normal equations),
    /// and indefinite or singular ones.
    #[test]
    fn factor_solve_and_inverse_are_nalgebras_bit_for_bit() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let (mut positive, mut refused) = (0, 0);
        for n in 0..20_000 {
            let b = Matrix3::from_fn(|_, _| rng.next() * 10f64.powi((n % 7) - 3));
            let eps = 10f64.powi((n % 14) - 12);
            let a = match n % 10 {
                // indefinite
                0 => b + b.transpose(),
                // singular: a zero row and column
                1 => {
                    let mut s = b.transpose() * b;
                    s.row_mut(1).fill(0.0);
                    s.column_mut(1).fill(0.0);
                    s
                }
                _ => b.transpose() * b + Matrix3::identity() * eps,
            };
            let rhs = Vector3::from_fn(|_, _| rng.next());
            let ours = Cholesky3::new(&a);
            match a.cholesky() {
                Some(c) => {
                    let ours = ours.unwrap_or_else(|| panic!("refused {a}"));
                    assert!(
                        same_bits(ours.solve(&rhs).as_slice(), c.solve(&rhs).as_slice()),
                        "solve differs for {a}"
                    );
                    assert!(
                        same_bits(ours.inverse().as_slice(), c.inverse().as_slice()),
                        "inverse differs for {a}"
                    );
                    positive += 1;
                }
                None => {
                    assert!(ours.is_none(), "nalgebra refuses {a}, we do not");
                    refused += 1;
                }
            }
        }
        assert!(positive > 15_000 && refused > 1_000, "{positive} {refused}");
        let nan = Matrix3::from_diagonal_element(f64::NAN);
        assert!(nan.cholesky().is_none() && Cholesky3::new(&nan).is_none());
    }
}

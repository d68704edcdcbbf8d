//! Measures what a reader attaching and detaching costs the *publisher* of each topic: the time
//! of its first `send` after a subscriber of another node appeared, and after it went away,
//! against an ordinary send.
//!
//! iceoryx2 0.10 updates a publisher's connections inside its next send. Removing a connection
//! walks the connection's used-chunk list, one atomic swap per sample of the publisher's data
//! segment (`Qos::samples_per_publisher`, sized for the worst case), however few samples the
//! reader held, so a detach costs time in proportion to that capacity, on the publisher's
//! thread: for State, Command, Truth, DriverStatus and TickLog that thread is the 10 kHz path, so
//! their QoS keeps the segments small (`r4_bus::services::MAX_SAMPLES_ON_THE_TICK_PATH`).
//!
//! `cargo run -p r4-bus --release --example detach_cost -- [ROUNDS]`

use std::time::Instant;

use r4_bus::services::Topic;
use r4_bus::{Bus, Command, DriverStatus, Reference, State, TickLog, Truth};

fn median(mut v: Vec<u64>) -> u64 {
    v.sort_unstable();
    v[v.len() / 2]
}

fn measure<T: Topic + Default>(ns: &str, rounds: usize) {
    let owner = Bus::open(ns, &format!("publisher-{}", T::SUFFIX)).unwrap();
    let reader = Bus::open(ns, &format!("reader-{}", T::SUFFIX)).unwrap();
    let mut publisher = owner.publisher::<T>().unwrap();
    // A reader that stays (a controller), so every send delivers.
    let _stays = owner.subscriber::<T>(2).unwrap();
    let sample = T::default();
    for _ in 0..100 {
        publisher.send(&sample).unwrap();
    }
    let (mut plain, mut attach, mut detach) = (Vec::new(), Vec::new(), Vec::new());
    let timed = |p: &mut r4_bus::Publisher<T>| {
        let t = Instant::now();
        p.send(&sample).unwrap();
        t.elapsed().as_nanos() as u64
    };
    for _ in 0..rounds {
        for _ in 0..20 {
            plain.push(timed(&mut publisher));
        }
        let visitor = reader.subscriber::<T>(2).unwrap();
        attach.push(timed(&mut publisher));
        drop(visitor);
        detach.push(timed(&mut publisher));
    }
    println!(
        "{:<14} {:>9} samples per publisher   send {:>6.2} µs   after an attach {:>8.1} µs   after a detach {:>8.1} µs",
        T::SUFFIX,
        T::QOS.samples_per_publisher(),
        median(plain) as f64 / 1e3,
        median(attach) as f64 / 1e3,
        median(detach) as f64 / 1e3
    );
}

fn main() {
    let rounds: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let ns = format!("detach{}", std::process::id());
    println!(
        "median of {rounds} rounds, each with one reader of another node attaching, then detaching"
    );
    measure::<State>(&ns, rounds);
    measure::<Command>(&ns, rounds);
    measure::<Truth>(&ns, rounds);
    measure::<Reference>(&ns, rounds);
    measure::<DriverStatus>(&ns, rounds);
    measure::<TickLog>(&ns, rounds);
}

use r4_bus::*;
use std::time::Duration;
fn main() {
    let ns = std::env::args().nth(1).unwrap_or("explore".into());
    let nsubs: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(3);
    let bus = Bus::open(&ns, "explorer").unwrap();
    println!("node id {}", bus.node_id());
    let mut p = bus.publisher::<State>().unwrap();
    let mut subs: Vec<_> = (0..nsubs).map(|i| bus.subscriber::<State>(if i == 0 { 16384 } else { 2 }).unwrap()).collect();
    let n = bus.notifier(Event::STATE_READY).unwrap();
    let l = bus.listener(Event::STATE_READY).unwrap();
    let t0 = std::time::Instant::now();
    for k in 0..200_000u64 {
        let s = State { tick: k, ..Default::default() };
        p.send(&s).unwrap();
        for (i, sub) in subs.iter_mut().enumerate() { if i > 0 || k % 1000 == 0 { sub.drain(|_| {}).unwrap(); } }
    }
    n.notify().unwrap();
    println!("sent in {:?}; woke {}", t0.elapsed(), l.timed_wait(Duration::from_millis(10)).unwrap());
    let t = std::time::Instant::now();
    let r = l.timed_wait(Duration::from_micros(50)).unwrap();
    println!("timed_wait 50us took {:?} -> {}", t.elapsed(), r);
    let t = std::time::Instant::now();
    let r = l.timed_wait(Duration::from_micros(300)).unwrap();
    println!("timed_wait 300us took {:?} -> {}", t.elapsed(), r);
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    for line in status.lines().filter(|l| l.starts_with("Sig")) { println!("{line}"); }
    if std::env::var("HOLD").is_ok() { std::thread::sleep(Duration::from_secs(600)); }
}

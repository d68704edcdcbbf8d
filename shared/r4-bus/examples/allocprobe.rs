use r4_bus::*;
#[inline(never)]
#[unsafe(no_mangle)]
pub extern "C" fn r4_marker() { std::hint::black_box(()); }
fn main() {
    let bus = Bus::open("probe", "test").unwrap();
    let mut p = bus.publisher::<State>().unwrap();
    let mut s = bus.subscriber::<State>(16).unwrap();
    for k in 0..10 { p.send(&State { tick: k, ..Default::default() }).unwrap(); s.drain(|_| {}).unwrap(); }
    r4_marker();
    p.send(&State::default()).unwrap();
    r4_marker();
}

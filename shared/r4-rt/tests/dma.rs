//! DmaLatencyGuard either holds the request or refuses with a reason; never panics.

use r4_rt::DmaLatencyGuard;

#[test]
fn hold_works_or_refuses_cleanly() {
    match DmaLatencyGuard::hold() {
        Ok(guard) => {
            assert_eq!(guard.target_us(), 0);
            // While held, the system-wide target is 0 (the strictest request wins).
            match DmaLatencyGuard::current_system_target_us() {
                Ok(v) => assert_eq!(v, 0),
                Err(why) => println!("could not read the target back: {why}"),
            }
            drop(guard);
        }
        Err(why) => {
            println!("refused, as allowed: {why}");
            assert!(why.to_string().contains("/dev/cpu_dma_latency"), "{why}");
        }
    }
}

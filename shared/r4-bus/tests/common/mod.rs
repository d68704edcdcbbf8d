//! Helpers shared by the integration tests.

use std::sync::atomic::{AtomicU32, Ordering};

/// A namespace no other test (of this or a parallel run) uses: tag, pid, counter.
pub fn unique_ns(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let ns = format!("{tag}-{}-{n}", std::process::id());
    assert!(ns.len() <= 32, "namespace {ns} too long");
    ns
}

//! The stop flag, set by a real SIGTERM/SIGINT delivered to this process.

use r4_rt::signals;

#[test]
fn sigterm_and_sigint_set_the_stop_flag() {
    signals::install().expect("installing the handlers");
    signals::install().expect("installing twice is harmless");
    assert!(!signals::stop_requested());
    assert_eq!(signals::last_signal(), None);
    // SAFETY: raise has no preconditions; our handler is installed, so the process survives.
    assert_eq!(unsafe { libc::raise(libc::SIGTERM) }, 0);
    assert!(signals::stop_requested());
    assert_eq!(signals::last_signal(), Some(libc::SIGTERM));
    // SAFETY: as above.
    assert_eq!(unsafe { libc::raise(libc::SIGINT) }, 0);
    assert_eq!(signals::last_signal(), Some(libc::SIGINT));
    assert!(signals::stop_requested());
}

//! Taking real-time privileges for the calling (control) thread, and reporting what was granted.
//!
//! Scope of each item:
//! - SCHED_FIFO and CPU affinity apply to the **calling thread only** (`pthread_setschedparam`
//!   on `pthread_self()`, `sched_setaffinity(0, ..)`, where 0 means the calling thread). Threads
//!   that this thread creates *afterwards* inherit both, so call [`RtSetup::apply`] first thing
//!   inside the control thread and spawn helpers from elsewhere.
//! - Memory locking (`mlockall(MCL_CURRENT | MCL_FUTURE)`) is process-wide by nature: the kernel
//!   has no per-thread lock. Every mapping of the process, present and future, stays resident.
//! - The DMA latency request is system-wide, held while the returned [`RtSetup`] lives.
//! - Stack prefaulting touches the calling thread's stack only.
//!
//! The OS may refuse any item (no CAP_SYS_NICE, a low RLIMIT_MEMLOCK, a cpuset without the
//! CPU, no /dev/cpu_dma_latency...). A refusal is reported with the errno text, never panics,
//! and the remaining items are still attempted.

use serde::{Deserialize, Serialize};

use crate::dma::DmaLatencyGuard;
use crate::errno_text;

/// Real-time settings for one control thread; embeddable in the daemons' configuration.
/// Every field defaults to "not requested".
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtConfig {
    /// SCHED_FIFO priority (1 ..= 99 on Linux) for the control thread.
    pub sched_fifo_priority: Option<u8>,
    /// The one CPU the control thread may run on.
    pub cpu: Option<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: process-wide.
    pub lock_memory: bool,
    /// Hold a 0 µs request on /dev/cpu_dma_latency (system-wide) while the setup lives.
    pub dma_latency_zero: bool,
    /// Touch this many KiB of the calling thread's stack so later ticks take no page faults.
    pub prefault_stack_kb: usize,
}

/// What happened to one requested item.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    NotRequested,
    /// Granted, with what exactly (e.g. "SCHED_FIFO priority 80 on thread 1234").
    Granted(String),
    /// Refused, with the reason as a sentence carrying the OS's errno text.
    Refused(String),
}

impl Outcome {
    pub fn is_granted(&self) -> bool {
        matches!(self, Outcome::Granted(_))
    }

    pub fn is_refused(&self) -> bool {
        matches!(self, Outcome::Refused(_))
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Outcome::NotRequested => f.write_str("not requested"),
            Outcome::Granted(what) => write!(f, "granted ({what})"),
            Outcome::Refused(why) => write!(f, "refused: {why}"),
        }
    }
}

/// Item-by-item result of [`RtSetup::apply`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtReport {
    pub sched_fifo: Outcome,
    pub cpu_affinity: Outcome,
    pub memory_lock: Outcome,
    pub stack_prefault: Outcome,
    pub dma_latency: Outcome,
}

impl RtReport {
    /// Every item with a short name, in a fixed order (for logging).
    pub fn items(&self) -> [(&'static str, &Outcome); 5] {
        [
            ("sched_fifo", &self.sched_fifo),
            ("cpu_affinity", &self.cpu_affinity),
            ("memory_lock", &self.memory_lock),
            ("stack_prefault", &self.stack_prefault),
            ("dma_latency", &self.dma_latency),
        ]
    }

    /// The refused items with their reasons: what the daemon warns about once.
    pub fn refusals(&self) -> impl Iterator<Item = (&'static str, &str)> {
        self.items().into_iter().filter_map(|(name, o)| match o {
            Outcome::Refused(why) => Some((name, why.as_str())),
            _ => None,
        })
    }

    pub fn any_refused(&self) -> bool {
        self.refusals().next().is_some()
    }
}

impl std::fmt::Display for RtReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, (name, outcome)) in self.items().into_iter().enumerate() {
            if i > 0 {
                f.write_str("; ")?;
            }
            write!(f, "{name}: {outcome}")?;
        }
        Ok(())
    }
}

/// The applied setup: its report, and the DMA latency request it holds while alive.
#[must_use = "dropping the RtSetup releases the DMA latency request"]
#[derive(Debug)]
pub struct RtSetup {
    report: RtReport,
    dma: Option<DmaLatencyGuard>,
}

impl RtSetup {
    /// Applies `config` to the calling thread (see the module docs for each item's scope).
    ///
    /// Order matters: affinity first, so the rest runs where the loop will; memory locking and
    /// stack prefaulting next, because faulting-in the whole process can take milliseconds and
    /// must not run at real-time priority, where it would starve the CPU; SCHED_FIFO last.
    pub fn apply(config: &RtConfig) -> RtSetup {
        let cpu_affinity = match config.cpu {
            None => Outcome::NotRequested,
            Some(cpu) => pin_to_cpu(cpu),
        };
        let memory_lock = if config.lock_memory {
            lock_memory()
        } else {
            Outcome::NotRequested
        };
        let stack_prefault = match config.prefault_stack_kb {
            0 => Outcome::NotRequested,
            kb => prefault_stack(kb),
        };
        let (dma_latency, dma) = if config.dma_latency_zero {
            match DmaLatencyGuard::hold() {
                Ok(g) => (
                    Outcome::Granted("0 µs CPU wake-up latency held".to_string()),
                    Some(g),
                ),
                Err(why) => (Outcome::Refused(why.to_string()), None),
            }
        } else {
            (Outcome::NotRequested, None)
        };
        let sched_fifo = match config.sched_fifo_priority {
            None => Outcome::NotRequested,
            Some(p) => set_fifo(p),
        };
        RtSetup {
            report: RtReport {
                sched_fifo,
                cpu_affinity,
                memory_lock,
                stack_prefault,
                dma_latency,
            },
            dma,
        }
    }

    pub fn report(&self) -> &RtReport {
        &self.report
    }

    /// The held DMA latency request, if it was requested and granted.
    pub fn dma_guard(&self) -> Option<&DmaLatencyGuard> {
        self.dma.as_ref()
    }
}

fn thread_id() -> libc::pid_t {
    // SAFETY: gettid has no preconditions and cannot fail.
    unsafe { libc::gettid() }
}

fn set_fifo(priority: u8) -> Outcome {
    // SAFETY: plain queries without pointers.
    let (lo, hi) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    let prio = i32::from(priority);
    if prio < lo || prio > hi {
        return Outcome::Refused(format!(
            "SCHED_FIFO priority {priority} is outside the range {lo}..={hi} this kernel accepts."
        ));
    }
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: pthread_self() is the live calling thread; `param` is a valid sched_param.
    // pthread_setschedparam returns the error number rather than setting errno.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    match rc {
        0 => Outcome::Granted(format!(
            "SCHED_FIFO priority {priority} on thread {}",
            thread_id()
        )),
        libc::EPERM => Outcome::Refused(format!(
            "SCHED_FIFO priority {priority} was refused: {}; it needs CAP_SYS_NICE or an \
             RLIMIT_RTPRIO of at least {priority} (systemd: LimitRTPRIO=), and a cgroup that \
             grants real-time runtime.",
            errno_text(rc)
        )),
        _ => Outcome::Refused(format!(
            "SCHED_FIFO priority {priority} was refused: {}.",
            errno_text(rc)
        )),
    }
}

fn pin_to_cpu(cpu: usize) -> Outcome {
    // cpu_set_t is a fixed bitmask of CPU_SETSIZE bits; a larger index cannot be expressed.
    let setsize = libc::CPU_SETSIZE as usize;
    if cpu >= setsize {
        return Outcome::Refused(format!(
            "CPU {cpu} cannot be expressed in an affinity mask of {setsize} CPUs."
        ));
    }
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET stays in bounds (checked above);
    // pid 0 means the calling thread, and the size matches the set passed.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        return Outcome::Granted(format!("pinned thread {} to CPU {cpu}", thread_id()));
    }
    let err = std::io::Error::last_os_error();
    let hint = if err.raw_os_error() == Some(libc::EINVAL) {
        " (that CPU does not exist, is offline, or lies outside this process's cpuset)"
    } else {
        ""
    };
    Outcome::Refused(format!("Pinning to CPU {cpu} was refused: {err}{hint}."))
}

fn lock_memory() -> Outcome {
    // MCL_ONFAULT: lock pages as they are touched, not every mapped page at once. iceoryx2
    // maps each publisher's worst-case segment (hundreds of MB for the whole stack) but touches
    // little of it; MCL_CURRENT alone made all 253 MB resident here, with ONFAULT 46 MB stayed.
    // SAFETY: mlockall takes only flags.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
    if rc == 0 {
        return Outcome::Granted(
            "mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT), process-wide".to_string(),
        );
    }
    let err = std::io::Error::last_os_error();
    let hint = match err.raw_os_error() {
        Some(libc::ENOMEM) => {
            "; RLIMIT_MEMLOCK is smaller than the process (systemd: LimitMEMLOCK=infinity)"
        }
        Some(libc::EPERM) => "; it needs CAP_IPC_LOCK or a sufficient RLIMIT_MEMLOCK",
        _ => "",
    };
    Outcome::Refused(format!("Locking memory was refused: {err}{hint}."))
}

/// Stack that must remain untouched below the prefaulted region: room for the frames of the
/// code that runs after us, and for the guard page.
const STACK_MARGIN: usize = 64 * 1024;
const PAGE: usize = 4096;

fn prefault_stack(kb: usize) -> Outcome {
    let want = kb.saturating_mul(1024);
    // Each recursion frame holds one page plus a little bookkeeping; allow 1/16 for it.
    let needed = want.saturating_add(want / 16).saturating_add(STACK_MARGIN);
    match stack_room_bytes() {
        Err(why) => Outcome::Refused(why.to_string()),
        Ok(room) if room < needed => Outcome::Refused(format!(
            "Prefaulting {kb} KiB of stack was refused: only {} KiB of this thread's stack \
             remain (a spawned thread's stack size is set by its builder).",
            room / 1024
        )),
        Ok(_) => {
            touch_stack(want.div_ceil(PAGE));
            Outcome::Granted(format!("{kb} KiB of stack touched"))
        }
    }
}

/// pthread could not say where this thread's stack is.
#[derive(Debug, thiserror::Error)]
#[error("Reading this thread's stack bounds failed: {0}.")]
struct StackBoundsError(#[source] std::io::Error);

/// Bytes of stack between the current stack pointer and the bottom of this thread's stack.
fn stack_room_bytes() -> Result<usize, StackBoundsError> {
    let marker = 0u8;
    let here = std::hint::black_box(&marker) as *const u8 as usize;
    // SAFETY: `attr` is initialised by pthread_getattr_np before use and destroyed after;
    // the out-pointers are valid locals.
    unsafe {
        let mut attr: libc::pthread_attr_t = std::mem::zeroed();
        let rc = libc::pthread_getattr_np(libc::pthread_self(), &mut attr);
        if rc != 0 {
            return Err(StackBoundsError(std::io::Error::from_raw_os_error(rc)));
        }
        let mut addr: *mut libc::c_void = std::ptr::null_mut();
        let mut size: libc::size_t = 0;
        let rc = libc::pthread_attr_getstack(&attr, &mut addr, &mut size);
        libc::pthread_attr_destroy(&mut attr);
        if rc != 0 {
            return Err(StackBoundsError(std::io::Error::from_raw_os_error(rc)));
        }
        // Stacks grow down on every Linux target r4 runs on: `addr` is the lowest address.
        Ok(here.saturating_sub(addr as usize))
    }
}

/// Touches `pages` pages of stack below the caller, one frame per page.
///
/// Recursion gives a variable-size stack region without allocation; `black_box` before and
/// after the call forces each frame's page to be written and kept, so the compiler can neither
/// elide the writes nor turn the recursion into a loop.
#[inline(never)]
fn touch_stack(pages: usize) {
    let mut page = [0u8; PAGE];
    std::hint::black_box(&mut page);
    if pages > 1 {
        touch_stack(pages - 1);
    }
    std::hint::black_box(&page);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_requested_means_nothing_done() {
        let setup = RtSetup::apply(&RtConfig::default());
        for (_, o) in setup.report().items() {
            assert_eq!(*o, Outcome::NotRequested);
        }
        assert!(!setup.report().any_refused());
        assert!(setup.dma_guard().is_none());
    }

    #[test]
    fn out_of_range_priority_and_cpu_are_refused_with_reasons() {
        assert!(matches!(set_fifo(0), Outcome::Refused(ref s) if s.contains("outside the range")));
        assert!(matches!(set_fifo(200), Outcome::Refused(_)));
        assert!(matches!(pin_to_cpu(1 << 20), Outcome::Refused(_)));
        // A CPU index that fits the mask but does not exist: EINVAL, explained.
        match pin_to_cpu(1000) {
            Outcome::Refused(s) => assert!(s.contains("does not exist"), "{s}"),
            other => panic!("CPU 1000 should not exist here: {other:?}"),
        }
    }

    #[test]
    fn stack_prefault_fits_or_is_refused() {
        // Test threads have a 2 MiB stack by default: 256 KiB fits, 1 GiB does not.
        assert!(prefault_stack(256).is_granted());
        match prefault_stack(1024 * 1024) {
            Outcome::Refused(s) => assert!(s.contains("remain"), "{s}"),
            other => panic!("1 GiB of stack cannot fit: {other:?}"),
        }
    }

    #[test]
    fn config_deserialises_with_defaults_and_rejects_unknown_fields() {
        let c: RtConfig = serde_json::from_str(r#"{"sched_fifo_priority": 80, "cpu": 1}"#)
            .expect("a valid partial config");
        assert_eq!(c.sched_fifo_priority, Some(80));
        assert_eq!(c.cpu, Some(1));
        assert!(!c.lock_memory && !c.dma_latency_zero && c.prefault_stack_kb == 0);
        let bad = serde_json::from_str::<RtConfig>(r#"{"sched_fifo": 80}"#);
        assert!(bad.is_err());
        let roundtrip: RtConfig =
            serde_json::from_str(&serde_json::to_string(&c).expect("serialisable"))
                .expect("round trip");
        assert_eq!(roundtrip, c);
    }

    #[test]
    fn report_lists_refusals() {
        let r = RtReport {
            sched_fifo: Outcome::Refused("no".into()),
            cpu_affinity: Outcome::Granted("cpu 1".into()),
            memory_lock: Outcome::NotRequested,
            stack_prefault: Outcome::NotRequested,
            dma_latency: Outcome::Refused("absent".into()),
        };
        let refused: Vec<_> = r.refusals().collect();
        assert_eq!(
            refused,
            vec![("sched_fifo", "no"), ("dma_latency", "absent")]
        );
        assert!(r.any_refused());
        assert!(r.to_string().contains("cpu_affinity: granted (cpu 1)"));
    }
}

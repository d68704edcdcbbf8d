//! A counting global allocator: proves in tests that a tick loop performs no allocation, and
//! audits the daemons' control loops ([`AllocationAudit`]; the daemons on the 10 kHz path
//! install it as their global allocator).
//!
//! ```ignore
//! #[global_allocator]
//! static A: r4_rt::alloc_counter::CountingAlloc = r4_rt::alloc_counter::CountingAlloc::new();
//!
//! let before = r4_rt::alloc_counter::allocations_on_this_thread();
//! tick();
//! assert_eq!(r4_rt::alloc_counter::allocations_on_this_thread(), before);
//! ```
//!
//! Counts are per thread, so other threads of the test harness do not disturb a measurement.
//! The counter is a `thread_local!` with const initialisation holding a `Cell<u64>`: such a slot
//! needs no lazy registration and no destructor, so touching it from inside the allocator cannot
//! allocate (which would recurse) nor fail after thread teardown has begun.

use std::alloc::{GlobalAlloc, Layout, System};
use std::backtrace::Backtrace;
use std::cell::{Cell, RefCell};

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
    /// Backtraces still to take of this thread's system allocations (see [`TRACE_ENV`]).
    static TRACE_LEFT: Cell<u32> = const { Cell::new(0) };
    /// Set while a backtrace is being taken: its own allocations are neither counted nor traced.
    static IN_TRACE: Cell<bool> = const { Cell::new(false) };
    static TRACES: RefCell<Vec<Backtrace>> = const { RefCell::new(Vec::new()) };
}

/// Environment variable: `R4_ALLOCATION_TRACE=N` makes an [`AllocationAudit`] take a backtrace
/// of the first N system allocations its loop makes after the warm-up and log them with its
/// summary ([`AllocationAudit::traces`]): where a loop's heap use comes from, for diagnosis
/// only (each backtrace costs the loop milliseconds).
pub const TRACE_ENV: &str = "R4_ALLOCATION_TRACE";

#[inline]
fn count_one() {
    // `try_with` rather than `with`: an allocation during thread teardown must not panic
    // inside the allocator; it is simply not counted.
    if IN_TRACE.try_with(Cell::get).unwrap_or(true) {
        return;
    }
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    if TRACE_LEFT.try_with(Cell::get).unwrap_or(0) > 0 {
        trace_one();
    }
}

#[cold]
#[inline(never)]
fn trace_one() {
    IN_TRACE.set(true);
    TRACE_LEFT.set(TRACE_LEFT.get() - 1);
    let bt = Backtrace::force_capture();
    let _ = TRACES.try_with(|t| t.borrow_mut().push(bt));
    IN_TRACE.set(false);
}

/// Allocations (`alloc`, `alloc_zeroed`, `realloc`) made by the calling thread so far.
pub fn allocations_on_this_thread() -> u64 {
    ALLOCATIONS.try_with(Cell::get).unwrap_or(0)
}

/// Runs `f` and returns its result with the number of allocations it made on this thread.
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = allocations_on_this_thread();
    let r = f();
    (r, allocations_on_this_thread() - before)
}

/// The system allocator, counting every allocation per thread. Frees are not counted: the
/// question asked is "did this code ask the allocator for memory", and a free implies an
/// earlier allocation anyway.
#[derive(Debug, Default, Clone, Copy)]
pub struct CountingAlloc;

impl CountingAlloc {
    pub const fn new() -> Self {
        Self
    }
}

// SAFETY: a call is either served by the calling thread's block pool (`crate::pool`, blocks of
// memory set aside at start-up that fit the layout) or forwarded unchanged to `System`; a block
// goes back to its pool and anything else to `System`. The counting touches only thread-local
// `Cell`s, which neither allocate nor unwind.
unsafe impl GlobalAlloc for CountingAlloc {
    #[inline]
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: called from the global allocator.
        if let Some(p) = unsafe { crate::pool::take(layout) } {
            return p;
        }
        count_one();
        // SAFETY: same contract as ours, forwarded.
        unsafe { System.alloc(layout) }
    }

    #[inline]
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: called from the global allocator; the block holds at least layout.size() bytes.
        if let Some(p) = unsafe { crate::pool::take(layout) } {
            unsafe { p.write_bytes(0, layout.size()) };
            return p;
        }
        count_one();
        // SAFETY: same contract as ours, forwarded.
        unsafe { System.alloc_zeroed(layout) }
    }

    #[inline]
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if crate::pool::is_pool_block(ptr) {
            // A pool block is moved, never resized in place.
            // SAFETY: the caller guarantees a valid layout for new_size with the old alignment.
            let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
            let new = unsafe { self.alloc(new_layout) };
            if !new.is_null() {
                // SAFETY: both regions are valid for the smaller size and do not overlap.
                unsafe {
                    std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size));
                    self.dealloc(ptr, layout);
                }
            }
            return new;
        }
        count_one();
        // SAFETY: same contract as ours, forwarded.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    #[inline]
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: ptr came from this allocator and is freed once.
        if unsafe { crate::pool::give_back(ptr) } {
            return;
        }
        // SAFETY: same contract as ours, forwarded.
        unsafe { System.dealloc(ptr, layout) }
    }
}

pub use crate::pool::{PoolError, pool_allocations_on_this_thread, use_pool_on_this_thread};

/// Is [`CountingAlloc`] this process's global allocator? (Without it every count stays 0,
/// which must not pass for "allocates nothing".)
pub fn installed() -> bool {
    let before = allocations_on_this_thread() + pool_allocations_on_this_thread();
    let probe = std::hint::black_box(Box::new(0u64));
    drop(probe);
    allocations_on_this_thread() + pool_allocations_on_this_thread() > before
}

/// What a control loop asks of the heap once warmed up: from its `warmup`-th iteration on,
/// the allocations its thread made from the system allocator, the blocks it took from its
/// preallocated pool (see [`use_pool_on_this_thread`]), and the iceoryx2 loans made meanwhile
/// (each of which allocates one small block inside iceoryx2 0.10). Call
/// [`iteration`](Self::iteration) once per loop turn, from the loop's thread; it reads three
/// thread-local counters and allocates nothing.
#[derive(Debug)]
pub struct AllocationAudit {
    warmup: u64,
    seen: u64,
    loans: fn() -> u64,
    from: Option<(u64, u64, u64)>,
    trace: u32,
}

/// The result of an [`AllocationAudit`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AuditSummary {
    /// Loop turns counted (after the warm-up).
    pub iterations: u64,
    /// Allocations from the system allocator on the loop's thread during them.
    pub allocations: u64,
    /// Blocks taken from the thread's pool during them.
    pub pool_blocks: u64,
    /// iceoryx2 loans during them.
    pub loans: u64,
}

impl AllocationAudit {
    /// `loans`: the calling thread's loan count (`r4_bus::loans_on_this_thread`).
    /// Reads [`TRACE_ENV`] (a count of backtraces to take; 0 or unset: none).
    pub fn new(warmup: u64, loans: fn() -> u64) -> Self {
        let trace = std::env::var(TRACE_ENV)
            .ok()
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(0);
        Self {
            warmup,
            seen: 0,
            loans,
            from: None,
            trace,
        }
    }

    /// Takes a backtrace of the first `n` system allocations after the warm-up, whatever
    /// [`TRACE_ENV`] says.
    pub fn with_trace(mut self, n: u32) -> Self {
        self.trace = n;
        self
    }

    /// The backtraces taken on this thread (see [`TRACE_ENV`]), one text each; call it from
    /// the loop's thread once the loop is done.
    pub fn traces(&self) -> Vec<String> {
        // Tracing ends first: formatting a backtrace allocates while it holds std's backtrace
        // lock, and a trace taken then would wait for that lock for ever.
        TRACE_LEFT.set(0);
        TRACES.with(|t| t.borrow().iter().map(|b| b.to_string()).collect())
    }

    #[inline]
    pub fn iteration(&mut self) {
        self.seen += 1;
        if self.seen == self.warmup.max(1) {
            self.from = Some((
                allocations_on_this_thread(),
                pool_allocations_on_this_thread(),
                (self.loans)(),
            ));
            TRACE_LEFT.set(self.trace);
        }
    }

    /// None before the warm-up ended, or when the counting allocator is not installed.
    pub fn summary(&self) -> Option<AuditSummary> {
        let (a0, p0, l0) = self.from?;
        // The loop is done: what allocates from here on is not its to trace.
        TRACE_LEFT.set(0);
        // Read before the probe of `installed`, which allocates.
        let s = AuditSummary {
            iterations: self.seen - self.warmup.max(1),
            allocations: allocations_on_this_thread() - a0,
            pool_blocks: pool_allocations_on_this_thread() - p0,
            loans: (self.loans)() - l0,
        };
        installed().then_some(s)
    }
}

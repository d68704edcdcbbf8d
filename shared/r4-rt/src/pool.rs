//! A preallocated pool of small blocks for a control thread, served by [`CountingAlloc`].
//!
//! iceoryx2 0.10 allocates one small shared state (48 bytes) per loaned sample, inside
//! `Publisher::loan_uninit`; no public API avoids it. A control thread that calls
//! [`use_pool_on_this_thread`] before its loop gets those blocks from memory set aside at start-up
//! instead of from the system allocator: taking and returning a block is a pointer swap on a
//! thread-local free list, O(1), no lock, no system call, no page fault (the blocks are touched
//! when the pool is built, and `mlockall` keeps them resident). Allocations that do not fit a
//! block, or that come while the pool is empty, go to the system allocator and are counted as
//! such, so an audit still sees them.
//!
//! A block freed by another thread than its owner is pushed onto the owner's "remote" list with
//! a compare-and-swap; the owner takes that whole list at once (one atomic swap) when its local
//! list runs dry. Only pushes race, and a push never reads a node another thread may free, so
//! the list has no ABA problem.
//!
//! [`CountingAlloc`]: crate::alloc_counter::CountingAlloc

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ptr::null_mut;
use std::sync::atomic::{AtomicPtr, AtomicUsize, Ordering};

/// Size and largest alignment of a pool block, bytes.
pub const BLOCK_SIZE: usize = 64;
/// Threads that may own a pool in one process.
pub const MAX_POOLS: usize = 8;

/// A free block: its first word links to the next free one.
struct Node {
    next: *mut Node,
}

/// The pools of the process, so that any thread can tell a pool block from a system one.
struct Registry {
    base: [AtomicUsize; MAX_POOLS],
    end: [AtomicUsize; MAX_POOLS],
    remote: [AtomicPtr<Node>; MAX_POOLS],
    used: AtomicUsize,
}

static REGISTRY: Registry = Registry {
    base: [const { AtomicUsize::new(0) }; MAX_POOLS],
    end: [const { AtomicUsize::new(0) }; MAX_POOLS],
    remote: [const { AtomicPtr::new(null_mut()) }; MAX_POOLS],
    used: AtomicUsize::new(0),
};

const NONE: usize = usize::MAX;

thread_local! {
    /// Index of this thread's pool in the registry, or NONE.
    static MINE: Cell<usize> = const { Cell::new(NONE) };
    /// This thread's local free list.
    static FREE: Cell<*mut Node> = const { Cell::new(null_mut()) };
    /// Blocks handed out from this thread's pool so far.
    static HANDED_OUT: Cell<u64> = const { Cell::new(0) };
}

/// Why a thread gets no block pool.
#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    #[error("this thread already has a block pool")]
    AlreadyHasOne,
    #[error("a block pool needs at least one block")]
    NoBlocks,
    #[error("at most {MAX_POOLS} threads of a process may have a block pool")]
    TooManyPools,
    #[error(transparent)]
    Layout(#[from] std::alloc::LayoutError),
    #[error("cannot set {bytes} bytes aside for a block pool")]
    OutOfMemory { bytes: usize },
}

/// Sets `blocks` blocks of [`BLOCK_SIZE`] bytes aside for the calling thread (one system
/// allocation, now). Effective only where [`crate::alloc_counter::CountingAlloc`] is the global
/// allocator. A thread has at most one pool; a process at most [`MAX_POOLS`].
pub fn use_pool_on_this_thread(blocks: usize) -> Result<(), PoolError> {
    if MINE.with(Cell::get) != NONE {
        return Err(PoolError::AlreadyHasOne);
    }
    if blocks == 0 {
        return Err(PoolError::NoBlocks);
    }
    let idx = REGISTRY.used.fetch_add(1, Ordering::AcqRel);
    if idx >= MAX_POOLS {
        return Err(PoolError::TooManyPools);
    }
    let layout = Layout::from_size_align(blocks * BLOCK_SIZE, BLOCK_SIZE)?;
    // SAFETY: a non-zero size; the memory is never returned (the pool lives as long as the
    // process, and blocks may still be in use anywhere).
    let base = unsafe { System.alloc_zeroed(layout) };
    if base.is_null() {
        return Err(PoolError::OutOfMemory {
            bytes: layout.size(),
        });
    }
    let mut head: *mut Node = null_mut();
    for i in (0..blocks).rev() {
        // SAFETY: block i lies inside the allocation and is aligned for a Node.
        unsafe {
            let n = base.add(i * BLOCK_SIZE).cast::<Node>();
            n.write(Node { next: head });
            head = n;
        }
    }
    FREE.with(|f| f.set(head));
    REGISTRY.base[idx].store(base as usize, Ordering::Release);
    REGISTRY.end[idx].store(base as usize + blocks * BLOCK_SIZE, Ordering::Release);
    MINE.with(|m| m.set(idx));
    Ok(())
}

/// Blocks the calling thread has taken from its pool so far.
pub fn pool_allocations_on_this_thread() -> u64 {
    HANDED_OUT.try_with(Cell::get).unwrap_or(0)
}

fn in_pool(idx: usize, p: usize) -> bool {
    p >= REGISTRY.base[idx].load(Ordering::Acquire) && p < REGISTRY.end[idx].load(Ordering::Acquire)
}

/// The pool that `ptr` belongs to, if any.
fn owner(ptr: *mut u8) -> Option<usize> {
    let p = ptr as usize;
    (0..REGISTRY.used.load(Ordering::Acquire).min(MAX_POOLS)).find(|&i| in_pool(i, p))
}

/// A block of the calling thread's pool for `layout`, or None (no pool, too large, or empty).
///
/// # Safety
/// Called from the global allocator only.
#[inline]
pub(crate) unsafe fn take(layout: Layout) -> Option<*mut u8> {
    if layout.size() > BLOCK_SIZE || layout.align() > BLOCK_SIZE {
        return None;
    }
    let idx = MINE.try_with(Cell::get).ok().filter(|&i| i != NONE)?;
    let mut head = FREE.try_with(Cell::get).ok()?;
    if head.is_null() {
        // Blocks other threads gave back, all at once.
        head = REGISTRY.remote[idx].swap(null_mut(), Ordering::Acquire);
    }
    if head.is_null() {
        return None;
    }
    // SAFETY: `head` is a free block of this thread's pool; nobody else reads it now.
    let next = unsafe { (*head).next };
    let _ = FREE.try_with(|f| f.set(next));
    let _ = HANDED_OUT.try_with(|n| n.set(n.get() + 1));
    Some(head.cast())
}

/// Takes `ptr` back if it is a pool block (returns true); otherwise leaves it to the caller.
///
/// # Safety
/// `ptr` was returned by the global allocator and is freed exactly once.
#[inline]
pub(crate) unsafe fn give_back(ptr: *mut u8) -> bool {
    if REGISTRY.used.load(Ordering::Relaxed) == 0 {
        return false;
    }
    let Some(idx) = owner(ptr) else { return false };
    let node = ptr.cast::<Node>();
    let mine = MINE.try_with(Cell::get).ok() == Some(idx);
    if mine && FREE.try_with(|_| ()).is_ok() {
        // SAFETY: the block is ours and free from now on.
        unsafe {
            node.write(Node {
                next: FREE.with(Cell::get),
            })
        };
        FREE.with(|f| f.set(node));
        return true;
    }
    let remote = &REGISTRY.remote[idx];
    let mut head = remote.load(Ordering::Relaxed);
    loop {
        // SAFETY: the block is free from now on; only this thread touches it until published.
        unsafe { node.write(Node { next: head }) };
        match remote.compare_exchange_weak(head, node, Ordering::Release, Ordering::Relaxed) {
            Ok(_) => return true,
            Err(h) => head = h,
        }
    }
}

/// Is `ptr` a block of some pool?
pub(crate) fn is_pool_block(ptr: *mut u8) -> bool {
    REGISTRY.used.load(Ordering::Relaxed) > 0 && owner(ptr).is_some()
}

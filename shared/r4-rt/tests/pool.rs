//! The block pool: small allocations of a pool thread never reach the system allocator, blocks
//! come back (also from other threads), and everything else still goes to the system.

use r4_rt::alloc_counter::{
    CountingAlloc, allocations_on_this_thread, pool_allocations_on_this_thread,
    use_pool_on_this_thread,
};
use std::hint::black_box;

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new();

/// (system allocations, pool blocks) made by `f` on this thread.
fn counts(f: impl FnOnce()) -> (u64, u64) {
    let (a, p) = (
        allocations_on_this_thread(),
        pool_allocations_on_this_thread(),
    );
    f();
    (
        allocations_on_this_thread() - a,
        pool_allocations_on_this_thread() - p,
    )
}

#[test]
fn small_blocks_come_from_the_pool_and_go_back_to_it() {
    std::thread::spawn(|| {
        use_pool_on_this_thread(4).unwrap();
        assert!(use_pool_on_this_thread(4).is_err(), "one pool per thread");
        // A 48-byte allocation (iceoryx2's per-loan state) and its free, many times: the pool.
        let mut first = 0usize;
        let (sys, pool) = counts(|| {
            for i in 0..10_000u64 {
                let b = black_box(Box::new([i; 6]));
                let at = &*b as *const _ as usize;
                if i == 0 {
                    first = at;
                }
                assert_eq!(at, first, "the freed block is the next one handed out");
                assert_eq!(b[5], i);
            }
        });
        assert_eq!((sys, pool), (0, 10_000));
        // Too large for a block: the system allocator, counted.
        let (sys, pool) = counts(|| drop(black_box(vec![0u8; 65])));
        assert_eq!((sys, pool), (1, 0));
        // Over-aligned: the system too.
        #[repr(align(128))]
        struct Wide(#[allow(dead_code)] [u8; 16]);
        let (sys, _) = counts(|| drop(black_box(Box::new(Wide([1; 16])))));
        assert_eq!(sys, 1);
        // An empty pool falls back to the system, and recovers when blocks come back.
        let held: Vec<Box<u64>> = (0..4).map(|i| black_box(Box::new(i))).collect();
        let (sys, pool) = counts(|| drop(black_box(Box::new(9u64))));
        assert_eq!((sys, pool), (1, 0), "pool exhausted");
        drop(held);
        let (sys, pool) = counts(|| drop(black_box(Box::new(9u64))));
        assert_eq!((sys, pool), (0, 1));
        // Zeroed blocks are zero.
        let z = black_box(Box::new([0u64; 8]));
        assert!(z.iter().all(|&x| x == 0));
    })
    .join()
    .unwrap();
}

#[test]
fn a_block_freed_by_another_thread_returns_to_its_owner() {
    std::thread::spawn(|| {
        use_pool_on_this_thread(2).unwrap();
        let a = black_box(Box::new(1u64));
        let b = black_box(Box::new(2u64));
        let (pa, pb) = (&*a as *const u64 as usize, &*b as *const u64 as usize);
        // Both blocks out; freed elsewhere.
        std::thread::spawn(move || drop((a, b))).join().unwrap();
        // The local list is empty: the next two come from the remote list, the third from the
        // system.
        let (sys, pool) = counts(|| {
            let x = black_box(Box::new(3u64));
            let y = black_box(Box::new(4u64));
            let mut got = [&*x as *const u64 as usize, &*y as *const u64 as usize];
            got.sort();
            let mut want = [pa, pb];
            want.sort();
            assert_eq!(got, want, "the owner's own blocks came back");
            let z = black_box(Box::new(5u64));
            drop((x, y, z));
        });
        assert_eq!((sys, pool), (1, 2));
    })
    .join()
    .unwrap();
}

#[test]
fn growing_a_pool_block_moves_it_to_the_system_with_its_contents() {
    std::thread::spawn(|| {
        use_pool_on_this_thread(8).unwrap();
        let mut v: Vec<u8> = Vec::with_capacity(16);
        v.extend(0..16u8);
        let (sys, _) = counts(|| {
            v.reserve(1000);
            black_box(&v);
        });
        assert_eq!(sys, 1, "the grown vector lives in the system heap");
        assert_eq!(v, (0..16u8).collect::<Vec<_>>());
    })
    .join()
    .unwrap();
}

#[test]
fn threads_without_a_pool_use_the_system_as_before() {
    let (sys, pool) = counts(|| drop(black_box(Box::new(1u64))));
    assert_eq!((sys, pool), (1, 0));
}

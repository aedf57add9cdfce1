//! Does publishing allocate? A counting global allocator counts the allocations made on
//! this test's thread while it publishes (`loan_uninit` → `write_payload` → `send`, then
//! the event `notify`) thousands of times after a warm-up, with a subscriber connected.
//! The daemon's tick publishes exactly this way, so it must count zero.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use poise_ipc::{GainSet, GainSource, IpcConfig, StateSample};

struct Counting;

thread_local! {
    // const-initialised Cells: touching them never allocates.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // try_with: the allocator also runs during thread teardown.
    let _ = COUNTING.try_with(|c| {
        if c.get() {
            let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
        }
    });
}

// SAFETY: every call is forwarded unchanged to the system allocator; counting touches
// only a thread-local and never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract for `alloc`, forwarded.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract for `alloc_zeroed`, forwarded.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: `ptr` came from this allocator, i.e. from `System`; contract forwarded.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator, i.e. from `System`; contract forwarded.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn count_allocs(f: impl FnOnce()) -> u64 {
    ALLOCS.with(|a| a.set(0));
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCS.with(|a| a.get())
}

/// A private iceoryx2 world; its shared memory is removed on drop.
struct World {
    _dir: tempfile::TempDir,
    config: IpcConfig,
}

impl Drop for World {
    fn drop(&mut self) {
        let _ = self.config.remove_private_shm();
    }
}

fn isolated(tag: &str) -> World {
    static SEQ: AtomicU32 = AtomicU32::new(0);
    let dir = tempfile::Builder::new().prefix("pipc").tempdir().unwrap();
    let n = SEQ.fetch_add(1, Ordering::Relaxed);
    let prefix = format!("pa{}_{n}_", std::process::id());
    let config = IpcConfig::isolated(&format!("a-{tag}"), &prefix, dir.path());
    World { _dir: dir, config }
}

#[test]
fn steady_state_publish_allocates_one_rc_per_loan() {
    const WARMUP: u64 = 100;
    const N: u64 = 5_000;
    let w = isolated("state");
    let node = w.config.open_node("alloc").unwrap();
    let publisher = node.state_publisher().unwrap();
    let subscriber = node.state_subscriber().unwrap();

    let mut sample = StateSample::default();
    let (mut publish_allocs, mut receive_allocs, mut wait_allocs) = (0, 0, 0);
    let mut received = 0u64;
    for tick in 0..WARMUP + N {
        sample.tick = tick;
        sample.x[0] = tick as f64;
        let measured = tick >= WARMUP;
        let a = count_allocs(|| {
            assert_eq!(publisher.publish(&sample).unwrap(), 1);
        });
        // The subscriber side, counted apart: a recorder wants to know too.
        let w = count_allocs(|| {
            assert!(subscriber.wait(Duration::ZERO).unwrap() >= 1);
        });
        let r = count_allocs(|| {
            while let Some(s) = subscriber.receive().unwrap() {
                assert_eq!(s.tick, received);
                received += 1;
            }
        });
        if measured {
            publish_allocs += a;
            wait_allocs += w;
            receive_allocs += r;
        }
    }
    assert_eq!(received, WARMUP + N);
    eprintln!(
        "over {N} ticks after {WARMUP} warm-up: publish+notify {publish_allocs} allocations, \
         listener wait {wait_allocs}, receive {receive_allocs}"
    );
    // iceoryx2 0.10 `loan_uninit` wraps every loaned chunk in a fresh `Rc` (48 bytes,
    // `ChunkMutSharedState::new`), freed again by `send`: exactly one heap allocation per
    // published sample, whatever the payload. If this changes, update the crate docs.
    assert_eq!(publish_allocs, N, "allocations per publish changed");
    assert_eq!(wait_allocs, 0, "listener wait allocated");
    assert_eq!(receive_allocs, 0, "receive allocated");
}

#[test]
fn the_allocation_is_in_the_loan_not_in_send_or_notify() {
    let w = isolated("parts");
    let node = w.config.open_node("alloc").unwrap();
    let publisher = node.state_publisher().unwrap();
    let subscriber = node.state_subscriber().unwrap();
    for _ in 0..100 {
        publisher.publish(&StateSample::default()).unwrap();
        while subscriber.receive().unwrap().is_some() {}
    }
    let raw = publisher.publisher();
    let mut loaned = None;
    let loan = count_allocs(|| loaned = Some(raw.loan_uninit().unwrap()));
    let mut written = None;
    let write = count_allocs(|| {
        written = Some(loaned.take().unwrap().write_payload(StateSample::default()))
    });
    let send = count_allocs(|| assert_eq!(written.take().unwrap().send().unwrap(), 1));
    let notify = count_allocs(|| assert_eq!(publisher.notifier().unwrap().notify().unwrap(), 1));
    eprintln!("loan_uninit {loan}, write_payload {write}, send {send}, notify {notify}");
    assert_eq!((loan, write, send, notify), (1, 0, 0, 0));
}

#[test]
fn the_send_after_a_subscriber_joins_sets_up_the_connection() {
    // The send after a subscriber appears opens and maps that subscriber's connection
    // inside `send`, on the caller's thread: more allocations (and syscalls) that tick.
    let w = isolated("join");
    let node = w.config.open_node("alloc").unwrap();
    let publisher = node.gains_publisher().unwrap();
    let g = GainSet::new(1, 0, GainSource::Config, "lqr", &[-1.0; 4]).unwrap();
    for _ in 0..10 {
        publisher.publish(&g).unwrap();
    }
    let alone = count_allocs(|| assert_eq!(publisher.publish(&g).unwrap(), 0));
    let _late = node.gains_subscriber().unwrap();
    let joined = count_allocs(|| assert_eq!(publisher.publish(&g).unwrap(), 1));
    let after = count_allocs(|| assert_eq!(publisher.publish(&g).unwrap(), 1));
    eprintln!(
        "send alone: {alone} allocations; right after a subscriber joined: {joined}; next: {after}"
    );
    assert_eq!((alone, after), (1, 1));
    assert!(
        joined > after,
        "connection setup no longer allocates: update the docs"
    );
}

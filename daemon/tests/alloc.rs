//! The tick allocates nothing: a counting global allocator over thousands of ticks of the
//! real engine — simulated robot with each estimator kind, the state-feedback law, the sample queue to the publisher
//! thread — including gain swaps, a controller switch, arming and reference changes
//! arriving through the mailbox; from the switch on the law has integral action (five
//! gains, rescaled at every gain change, reset while disarmed). Every command's acknowledgement is checked (the tick it
//! applied at, the gain set and controller it left active), so the test fails if the mailbox
//! were ignored. The real-time loop's clock and absolute sleep are counted too. Its own
//! test binary, so no other test allocates meanwhile.

use crossbeam_queue::ArrayQueue;
use poise_control::EstimatorKind;
use poise_daemon::{QueueSink, limits_of};
use poise_engine::Config;
use poise_engine::controllers::InProcess;
use poise_engine::driver::sim::SimDriver;
use poise_engine::engine::{
    Command, ControllerSlot, Engine, EngineParts, Event, GainSlot, Mailbox, TrialSpec, Wake,
};
use poise_ipc::GainSource;
use poise_plugin::{Controller, Params, PoiseGains, StateFeedback};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::sync::Arc;

struct Counting;
// Per thread, both: the test harness runs the other test on another thread at the same
// time, and its allocations must not land in this one's count.
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn count_one() {
    if COUNTING.with(Cell::get) {
        ALLOCS.with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        // SAFETY: the caller's layout contract is passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count_one();
        // SAFETY: `ptr` came from `alloc` above with this layout (the caller's contract).
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        count_one();
        // SAFETY: as for dealloc; `new` is the caller's valid size.
        unsafe { System.realloc(ptr, layout, new) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ALLOCS.with(Cell::get);
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCS.with(Cell::get) - before)
}

const K_LQR4: [f64; 4] = [-0.25, -5.25, -0.0914, -0.462];
const K_LQR8: [f64; 4] = [-0.125, -4.174, -0.0555, -0.362];
/// Bessel-5, t_s = 1 s, discrete (poise_control::integral), and the same with less K₅.
const K_BESSEL5: [f64; 5] = [-0.2563, -3.9870, -0.0690, -0.3412, -0.4490];
const K_BESSEL5_SOFT: [f64; 5] = [-0.2563, -3.9870, -0.0690, -0.3412, -0.3];

fn law() -> Box<ControllerSlot> {
    law_with("")
}

fn law_with(params: &str) -> Box<ControllerSlot> {
    let sf = StateFeedback::create(&Params::parse(params).unwrap()).unwrap();
    Box::new(ControllerSlot {
        stepper: Box::new(InProcess(sf)),
        id: 1,
        name: "lqr".into(),
    })
}

// Each estimator the simulated driver can run (`[estimator] kind`), through the tick.
#[test]
fn thousands_of_ticks_with_swaps_allocate_nothing_with_the_kalman_filter() {
    thousands_of_ticks_with_swaps(EstimatorKind::Kalman);
}

#[test]
fn thousands_of_ticks_with_swaps_allocate_nothing_with_the_complementary_filter() {
    thousands_of_ticks_with_swaps(EstimatorKind::Complementary);
}

#[test]
fn thousands_of_ticks_with_swaps_allocate_nothing_with_the_raw_estimate() {
    thousands_of_ticks_with_swaps(EstimatorKind::Raw);
}

fn thousands_of_ticks_with_swaps(kind: EstimatorKind) {
    let mut cfg = Config::default();
    cfg.estimator.kind = kind;
    // Measurement noise too: the driver adds it to the estimate.
    cfg.sim.measurement_noise_deg = 0.1;
    let mailbox = Mailbox::new();
    let mut engine = Engine::new(
        mailbox.clone(),
        EngineParts {
            driver: Box::new(SimDriver::new(&cfg).unwrap()),
            controller: law(),
            gains: GainSlot {
                gains: PoiseGains::new(1, &K_LQR4).unwrap(),
                source: GainSource::Config,
            },
            limits: limits_of(&cfg),
            arm_at_start: true,
            dt_s: 0.01,
            excitation: Some(poise_engine::excite::Excitation::gaussian(
                0.1, 3, 0.01, 1.5,
            )),
            virtual_clock: false,
            reference: poise_control::Reference::Hold { value_rad: 0.0 },
        },
    );
    let queue = Arc::new(ArrayQueue::new(1024));
    let mut sink = QueueSink::new(queue.clone(), std::thread::current(), false);
    let mut tick = |engine: &mut Engine, k: u64| {
        engine.tick(
            Wake {
                now_ns: k * 10_000_000,
                latency_ns: 1_000,
                missed: 0,
            },
            &mut sink,
        );
    };
    // Warm up: first-use paths (thread-locals, the stats window) settle.
    for k in 0..200 {
        tick(&mut engine, k);
    }
    while queue.pop().is_some() {}

    let mut total = 0;
    let mut k = 200;
    // request id → (tick applied, gain id, controller id), from the tick's acknowledgements.
    let mut acks: BTreeMap<u64, (u64, u64, u32)> = BTreeMap::new();
    for round in 0..10u64 {
        // Everything the tick will take is built here, off the counted region.
        // Up to the switch (round 5) the 4-state law, then the integral one.
        let values: &[f64] = match (round <= 5, round % 2 == 0) {
            (true, true) => &K_LQR8,
            (true, false) => &K_LQR4,
            (false, true) => &K_BESSEL5_SOFT,
            (false, false) => &K_BESSEL5,
        };
        let gains = Box::new(GainSlot {
            gains: PoiseGains::new(10 + round, values).unwrap(),
            source: GainSource::Cli,
        });
        let trial = (round == 3).then_some(TrialSpec {
            ticks: 50,
            theta_max_rad: 0.5,
            u_max_v: 7.0,
            confirm: true,
        });
        // A lease, an excitation under it that lapses with it, then a stopped one.
        if round == 4 {
            let excitation = Box::new(poise_engine::excite::Excitation {
                for_ticks: Some(40),
                leased: true,
                ends_at_disarm: true,
                ..poise_engine::excite::Excitation::gaussian(0.2, 9, 0.01, 1.5)
            });
            for c in [
                Command::Lease {
                    request: 200,
                    holder_pid: 1,
                    ticks: 20,
                },
                Command::Excite {
                    request: 201,
                    excitation,
                },
            ] {
                mailbox.commands.push(c).ok().unwrap();
            }
        }
        if round == 7 {
            let excitation = Box::new(poise_engine::excite::Excitation::gaussian(
                0.2, 9, 0.01, 1.5,
            ));
            for c in [
                Command::Excite {
                    request: 202,
                    excitation,
                },
                Command::StopExcite { request: 203 },
            ] {
                mailbox.commands.push(c).ok().unwrap();
            }
        }
        mailbox
            .commands
            .push(Command::SetGains {
                request: round,
                gains,
                trial,
            })
            .ok()
            .unwrap();
        if round == 5 {
            let mut c = law_with("integral=true");
            c.id = 2;
            let g = Box::new(GainSlot {
                gains: PoiseGains::new(100, &K_BESSEL5).unwrap(),
                source: GainSource::Cli,
            });
            mailbox
                .commands
                .push(Command::SwitchController {
                    request: 100,
                    controller: c,
                    gains: g,
                })
                .ok()
                .unwrap();
            mailbox
                .commands
                .push(Command::SetReference {
                    request: 101,
                    reference: poise_control::Reference::ThesisTracking,
                })
                .ok()
                .unwrap();
        }
        if round == 7 {
            mailbox
                .commands
                .push(Command::Disarm { request: 102 })
                .ok()
                .unwrap();
            mailbox
                .commands
                .push(Command::Arm { request: 103 })
                .ok()
                .unwrap();
        }
        let ((), n) = counted(|| {
            for _ in 0..500 {
                tick(&mut engine, k);
                k += 1;
            }
        });
        total += n;
        // Off the tick: drop what it retired, take the samples.
        while let Some(e) = mailbox.events.pop() {
            if let Event::Applied {
                request,
                tick,
                gain_id,
                controller_id,
                ..
            } = e
            {
                let again = acks.insert(request, (tick, gain_id, controller_id));
                assert!(again.is_none(), "request {request} acknowledged twice");
            }
        }
        // Both laws ran on every tick: a gain set a law refuses would be a plugin fault.
        while let Some(s) = queue.pop() {
            assert!(
                !s.has(poise_ipc::state_flags::PLUGIN_FAULT),
                "round {round}, tick {}: plugin fault",
                s.tick
            );
        }
    }
    assert_eq!(engine.tick_count(), 5200);
    // Each round's commands wait in the mailbox and take effect at the round's first tick.
    let first_tick = |round: u64| 200 + 500 * round;
    let mut expected: BTreeMap<u64, (u64, Option<u64>, Option<u32>)> = (0..10u64)
        .map(|round| (round, (first_tick(round), Some(10 + round), None)))
        .collect();
    expected.insert(100, (first_tick(5), Some(100), Some(2)));
    expected.insert(101, (first_tick(5), None, None));
    expected.insert(102, (first_tick(7), None, None));
    expected.insert(103, (first_tick(7), None, None));
    // The lease and excitation of round 4, the excitation stopped at round 7.
    for (request, round) in [(200, 4), (201, 4), (202, 7), (203, 7)] {
        expected.insert(request, (first_tick(round), None, None));
    }
    assert_eq!(
        acks.keys().copied().collect::<Vec<_>>(),
        expected.keys().copied().collect::<Vec<_>>(),
        "every one of the 18 commands is acknowledged, and nothing else"
    );
    for (request, (tick, gain_id, controller_id)) in &expected {
        let (t, g, c) = acks[request];
        assert_eq!(t, *tick, "request {request}: applied at tick {t}");
        if let Some(g_want) = gain_id {
            assert_eq!(g, *g_want, "request {request}: gain set {g} active");
        }
        if let Some(c_want) = controller_id {
            assert_eq!(c, *c_want, "request {request}: controller {c} active");
        }
    }
    // The sets up to round 5's (queued before the switch, applied in the same tick) ran
    // controller 1, the later ones the switched-in controller 2.
    for round in 0..10u64 {
        let want = if round <= 5 { 1 } else { 2 };
        assert_eq!(acks[&round].2, want, "round {round}");
    }
    assert_eq!(sink.dropped(), 0);
    assert_eq!(
        total, 0,
        "{kind}: the tick allocated {total} times over 5000 ticks"
    );
}

/// The real-time loop's own calls on every tick: the clock and the absolute sleep (nix).
#[test]
fn the_clock_and_the_absolute_sleep_allocate_nothing() {
    use poise_engine::rt::{now_ns, sleep_until_ns};
    let ((), n) = counted(|| {
        for _ in 0..100 {
            sleep_until_ns(now_ns() + 100_000);
        }
    });
    assert_eq!(
        n, 0,
        "now_ns/sleep_until_ns allocated {n} times over 100 periods"
    );
}

#[test]
fn the_counter_counts() {
    let (v, n) = counted(|| vec![1u8; 64]);
    assert!(n >= 1 && v.len() == 64);
}

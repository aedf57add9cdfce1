//! The serial driver: the real Balboa (or `poise fakebot`) over a serial port speaking
//! `firmware/PROTOCOL.md`. A reader thread opens the port (by path, or by USB VID/PID),
//! decodes frames, checks sequence numbers, runs the estimator on every accepted SENSOR
//! frame (with the command the tick last wrote as the period's input) and publishes the
//! newest estimate and its raw measurement in a seqlock slot of atomics. The tick's `read`
//! takes that slot (no lock, no allocation) and `write` encodes a COMMAND on the stack and
//! writes it to the port with one non-blocking `write(2)`. When the device goes away the
//! reader reopens it every 200 ms; meanwhile the tick sees the sample age grow, and the
//! supervisor disarms on a stale sensor and stays disarmed until armed again.

use super::estimator::{loop_estimator, raw_of_frame};
use super::{Driver, Reading};
use crate::config::{Config, RealtimeConfig};
use nix::errno::Errno;
use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::poll::{PollFd, PollFlags, poll};
use poise_control::estimator::{LoopEstimator, RawMeasurement};
use poise_protocol::{
    Command, Deframer, Frame, MAX_ENCODED, Payload, SeqCheck, SeqTracker, cmd_flags, encode,
};
use serialport::{SerialPort, TTYPort};
use std::os::fd::{AsRawFd, BorrowedFd};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU32, AtomicU64, Ordering, fence};
use std::sync::{Arc, OnceLock};
use std::thread::{JoinHandle, Thread};

/// Buckets of the latency histogram: bucket i counts latencies in [2^i, 2^(i+1)) µs.
const LATENCY_BUCKETS: usize = 24;

/// Frame → command latencies kept for the exact percentiles: the last 1024 (about 10 s
/// at 100 Hz).
pub(crate) const LATENCY_WINDOW: usize = 1024;

/// The last [`LATENCY_WINDOW`] frame → command latencies \[ns, saturated at u32\], written
/// by the tick (one writer, one relaxed store, allocated once at start) and copied and
/// sorted by the service thread when status is asked: exact percentiles with nothing on
/// the tick but a store. A copy racing the tick may mix two neighbouring windows, which a
/// percentile over a thousand values does not notice.
pub(crate) struct LatencyRing {
    slots: Box<[AtomicU32]>,
}

impl Default for LatencyRing {
    fn default() -> Self {
        LatencyRing {
            slots: (0..LATENCY_WINDOW).map(|_| AtomicU32::new(0)).collect(),
        }
    }
}

impl LatencyRing {
    /// Store latency number `k` (0-based, the count before this one).
    fn put(&self, k: u64, lat_ns: u64) {
        let i = (k % self.slots.len() as u64) as usize;
        self.slots[i].store(lat_ns.min(u32::MAX as u64) as u32, Ordering::Relaxed);
    }

    /// The latencies held after `count` stores, sorted \[ns\] (service side: allocates).
    fn sorted(&self, count: u64) -> Vec<u64> {
        let n = (count as usize).min(self.slots.len());
        let mut v: Vec<u64> = self.slots[..n]
            .iter()
            .map(|a| a.load(Ordering::Relaxed) as u64)
            .collect();
        v.sort_unstable();
        v
    }
}

/// The q-quantile of sorted values, nearest rank as the loop statistics pick it.
pub(crate) fn quantile_sorted(sorted: &[u64], q: f64) -> Option<u64> {
    let n = sorted.len();
    (n > 0).then(|| sorted[((q * (n - 1) as f64).round() as usize).min(n - 1)])
}

/// Counters of the link, written by the reader thread and the tick, read by the service.
#[derive(Default)]
pub(crate) struct LinkStats {
    pub(crate) frames_ok: AtomicU64,
    pub(crate) crc_errors: AtomicU64,
    pub(crate) framing_errors: AtomicU64,
    pub(crate) seq_gaps: AtomicU64,
    pub(crate) replays: AtomicU64,
    pub(crate) late_frames: AtomicU64,
    pub(crate) hellos: AtomicU64,
    pub(crate) version_mismatches: AtomicU64,
    pub(crate) before_hello: AtomicU64,
    pub(crate) other_frames: AtomicU64,
    pub(crate) reconnects: AtomicU64,
    pub(crate) connected: AtomicBool,
    pub(crate) stale: AtomicBool,
    pub(crate) stale_events: AtomicU64,
    pub(crate) commands_written: AtomicU64,
    pub(crate) write_errors: AtomicU64,
    pub(crate) latency_count: AtomicU64,
    pub(crate) latency_sum_ns: AtomicU64,
    pub(crate) latency_max_ns: AtomicU64,
    pub(crate) latency_last_ns: AtomicU64,
    pub(crate) latency_hist: [AtomicU64; LATENCY_BUCKETS],
    pub(crate) latency_ring: LatencyRing,
}

/// The newest estimate: a seqlock over atomics (one writer, the reader thread).
#[derive(Default)]
struct Slot {
    seq: AtomicU64,
    x: [AtomicU64; 4],
    /// The raw measurement: both encoder counts, the gyro's bits, the accelerometer's two
    /// axes and the board time, packed into three words.
    raw: [AtomicU64; 3],
    arrival_ns: AtomicU64,
    generation: AtomicU64,
}

fn pack_raw(m: &RawMeasurement) -> [u64; 3] {
    [
        (m.encoder_counts[0] as u32 as u64) | ((m.encoder_counts[1] as u32 as u64) << 32),
        m.gyro_radps.to_bits(),
        (m.accel_lsb[0] as u16 as u64)
            | ((m.accel_lsb[1] as u16 as u64) << 16)
            | ((m.time_us as u64) << 32),
    ]
}

fn unpack_raw(w: [u64; 3]) -> RawMeasurement {
    RawMeasurement {
        time_us: (w[2] >> 32) as u32,
        encoder_counts: [w[0] as u32 as i32, (w[0] >> 32) as u32 as i32],
        gyro_radps: f64::from_bits(w[1]),
        accel_lsb: [w[2] as u16 as i16, (w[2] >> 16) as u16 as i16],
    }
}

impl Slot {
    fn store(&self, x: &[f64; 4], raw: &RawMeasurement, arrival_ns: u64) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        for (a, v) in self.x.iter().zip(x) {
            a.store(v.to_bits(), Ordering::Relaxed);
        }
        for (a, v) in self.raw.iter().zip(pack_raw(raw)) {
            a.store(v, Ordering::Relaxed);
        }
        self.arrival_ns.store(arrival_ns, Ordering::Relaxed);
        self.generation.fetch_add(1, Ordering::Relaxed);
        self.seq.store(s + 2, Ordering::Release);
    }

    /// (x, raw, arrival, generation); generation 0 = nothing yet.
    fn load(&self) -> ([f64; 4], RawMeasurement, u64, u64) {
        loop {
            let s1 = self.seq.load(Ordering::Acquire);
            if s1 & 1 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let x = std::array::from_fn(|i| f64::from_bits(self.x[i].load(Ordering::Relaxed)));
            let raw: [u64; 3] = std::array::from_fn(|i| self.raw[i].load(Ordering::Relaxed));
            let t = self.arrival_ns.load(Ordering::Relaxed);
            let g = self.generation.load(Ordering::Relaxed);
            fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s1 {
                return (x, unpack_raw(raw), t, g);
            }
        }
    }
}

struct Shared {
    slot: Slot,
    stats: LinkStats,
    /// The port's fd for the tick's writes, -1 while disconnected.
    fd: AtomicI32,
    /// The tick is inside `write(2)` on `fd`: the reader must not close it yet.
    writing: AtomicBool,
    /// The command the tick last wrote \[V, f64 bits\] (0 disarmed): the input the
    /// estimator is told was held over the period the next frame ends.
    command_v: AtomicU64,
    shutdown: AtomicBool,
    /// The loop thread, woken on every frame when the loop is paced by frames.
    rt_thread: OnceLock<Thread>,
}

/// Where to find the device.
#[derive(Debug, Clone)]
pub(crate) struct PortSpec {
    pub(crate) path: String,
    pub(crate) vid_pid: Option<(u16, u16)>,
    pub(crate) baud: u32,
}

/// Why the reader could not open the robot's port (it logs it once and retries).
#[derive(Debug, thiserror::Error)]
enum PortError {
    #[error("no driver.path and no driver.vid/pid")]
    Unnamed,
    #[error("{0}")]
    List(#[source] serialport::Error),
    #[error("no USB serial device {vid:04x}:{pid:04x}")]
    NoDevice { vid: u16, pid: u16 },
    #[error("{path}: {source}")]
    Open {
        path: String,
        source: serialport::Error,
    },
}

impl PortSpec {
    fn resolve(&self) -> Result<String, PortError> {
        if !self.path.is_empty() {
            return Ok(self.path.clone());
        }
        let (vid, pid) = self.vid_pid.ok_or(PortError::Unnamed)?;
        let ports = serialport::available_ports().map_err(PortError::List)?;
        ports
            .into_iter()
            .find(|p| {
                matches!(&p.port_type, serialport::SerialPortType::UsbPort(u) if u.vid == vid && u.pid == pid)
            })
            .map(|p| p.port_name)
            .ok_or(PortError::NoDevice { vid, pid })
    }
}

/// A handle on the link for the service thread (status) and the loop (pacing).
#[derive(Clone)]
pub struct SerialHandle {
    shared: Arc<Shared>,
}

impl SerialHandle {
    /// The counters as the `"serial"` object of `poise status --json`.
    pub fn stats_json(&self) -> serde_json::Value {
        let s = &self.shared.stats;
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let count = s.latency_count.load(Ordering::Acquire);
        let hist: Vec<u64> = s.latency_hist.iter().map(g).collect();
        let quantile_us = |q: f64| -> Option<u64> {
            if count == 0 {
                return None;
            }
            let want = (q * count as f64).ceil() as u64;
            let mut acc = 0;
            for (i, n) in hist.iter().enumerate() {
                acc += n;
                if acc >= want {
                    // Upper edge of the bucket.
                    return Some(1u64 << (i + 1));
                }
            }
            None
        };
        let recent = s.latency_ring.sorted(count);
        // To 0.1 µs: the status reply is one fixed-size text (REPLY_TEXT_LEN) that this
        // object shares with the daemon's own lines.
        let us = |ns: u64| (ns as f64 / 100.0).round() / 10.0;
        let exact_us = |q: f64| quantile_sorted(&recent, q).map(us);
        let mean_us = g(&s.latency_sum_ns).checked_div(count).map_or(0.0, us);
        serde_json::json!({
            "frames_ok": g(&s.frames_ok),
            "crc_errors": g(&s.crc_errors),
            "framing_errors": g(&s.framing_errors),
            "seq_gaps": g(&s.seq_gaps),
            "replays": g(&s.replays),
            "late_frames": g(&s.late_frames),
            "hellos": g(&s.hellos),
            "version_mismatches": g(&s.version_mismatches),
            "before_hello": g(&s.before_hello),
            "other_frames": g(&s.other_frames),
            "reconnects": g(&s.reconnects),
            "connected": s.connected.load(Ordering::Relaxed),
            "stale": s.stale.load(Ordering::Relaxed),
            "stale_events": g(&s.stale_events),
            "commands_written": g(&s.commands_written),
            "write_errors": g(&s.write_errors),
            "latency": {
                "count": count,
                "mean_us": mean_us,
                "max_us": us(g(&s.latency_max_ns)),
                "last_us": us(g(&s.latency_last_ns)),
                // Exact, over the last `window` latencies.
                "window": recent.len(),
                "p50_us": exact_us(0.5),
                "p99_us": exact_us(0.99),
                // Since start, as histogram bucket upper edges (kept for old readers).
                "p50_us_le": quantile_us(0.5),
                "p99_us_le": quantile_us(0.99),
            },
        })
    }

    /// Frames accepted so far.
    pub fn frames_ok(&self) -> u64 {
        self.shared.stats.frames_ok.load(Ordering::Relaxed)
    }

    /// Register the calling thread as the one to wake on each frame.
    pub fn register_loop_thread(&self) {
        let _ = self.shared.rt_thread.set(std::thread::current());
    }

    /// Block (park, no lock) until a frame newer than `seen_generation` arrives or the
    /// monotonic clock passes `deadline_ns`; the newest generation.
    pub fn wait_frame(&self, seen_generation: u64, deadline_ns: u64) -> u64 {
        loop {
            let g = self.shared.slot.generation.load(Ordering::Acquire);
            if g != seen_generation {
                return g;
            }
            let now = crate::rt::now_ns();
            if now >= deadline_ns {
                return g;
            }
            std::thread::park_timeout(std::time::Duration::from_nanos(deadline_ns - now));
        }
    }

    /// Arrival time of the newest frame \[ns\].
    pub fn last_arrival_ns(&self) -> u64 {
        self.shared.slot.load().2
    }
}

/// The real robot over its serial link: a reader thread decodes frames into a slot the tick reads without a lock.
pub struct SerialDriver {
    shared: Arc<Shared>,
    reader: Option<JoinHandle<()>>,
    last_generation: u64,
    last_fresh_tick: u64,
    stale_ticks: u32,
    /// Arrival of the frame this tick read, when it was fresh (for the latency figure).
    fresh_arrival_ns: Option<u64>,
    cmd_seq: u16,
}

impl SerialDriver {
    /// Open the port `cfg.driver` names and start the reader thread.
    pub fn new(cfg: &Config) -> Result<SerialDriver, super::DriverError> {
        let d = &cfg.driver;
        let spec = PortSpec {
            path: d.path.clone(),
            vid_pid: d.vid.zip(d.pid),
            baud: d.baud,
        };
        let est = FrameEstimator {
            filter: loop_estimator(cfg).map_err(super::DriverError::Estimator)?,
            gyro_radps_per_lsb: d.gyro_dps_per_lsb.to_radians(),
        };
        let shared = Arc::new(Shared {
            slot: Slot::default(),
            stats: LinkStats::default(),
            fd: AtomicI32::new(-1),
            writing: AtomicBool::new(false),
            command_v: AtomicU64::new(0),
            shutdown: AtomicBool::new(false),
            rt_thread: OnceLock::new(),
        });
        let period_ns = cfg.period_ns();
        let sh = shared.clone();
        // The reader is the first half of the frame → command path (the loop, paced, the
        // second): with `realtime.sched_fifo` it runs in the loop's class and priority, so
        // neither waits behind ordinary threads, and the loop never spins on a half-written
        // slot behind a preempted reader. Not pinned: the CPU is the loop's.
        let rt = RealtimeConfig {
            cpu: -1,
            mlockall: false,
            ..cfg.realtime.clone()
        };
        let reader = std::thread::Builder::new()
            .name("poise-serial".into())
            .spawn(move || {
                for w in crate::rt::setup_thread(&rt, None) {
                    tracing::warn!("serial reader: {w}");
                }
                reader_thread(&sh, &spec, est, period_ns)
            })
            .map_err(super::DriverError::ReaderThread)?;
        Ok(SerialDriver {
            shared,
            reader: Some(reader),
            last_generation: 0,
            last_fresh_tick: 0,
            stale_ticks: d.stale_ticks,
            fresh_arrival_ns: None,
            cmd_seq: 0,
        })
    }

    /// A handle on the link for the service thread (status, pacing).
    pub fn handle(&self) -> SerialHandle {
        SerialHandle {
            shared: self.shared.clone(),
        }
    }
}

impl Drop for SerialDriver {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::Release);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
    }
}

impl Driver for SerialDriver {
    fn read(&mut self, tick: u64) -> Reading {
        let (x, raw, arrival, generation) = self.shared.slot.load();
        let age = if generation == 0 {
            u32::MAX
        } else if generation != self.last_generation {
            self.last_generation = generation;
            self.last_fresh_tick = tick;
            0
        } else {
            (tick - self.last_fresh_tick).min(u32::MAX as u64) as u32
        };
        self.fresh_arrival_ns = (age == 0).then_some(arrival);
        let stats = &self.shared.stats;
        let stale = age >= self.stale_ticks;
        if stale && !stats.stale.load(Ordering::Relaxed) {
            stats.stale_events.fetch_add(1, Ordering::Relaxed);
        }
        stats.stale.store(stale, Ordering::Relaxed);
        Reading {
            x: if generation == 0 { [0.0; 4] } else { x },
            x_true: [f64::NAN; 4],
            age_ticks: age,
            raw,
        }
    }

    fn write(&mut self, u_v: f64, armed: bool) {
        let mv = (u_v * 1000.0).round().clamp(-32_000.0, 32_000.0) as i16;
        // What the motors get: the millivolts sent, or nothing disarmed.
        let applied_v = if armed { mv as f64 * 1e-3 } else { 0.0 };
        self.shared
            .command_v
            .store(applied_v.to_bits(), Ordering::Relaxed);
        let frame = Frame {
            seq: self.cmd_seq,
            payload: Payload::Command(Command {
                motor_mv: if armed { [mv, mv] } else { [0, 0] },
                flags: if armed { cmd_flags::ARM } else { 0 },
            }),
        };
        self.cmd_seq = self.cmd_seq.wrapping_add(1);
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&frame, &mut out);
        let sh = &self.shared;
        sh.writing.store(true, Ordering::SeqCst);
        let fd = sh.fd.load(Ordering::SeqCst);
        let written = if fd >= 0 {
            // SAFETY: fd stays open while `writing` is set (the reader waits for it before
            // closing), and the borrow ends within this block. The fd is non-blocking.
            let port = unsafe { BorrowedFd::borrow_raw(fd) };
            nix::unistd::write(port, &out[..n]).ok()
        } else {
            None
        };
        sh.writing.store(false, Ordering::SeqCst);
        let stats = &sh.stats;
        if written == Some(n) {
            stats.commands_written.fetch_add(1, Ordering::Relaxed);
            if let Some(arrival) = self.fresh_arrival_ns.take() {
                let lat = crate::rt::now_ns().saturating_sub(arrival);
                // The tick is the only writer: the ring slot first, then the count that
                // shows it to the service thread.
                let k = stats.latency_count.load(Ordering::Relaxed);
                stats.latency_ring.put(k, lat);
                stats.latency_count.store(k + 1, Ordering::Release);
                stats.latency_sum_ns.fetch_add(lat, Ordering::Relaxed);
                stats.latency_max_ns.fetch_max(lat, Ordering::Relaxed);
                stats.latency_last_ns.store(lat, Ordering::Relaxed);
                let us = (lat / 1000).max(1);
                let b = (63 - us.leading_zeros() as usize).min(LATENCY_BUCKETS - 1);
                stats.latency_hist[b].fetch_add(1, Ordering::Relaxed);
            }
        } else if fd >= 0 {
            stats.write_errors.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The estimator on the reader thread, and the gyro scale of the frames.
struct FrameEstimator {
    filter: LoopEstimator,
    gyro_radps_per_lsb: f64,
}

impl FrameEstimator {
    fn reset(&mut self) {
        // θ̂ starts at the first frame's accelerometer pitch.
        self.filter.reset(None);
    }
}

/// What the reader knows of the current connection.
struct Link {
    deframer: Deframer,
    seq: SeqTracker,
    hello_ok: bool,
    est: FrameEstimator,
    last_arrival_ns: Option<u64>,
}

fn reader_thread(sh: &Shared, spec: &PortSpec, est: FrameEstimator, period_ns: u64) {
    let mut link = Link {
        deframer: Deframer::new(),
        seq: SeqTracker::default(),
        hello_ok: false,
        est,
        last_arrival_ns: None,
    };
    let mut ever_connected = false;
    let mut last_error = String::new();
    while !sh.shutdown.load(Ordering::Acquire) {
        let port = spec.resolve().and_then(|p| {
            serialport::new(&p, spec.baud)
                .timeout(std::time::Duration::from_millis(50))
                .open_native()
                .map_err(|source| PortError::Open { path: p, source })
        });
        let port = match port {
            Ok(p) => p,
            Err(e) => {
                // Said once per distinct failure, not every 200 ms.
                let e = e.to_string();
                if e != last_error {
                    tracing::warn!("serial: cannot open the robot's port: {e}; retrying");
                    last_error = e;
                }
                std::thread::sleep(std::time::Duration::from_millis(200));
                continue;
            }
        };
        last_error.clear();
        let fd = port_fd(&port);
        // Non-blocking, so neither thread ever blocks on the port.
        if let Ok(fl) = fcntl(fd, FcntlArg::F_GETFL) {
            let _ = fcntl(
                fd,
                FcntlArg::F_SETFL(OFlag::from_bits_retain(fl) | OFlag::O_NONBLOCK),
            );
        }
        if ever_connected {
            sh.stats.reconnects.fetch_add(1, Ordering::Relaxed);
        }
        ever_connected = true;
        tracing::info!("serial: connected to {}", port.name().unwrap_or_default());
        link.deframer.clear();
        link.seq.reset();
        link.hello_ok = false;
        link.est.reset();
        link.last_arrival_ns = None;
        sh.fd.store(fd.as_raw_fd(), Ordering::SeqCst);
        sh.stats.connected.store(true, Ordering::Relaxed);
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(
            &Frame {
                seq: 0,
                payload: Payload::HelloRequest {
                    version: poise_protocol::VERSION,
                },
            },
            &mut out,
        );
        // A leading delimiter resynchronises the robot's deframer.
        let _ = nix::unistd::write(fd, &[0u8]);
        let _ = nix::unistd::write(fd, &out[..n]);
        let why = read_until_gone(sh, fd, &mut link, period_ns);
        tracing::warn!("serial: link lost ({why}); reopening");
        sh.stats.connected.store(false, Ordering::Relaxed);
        sh.fd.store(-1, Ordering::SeqCst);
        while sh.writing.load(Ordering::SeqCst) {
            std::hint::spin_loop();
        }
        drop(port);
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// The port's fd, borrowed for as long as the port lives (serialport's `TTYPort` offers
/// only `AsRawFd`, so the borrow is asserted here, once, and nix's calls are safe after it).
fn port_fd(port: &TTYPort) -> BorrowedFd<'_> {
    // SAFETY: the fd is the port's own and stays open until the port is dropped; the
    // returned borrow cannot outlive `port`.
    unsafe { BorrowedFd::borrow_raw(port.as_raw_fd()) }
}

/// Read and decode until the device goes away (or shutdown); why it ended.
fn read_until_gone(sh: &Shared, fd: BorrowedFd<'_>, link: &mut Link, period_ns: u64) -> String {
    let mut buf = [0u8; 512];
    while !sh.shutdown.load(Ordering::Acquire) {
        let mut pfd = [PollFd::new(fd, PollFlags::POLLIN)];
        match poll(&mut pfd, 50u16) {
            Ok(0) | Err(Errno::EINTR) => continue,
            Ok(_) => {}
            Err(e) => return format!("poll: {}", std::io::Error::from(e)),
        }
        let revents = pfd[0].revents().unwrap_or(PollFlags::empty());
        if !revents.contains(PollFlags::POLLIN)
            && revents.intersects(PollFlags::POLLHUP | PollFlags::POLLERR)
        {
            return "hang-up".into();
        }
        let n = match nix::unistd::read(fd, &mut buf) {
            Ok(0) => return "end of file".into(),
            Ok(n) => n,
            // EWOULDBLOCK is EAGAIN on Linux.
            Err(Errno::EAGAIN | Errno::EINTR) => continue,
            Err(e) => return format!("read: {}", std::io::Error::from(e)),
        };
        let arrival = crate::rt::now_ns();
        for &b in &buf[..n] {
            if let Some(r) = link.deframer.push(b) {
                handle_frame(sh, link, r, arrival, period_ns);
            }
        }
    }
    "shutdown".into()
}

fn handle_frame(
    sh: &Shared,
    link: &mut Link,
    r: Result<Frame, poise_protocol::DecodeError>,
    arrival_ns: u64,
    period_ns: u64,
) {
    let s = &sh.stats;
    let f = match r {
        Ok(f) => f,
        Err(e) if e.is_crc() => {
            s.crc_errors.fetch_add(1, Ordering::Relaxed);
            return;
        }
        Err(_) => {
            s.framing_errors.fetch_add(1, Ordering::Relaxed);
            return;
        }
    };
    match f.payload {
        Payload::Hello(h) => {
            s.hellos.fetch_add(1, Ordering::Relaxed);
            if h.version != poise_protocol::VERSION {
                if link.hello_ok || s.version_mismatches.load(Ordering::Relaxed) == 0 {
                    tracing::error!(
                        "serial: the robot speaks protocol version {}, poised {}; ignoring its frames",
                        h.version,
                        poise_protocol::VERSION
                    );
                }
                s.version_mismatches.fetch_add(1, Ordering::Relaxed);
                link.hello_ok = false;
                return;
            }
            // A hello behind the last number means the robot restarted: start over.
            if link.seq.check(f.seq) == SeqCheck::Replay {
                link.seq.reset();
                link.seq.check(f.seq);
                link.est.reset();
            }
            link.hello_ok = true;
        }
        Payload::Sensor(sensor) => {
            if !link.hello_ok {
                s.before_hello.fetch_add(1, Ordering::Relaxed);
                return;
            }
            match link.seq.check(f.seq) {
                SeqCheck::Replay => {
                    s.replays.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                SeqCheck::Gap(n) => {
                    s.seq_gaps.fetch_add(n as u64, Ordering::Relaxed);
                }
                SeqCheck::Next => {}
            }
            if let Some(prev) = link.last_arrival_ns
                && arrival_ns.saturating_sub(prev) > period_ns * 3 / 2
            {
                s.late_frames.fetch_add(1, Ordering::Relaxed);
            }
            link.last_arrival_ns = Some(arrival_ns);
            let raw = raw_of_frame(&sensor, link.est.gyro_radps_per_lsb);
            link.est
                .filter
                .command(f64::from_bits(sh.command_v.load(Ordering::Relaxed)));
            let x = link.est.filter.update(&raw);
            sh.slot.store(&x, &raw, arrival_ns);
            s.frames_ok.fetch_add(1, Ordering::Relaxed);
            if let Some(t) = sh.rt_thread.get() {
                t.unpark();
            }
        }
        // Frames for the robot echoed back (a loopback) are not ours.
        Payload::HelloRequest { .. } | Payload::Command(_) => {
            s.other_frames.fetch_add(1, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_latency_ring_gives_exact_percentiles_of_the_last_window() {
        let ring = LatencyRing::default();
        assert!(ring.sorted(0).is_empty());
        assert_eq!(quantile_sorted(&[], 0.5), None);
        // 1..=100 µs in a scrambled order.
        for k in 0..100u64 {
            ring.put(k, (k * 37 % 100 + 1) * 1000);
        }
        let v = ring.sorted(100);
        assert_eq!(v.len(), 100);
        assert_eq!(quantile_sorted(&v, 0.5), Some(51_000));
        assert_eq!(quantile_sorted(&v, 0.99), Some(99_000));
        assert_eq!(quantile_sorted(&v, 1.0), Some(100_000));
        // Past the window the oldest are overwritten: 5 s latencies saturate at u32.
        let n = LATENCY_WINDOW as u64;
        for k in 100..100 + n {
            ring.put(k, if k % 2 == 0 { 2_000 } else { 5_000_000_000 });
        }
        let v = ring.sorted(100 + n);
        assert_eq!(v.len(), LATENCY_WINDOW);
        assert_eq!(v[0], 2_000);
        assert_eq!(*v.last().unwrap(), u32::MAX as u64);
    }

    #[test]
    fn the_link_figures_fit_the_status_reply_beside_the_daemon_lines() {
        let shared = Shared {
            slot: Slot::default(),
            stats: LinkStats::default(),
            fd: AtomicI32::new(-1),
            writing: AtomicBool::new(false),
            command_v: AtomicU64::new(0),
            shutdown: AtomicBool::new(false),
            rt_thread: OnceLock::new(),
        };
        let s = &shared.stats;
        // A year at 100 Hz on every counter, and latencies with every digit.
        let big = 3_153_600_000u64;
        for a in [
            &s.frames_ok,
            &s.crc_errors,
            &s.framing_errors,
            &s.seq_gaps,
            &s.replays,
            &s.late_frames,
            &s.hellos,
            &s.version_mismatches,
            &s.before_hello,
            &s.other_frames,
            &s.reconnects,
            &s.stale_events,
            &s.commands_written,
            &s.write_errors,
            &s.latency_last_ns,
            &s.latency_max_ns,
        ] {
            a.store(big, Ordering::Relaxed);
        }
        s.latency_sum_ns.store(u64::MAX / 3, Ordering::Relaxed);
        for k in 0..LATENCY_WINDOW as u64 {
            s.latency_ring.put(k, 4_294_967_295 - k * 7_919);
        }
        s.latency_count.store(big, Ordering::Relaxed);
        let h = SerialHandle {
            shared: Arc::new(shared),
        };
        let text = format!("serial={}\n", h.stats_json());
        // The daemon's own lines take about 250 of the reply's 1024 bytes.
        assert!(text.len() <= 720, "{} bytes: {text}", text.len());
    }

    fn raw_for(k: u64) -> RawMeasurement {
        let k32 = k as u32;
        RawMeasurement {
            time_us: k32.wrapping_mul(10_000),
            encoder_counts: [k32 as i32, -(k32 as i32)],
            gyro_radps: k as f64,
            accel_lsb: [k as i16, -(k as i16)],
        }
    }

    #[test]
    fn the_raw_measurement_packs_into_the_slot_exactly() {
        for m in [
            RawMeasurement::default(),
            RawMeasurement {
                time_us: u32::MAX,
                encoder_counts: [i32::MIN, i32::MAX],
                gyro_radps: -1.25e-3,
                accel_lsb: [i16::MIN, -1],
            },
            RawMeasurement {
                time_us: 7,
                encoder_counts: [-1, 0],
                gyro_radps: f64::NAN,
                accel_lsb: [i16::MAX, 16_393],
            },
        ] {
            let back = unpack_raw(pack_raw(&m));
            assert_eq!(
                (back.time_us, back.encoder_counts, back.accel_lsb),
                (m.time_us, m.encoder_counts, m.accel_lsb)
            );
            assert_eq!(back.gyro_radps.to_bits(), m.gyro_radps.to_bits());
        }
    }

    #[test]
    fn the_slot_hands_over_whole_estimates() {
        let slot = Arc::new(Slot::default());
        assert_eq!(slot.load().3, 0);
        let w = {
            let slot = slot.clone();
            std::thread::spawn(move || {
                // A frame at a time, as the reader thread stores them, with the CPU given
                // up in between: a writer storing back to back on a loaded machine never
                // leaves the reader a quiet window to finish a read in.
                for k in 1..=20_000u64 {
                    let v = k as f64;
                    slot.store(&[v, v, v, v], &raw_for(k), k);
                    std::thread::yield_now();
                }
            })
        };
        let mut last = 0;
        while last < 20_000 {
            let (x, raw, t, g) = slot.load();
            // Never a torn read: all four, the raw measurement and the arrival come from
            // one store.
            assert!(x.iter().all(|v| *v == t as f64), "{x:?} {t}");
            assert_eq!(raw, raw_for(t), "{t}");
            assert!(g >= last);
            last = g;
        }
        w.join().unwrap();
    }
}

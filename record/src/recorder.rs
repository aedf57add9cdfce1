//! `poise record`: a separate process that subscribes to a daemon's state, gains and stats
//! topics, sleeps on the state event (no polling), and writes every tick to CSV or MCAP.
//! It reports gaps in the tick numbers and every gain change at its tick, shows a progress
//! line, and on SIGINT/SIGTERM finishes the file so a stopped recording is complete.
//! With `--out DIR/` it writes a series of files instead ([`crate::rotation`]): a new one
//! every `--split-every` seconds of loop time or `--split-size` MB, each complete on its
//! own and opening with the gain set in use, the oldest deleted past `--keep-files` or
//! `--keep-size`; the gap and gain-change reports run across them. A full disk (ENOSPC,
//! EIO, EDQUOT) does not stop a series: the recorder deletes its own oldest file if
//! retention allows, else closes the current file, logs one error and retries every few
//! seconds; it resumes in a new file and reports the gap in ticks.

use crate::csv as csvrec;
use crate::error::RecordError;
use crate::mcap::{Compression, McapOut, McapProfile, source_name, torn_safe};
use crate::rotation::{self, Retention, SizedFile};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use nix::errno::Errno;
use poise_client::{Feed, FeedError, RemoteArgs};
use poise_ipc::{GainSet, StateSample};
use serde_json::json;
use std::cell::Cell;
use std::collections::{HashMap, VecDeque};
use std::io::{BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock};
use std::time::{Duration, Instant};

/// `poise record --out FILE|DIR/ [--format csv|mcap] [--duration S | --ticks N]
/// [--split-every S] [--split-size MB] [--keep-files N] [--keep-size MB]`.
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// File to write; or a directory (`DIR/`, created if need be, or one that exists) for a
    /// series of files named `<instance>-<UTC start>-<first tick>.<format>`.
    #[arg(long)]
    pub out: PathBuf,
    /// csv, mcap or ros2 (a ROS 2 bag); default: from the file extension, else csv; mcap
    /// for a directory.
    #[arg(long, value_enum)]
    pub format: Option<OutFormat>,
    /// How MCAP chunks are compressed.
    #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
    pub compression: CompressionArg,
    /// Start a new file after this much loop time [s] (needs --out DIR/).
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub split_every: Option<f64>,
    /// Start a new file once this one has passed this size [MB, decimal] (needs --out DIR/).
    #[arg(long, value_name = "MB", allow_hyphen_values = true)]
    pub split_size: Option<f64>,
    /// Delete the oldest files of this instance's recording in DIR once they pass this
    /// size in all [MB, decimal] (needs --out DIR/).
    #[arg(long, value_name = "MB", allow_hyphen_values = true)]
    pub keep_size: Option<f64>,
    /// Keep at most this many files of this instance's recording in DIR, the newest
    /// (needs --out DIR/).
    #[arg(long, value_name = "N", allow_hyphen_values = true)]
    pub keep_files: Option<i64>,
    /// Stop after this much loop time [s]: duration / period samples.
    #[arg(long, conflicts_with = "ticks")]
    pub duration: Option<f64>,
    /// Stop after this many samples.
    #[arg(long)]
    pub ticks: Option<u64>,
    /// How long to wait for the daemon's services to appear [s].
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
    /// Give up when no sample arrives for this long [s].
    #[arg(long, default_value_t = 5.0)]
    pub idle_timeout: f64,
    /// Record from a `poise zenoh` bridge instead of shared memory.
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// The file format of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutFormat {
    /// Our CSV, the firmware's columns first.
    Csv,
    /// MCAP with JSON messages (Foxglove, PlotJuggler).
    Mcap,
    /// A ROS 2 bag: MCAP with the `ros2` profile, CDR messages and their `.msg` schemas,
    /// on the topics of `poise ros2` (`ros2 bag play`, rosbag2's readers).
    Ros2,
}

/// `--compression`: how MCAP chunks are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CompressionArg {
    /// Uncompressed chunks.
    None,
    /// zstd: the smallest files.
    Zstd,
    /// lz4: faster, larger.
    Lz4,
}

impl From<CompressionArg> for Compression {
    fn from(c: CompressionArg) -> Compression {
        match c {
            CompressionArg::None => Compression::None,
            CompressionArg::Zstd => Compression::Zstd,
            CompressionArg::Lz4 => Compression::Lz4,
        }
    }
}

impl OutFormat {
    /// The file extension.
    pub fn ext(self) -> &'static str {
        match self {
            OutFormat::Csv => "csv",
            OutFormat::Mcap | OutFormat::Ros2 => "mcap",
        }
    }

    /// The name the summary and messages use.
    pub fn name(self) -> &'static str {
        match self {
            OutFormat::Csv => "csv",
            OutFormat::Mcap => "mcap",
            OutFormat::Ros2 => "ros2",
        }
    }

    /// Written as MCAP (poise's or ROS 2's).
    pub fn is_mcap(self) -> bool {
        self != OutFormat::Csv
    }
}

/// The format asked for, or the one the file extension names (`.mcap`), else CSV; MCAP
/// for a directory (compressed, and what Foxglove opens).
pub fn out_format(a: &RecordArgs) -> OutFormat {
    match a.format {
        Some(f) => f,
        None if is_dir_out(&a.out) => OutFormat::Mcap,
        None if a.out.extension().is_some_and(|e| e == "mcap") => OutFormat::Mcap,
        None => OutFormat::Csv,
    }
}

/// `--out DIR/` (a trailing slash) or a directory that exists: a series of files.
pub fn is_dir_out(out: &Path) -> bool {
    out.as_os_str().as_encoded_bytes().ends_with(b"/") || out.is_dir()
}

/// A rotating recording's directory and bounds.
struct Series {
    dir: PathBuf,
    instance: String,
    split_every_s: Option<f64>,
    split_bytes: Option<u64>,
    keep: Retention,
}

/// Check the split and keep flags and make `--out DIR/` ready, before anything is recorded.
fn series(a: &RecordArgs, instance: &str) -> Result<Option<Series>, RecordError> {
    let positive = |flag, v: Option<f64>, unit| match v {
        Some(x) if !(x.is_finite() && x > 0.0) => Err(RecordError::NotPositive {
            flag,
            value: x.to_string(),
            unit,
        }),
        _ => Ok(v),
    };
    let split_every_s = positive("split-every", a.split_every, " of seconds")?;
    let split_mb = positive("split-size", a.split_size, " of megabytes")?;
    let keep_mb = positive("keep-size", a.keep_size, " of megabytes")?;
    let keep_files = match a.keep_files {
        Some(n) if n <= 0 => Err(RecordError::NotPositive {
            flag: "keep-files",
            value: n.to_string(),
            unit: " of files",
        }),
        n => Ok(n.map(|n| n as u64)),
    }?;
    if !is_dir_out(&a.out) {
        let given = [
            ("split-every", a.split_every.is_some()),
            ("split-size", a.split_size.is_some()),
            ("keep-size", a.keep_size.is_some()),
            ("keep-files", a.keep_files.is_some()),
        ];
        if let Some((flag, _)) = given.iter().find(|g| g.1) {
            return Err(RecordError::NeedsDir {
                flag,
                out: a.out.display().to_string(),
            });
        }
        return Ok(None);
    }
    let dir = a.out.clone();
    let shown = || dir.display().to_string();
    std::fs::create_dir_all(&dir).map_err(|source| RecordError::CreateDir {
        dir: shown(),
        source,
    })?;
    // A file can be created there: the probe is what the first file will meet.
    let probe = dir.join(format!(".poise-record-probe-{}", std::process::id()));
    std::fs::File::create(&probe).map_err(|source| RecordError::Unwritable {
        dir: shown(),
        source,
    })?;
    let _ = std::fs::remove_file(&probe);
    let mb = |x: f64| (x * 1e6).round().max(1.0) as u64;
    Ok(Some(Series {
        dir,
        instance: instance.to_string(),
        split_every_s,
        split_bytes: split_mb.map(mb),
        keep: Retention {
            files: keep_files,
            bytes: keep_mb.map(mb),
        },
    }))
}

/// Set by SIGINT or SIGTERM: finish the file and exit.
static STOP: LazyLock<Arc<AtomicBool>> = LazyLock::new(|| Arc::new(AtomicBool::new(false)));

/// The flag SIGINT and SIGTERM set (after [`install_signal_handlers`]): what a
/// subscription waiting for the daemon gives up on.
pub fn stop_flag() -> &'static AtomicBool {
    &STOP
}

/// Whether SIGINT or SIGTERM asked the recording to stop (a fleet's recorders share it).
pub fn stopped() -> bool {
    STOP.load(Ordering::Acquire)
}

/// SIGINT and SIGTERM set [`stopped`].
pub fn install_signal_handlers() {
    use signal_hook::consts::{SIGINT, SIGTERM};
    for sig in [SIGINT, SIGTERM] {
        // Only a signal that may not be caught (SIGKILL, SIGSTOP) fails to register.
        let _ = signal_hook::flag::register(sig, Arc::clone(&STOP));
    }
}

enum Sink {
    Csv(BufWriter<SizedFile>),
    Mcap(Box<McapOut<BufWriter<SizedFile>>>),
}

impl Sink {
    /// Create `path` and start it: the CSV header, or the MCAP header, schemas and channels.
    fn create(
        path: &Path,
        format: OutFormat,
        compression: Compression,
        namespace: &str,
        size: &Rc<Cell<u64>>,
    ) -> Result<Sink, RecordError> {
        let file = std::fs::File::create(path).map_err(|source| RecordError::Create {
            file: path.display().to_string(),
            source,
        })?;
        let mut w = BufWriter::new(SizedFile::new(file, size.clone()));
        Ok(match format {
            OutFormat::Csv => {
                writeln!(w, "{}", csvrec::header())?;
                Sink::Csv(w)
            }
            OutFormat::Mcap => Sink::Mcap(Box::new(McapOut::with_compression(w, compression)?)),
            OutFormat::Ros2 => Sink::Mcap(Box::new(McapOut::with_profile(
                w,
                compression,
                &McapProfile::Ros2 {
                    namespace: namespace.to_string(),
                },
            )?)),
        })
    }

    fn state(&mut self, s: &StateSample, k: &[f64; 4]) -> Result<(), RecordError> {
        match self {
            Sink::Csv(w) => csvrec::write_row(w, s, k)?,
            Sink::Mcap(m) => m.state(s)?,
        }
        Ok(())
    }

    /// Finish the file (MCAP: summary and footer) and flush it to the disk.
    fn close(self) -> Result<(), RecordError> {
        let w = match self {
            Sink::Csv(mut w) => {
                w.flush()?;
                w
            }
            Sink::Mcap(m) => {
                let mut w = m.finish()?;
                w.flush()?;
                w
            }
        };
        w.get_ref().sync()?;
        Ok(())
    }
}

/// How often a recording on a full disk tries again.
const DISK_RETRY: Duration = Duration::from_secs(3);

/// The cause when `e` is the disk refusing a write (full, quota, I/O error): what a series
/// survives. Anything else stops the recording.
fn disk_refusal(e: &RecordError) -> Option<String> {
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(x) = cur {
        if let Some(io) = x.downcast_ref::<std::io::Error>()
            && refused_by_disk(io)
        {
            return Some(io.to_string());
        }
        cur = x.source();
    }
    None
}

/// Whether `io` is ENOSPC, EIO or EDQUOT, also when it comes wrapped: the MCAP writer
/// hands on a record's write failure as `io::Error::other(binrw::Error::Io(…))`, whose
/// `source()` skips the wrapped error (only `get_ref` reaches it), so a full disk met while
/// a message was written went unrecognised and stopped the recording.
fn refused_by_disk(io: &std::io::Error) -> bool {
    const REFUSALS: [Errno; 3] = [Errno::ENOSPC, Errno::EIO, Errno::EDQUOT];
    if let Some(c) = io.raw_os_error() {
        return REFUSALS.contains(&Errno::from_raw(c));
    }
    if matches!(
        io.kind(),
        std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
    ) {
        return true;
    }
    let mut inner: Option<&(dyn std::error::Error + 'static)> = io
        .get_ref()
        .map(|e| e as &(dyn std::error::Error + 'static));
    while let Some(e) = inner {
        if let Some(io) = e.downcast_ref::<std::io::Error>() {
            return refused_by_disk(io);
        }
        // A wrapper that keeps only the OS error's text: std's "… (os error N)".
        if let Some(code) = os_error_code(&e.to_string()) {
            return REFUSALS.contains(&Errno::from_raw(code));
        }
        inner = e.source();
    }
    false
}

/// N of a message ending in std's "(os error N)".
fn os_error_code(text: &str) -> Option<i32> {
    let rest = text.trim_end().strip_suffix(')')?;
    let at = rest.rfind("(os error ")?;
    rest[at + "(os error ".len()..].parse().ok()
}

/// Whether a closed file reads whole; a CSV loses a torn last line first.
fn complete(path: &Path, format: OutFormat) -> bool {
    match format {
        OutFormat::Mcap | OutFormat::Ros2 => std::fs::read(path).is_ok_and(|b| {
            torn_safe(|| {
                matches!(mcap::Summary::read(&b), Ok(Some(_)))
                    && mcap::MessageStream::new(&b).is_ok_and(|mut m| m.all(|m| m.is_ok()))
            })
            .unwrap_or(false)
        }),
        OutFormat::Csv => {
            let Ok(b) = std::fs::read(path) else {
                return false;
            };
            let whole = b.iter().rposition(|&c| c == b'\n').map_or(0, |i| i + 1);
            if whole < b.len()
                && std::fs::OpenOptions::new()
                    .write(true)
                    .open(path)
                    .and_then(|f| f.set_len(whole as u64))
                    .is_err()
            {
                return false;
            }
            csvrec::parse(&b[..whole], &path.display().to_string()).is_ok()
        }
    }
}

/// Rewrite a torn MCAP file whole from the messages of its complete chunks (the torn one
/// is lost); the samples it keeps and the last one's tick, or None when nothing could be
/// kept (it is removed).
fn salvage(
    path: &Path,
    format: OutFormat,
    compression: Compression,
    namespace: &str,
) -> Option<(u64, u64)> {
    let bytes = std::fs::read(path).ok()?;
    // Message by message, so a panic on the torn chunk keeps what came before it.
    let mut kept: Vec<(String, u64, Vec<u8>)> = Vec::new();
    let _ = torn_safe(|| -> Option<()> {
        for m in mcap::MessageStream::new(&bytes).ok()? {
            let m = m.ok()?;
            kept.push((m.channel.topic.clone(), m.log_time, m.data.into_owned()));
        }
        Some(())
    });
    drop(bytes);
    let _ = std::fs::remove_file(path);
    let state_topic = match format {
        OutFormat::Ros2 => poise_ros2_msgs::full_name(namespace, poise_ros2_msgs::STATE.name),
        _ => crate::mcap::STATE_TOPIC.to_string(),
    };
    let state = |m: &&(String, u64, Vec<u8>)| m.0 == state_topic;
    let samples = kept.iter().filter(state).count() as u64;
    let last_tick = kept.iter().rfind(state).and_then(|m| match format {
        OutFormat::Ros2 => poise_ros2_msgs::cdr::from_slice::<poise_ros2_msgs::msg::State>(&m.2)
            .ok()
            .map(|s| s.tick),
        _ => serde_json::from_slice::<serde_json::Value>(&m.2)
            .ok()
            .and_then(|v| v["tick"].as_u64()),
    })?;
    let write = || -> Result<(), RecordError> {
        let size = Rc::new(Cell::new(0));
        let Sink::Mcap(mut m) = Sink::create(path, format, compression, namespace, &size)? else {
            return Ok(());
        };
        for (topic, t, data) in &kept {
            m.copy(topic, *t, data)?;
        }
        Sink::Mcap(m).close()
    };
    if write().is_ok() && complete(path, format) {
        Some((samples, last_tick))
    } else {
        let _ = std::fs::remove_file(path);
        None
    }
}

/// A disk that refused a write: samples are dropped until a new file can be opened.
struct Outage {
    /// When to try again.
    next_try: Instant,
}

/// Entries the end-of-run summary lists (gain changes, gaps, files), the newest; the files
/// hold every one. Small enough to fill within minutes of a churn of swaps (the soak's 25
/// a minute), so a long run shows the recorder flat rather than filling for an hour.
pub const SUMMARY_KEPT: usize = 256;

/// Files the summary names (created, deleted), the newest: at a file a minute 256 paths
/// took over four hours to fill (the soak's recorder grew ~1 kB a file meanwhile), and
/// the directory lists them all anyway.
pub const FILES_KEPT: usize = 16;

/// Gain sets the recorder keeps to name the K of the samples in flight, the newest ids.
const GAINS_KEPT: usize = 64;

/// A list that keeps its newest [`SUMMARY_KEPT`] entries and counts the ones it dropped:
/// a recorder that runs for months must not grow with what it reports at the end.
#[derive(Debug)]
pub struct Newest<T> {
    items: VecDeque<T>,
    dropped: u64,
    kept: usize,
}

impl<T> Default for Newest<T> {
    fn default() -> Self {
        Newest::keeping(SUMMARY_KEPT)
    }
}

impl<T> Newest<T> {
    /// A list that keeps its newest `kept` entries.
    pub fn keeping(kept: usize) -> Self {
        Newest {
            items: VecDeque::with_capacity(kept + 1),
            dropped: 0,
            kept,
        }
    }

    fn push(&mut self, v: T) {
        self.items.push_back(v);
        if self.items.len() > self.kept {
            self.items.pop_front();
            self.dropped += 1;
        }
    }

    /// The entries kept, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &T> {
        self.items.iter()
    }

    /// How many were pushed in all.
    pub fn total(&self) -> u64 {
        self.items.len() as u64 + self.dropped
    }

    /// How many of the oldest were dropped.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Nothing was pushed.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

/// The file being written.
struct Open {
    sink: Sink,
    path: PathBuf,
    first_tick: u64,
}

/// Where the samples go: one file, or a series of them in a directory ([`prepare`] makes
/// it ready, [`record_from`] writes it).
pub struct Out {
    format: OutFormat,
    compression: Compression,
    /// The topics' namespace of a ROS 2 bag (`/poise/<instance>`).
    namespace: String,
    series: Option<Series>,
    file: Option<Open>,
    /// The current file's size so far [bytes].
    size: Rc<Cell<u64>>,
    /// The files this run created, in order (the newest [`FILES_KEPT`]).
    written: Newest<PathBuf>,
    /// The files retention deleted, in order (the newest [`FILES_KEPT`]).
    deleted: Newest<PathBuf>,
    /// Set while the disk refuses writes.
    outage: Option<Outage>,
    /// The file being closed at a split: (path, first tick), for a close the disk refuses.
    closing: Option<(PathBuf, u64)>,
    /// The last tick written to a file.
    last_written: Option<u64>,
    /// (last tick written, first tick written after) of each gap a full disk caused (the
    /// newest [`SUMMARY_KEPT`]).
    disk_gaps: Newest<(u64, u64)>,
}

impl Out {
    /// `--out FILE` is created at once (so a bad path fails before recording); a series
    /// opens its first file with the first sample, whose tick names it.
    fn new(
        a: &RecordArgs,
        format: OutFormat,
        series: Option<Series>,
        instance: &str,
    ) -> Result<Out, RecordError> {
        let mut out = Out {
            format,
            compression: a.compression.into(),
            namespace: poise_ros2_msgs::default_namespace(instance),
            series,
            file: None,
            size: Rc::new(Cell::new(0)),
            written: Newest::keeping(FILES_KEPT),
            deleted: Newest::keeping(FILES_KEPT),
            outage: None,
            closing: None,
            last_written: None,
            disk_gaps: Newest::default(),
        };
        if out.series.is_none() {
            out.file = Some(Open {
                sink: Sink::create(&a.out, format, out.compression, &out.namespace, &out.size)?,
                path: a.out.clone(),
                first_tick: 0,
            });
            out.written.push(a.out.clone());
        }
        Ok(out)
    }

    fn sink(&mut self) -> Option<&mut Sink> {
        self.file.as_mut().map(|f| &mut f.sink)
    }

    /// Whether `s` starts a new file of the series.
    fn starts_file(&self, s: &StateSample, period_ns: Option<u64>) -> bool {
        let (Some(sr), Some(f)) = (&self.series, &self.file) else {
            return self.series.is_some();
        };
        let by_size = sr.split_bytes.is_some_and(|b| self.size.get() >= b);
        // Loop time from the tick count, so a skipped deadline does not shorten a file.
        let by_time = sr.split_every_s.zip(period_ns).is_some_and(|(secs, p)| {
            let ticks = ((secs * 1e9 / p as f64).round() as u64).max(1);
            s.tick >= f.first_tick.saturating_add(ticks)
        });
        by_size || by_time
    }

    /// Before writing `s`: close the current file and open the next when `s` starts one;
    /// every file of a series opens with the gain set in use (when the gains topic named
    /// it), so each reads on its own.
    fn before(
        &mut self,
        s: &StateSample,
        period_ns: Option<u64>,
        gains: &HashMap<u64, GainSet>,
        gains_to_write: &mut Vec<GainSet>,
    ) -> Result<bool, RecordError> {
        if let Some(o) = &self.outage
            && Instant::now() < o.next_try
        {
            return Ok(false);
        }
        if !self.starts_file(s, period_ns) {
            return Ok(true);
        }
        let r = self.open_next(s, gains, gains_to_write);
        Ok(self.guard(r)?.is_some())
    }

    fn open_next(
        &mut self,
        s: &StateSample,
        gains: &HashMap<u64, GainSet>,
        gains_to_write: &mut Vec<GainSet>,
    ) -> Result<(), RecordError> {
        let Some(sr) = &self.series else {
            return Ok(());
        };
        let name = rotation::file_name(
            &sr.instance,
            &rotation::utc_stamp(std::time::SystemTime::now()),
            s.tick,
            self.format.ext(),
        );
        let path = sr.dir.join(name);
        if let Some(f) = self.file.take() {
            self.closing = Some((f.path.clone(), f.first_tick));
            f.sink.close()?;
            self.closing = None;
            // The closed file's compressor and buffers: megabytes, freed once a split.
            poise_engine::rt::return_free_memory();
        }
        self.written.push(path.clone());
        let mut sink = Sink::create(
            &path,
            self.format,
            self.compression,
            &self.namespace,
            &self.size,
        )?;
        if let (Sink::Mcap(m), Some(g)) = (&mut sink, gains.get(&s.gain_id)) {
            m.gains(g, s.time_ns)?;
            gains_to_write.retain(|x| x.gain_id != g.gain_id);
        }
        self.file = Some(Open {
            sink,
            path: path.clone(),
            first_tick: s.tick,
        });
        if self.outage.is_some() {
            // Only a file that reached the disk ends the outage.
            match self.sink() {
                Some(Sink::Mcap(m)) => m.flush()?,
                Some(Sink::Csv(w)) => w.flush()?,
                None => {}
            }
            self.outage = None;
            let lost = self
                .last_written
                .map_or(0, |t| s.tick.saturating_sub(t + 1));
            if let Some(t) = self.last_written {
                self.disk_gaps.push((t, s.tick));
            }
            eprintln!(
                "poise record: INFO the disk takes writes again: resumed in {} at tick {} after a gap of {lost} ticks",
                path.display(),
                s.tick
            );
        }
        self.retain();
        Ok(())
    }

    /// `r`, unless it is the disk refusing a write to a series: then the current file is
    /// closed (or removed when it cannot be read whole), the oldest file deleted if
    /// retention allows (and the next sample tries a new file), else an outage begins:
    /// one ERROR, and a retry every [`DISK_RETRY`].
    fn guard<T>(&mut self, r: Result<T, RecordError>) -> Result<Option<T>, RecordError> {
        let e = match r {
            Ok(v) => return Ok(Some(v)),
            Err(e) => e,
        };
        let Some(cause) = self.series.as_ref().and_then(|_| disk_refusal(&e)) else {
            return Err(e);
        };
        let size = self.size.get();
        let torn = match self.file.take() {
            Some(f) => {
                let _ = f.sink.close();
                Some((f.path, f.first_tick))
            }
            None => self.closing.take(),
        };
        let path = torn.as_ref().map(|t| t.0.clone());
        // Room first, so a torn file can be rewritten whole.
        self.closing = torn.clone();
        let freed = self.delete_oldest(size);
        self.closing = None;
        if let Some((t_path, first_tick)) = torn
            && !complete(&t_path, self.format)
        {
            let kept = match self.format {
                OutFormat::Mcap | OutFormat::Ros2 => {
                    salvage(&t_path, self.format, self.compression, &self.namespace)
                }
                OutFormat::Csv => None,
            };
            // What it lost is in the gap: it starts after the last sample kept.
            self.last_written = match kept {
                Some((_, last)) => Some(last),
                None => first_tick.checked_sub(1),
            };
            let what = kept.map_or("removed".to_string(), |(n, _)| {
                format!("rewritten from its complete chunks ({n} samples)")
            });
            eprintln!(
                "poise record: WARN {} could not be closed whole on the full disk: {what}",
                t_path.display()
            );
            if kept.is_none() {
                let _ = std::fs::remove_file(&t_path);
            }
        }
        let shown = path.map_or_else(|| "the next file".to_string(), |p| p.display().to_string());
        if let Some(old) = freed {
            eprintln!(
                "poise record: WARN {shown}: {cause}: deleted the oldest file {} to make room",
                old.display()
            );
            self.outage = Some(Outage {
                next_try: Instant::now(),
            });
        } else {
            if self.outage.is_none() {
                eprintln!(
                    "poise record: ERROR {shown}: {cause}: recording paused, retrying every {} s",
                    DISK_RETRY.as_secs()
                );
            }
            self.outage = Some(Outage {
                next_try: Instant::now() + DISK_RETRY,
            });
        }
        Ok(None)
    }

    /// Delete the oldest files of the series when retention is set (its bounds allow
    /// giving up old files), until `room` bytes are freed (the size of the file the disk
    /// refused, so the next one fits) or one file at least; the last one deleted.
    fn delete_oldest(&mut self, room: u64) -> Option<PathBuf> {
        let sr = self.series.as_ref().filter(|sr| sr.keep.bounded())?;
        let files = rotation::list(&sr.dir, &sr.instance, self.format.ext()).ok()?;
        let current = self.file.as_ref().map(|f| f.path.clone());
        let torn = self.closing.as_ref().map(|c| c.0.clone());
        let mut freed = 0;
        let mut last = None;
        for f in files
            .into_iter()
            .filter(|f| Some(&f.path) != current.as_ref() && Some(&f.path) != torn.as_ref())
        {
            if last.is_some() && freed >= room {
                break;
            }
            if std::fs::remove_file(&f.path).is_ok() {
                freed += f.bytes;
                self.deleted.push(f.path.clone());
                last = Some(f.path);
            }
        }
        last
    }

    /// Write one sample (after [`Out::before`] said to).
    fn state(&mut self, s: &StateSample, k: &[f64; 4]) -> Result<(), RecordError> {
        let r = match self.sink() {
            Some(sink) => sink.state(s, k),
            None => return Ok(()),
        };
        if self.guard(r)?.is_some() {
            self.last_written = Some(s.tick);
        }
        Ok(())
    }

    /// Write a gain set into the current MCAP file.
    fn gains(&mut self, g: &GainSet, time_ns: u64) -> Result<(), RecordError> {
        if let Some(Sink::Mcap(m)) = self.sink() {
            let r = m.gains(g, time_ns).map_err(RecordError::from);
            self.guard(r)?;
        }
        Ok(())
    }

    /// Write a statistics message into the current MCAP file.
    fn stats(&mut self, st: &poise_ipc::LoopStats) -> Result<(), RecordError> {
        if let Some(Sink::Mcap(m)) = self.sink() {
            let r = m.stats(st).map_err(RecordError::from);
            self.guard(r)?;
        }
        Ok(())
    }

    /// Delete the oldest files of the series past its bounds (never the current one).
    fn retain(&mut self) {
        let Some(sr) = self.series.as_ref().filter(|sr| sr.keep.bounded()) else {
            return;
        };
        let files = match rotation::list(&sr.dir, &sr.instance, self.format.ext()) {
            Ok(f) => f,
            Err(e) => {
                eprintln!("poise record: WARN cannot list {}: {e}", sr.dir.display());
                return;
            }
        };
        let current = self
            .file
            .as_ref()
            .map(|f| (f.path.as_path(), self.size.get()));
        for f in sr.keep.excess(&files, current) {
            match std::fs::remove_file(&f.path) {
                Ok(()) => self.deleted.push(f.path.clone()),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => eprintln!("poise record: WARN cannot delete {}: {e}", f.path.display()),
            }
        }
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        if let Some(Sink::Csv(w)) = self.sink() {
            let r = w.flush().map_err(RecordError::from);
            self.guard(r)?;
        }
        Ok(())
    }

    fn close(&mut self) -> Result<(), RecordError> {
        if let Some(f) = self.file.take() {
            let path = f.path.clone();
            let r = f.sink.close();
            if self.guard(r)?.is_none() && !complete(&path, self.format) {
                let _ = std::fs::remove_file(&path);
            }
        }
        self.retain();
        Ok(())
    }
}

/// A gain change seen in the sample stream.
#[derive(Debug, Clone)]
pub struct GainChange {
    /// The first tick with the new gain set.
    pub tick: u64,
    /// The new gain set.
    pub gain_id: u64,
    /// Whether that tick's sample carries `GAINS_CHANGED`.
    pub flagged: bool,
    /// Its values, once the gains topic named them.
    pub k: Option<Vec<f64>>,
    /// Who set it, once the gains topic named it.
    pub source: Option<&'static str>,
}

/// What a recording saw.
#[derive(Debug, Default)]
pub struct Tally {
    /// Samples written.
    pub samples: u64,
    /// The first tick written.
    pub first_tick: Option<u64>,
    /// The last tick written.
    pub last_tick: Option<u64>,
    /// (last tick before, first tick after) of each gap (the newest [`SUMMARY_KEPT`]).
    pub gaps: Newest<(u64, u64)>,
    /// Ticks missing in all gaps together.
    pub lost_ticks: u64,
    /// The gain set of the first sample.
    pub initial_gain_id: Option<u64>,
    /// Every change after it (the newest [`SUMMARY_KEPT`]).
    pub changes: Newest<GainChange>,
    /// Stats messages received.
    pub stats_messages: u64,
}

impl Tally {
    fn sample(&mut self, s: &StateSample, prev_gain: Option<u64>) {
        if let Some(p) = self.last_tick
            && s.tick != p + 1
        {
            self.gaps.push((p, s.tick));
            self.lost_ticks += s.tick.saturating_sub(p + 1);
        }
        self.first_tick.get_or_insert(s.tick);
        self.last_tick = Some(s.tick);
        self.samples += 1;
        if prev_gain.is_none() {
            self.initial_gain_id = Some(s.gain_id);
        } else if prev_gain != Some(s.gain_id) {
            self.changes.push(GainChange {
                tick: s.tick,
                gain_id: s.gain_id,
                flagged: s.has(poise_ipc::state_flags::GAINS_CHANGED),
                k: None,
                source: None,
            });
        }
    }

    /// Name the K and source of the changes to `g` (the gains message comes a few ms
    /// after the tick that applied it).
    fn name(&mut self, g: &GainSet) {
        for c in self.changes.items.iter_mut().rev().take(GAINS_KEPT) {
            if c.gain_id == g.gain_id && c.k.is_none() {
                c.k = Some(g.values().unwrap_or(&[]).to_vec());
                c.source = Some(source_name(g.source));
            }
        }
    }
}

/// Keep `g`, the newest [`GAINS_KEPT`] gain sets, and the ones still to be written into
/// an MCAP file; name the changes to it.
fn keep_gains(
    g: GainSet,
    gains: &mut HashMap<u64, GainSet>,
    gains_to_write: &mut Vec<GainSet>,
    tally: &mut Tally,
    format: OutFormat,
) {
    if gains.insert(g.gain_id, g).is_some() {
        return;
    }
    // CSV carries K in its columns: nothing to write later.
    if format.is_mcap() {
        gains_to_write.push(g);
    }
    tally.name(&g);
    while gains.len() > GAINS_KEPT {
        let Some(oldest) = gains.keys().min().copied() else {
            break;
        };
        gains.remove(&oldest);
    }
}

fn median(v: &[u64]) -> Option<u64> {
    if v.is_empty() {
        return None;
    }
    let mut v = v.to_vec();
    v.sort_unstable();
    Some(v[v.len() / 2])
}

/// How long a sample waits for the gains message naming its gain set [samples]: the
/// daemon publishes a new set on its service thread a few ms after the tick that applied it.
const GAIN_WAIT_SAMPLES: usize = 200;

/// Check the limits and output options, make `--out` ready (a series named `name`), and
/// install the signal handlers: everything before the first sample.
///
/// # Errors
/// Bad limits or split/keep flags, or an uncreatable file or directory.
pub fn prepare(a: &RecordArgs, name: &str) -> Result<Out, RecordError> {
    let format = out_format(a);
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err(RecordError::Duration(d));
    }
    if a.ticks == Some(0) {
        return Err(RecordError::ZeroTicks);
    }
    let series = series(a, name)?;
    install_signal_handlers();
    Out::new(a, format, series, name)
}

/// Record `feed` into `out` until the limit, a signal or an idle stream, then print the
/// summary (naming `robot` when given: one of a fleet).
///
/// # Errors
/// The feed fails, or a write that fails.
pub fn record_from(
    subs: &mut dyn Feed,
    mut out: Out,
    a: &RecordArgs,
    json_out: bool,
    robot: Option<&str>,
) -> Result<(), RecordError> {
    let progress_tty = std::io::stderr().is_terminal();
    // On a terminal a line redrawn in place; on a pipe a plain line now and then.
    let bar = progress_tty.then(|| {
        ProgressBar::new_spinner().with_style(
            ProgressStyle::with_template("poise record: {msg} ({elapsed})")
                .expect("a valid template"),
        )
    });
    let format = out.format;
    let mut tally = Tally::default();
    let mut gains: HashMap<u64, GainSet> = HashMap::new();
    let mut pending: VecDeque<StateSample> = VecDeque::new();
    let mut prev_gain: Option<u64> = None;
    let mut last_time_ns: Option<u64> = None;
    let mut diffs_ns: Vec<u64> = Vec::new();
    // The loop period, from the stats topic (history 1, so a running daemon's is there at
    // once); until then the median spacing of the first samples.
    let mut period_ns: Option<u64> = None;
    let mut last_rx = Instant::now();
    let mut last_progress = Instant::now();
    let mut last_flush = Instant::now();
    let mut last_retain = Instant::now();
    let mut ended_by = "signal";
    // Gain sets seen on the gains topic but not yet written (MCAP stamps them at their tick).
    let mut gains_to_write: Vec<GainSet> = Vec::new();
    'outer: loop {
        if STOP.load(Ordering::Acquire) {
            break;
        }
        if let Err(e) = subs.wait(Duration::from_millis(100)) {
            // SIGINT/SIGTERM interrupt the wait: that is the stop, not a failure.
            if STOP.load(Ordering::Acquire) {
                break;
            }
            return Err(e.into());
        }
        while let Some(g) = subs.gains()? {
            keep_gains(g, &mut gains, &mut gains_to_write, &mut tally, format);
        }
        while let Some(s) = subs.stats()? {
            tally.stats_messages += 1;
            if s.period_ns > 0 {
                period_ns = Some(s.period_ns);
            }
            out.stats(&s)?;
        }
        while let Some(s) = subs.state()? {
            last_rx = Instant::now();
            tally.sample(&s, prev_gain);
            // Its gain set may have come before the sample that applied it.
            if prev_gain.is_some_and(|p| p != s.gain_id)
                && let Some(g) = gains.get(&s.gain_id)
            {
                tally.name(g);
            }
            prev_gain = Some(s.gain_id);
            if let Some(prev) = last_time_ns
                && diffs_ns.len() < 64
            {
                diffs_ns.push(s.time_ns.saturating_sub(prev));
            }
            last_time_ns = Some(s.time_ns);
            pending.push_back(s);
            let done_ticks = a.ticks.is_some_and(|n| tally.samples >= n);
            // The duration is loop time: duration / period ticks, so overruns (a skipped
            // deadline) do not shorten the recording.
            let done_time = a.duration.is_some_and(|d| {
                let period = period_ns.or_else(|| median(&diffs_ns)).unwrap_or(0);
                period > 0 && tally.samples >= (d * 1e9 / period as f64).round() as u64
            });
            if done_ticks || done_time {
                ended_by = "limit";
                break 'outer;
            }
        }
        let period = period_ns.or_else(|| median(&diffs_ns));
        write_ready(
            &mut out,
            period,
            &mut pending,
            &gains,
            &mut gains_to_write,
            false,
        )?;
        if last_flush.elapsed() > Duration::from_secs(1) {
            out.flush()?;
            last_flush = Instant::now();
        }
        // --keep-size also bounds a file that grows without a split.
        if last_retain.elapsed() > Duration::from_secs(5) {
            out.retain();
            last_retain = Instant::now();
        }
        if last_progress.elapsed() > Duration::from_millis(if progress_tty { 250 } else { 10_000 })
        {
            progress(&tally, bar.as_ref());
            last_progress = Instant::now();
        }
        if last_rx.elapsed().as_secs_f64() > a.idle_timeout {
            if tally.samples == 0 {
                return Err(FeedError::Quiet {
                    source_name: subs.source(),
                    idle_timeout_s: a.idle_timeout,
                    hint: "is poised running, or waiting for --wait-subscribers?",
                }
                .into());
            }
            ended_by = "idle";
            break;
        }
    }
    // Whatever is still in flight: the last gain sets, then every pending sample.
    std::thread::sleep(Duration::from_millis(20));
    let _ = subs.wait(Duration::ZERO);
    while let Ok(Some(g)) = subs.gains() {
        keep_gains(g, &mut gains, &mut gains_to_write, &mut tally, format);
    }
    let period = period_ns.or_else(|| median(&diffs_ns));
    write_ready(
        &mut out,
        period,
        &mut pending,
        &gains,
        &mut gains_to_write,
        true,
    )?;
    out.close()?;
    for g in gains.values() {
        tally.name(g);
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    summary(&tally, a, &out, ended_by, json_out, robot);
    Ok(())
}

/// Write the pending samples whose gain set is known (or that waited long enough, or all
/// of them when `all`), in order; gain sets go to MCAP at the first sample that uses them.
fn write_ready(
    out: &mut Out,
    period_ns: Option<u64>,
    pending: &mut VecDeque<StateSample>,
    gains: &HashMap<u64, GainSet>,
    gains_to_write: &mut Vec<GainSet>,
    all: bool,
) -> Result<(), RecordError> {
    while let Some(s) = pending.front() {
        let known = gains.get(&s.gain_id);
        if known.is_none() && !all && pending.len() < GAIN_WAIT_SAMPLES {
            break;
        }
        let s = pending.pop_front().expect("front exists");
        let mut k = [f64::NAN; 4];
        if let Some(g) = known {
            for (d, v) in k.iter_mut().zip(g.values().unwrap_or(&[])) {
                *d = *v;
            }
        }
        if !out.before(&s, period_ns, gains, gains_to_write)? {
            continue;
        }
        if out.format.is_mcap()
            && let Some(i) = gains_to_write.iter().position(|g| g.applied_tick <= s.tick)
        {
            let g = gains_to_write.remove(i);
            out.gains(&g, s.time_ns)?;
        }
        out.state(&s, &k)?;
    }
    Ok(())
}

fn progress(t: &Tally, bar: Option<&ProgressBar>) {
    let line = format!(
        "{} samples, tick {}, {} gap(s), {} gain change(s)",
        t.samples,
        t.last_tick.map_or("-".into(), |v| v.to_string()),
        t.gaps.total(),
        t.changes.total()
    );
    match bar {
        Some(b) => b.set_message(line),
        None => eprintln!("poise record: {line}"),
    }
}

fn summary(
    t: &Tally,
    a: &RecordArgs,
    out: &Out,
    ended_by: &str,
    json_out: bool,
    robot: Option<&str>,
) {
    let format = out.format;
    let paths = |v: &Newest<PathBuf>| -> Vec<String> {
        v.iter().map(|p| p.display().to_string()).collect()
    };
    let gaps: Vec<_> = t.gaps.iter().collect();
    let changes: Vec<_> = t
        .changes
        .iter()
        .map(|c| json!({"tick": c.tick, "gain_id": c.gain_id, "flagged": c.flagged, "k": c.k, "source": c.source}))
        .collect();
    if json_out {
        let mut v = json!({
                "file": a.out.display().to_string(),
                "format": format.name(),
                "compression": format.is_mcap().then(|| out.compression.name()),
                "samples": t.samples, "first_tick": t.first_tick, "last_tick": t.last_tick,
                "gaps": gaps, "gaps_dropped": t.gaps.dropped(), "lost_ticks": t.lost_ticks,
                "initial_gain_id": t.initial_gain_id,
                "gain_changes": changes, "gain_changes_dropped": t.changes.dropped(),
                "stats_messages": t.stats_messages,
                "ended_by": ended_by,
                "files": paths(&out.written), "files_dropped": out.written.dropped(),
                "deleted": paths(&out.deleted), "deleted_dropped": out.deleted.dropped(),
                "disk_gaps": out.disk_gaps.iter().collect::<Vec<_>>(), "disk_gaps_dropped": out.disk_gaps.dropped(),
        });
        if let Some(r) = robot {
            v["robot"] = json!(r);
        }
        println!("{v}");
        return;
    }
    if let Some(r) = robot {
        print!("robot {r}: ");
    }
    println!(
        "recorded {} samples (ticks {}..{}) to {} [{}]",
        t.samples,
        t.first_tick.map_or("-".into(), |v| v.to_string()),
        t.last_tick.map_or("-".into(), |v| v.to_string()),
        a.out.display(),
        format.ext()
    );
    if out.series.is_some() {
        println!(
            "files: {} written, {} deleted by retention",
            out.written.total(),
            out.deleted.total()
        );
    }
    if t.gaps.is_empty() {
        println!("gaps: none");
    } else {
        println!("gaps: {} ({} ticks lost)", t.gaps.total(), t.lost_ticks);
        if t.gaps.dropped() > 0 {
            println!("  (the oldest {} not listed)", t.gaps.dropped());
        }
        for (a, b) in t.gaps.iter() {
            println!("  after tick {a}, next tick {b}");
        }
    }
    if t.changes.dropped() > 0 {
        println!(
            "gain changes: {} (the oldest {} not listed)",
            t.changes.total(),
            t.changes.dropped()
        );
    }
    for c in t.changes.iter() {
        println!(
            "gain change at tick {}: gain set {}{}{}",
            c.tick,
            c.gain_id,
            c.source.map_or(String::new(), |s| format!(" ({s})")),
            c.k.as_ref().map_or(String::new(), |k| format!(
                " K = [{}]",
                k.iter()
                    .map(|v| format!("{v:.4}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            ))
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use poise_ipc::GainSource;

    #[test]
    fn a_list_kept_short_keeps_its_newest_and_counts_the_rest() {
        let mut n = Newest::keeping(FILES_KEPT);
        for i in 0..FILES_KEPT + 5 {
            n.push(i);
        }
        assert_eq!(n.dropped(), 5);
        assert_eq!(n.total(), (FILES_KEPT + 5) as u64);
        assert_eq!(
            n.iter().copied().collect::<Vec<_>>(),
            (5..FILES_KEPT + 5).collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_full_disk_is_recognised_also_inside_a_wrapped_io_error() {
        let enospc = || std::io::Error::from_raw_os_error(Errno::ENOSPC as i32);
        let mcap = |io| RecordError::from(crate::mcap::McapError::Write(mcap::McapError::Io(io)));
        assert!(disk_refusal(&mcap(enospc())).is_some());
        // What a compression stream hands on: the OS error inside another io::Error.
        let wrapped = std::io::Error::new(enospc().kind(), enospc());
        assert_eq!(wrapped.raw_os_error(), None);
        let cause = disk_refusal(&mcap(wrapped)).expect("a full disk");
        assert!(cause.contains("No space left on device"), "{cause}");
        let eio = std::io::Error::from_raw_os_error(Errno::EIO as i32);
        assert!(disk_refusal(&mcap(std::io::Error::other(eio))).is_some());
        // The MCAP writer's own wrapping: a non-io error that keeps only the OS text.
        #[derive(Debug)]
        struct Binrw(std::io::Error);
        impl std::fmt::Display for Binrw {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                self.0.fmt(f)
            }
        }
        impl std::error::Error for Binrw {}
        assert!(disk_refusal(&mcap(std::io::Error::other(Binrw(enospc())))).is_some());
        assert_eq!(
            os_error_code("No space left on device (os error 28)"),
            Some(28)
        );
        assert_eq!(os_error_code("disk on fire"), None);
        // Anything else stops the recording.
        let denied = std::io::Error::from_raw_os_error(Errno::EACCES as i32);
        assert!(disk_refusal(&mcap(std::io::Error::other(denied))).is_none());
        assert!(disk_refusal(&mcap(std::io::ErrorKind::InvalidData.into())).is_none());
    }

    #[test]
    fn what_the_summary_keeps_is_bounded_and_counts_the_rest() {
        let mut n = Newest::default();
        for i in 0..2500u64 {
            n.push(i);
        }
        let dropped = 2500 - SUMMARY_KEPT as u64;
        assert_eq!((n.total(), n.dropped()), (2500, dropped));
        assert_eq!(n.iter().next(), Some(&dropped));
        assert_eq!(n.iter().count(), SUMMARY_KEPT);

        // A gain change every sample: the map keeps the newest sets, and each change is
        // named by its set while it is kept.
        for format in [OutFormat::Csv, OutFormat::Mcap] {
            let (mut gains, mut to_write, mut tally) =
                (HashMap::new(), Vec::new(), Tally::default());
            let mut prev = None;
            for id in 1..=3000u64 {
                let s = StateSample {
                    tick: id,
                    gain_id: id,
                    ..StateSample::default()
                };
                tally.sample(&s, prev);
                prev = Some(id);
                let g = GainSet::new(id, id, GainSource::Cli, "lqr", &[-1.0, id as f64]).unwrap();
                keep_gains(g, &mut gains, &mut to_write, &mut tally, format);
            }
            assert_eq!(gains.len(), GAINS_KEPT);
            assert!(gains.contains_key(&3000) && !gains.contains_key(&(3000 - GAINS_KEPT as u64)));
            // CSV holds K in its columns; MCAP writes the sets as samples go out.
            assert_eq!(
                to_write.len(),
                if format == OutFormat::Csv { 0 } else { 3000 }
            );
            assert_eq!(tally.changes.total(), 2999);
            let last = tally.changes.iter().last().unwrap();
            assert_eq!(
                (last.gain_id, last.k.as_deref()),
                (3000, Some(&[-1.0, 3000.0][..]))
            );
            assert!(tally.changes.iter().all(|c| c.k.is_some()));
        }
    }
}

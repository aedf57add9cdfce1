//! A recording as the analysis commands (`poise report`, `poise tune dd`) see it, whatever
//! file it came from: our CSV, our MCAP, or the reference firmware's log (read with
//! `poise_control::read_log`). The format is recognised from the file's first bytes.
//! A directory, or several files, of our formats read as one recording in tick order
//! ([`Recording::load_all`]: the files of a rotating `poise record --out DIR/`); its gaps
//! are named, and a tick in two files is refused. A file that ends torn (the recorder
//! was killed, or the power cut, while writing it) gives every complete sample and is
//! named in [`Recording::torn`]: an MCAP without summary loses at most its last chunk (a
//! second of samples), a CSV its last, unended line.

use crate::csv::{self as csvrec, CsvError};
use crate::mcap::{self as mcaprec, GainInfo, McapError};
use poise_control::LogError;
use poise_control::estimator::{
    EstimatorConfig, EstimatorError, EstimatorKind, RawMeasurement, reestimate,
};
use poise_control::model::StateSpace;
use poise_ipc::StateSample;
use std::path::{Path, PathBuf};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file could not be read at all.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// An MCAP file that is not a poise recording.
    #[error(transparent)]
    Mcap(#[from] McapError),
    /// A broken poise CSV.
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// No format fits: what the firmware-log reader said, the last one tried.
    #[error("{0} (not a poise CSV, not an MCAP file, and not a firmware log either)")]
    Unrecognised(#[source] LogError),
    /// A directory that cannot be listed.
    #[error("{dir}: cannot list: {source}")]
    List {
        /// The directory.
        dir: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A directory with no `.mcap` or `.csv` file.
    #[error("{dir}: no .mcap or .csv recording in it")]
    EmptyDir {
        /// The directory.
        dir: String,
    },
    /// A file torn before its first complete sample (or every file of a recording).
    #[error("{file}: torn before its first complete sample: {why}")]
    TornEmpty {
        /// The file (or files).
        file: String,
        /// How it ends.
        why: String,
    },
    /// A file without tick numbers among several: it cannot be put in tick order.
    #[error(
        "{file}: a {format} has no tick numbers; only poise CSV and MCAP files join into one recording"
    )]
    NotJoinable {
        /// The file.
        file: String,
        /// Its format's name.
        format: &'static str,
    },
    /// The same tick in two files (or twice in one): the files overlap.
    #[error(
        "tick {tick} is in both {first} and {second}: the files overlap (the same recording twice, or a CSV and an MCAP of it?)"
    )]
    DuplicateTick {
        /// The tick.
        tick: u64,
        /// A file holding it.
        first: String,
        /// Another file holding it.
        second: String,
    },
}

/// Where a recording came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// The reference firmware's 8-column log (no header).
    Firmware,
    /// Our CSV (`poise record`).
    Csv,
    /// Our MCAP (`poise record`).
    Mcap,
}

impl Format {
    /// The format's name as messages say it.
    pub fn name(self) -> &'static str {
        match self {
            Format::Firmware => "firmware log",
            Format::Csv => "poise CSV",
            Format::Mcap => "poise MCAP",
        }
    }
}

/// A run, column by column, on a time axis starting at 0 with its first sample.
pub struct Recording {
    /// The file name (or a label), for messages.
    pub name: String,
    /// Where it came from.
    pub format: Format,
    /// Time since the first sample [s] (the firmware's millis clock, or our sample clock).
    pub t_s: Vec<f64>,
    /// [φ, θ, φ̇, θ̇] [rad, rad/s] as the controller saw them.
    pub x: Vec<[f64; 4]>,
    /// Motor voltage [V].
    pub u_v: Vec<f64>,
    /// The reference column: r(t) [rad] for our recordings; for a firmware log whatever its
    /// `ref` column holds (a reference, or the excitation of an identification run).
    pub r_rad: Vec<f64>,
    /// Our recordings: every sample as published.
    pub samples: Option<Vec<StateSample>>,
    /// Our recordings: the gain sets the file names (MCAP: from the gains channel; CSV:
    /// from its k columns), in order of first use.
    pub gains: Vec<GainInfo>,
    /// Our recordings: (last tick before, first tick after) of every gap in the ticks.
    pub gaps: Vec<(u64, u64)>,
    /// The raw measurement each x̂ was made from, when the file carries it (our CSV and
    /// MCAP since the raw columns; None for older files and firmware logs).
    pub raw: Option<Vec<RawMeasurement>>,
    /// Files read only in part (a recorder killed, or a power cut, while it wrote them):
    /// every complete sample is kept, the torn end is not.
    pub torn: Vec<TornFile>,
}

/// A file that ends torn: what was kept of it, and why the rest was not.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct TornFile {
    /// The file.
    pub file: String,
    /// Its complete samples, all kept.
    pub samples: usize,
    /// Where and why reading stopped.
    pub why: String,
}

/// An MCAP header cut short, an empty file, or a CSV cut inside its header: a file the
/// recorder had only just started.
fn just_started(bytes: &[u8]) -> bool {
    let head = csvrec::header();
    bytes.is_empty()
        || (bytes.len() < MCAP_MAGIC.len() && MCAP_MAGIC.starts_with(bytes))
        || (!bytes.contains(&b'\n') && head.as_bytes().starts_with(bytes))
}

const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

impl Recording {
    /// Read any of the three formats.
    ///
    /// # Errors
    /// A [`RecordingError`] naming the file (and the line, message or column).
    pub fn load(path: &Path) -> Result<Recording, RecordingError> {
        let r = Self::load_part(path)?;
        match (&r.samples, r.torn.first()) {
            // Torn before its first sample: nothing to analyse.
            (Some(s), Some(t)) if s.is_empty() => Err(RecordingError::TornEmpty {
                file: r.name.clone(),
                why: t.why.clone(),
            }),
            _ => Ok(r),
        }
    }

    /// [`Recording::load`], but a torn file may come back without samples.
    fn load_part(path: &Path) -> Result<Recording, RecordingError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| RecordingError::Read {
            file: name.clone(),
            source,
        })?;
        let torn = |why: String, samples: usize| TornFile {
            file: name.clone(),
            samples,
            why,
        };
        if just_started(&bytes) {
            let mut r = Self::from_samples(name.clone(), Format::Mcap, Vec::new(), Vec::new());
            r.torn.push(torn(
                format!(
                    "only {} bytes: the recorder had just opened it",
                    bytes.len()
                ),
                0,
            ));
            return Ok(r);
        }
        if bytes.starts_with(MCAP_MAGIC) {
            let m = mcaprec::parse(&bytes, &name)?;
            let n = m.samples.len();
            let has_raw = m.has_raw;
            let mut r =
                Self::from_samples(name.clone(), Format::Mcap, m.samples, m.gains).raw_if(has_raw);
            if let Some(why) = m.torn {
                r.torn.push(torn(
                    format!("{why}: kept the {n} samples of its complete chunks"),
                    n,
                ));
            }
            return Ok(r);
        }
        let first_line = bytes.split(|&b| b == b'\n').next().unwrap_or(&[]);
        if csvrec::is_ours(&String::from_utf8_lossy(first_line)) {
            let c = csvrec::parse(bytes.as_slice(), &name)?;
            let torn_line = c.torn_line;
            let mut gains: Vec<GainInfo> = Vec::new();
            for (s, k) in c.samples.iter().zip(&c.k) {
                if k.iter().all(|v| v.is_finite()) && !gains.iter().any(|g| g.gain_id == s.gain_id)
                {
                    gains.push(GainInfo {
                        gain_id: s.gain_id,
                        applied_tick: s.tick,
                        source: String::new(),
                        controller: String::new(),
                        values: k.to_vec(),
                    });
                }
            }
            let n = c.samples.len();
            let mut r =
                Self::from_samples(name.clone(), Format::Csv, c.samples, gains).raw_if(c.has_raw);
            if let Some(line) = torn_line {
                r.torn.push(torn(
                    format!("line {line} has no line end: dropped, kept the {n} samples before it"),
                    n,
                ));
            }
            return Ok(r);
        }
        let log = poise_control::parse_log(bytes.as_slice(), &name)
            .map_err(RecordingError::Unrecognised)?;
        Ok(Recording {
            t_s: log.t_s(),
            x: log.x,
            u_v: log.u_v,
            r_rad: log.ref_col,
            samples: None,
            gains: Vec::new(),
            gaps: Vec::new(),
            raw: None,
            torn: Vec::new(),
            name,
            format: Format::Firmware,
        })
    }

    /// Drop the raw measurement when the file did not carry it (its samples' raw fields
    /// are zeros then, not measurements).
    fn raw_if(mut self, carried: bool) -> Recording {
        if !carried {
            self.raw = None;
        }
        self
    }

    /// Run an estimator of `kind` over the recorded raw measurements and commands
    /// (`poise_control::estimator::reestimate`): x̂ per sample as a loop running that
    /// estimator would have had it. `model` is the Kalman filter's. None when the
    /// recording carries no raw measurement.
    ///
    /// # Errors
    /// [`EstimatorError`] for constants the estimator refuses.
    pub fn reestimate(
        &self,
        kind: EstimatorKind,
        cfg: &EstimatorConfig,
        model: &StateSpace,
    ) -> Option<Result<Vec<[f64; 4]>, EstimatorError>> {
        let raw = self.raw.as_ref()?;
        Some(reestimate(kind, cfg, model, raw, &self.u_v))
    }

    /// A recording of published samples (our formats, or an experiment just run).
    pub fn from_samples(
        name: String,
        format: Format,
        samples: Vec<StateSample>,
        gains: Vec<GainInfo>,
    ) -> Recording {
        let t0 = samples.first().map_or(0, |s| s.time_ns);
        let gaps = samples
            .windows(2)
            .filter(|w| w[1].tick != w[0].tick + 1)
            .map(|w| (w[0].tick, w[1].tick))
            .collect();
        Recording {
            gaps,
            t_s: samples
                .iter()
                .map(|s| s.time_ns.saturating_sub(t0) as f64 * 1e-9)
                .collect(),
            x: samples.iter().map(|s| s.x).collect(),
            u_v: samples.iter().map(|s| s.u_v).collect(),
            r_rad: samples.iter().map(|s| s.r_rad).collect(),
            raw: Some(
                samples
                    .iter()
                    .map(|s| RawMeasurement {
                        time_us: s.board_time_us,
                        encoder_counts: s.enc_counts,
                        gyro_radps: s.gyro_radps,
                        accel_lsb: s.accel_lsb,
                    })
                    .collect(),
            ),
            samples: Some(samples),
            gains,
            torn: Vec::new(),
            name,
            format,
        }
    }

    /// Read `paths` as one recording: a single file as [`Recording::load`] does; a
    /// directory's `.mcap` and `.csv` files, or several files, as our samples in tick
    /// order, named by the directory (or the first and last file).
    ///
    /// # Errors
    /// A file that cannot be read, a directory without recordings, a firmware log among
    /// several files, or a tick that two files hold ([`RecordingError::DuplicateTick`]).
    pub fn load_all(paths: &[PathBuf]) -> Result<Recording, RecordingError> {
        let mut files = Vec::new();
        for p in paths {
            if p.is_dir() {
                let dir = || p.display().to_string();
                let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                    .and_then(|d| d.map(|e| e.map(|e| e.path())).collect())
                    .map_err(|source| RecordingError::List { dir: dir(), source })?;
                found.retain(|f| {
                    f.is_file() && f.extension().is_some_and(|e| e == "mcap" || e == "csv")
                });
                if found.is_empty() {
                    return Err(RecordingError::EmptyDir { dir: dir() });
                }
                found.sort();
                files.extend(found);
            } else {
                files.push(p.clone());
            }
        }
        if let ([one], [_]) = (files.as_slice(), paths) {
            return Recording::load(one);
        }
        let mut parts = Vec::new();
        let mut all_raw = true;
        let mut torn = Vec::new();
        for f in &files {
            let r = Recording::load_part(f)?;
            torn.extend(r.torn);
            let has_raw = r.raw.is_some();
            let Some(samples) = r.samples else {
                return Err(RecordingError::NotJoinable {
                    file: r.name,
                    format: r.format.name(),
                });
            };
            // Torn before its first sample: named in `torn`, nothing to join.
            if !samples.is_empty() {
                all_raw &= has_raw;
                parts.push((r.name, r.format, samples, r.gains));
            }
        }
        if parts.is_empty() {
            return Err(RecordingError::TornEmpty {
                file: files
                    .iter()
                    .map(|f| f.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                why: "every file is torn before its first sample".into(),
            });
        }
        // Every sample with its file, in tick order; a tick twice is refused.
        let mut tagged: Vec<(u64, usize, StateSample)> = parts
            .iter()
            .enumerate()
            .flat_map(|(i, p)| p.2.iter().map(move |s| (s.tick, i, *s)))
            .collect();
        tagged.sort_by_key(|t| (t.0, t.1));
        if let Some(w) = tagged.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(RecordingError::DuplicateTick {
                tick: w[0].0,
                first: parts[w[0].1].0.clone(),
                second: parts[w[1].1].0.clone(),
            });
        }
        let mut gains: Vec<GainInfo> = Vec::new();
        let mut order: Vec<usize> = (0..parts.len()).collect();
        order.sort_by_key(|&i| parts[i].2.first().map(|s| s.tick));
        for &i in &order {
            for g in &parts[i].3 {
                if !gains.iter().any(|h| h.gain_id == g.gain_id) {
                    gains.push(g.clone());
                }
            }
        }
        let name = match paths {
            [one] => one.display().to_string(),
            _ => format!(
                "{} … {} ({} files)",
                parts[order[0]].0,
                parts[order[order.len() - 1]].0,
                parts.len()
            ),
        };
        let format = parts[order[0]].1;
        let samples = tagged.into_iter().map(|t| t.2).collect();
        let mut r = Self::from_samples(name, format, samples, gains).raw_if(all_raw);
        r.torn = torn;
        Ok(r)
    }

    /// The gain set with this id, if the recording names it.
    pub fn gain(&self, gain_id: u64) -> Option<&GainInfo> {
        self.gains.iter().find(|g| g.gain_id == gain_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(from: u64, n: u64) -> Vec<StateSample> {
        (from..from + n)
            .map(|t| StateSample {
                tick: t,
                time_ns: 1_000_000_000 + t * 10_000_000,
                gain_id: 1,
                ..StateSample::default()
            })
            .collect()
    }

    /// An MCAP of 3 chunks of 100 samples, closed; and where its third chunk starts.
    fn three_chunks(c: mcaprec::Compression) -> (Vec<u8>, usize) {
        let mut out =
            mcaprec::McapOut::with_compression(std::io::Cursor::new(Vec::new()), c).unwrap();
        for (i, s) in samples(0, 300).iter().enumerate() {
            if i % 100 == 0 && i > 0 {
                out.flush().unwrap();
            }
            out.state(s).unwrap();
        }
        let bytes = out.finish().unwrap().into_inner();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let third = summary.chunk_indexes[2].chunk_start_offset;
        (bytes, third as usize)
    }

    #[test]
    fn an_mcap_torn_mid_chunk_keeps_its_complete_chunks_and_is_named() {
        let dir = tempfile::tempdir().unwrap();
        for c in [
            mcaprec::Compression::None,
            mcaprec::Compression::Zstd,
            mcaprec::Compression::Lz4,
        ] {
            let (bytes, third) = three_chunks(c);
            // Killed while the third chunk was written: half of it on the disk.
            let path = dir.path().join(format!("torn-{}.mcap", c.name()));
            std::fs::write(&path, &bytes[..third + 40]).unwrap();
            let r = Recording::load(&path).unwrap();
            let ticks: Vec<u64> = r.samples.as_ref().unwrap().iter().map(|s| s.tick).collect();
            assert_eq!(ticks, (0..200).collect::<Vec<_>>(), "{}", c.name());
            assert_eq!(r.torn.len(), 1);
            assert_eq!(r.torn[0].samples, 200);
            assert!(r.torn[0].why.contains("no summary"), "{:?}", r.torn);
            // Killed between chunks: every sample written is there, the file still named.
            std::fs::write(&path, &bytes[..third]).unwrap();
            let r = Recording::load(&path).unwrap();
            assert_eq!(r.x.len(), 200);
            assert!(r.torn[0].why.contains("no summary"), "{:?}", r.torn);
            // A power cut: the tail is zeros.
            let mut zeros = bytes[..third + 40].to_vec();
            zeros.resize(third + 4096, 0);
            std::fs::write(&path, &zeros).unwrap();
            assert_eq!(Recording::load(&path).unwrap().x.len(), 200);
            // The whole file is not torn.
            std::fs::write(&path, &bytes).unwrap();
            let r = Recording::load(&path).unwrap();
            assert_eq!((r.x.len(), r.torn.len()), (300, 0));
        }
    }

    #[test]
    fn a_csv_torn_mid_line_loses_that_line_only() {
        let dir = tempfile::tempdir().unwrap();
        let mut text = format!("{}\n", csvrec::header());
        for x in &samples(0, 5) {
            let mut row = Vec::new();
            csvrec::write_row(&mut row, x, &[-1.0, -2.0, -3.0, -4.0]).unwrap();
            text.push_str(std::str::from_utf8(&row).unwrap());
        }
        let path = dir.path().join("torn.csv");
        // Cut in the last column of the fifth row: it would parse, with a wrong value.
        std::fs::write(&path, &text[..text.len() - 2]).unwrap();
        let r = Recording::load(&path).unwrap();
        assert_eq!(r.x.len(), 4);
        assert_eq!(r.torn[0].samples, 4);
        assert!(
            r.torn[0].why.starts_with("line 6 has no line end"),
            "{:?}",
            r.torn
        );
        // A power cut's zeros after the last line end.
        let mut zeros = text.clone().into_bytes();
        zeros.extend([0u8; 512]);
        std::fs::write(&path, &zeros).unwrap();
        let r = Recording::load(&path).unwrap();
        assert_eq!((r.x.len(), r.torn.len()), (5, 1));
        // A bad line inside the file is still an error naming it.
        let mut lines: Vec<&str> = text.split_inclusive('\n').collect();
        lines[2] = "1,2,3\n";
        std::fs::write(&path, lines.concat()).unwrap();
        assert!(Recording::load(&path).is_err());
    }

    #[test]
    fn a_recording_of_many_files_reads_past_a_torn_one() {
        let dir = tempfile::tempdir().unwrap();
        let (bytes, third) = three_chunks(mcaprec::Compression::Zstd);
        std::fs::write(dir.path().join("a-0.mcap"), &bytes[..third + 10]).unwrap();
        // The recorder restarted: a new file from tick 300 on, and one it had just opened.
        let mut out = mcaprec::McapOut::new(std::io::Cursor::new(Vec::new())).unwrap();
        for s in &samples(300, 50) {
            out.state(s).unwrap();
        }
        std::fs::write(
            dir.path().join("a-1.mcap"),
            out.finish().unwrap().into_inner(),
        )
        .unwrap();
        std::fs::write(dir.path().join("a-2.mcap"), &bytes[..5]).unwrap();
        std::fs::write(dir.path().join("a-3.csv"), b"").unwrap();
        let r = Recording::load_all(&[dir.path().to_path_buf()]).unwrap();
        assert_eq!(r.x.len(), 250);
        assert_eq!(r.gaps, vec![(199, 300)]);
        let names: Vec<&str> = r
            .torn
            .iter()
            .map(|t| t.file.rsplit('/').next().unwrap())
            .collect();
        assert_eq!(names, ["a-0.mcap", "a-2.mcap", "a-3.csv"]);
        // Alone, a file torn before its first sample is an error that says so.
        let Err(e) = Recording::load(&dir.path().join("a-2.mcap")) else {
            panic!("a file torn before its first sample loaded");
        };
        assert!(
            e.to_string()
                .contains("torn before its first complete sample"),
            "{e}"
        );
    }

    fn data(file: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../data/balboa")
            .join(file)
    }

    #[test]
    fn the_three_formats_are_recognised() {
        let r = Recording::load(&data("bessel_0.6_tracking.txt")).unwrap();
        assert_eq!((r.format, r.t_s.len()), (Format::Firmware, 4205));
        assert!(r.samples.is_none());

        let dir = tempfile::tempdir().unwrap();
        let s: Vec<StateSample> = (0..4)
            .map(|t| StateSample {
                tick: 10 + t,
                time_ns: 5_000_000_000 + t * 10_000_000,
                gain_id: 1,
                ..StateSample::default()
            })
            .collect();
        let csv = dir.path().join("a.csv");
        let mut text = format!("{}\n", csvrec::header());
        for x in &s {
            let mut row = Vec::new();
            csvrec::write_row(&mut row, x, &[-1.0, -2.0, -3.0, -4.0]).unwrap();
            text.push_str(std::str::from_utf8(&row).unwrap());
        }
        std::fs::write(&csv, text).unwrap();
        let r = Recording::load(&csv).unwrap();
        assert_eq!((r.format, r.t_s.len()), (Format::Csv, 4));
        assert!((r.t_s[3] - 0.03).abs() < 1e-12);
        assert_eq!(r.gain(1).unwrap().values, vec![-1.0, -2.0, -3.0, -4.0]);

        let mcap = dir.path().join("a.mcap");
        let mut out = mcaprec::McapOut::new(std::io::BufWriter::new(
            std::fs::File::create(&mcap).unwrap(),
        ))
        .unwrap();
        for x in &s {
            out.state(x).unwrap();
        }
        drop(out.finish().unwrap());
        let r = Recording::load(&mcap).unwrap();
        assert_eq!((r.format, r.t_s.len()), (Format::Mcap, 4));

        // Two files as one, in tick order whatever the order given; a tick twice refused.
        let later = dir.path().join("b.mcap");
        let mut out = mcaprec::McapOut::new(std::io::BufWriter::new(
            std::fs::File::create(&later).unwrap(),
        ))
        .unwrap();
        for x in &s {
            out.state(&StateSample {
                tick: x.tick + 6,
                ..*x
            })
            .unwrap();
        }
        drop(out.finish().unwrap());
        let r = Recording::load_all(&[later.clone(), mcap.clone()]).unwrap();
        let ticks: Vec<u64> = r.samples.as_ref().unwrap().iter().map(|s| s.tick).collect();
        assert_eq!(ticks, [10, 11, 12, 13, 16, 17, 18, 19]);
        assert_eq!(r.gaps, [(13, 16)]);
        let e = Recording::load_all(&[mcap.clone(), csv.clone()])
            .err()
            .unwrap()
            .to_string();
        assert!(e.starts_with("tick 10 is in both"), "{e}");
        let e = Recording::load_all(&[dir.path().to_path_buf()])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("tick 10 is in both"), "{e}");

        let bad = dir.path().join("bad.txt");
        std::fs::write(&bad, "hello\n").unwrap();
        let e = Recording::load(&bad).err().unwrap().to_string();
        assert!(
            e.contains("bad.txt:1") && e.contains("not a poise CSV"),
            "{e}"
        );
        let e = Recording::load(&dir.path().join("missing"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("cannot read"), "{e}");
    }
}

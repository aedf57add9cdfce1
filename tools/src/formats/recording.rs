//! A recording as the analysis commands (`poise report`, `poise tune dd`) see it, whatever
//! file it came from: our CSV, our MCAP, or the reference firmware's log (read with
//! `poise_control::read_log`). The format is recognised from the file's first bytes.

use crate::formats::csv::{self as csvrec, CsvError};
use crate::formats::mcap::{self as mcaprec, GainInfo, McapError};
use poise_control::LogError;
use poise_ipc::StateSample;
use std::path::Path;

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
}

const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

impl Recording {
    /// Read any of the three formats.
    ///
    /// # Errors
    /// A [`RecordingError`] naming the file (and the line, message or column).
    pub fn load(path: &Path) -> Result<Recording, RecordingError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| RecordingError::Read {
            file: name.clone(),
            source,
        })?;
        if bytes.starts_with(MCAP_MAGIC) {
            let m = mcaprec::parse(&bytes, &name)?;
            return Ok(Self::from_samples(name, Format::Mcap, m.samples, m.gains));
        }
        let first_line = bytes.split(|&b| b == b'\n').next().unwrap_or(&[]);
        if csvrec::is_ours(&String::from_utf8_lossy(first_line)) {
            let c = csvrec::parse(bytes.as_slice(), &name)?;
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
            return Ok(Self::from_samples(name, Format::Csv, c.samples, gains));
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
            name,
            format: Format::Firmware,
        })
    }

    /// A recording of published samples (our formats, or an experiment just run).
    pub fn from_samples(
        name: String,
        format: Format,
        samples: Vec<StateSample>,
        gains: Vec<GainInfo>,
    ) -> Recording {
        let t0 = samples.first().map_or(0, |s| s.time_ns);
        Recording {
            t_s: samples
                .iter()
                .map(|s| s.time_ns.saturating_sub(t0) as f64 * 1e-9)
                .collect(),
            x: samples.iter().map(|s| s.x).collect(),
            u_v: samples.iter().map(|s| s.u_v).collect(),
            r_rad: samples.iter().map(|s| s.r_rad).collect(),
            samples: Some(samples),
            gains,
            name,
            format,
        }
    }

    /// The gain set with this id, if the recording names it.
    pub fn gain(&self, gain_id: u64) -> Option<&GainInfo> {
        self.gains.iter().find(|g| g.gain_id == gain_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

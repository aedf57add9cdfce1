//! The CSV recording format of `poise record`: one header line, then one line per tick.
//! The first eight columns are the reference firmware's (millis, φ, θ, φ̇, θ̇, u, r, tag),
//! so scripts written for its logs read ours; our extra columns follow, the raw measurement
//! x̂ was made from last ([`RAW_COLUMNS`]: `enc_left_counts`, `enc_right_counts` [counts,
//! wrapping i32, 161 per wheel radian], `gyro_radps` [rad/s, bias and noise included],
//! `accel_x_lsb`, `accel_z_lsb` [LSB of 0.061 mg, body frame], `board_time_us` [µs,
//! wrapping]; files written before them lack them and still read), then the controller's
//! report ([`REPORT_COLUMNS`]: `u_fb_v` [V], `x_int` [rad·s]; NaN in files without them).
//! Floats are written
//! in Rust's shortest round-trip form, so reading a file back gives the published samples
//! bit for bit (NaN, the hardware's "no plant truth", is written `NaN`).

use poise_ipc::StateSample;
use std::io::{BufRead, Write};

/// Why a CSV recording could not be read; every message names the file, and the line and
/// column where there is one.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    /// No line at all.
    #[error("{file}: empty file")]
    Empty {
        /// The file.
        file: String,
    },
    /// Reading a line failed.
    #[error("{file}:{line}: {source}")]
    Read {
        /// The file.
        file: String,
        /// The 1-based line.
        line: usize,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The first line is not our header.
    #[error("{file}:1: not a poise recording header (expected {})", header())]
    Header {
        /// The file.
        file: String,
    },
    /// A row with another number of fields than the header.
    #[error("{file}:{line}: {found} fields, the header has {header}")]
    FieldCount {
        /// The file.
        file: String,
        /// The 1-based line.
        line: usize,
        /// Fields in the row.
        found: usize,
        /// Fields in the header.
        header: usize,
    },
    /// A column that must be a number is not.
    #[error("{file}:{line}: column {column} is not a number: {value:?}")]
    NotANumber {
        /// The file.
        file: String,
        /// The 1-based line.
        line: usize,
        /// The column's name.
        column: &'static str,
        /// The text found.
        value: String,
    },
    /// A column that must be an integer is not.
    #[error("{file}:{line}: column {column} is not an integer: {value:?}")]
    NotAnInteger {
        /// The file.
        file: String,
        /// The 1-based line.
        line: usize,
        /// The column's name.
        column: &'static str,
        /// The text found.
        value: String,
    },
    /// An integer outside its column's type.
    #[error("{file}:{line}: column {column} = {value} is out of range")]
    OutOfRange {
        /// The file.
        file: String,
        /// The 1-based line.
        line: usize,
        /// The column's name.
        column: &'static str,
        /// The value found.
        value: i128,
    },
    /// A header and nothing else.
    #[error("{file}: a header but no samples")]
    NoSamples {
        /// The file.
        file: String,
    },
}

/// The header line's column names, in file order (the raw measurement's,
/// [`RAW_COLUMNS`], follow them).
pub const COLUMNS: [&str; 25] = [
    "millis",
    "phi",
    "theta",
    "phi_dot",
    "theta_dot",
    "ua",
    "ref",
    "tag",
    "tick",
    "time_ns",
    "u_raw_v",
    "excitation_v",
    "gain_id",
    "controller_id",
    "flags",
    "wake_latency_ns",
    "compute_ns",
    "phi_true",
    "theta_true",
    "phi_dot_true",
    "theta_dot_true",
    "k1",
    "k2",
    "k3",
    "k4",
];

/// The raw measurement's columns, after [`COLUMNS`].
pub const RAW_COLUMNS: [&str; 6] = [
    "enc_left_counts",
    "enc_right_counts",
    "gyro_radps",
    "accel_x_lsb",
    "accel_z_lsb",
    "board_time_us",
];

/// What the controller reported of each step, after [`RAW_COLUMNS`]: its output before
/// its compensation, excitation, transfer and limits \[V\], and the integral state x₅ it
/// used \[rad·s\] (NaN when it does not report, or has no integral action). Files written
/// before them read as NaN.
pub const REPORT_COLUMNS: [&str; 2] = ["u_fb_v", "x_int"];

/// The header line (without its newline).
pub fn header() -> String {
    let mut h = COLUMNS.join(",");
    for c in RAW_COLUMNS.iter().chain(&REPORT_COLUMNS) {
        h.push(',');
        h.push_str(c);
    }
    h
}

/// One sample as a line (without its newline). `tag` is the gain set id, the closest thing
/// we have to the firmware's controller tag; `k` the values of that gain set (NaN if the
/// gains topic had not told us yet).
pub fn write_row(out: &mut impl Write, s: &StateSample, k: &[f64; 4]) -> std::io::Result<()> {
    // millis in the firmware's unit, exact (fractional only above 1 kHz).
    let millis = s.time_ns as f64 / 1e6;
    writeln!(
        out,
        "{millis},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        s.x[0],
        s.x[1],
        s.x[2],
        s.x[3],
        s.u_v,
        s.r_rad,
        s.gain_id,
        s.tick,
        s.time_ns,
        s.u_raw_v,
        s.excitation_v,
        s.gain_id,
        s.controller_id,
        s.flags,
        s.wake_latency_ns,
        s.compute_ns,
        s.x_true[0],
        s.x_true[1],
        s.x_true[2],
        s.x_true[3],
        k[0],
        k[1],
        k[2],
        k[3],
        s.enc_counts[0],
        s.enc_counts[1],
        s.gyro_radps,
        s.accel_lsb[0],
        s.accel_lsb[1],
        s.board_time_us,
        s.u_fb_v,
        s.x_int,
    )
}

/// A parsed CSV recording: the samples and, per sample, the K the file gives for it.
pub struct CsvRecording {
    /// Every sample, in file order (raw fields zero when the file has no raw columns).
    pub samples: Vec<StateSample>,
    /// Per sample, the K columns (NaN where the recorder did not know K yet).
    pub k: Vec<[f64; 4]>,
    /// The file has the raw measurement's columns.
    pub has_raw: bool,
    /// The file has the controller's report ([`REPORT_COLUMNS`]).
    pub has_report: bool,
    /// The 1-based number of a last line that was dropped because it does not end in a
    /// newline: the recorder was killed, or the power cut, while it was written.
    pub torn_line: Option<usize>,
}

/// The lines of `reader` without their line ends, each with whether it had one. A last
/// line without one is torn (its bytes as far as they are text).
fn ended_lines(mut reader: impl BufRead) -> impl Iterator<Item = std::io::Result<(String, bool)>> {
    std::iter::from_fn(move || {
        let mut buf = Vec::new();
        match reader.read_until(b'\n', &mut buf) {
            Ok(0) => None,
            Ok(_) if buf.last() == Some(&b'\n') => {
                buf.pop();
                Some(
                    String::from_utf8(buf)
                        .map(|l| (l, true))
                        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e)),
                )
            }
            Ok(_) => Some(Ok((String::from_utf8_lossy(&buf).into_owned(), false))),
            Err(e) => Some(Err(e)),
        }
    })
}

/// True when `first_line` is our header (or starts like it: later versions may add columns).
pub fn is_ours(first_line: &str) -> bool {
    first_line
        .trim_end()
        .starts_with("millis,phi,theta,phi_dot,theta_dot,ua,ref,tag,tick")
}

/// Parse a CSV recording; errors name the file, line and column. A last line without a
/// line end is torn (the recorder writes whole lines): it is dropped and named in
/// [`CsvRecording::torn_line`], and a file torn within its header holds no sample.
///
/// # Errors
/// A [`CsvError`] naming the file, line and column.
pub fn parse(reader: impl BufRead, name: &str) -> Result<CsvRecording, CsvError> {
    let file = || name.to_string();
    let mut lines = ended_lines(reader);
    let (head, head_ended) = lines
        .next()
        .ok_or_else(|| CsvError::Empty { file: file() })?
        .map_err(|source| CsvError::Read {
            file: file(),
            line: 1,
            source,
        })?;
    let mut rec = CsvRecording {
        samples: Vec::new(),
        k: Vec::new(),
        has_raw: false,
        has_report: false,
        torn_line: None,
    };
    if !head_ended && header().starts_with(head.trim_end_matches('\0')) {
        rec.torn_line = Some(1);
        return Ok(rec);
    }
    let cols: Vec<&str> = head.trim_end().split(',').collect();
    if cols.len() < COLUMNS.len() || cols[..COLUMNS.len()] != COLUMNS {
        return Err(CsvError::Header { file: file() });
    }
    let n = COLUMNS.len();
    let has_raw =
        cols.len() >= n + RAW_COLUMNS.len() && cols[n..n + RAW_COLUMNS.len()] == RAW_COLUMNS;
    let nr = n + RAW_COLUMNS.len();
    let has_report = has_raw
        && cols.len() >= nr + REPORT_COLUMNS.len()
        && cols[nr..nr + REPORT_COLUMNS.len()] == REPORT_COLUMNS;
    let name_of = |j: usize| -> &'static str {
        if j < n {
            COLUMNS[j]
        } else if j < nr {
            RAW_COLUMNS[j - n]
        } else {
            REPORT_COLUMNS[j - nr]
        }
    };
    rec.has_raw = has_raw;
    rec.has_report = has_report;
    for (i, line) in lines.enumerate() {
        let lineno = i + 2;
        let (line, ended) = line.map_err(|source| CsvError::Read {
            file: file(),
            line: lineno,
            source,
        })?;
        if !ended {
            // Even a torn line that parses may have lost digits of its last column.
            rec.torn_line = Some(lineno);
            break;
        }
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.trim_end().split(',').collect();
        if f.len() != cols.len() {
            return Err(CsvError::FieldCount {
                file: file(),
                line: lineno,
                found: f.len(),
                header: cols.len(),
            });
        }
        let float = |j: usize| -> Result<f64, CsvError> {
            f[j].parse::<f64>().map_err(|_| CsvError::NotANumber {
                file: file(),
                line: lineno,
                column: name_of(j),
                value: f[j].to_string(),
            })
        };
        let int = |j: usize| -> Result<i128, CsvError> {
            f[j].parse::<i128>().map_err(|_| CsvError::NotAnInteger {
                file: file(),
                line: lineno,
                column: name_of(j),
                value: f[j].to_string(),
            })
        };
        let ranged = |j: usize, lo: i128, hi: i128| -> Result<i128, CsvError> {
            let v = int(j)?;
            if (lo..=hi).contains(&v) {
                Ok(v)
            } else {
                Err(CsvError::OutOfRange {
                    file: file(),
                    line: lineno,
                    column: name_of(j),
                    value: v,
                })
            }
        };
        let (i32s, i16s) = (
            (i32::MIN as i128, i32::MAX as i128),
            (i16::MIN as i128, i16::MAX as i128),
        );
        let s = StateSample {
            enc_counts: if has_raw {
                [
                    ranged(n, i32s.0, i32s.1)? as i32,
                    ranged(n + 1, i32s.0, i32s.1)? as i32,
                ]
            } else {
                [0; 2]
            },
            gyro_radps: if has_raw { float(n + 2)? } else { 0.0 },
            accel_lsb: if has_raw {
                [
                    ranged(n + 3, i16s.0, i16s.1)? as i16,
                    ranged(n + 4, i16s.0, i16s.1)? as i16,
                ]
            } else {
                [0; 2]
            },
            board_time_us: if has_raw {
                ranged(n + 5, 0, u32::MAX as i128)? as u32
            } else {
                0
            },
            x: [float(1)?, float(2)?, float(3)?, float(4)?],
            u_v: float(5)?,
            r_rad: float(6)?,
            tick: ranged(8, 0, u64::MAX as i128)? as u64,
            time_ns: ranged(9, 0, u64::MAX as i128)? as u64,
            u_raw_v: float(10)?,
            excitation_v: float(11)?,
            gain_id: ranged(12, 0, u64::MAX as i128)? as u64,
            controller_id: ranged(13, 0, u32::MAX as i128)? as u32,
            flags: ranged(14, 0, u32::MAX as i128)? as u32,
            wake_latency_ns: ranged(15, i64::MIN as i128, i64::MAX as i128)? as i64,
            compute_ns: ranged(16, 0, u32::MAX as i128)? as u32,
            x_true: [float(17)?, float(18)?, float(19)?, float(20)?],
            _pad0: 0,
            u_fb_v: if has_report { float(nr)? } else { f64::NAN },
            x_int: if has_report { float(nr + 1)? } else { f64::NAN },
        };
        rec.samples.push(s);
        rec.k.push([float(21)?, float(22)?, float(23)?, float(24)?]);
    }
    if rec.samples.is_empty() && rec.torn_line.is_none() {
        return Err(CsvError::NoSamples { file: file() });
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(tick: u64) -> StateSample {
        StateSample {
            tick,
            time_ns: tick * 10_000_000,
            x: [0.1 * tick as f64, -1e-17, 1.0 / 3.0, f64::MIN_POSITIVE],
            x_true: [f64::NAN; 4],
            r_rad: 12.5,
            u_v: -7.2,
            u_raw_v: f64::NAN,
            gain_id: 3,
            controller_id: 2,
            flags: 0x101,
            wake_latency_ns: -42,
            compute_ns: 1234,
            _pad0: 0,
            excitation_v: 0.25,
            enc_counts: [i32::MIN + tick as i32, i32::MAX],
            gyro_radps: -0.1 / 3.0,
            accel_lsb: [-1234, 16_393],
            board_time_us: u32::MAX - tick as u32,
            u_fb_v: -6.9 + tick as f64 / 7.0,
            x_int: if tick == 0 { f64::NAN } else { 1e-3 / 3.0 },
        }
    }

    #[test]
    fn the_firmware_columns_come_first_as_the_log_reader_names_them() {
        // One list for the firmware's columns: what `poise_control::log` reads is what
        // our CSV starts with, so its readers (and MATLAB scripts) take both.
        assert_eq!(
            COLUMNS[..poise_control::log::FIELDS.len()],
            poise_control::log::FIELDS
        );
    }

    #[test]
    fn rows_read_back_bit_for_bit() {
        let mut buf = Vec::new();
        writeln!(buf, "{}", header()).unwrap();
        for t in 0..3 {
            write_row(&mut buf, &sample(t), &[-0.25, -5.3, f64::NAN, -0.46]).unwrap();
        }
        let text = String::from_utf8(buf).unwrap();
        assert!(text.starts_with("millis,phi,theta,phi_dot,theta_dot,ua,ref,tag,"));
        assert!(
            text.lines().nth(2).unwrap().starts_with("10,0.1,"),
            "{text}"
        );
        let rec = parse(text.as_bytes(), "t.csv").unwrap();
        assert_eq!(rec.samples.len(), 3);
        for (t, s) in rec.samples.iter().enumerate() {
            let want = sample(t as u64);
            // NaN != NaN: compare the bits.
            let bits = |s: &StateSample| {
                let mut v: Vec<u64> = s.x.iter().chain(&s.x_true).map(|f| f.to_bits()).collect();
                v.extend([s.r_rad, s.u_v, s.u_raw_v, s.excitation_v].map(f64::to_bits));
                v.extend([s.tick, s.time_ns, s.gain_id, s.controller_id as u64]);
                v.extend([
                    s.flags as u64,
                    s.wake_latency_ns as u64,
                    s.compute_ns as u64,
                ]);
                v.extend(s.enc_counts.map(|c| c as u64));
                v.extend(s.accel_lsb.map(|c| c as u64));
                v.extend([s.gyro_radps.to_bits(), s.board_time_us as u64]);
                v.extend([s.u_fb_v, s.x_int].map(f64::to_bits));
                v
            };
            assert_eq!(bits(s), bits(&want));
        }
        assert!(rec.has_raw && rec.has_report);
        assert_eq!(rec.k[1][1], -5.3);
    }

    #[test]
    fn files_without_the_raw_columns_still_read() {
        // A recording of before the raw measurement: its 25 columns only.
        let mut text = format!("{}\n", COLUMNS.join(","));
        let mut row = Vec::new();
        write_row(&mut row, &sample(1), &[0.0; 4]).unwrap();
        let row = String::from_utf8(row).unwrap();
        let old: Vec<&str> = row.trim_end().split(',').take(COLUMNS.len()).collect();
        text.push_str(&old.join(","));
        text.push('\n');
        let rec = parse(text.as_bytes(), "old.csv").unwrap();
        assert!(!rec.has_raw && !rec.has_report);
        assert_eq!(rec.samples[0].x, sample(1).x);
        assert_eq!(rec.samples[0].enc_counts, [0, 0]);
        assert!(rec.samples[0].u_fb_v.is_nan() && rec.samples[0].x_int.is_nan());
        // A recording of before the controller's report: raw columns, no u_fb_v, x_int.
        let n = COLUMNS.len() + RAW_COLUMNS.len();
        let head: Vec<&str> = COLUMNS.iter().chain(&RAW_COLUMNS).copied().collect();
        let fields: Vec<&str> = row.trim_end().split(',').take(n).collect();
        let text = format!("{}\n{}\n", head.join(","), fields.join(","));
        let rec = parse(text.as_bytes(), "raw.csv").unwrap();
        assert!(rec.has_raw && !rec.has_report);
        assert_eq!(rec.samples[0].board_time_us, sample(1).board_time_us);
        assert!(rec.samples[0].u_fb_v.is_nan() && rec.samples[0].x_int.is_nan());
        // A raw column out of its type is named.
        let mut text = format!("{}\n", header());
        text.push_str(&row.replace(",-1234,", ",40000,"));
        let e = parse(text.as_bytes(), "t.csv").err().unwrap().to_string();
        assert_eq!(e, "t.csv:2: column accel_x_lsb = 40000 is out of range");
    }

    #[test]
    fn broken_files_name_line_and_column() {
        let e = parse("a,b\n".as_bytes(), "t.csv")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("t.csv:1: not a poise recording header"), "{e}");
        let mut text = format!("{}\n", header());
        let e = parse(text.as_bytes(), "t.csv").err().unwrap().to_string();
        assert!(e.contains("no samples"), "{e}");
        let mut row = Vec::new();
        write_row(&mut row, &sample(1), &[0.0; 4]).unwrap();
        let row = String::from_utf8(row).unwrap().replace(",12.5,", ",x,");
        text.push_str(&row);
        let e = parse(text.as_bytes(), "t.csv").err().unwrap().to_string();
        assert_eq!(e, "t.csv:2: column ref is not a number: \"x\"");
        let e = parse(format!("{}\n1,2\n", header()).as_bytes(), "t.csv")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("t.csv:2: 2 fields, the header has 33"), "{e}");
    }
}

//! Reader for the reference firmware's log format: one line per 10 ms tick, no header, LF,
//! 8 comma-separated fields `millis, phi, theta, phi_dot, theta_dot, ua, ref, tag`
//! (see `data/balboa/README.md`). The logs end with the robot falling over; the
//! reader keeps every line, choosing the window is the caller's business.

use std::io::BufRead;
use std::path::Path;

/// Field names in file order, as used in error messages.
pub const FIELDS: [&str; 8] = [
    "millis",
    "phi",
    "theta",
    "phi_dot",
    "theta_dot",
    "ua",
    "ref",
    "tag",
];

/// A firmware log, column by column. `x[k] = [φ, θ, φ̇, θ̇]` in rad and rad/s.
#[derive(Debug, Clone, PartialEq)]
pub struct FirmwareLog {
    /// File name (or the name given to `parse_log`), for messages.
    pub name: String,
    /// Arduino `millis()` \[ms\], strictly increasing.
    pub millis: Vec<u64>,
    /// The firmware's state estimate x = \[φ, θ, φ̇, θ̇\] per line \[rad, rad, rad/s, rad/s\].
    pub x: Vec<[f64; 4]>,
    /// Motor voltage command `ua` \[V\], including the firmware's ±c friction offset.
    pub u_v: Vec<f64>,
    /// The `ref` column: a wheel-angle reference \[rad\] or an excitation voltage \[V\],
    /// depending on the run.
    pub ref_col: Vec<f64>,
    /// Controller tag (the settling time of the pole set) \[s\].
    pub tag: Vec<f64>,
}

impl FirmwareLog {
    /// Lines (samples) in the log.
    pub fn len(&self) -> usize {
        self.millis.len()
    }

    /// Whether the log has no sample.
    pub fn is_empty(&self) -> bool {
        self.millis.is_empty()
    }

    /// Time since the first sample \[s\], from `millis`. The firmware's clock slips (ticks
    /// of 8–12 ms), so this is the time base that matches the recorded reference profile,
    /// not `index × 10 ms`.
    pub fn t_s(&self) -> Vec<f64> {
        let t0 = self.millis.first().copied().unwrap_or(0);
        self.millis
            .iter()
            .map(|&m| (m - t0) as f64 * 1e-3)
            .collect()
    }
}

/// A parse failure at `file:line` (1-based; 0 when no line applies, e.g. the file could
/// not be opened).
#[derive(Debug, thiserror::Error)]
#[error("{}{}: {}", .file, at_line(*.line), .kind)]
pub struct LogError {
    /// The file name (or the name given to [`parse_log`]).
    pub file: String,
    /// The 1-based line, 0 when the failure is not on a line.
    pub line: usize,
    /// What is wrong there.
    pub kind: LogErrorKind,
}

fn at_line(line: usize) -> String {
    if line == 0 {
        String::new()
    } else {
        format!(":{line}")
    }
}

/// What is wrong with a firmware log, at the place a [`LogError`] names.
#[derive(Debug, thiserror::Error)]
pub enum LogErrorKind {
    /// The file could not be opened.
    #[error("cannot open: {0}")]
    Open(#[source] std::io::Error),
    /// Reading a line failed.
    #[error("read error: {0}")]
    Read(#[source] std::io::Error),
    /// A blank line with data after it.
    #[error("blank line inside the data (more data follows on line {next})")]
    BlankInside {
        /// The line where data follows.
        next: usize,
    },
    /// Not the 8 fields of the format.
    #[error("expected {} comma-separated fields ({}), found {found}", FIELDS.len(), FIELDS.join(", "))]
    FieldCount {
        /// How many fields the line has.
        found: usize,
    },
    /// `millis` is not a non-negative integer.
    #[error("field millis is not a non-negative integer: '{0}'")]
    Millis(String),
    /// A float field is not a finite number.
    #[error("field {field} is not a finite number: '{value}'")]
    NotFinite {
        /// The field's name (one of [`FIELDS`]).
        field: &'static str,
        /// The text found.
        value: String,
    },
    /// The clock went backwards or stood still.
    #[error("millis {millis} does not increase (previous sample: {previous})")]
    NotIncreasing {
        /// This line's millis.
        millis: u64,
        /// The previous line's.
        previous: u64,
    },
    /// No sample at all.
    #[error("empty log: no samples")]
    Empty,
}

/// Read a firmware log from a file.
pub fn read_log(path: &Path) -> Result<FirmwareLog, LogError> {
    let name = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| LogError {
        file: name.clone(),
        line: 0,
        kind: LogErrorKind::Open(e),
    })?;
    parse_log(std::io::BufReader::new(file), &name)
}

/// Parse a firmware log; `name` is used in error messages. Blank lines are accepted only
/// at the end of the input.
pub fn parse_log(reader: impl BufRead, name: &str) -> Result<FirmwareLog, LogError> {
    let err = |line: usize, kind: LogErrorKind| LogError {
        file: name.to_string(),
        line,
        kind,
    };
    let mut log = FirmwareLog {
        name: name.to_string(),
        millis: Vec::new(),
        x: Vec::new(),
        u_v: Vec::new(),
        ref_col: Vec::new(),
        tag: Vec::new(),
    };
    let mut first_blank: Option<usize> = None;
    for (i, line) in reader.lines().enumerate() {
        let lineno = i + 1;
        let line = line.map_err(|e| err(lineno, LogErrorKind::Read(e)))?;
        // Tolerate a CR from a log that went through a Windows tool.
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            first_blank.get_or_insert(lineno);
            continue;
        }
        if let Some(blank) = first_blank {
            return Err(err(blank, LogErrorKind::BlankInside { next: lineno }));
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != FIELDS.len() {
            return Err(err(
                lineno,
                LogErrorKind::FieldCount {
                    found: fields.len(),
                },
            ));
        }
        let millis: u64 = fields[0]
            .parse()
            .map_err(|_| err(lineno, LogErrorKind::Millis(fields[0].to_string())))?;
        let mut v = [0.0; 8];
        for j in 1..FIELDS.len() {
            v[j] = fields[j]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    err(
                        lineno,
                        LogErrorKind::NotFinite {
                            field: FIELDS[j],
                            value: fields[j].to_string(),
                        },
                    )
                })?;
        }
        if let Some(&prev) = log.millis.last()
            && millis <= prev
        {
            return Err(err(
                lineno,
                LogErrorKind::NotIncreasing {
                    millis,
                    previous: prev,
                },
            ));
        }
        log.millis.push(millis);
        log.x.push([v[1], v[2], v[3], v[4]]);
        log.u_v.push(v[5]);
        log.ref_col.push(v[6]);
        log.tag.push(v[7]);
    }
    if log.is_empty() {
        return Err(err(1, LogErrorKind::Empty));
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/balboa/");

    fn parse(s: &str) -> Result<FirmwareLog, LogError> {
        parse_log(s.as_bytes(), "t.txt")
    }

    #[test]
    fn reads_the_bessel_tracking_run() {
        let log = read_log(Path::new(&format!("{DATA}bessel_0.6_tracking.txt"))).unwrap();
        assert_eq!(log.len(), 4205);
        assert_eq!(log.millis[0], 30261);
        assert_eq!(log.x[0], [0.00, 0.08, 0.00, -0.03]);
        assert_eq!((log.u_v[0], log.ref_col[0], log.tag[0]), (0.84, 0.00, 0.60));
        let last = log.len() - 1;
        assert_eq!(log.millis[last], 72466);
        assert_eq!(log.x[last], [1.54, 1.51, 40.00, 3.40]);
        assert_eq!((log.u_v[last], log.ref_col[last]), (22.49, 0.00));
        let t = log.t_s();
        assert_eq!(t[0], 0.0);
        assert!((t[last] - 42.205).abs() < 1e-9, "{}", t[last]);
        // The thesis-tracking profile holds 12.5 rad between 15 and 25 s.
        let k = t.iter().position(|&t| t >= 20.0).unwrap();
        assert!((log.ref_col[k] - 12.5).abs() < 1e-9, "{}", log.ref_col[k]);
    }

    #[test]
    fn reads_the_itae_excited_run() {
        let log = read_log(Path::new(&format!("{DATA}itae_1.0_excited.txt"))).unwrap();
        assert_eq!(log.len(), 3192);
        assert_eq!(log.millis[0], 29388);
        assert_eq!(log.x[0], [0.00, 0.02, 0.00, -1.08]);
        assert_eq!(log.u_v[0], -0.66);
        assert_eq!(log.tag[0], 1.0);
        let last = log.len() - 1;
        assert_eq!(log.millis[last], 61423);
        assert_eq!(log.x[last], [2.26, 1.50, 35.00, 3.82]);
        assert_eq!((log.u_v[last], log.ref_col[last]), (18.40, -0.29));
        // No excitation for the first 5 s: it starts on line 499, at t = 4.999 s.
        let first = log.ref_col.iter().position(|&e| e != 0.0).unwrap();
        assert_eq!((first, log.ref_col[first]), (498, -0.08));
        assert!((log.t_s()[first] - 4.999).abs() < 1e-9);
    }

    #[test]
    fn trailing_blank_lines_and_cr_are_accepted() {
        let log = parse("10,0,0,0,0,0,0,1\r\n20,1,2,3,4,5,6,7\n\n  \n").unwrap();
        assert_eq!(log.len(), 2);
        assert_eq!(log.x[1], [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(log.t_s(), vec![0.0, 0.01]);
    }

    #[test]
    fn broken_inputs_name_file_line_and_field() {
        let e = parse("10,0,0,0,0,0,0,1\n20,0,0,0,0,0,0\n").unwrap_err();
        assert_eq!((e.line, e.file.as_str()), (2, "t.txt"));
        assert!(e.to_string().starts_with("t.txt:2: expected 8"), "{e}");
        assert!(e.kind.to_string().contains("found 7"), "{e}");

        let e = parse("10,0,0,0,0,0,0,1\n20,0,0,0,0,1.2.3,0,1\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.txt:2: field ua is not a finite number: '1.2.3'"
        );

        let e = parse("10,0,NaN,0,0,0,0,1\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.txt:1: field theta is not a finite number: 'NaN'"
        );

        let e = parse("1x,0,0,0,0,0,0,1\n").unwrap_err();
        assert!(e.to_string().starts_with("t.txt:1: field millis"), "{e}");

        let e = parse("10,0,0,0,0,0,0,1\n30,0,0,0,0,0,0,1\n30,0,0,0,0,0,0,1\n").unwrap_err();
        assert_eq!(e.line, 3);
        assert!(e.kind.to_string().contains("does not increase"), "{e}");

        let e = parse("").unwrap_err();
        assert_eq!(e.to_string(), "t.txt:1: empty log: no samples");
        let e = parse("\n\n").unwrap_err();
        assert!(e.kind.to_string().contains("empty"), "{e}");

        let e = parse("10,0,0,0,0,0,0,1\n\n20,0,0,0,0,0,0,1\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.kind.to_string().contains("blank line"), "{e}");

        let e = read_log(Path::new("/nonexistent/poise.txt")).unwrap_err();
        assert_eq!(e.line, 0);
        assert!(
            e.to_string()
                .starts_with("/nonexistent/poise.txt: cannot open"),
            "{e}"
        );
    }
}

//! The files of a rotating recording (`poise record --out DIR/`): their names,
//! `<instance>-<UTC start>-<first tick>.<ext>` (e.g. `lab-20261215T191500Z-3000.mcap`),
//! finding those of one instance and format in a directory oldest first, and the retention
//! that deletes the oldest once `--keep-files` or `--keep-size` is passed. Age is the name's
//! UTC start, then its first tick, so files of earlier recorder runs count too: a recorder
//! restarted by systemd keeps the same bound.

use std::cell::Cell;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::{SystemTime, UNIX_EPOCH};

/// `t` as `YYYYMMDDTHHMMSSZ` (UTC, whole seconds).
pub fn utc_stamp(t: SystemTime) -> String {
    let secs = t.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// The name of a file of `instance`'s recording that starts at `stamp` with `first_tick`.
pub fn file_name(instance: &str, stamp: &str, first_tick: u64, ext: &str) -> String {
    format!("{instance}-{stamp}-{first_tick}.{ext}")
}

/// (UTC start, first tick) when `name` is a file of `instance`'s recording in format `ext`.
pub fn parse_name(instance: &str, ext: &str, name: &str) -> Option<(String, u64)> {
    let rest = name.strip_prefix(instance)?.strip_prefix('-')?;
    let rest = rest.strip_suffix(ext)?.strip_suffix('.')?;
    let (stamp, tick) = rest.split_once('-')?;
    let ok = stamp.len() == 16
        && stamp.as_bytes()[8] == b'T'
        && stamp.ends_with('Z')
        && stamp[..8]
            .bytes()
            .chain(stamp[9..15].bytes())
            .all(|b| b.is_ascii_digit());
    if !ok || tick.is_empty() || !tick.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((stamp.to_string(), tick.parse().ok()?))
}

/// A file of a rotating recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeriesFile {
    /// Where it is.
    pub path: PathBuf,
    /// Its UTC start, as named.
    pub stamp: String,
    /// Its first tick, as named.
    pub first_tick: u64,
    /// Its size [bytes].
    pub bytes: u64,
}

/// The files of `instance`'s recording in format `ext` in `dir`, oldest first.
///
/// # Errors
/// The directory cannot be listed.
pub fn list(dir: &Path, instance: &str, ext: &str) -> std::io::Result<Vec<SeriesFile>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let Some((stamp, first_tick)) = name.to_str().and_then(|n| parse_name(instance, ext, n))
        else {
            continue;
        };
        // A file deleted meanwhile (another recorder's retention) is simply not there.
        let Ok(meta) = entry.metadata() else { continue };
        if meta.is_file() {
            files.push(SeriesFile {
                path: entry.path(),
                stamp,
                first_tick,
                bytes: meta.len(),
            });
        }
    }
    files.sort_by(|a, b| (&a.stamp, a.first_tick).cmp(&(&b.stamp, b.first_tick)));
    Ok(files)
}

/// How much of a recording to keep.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Retention {
    /// At most this many files (`--keep-files`).
    pub files: Option<u64>,
    /// At most this many bytes in all (`--keep-size`, given in decimal MB).
    pub bytes: Option<u64>,
}

impl Retention {
    /// Whether any bound is set.
    pub fn bounded(&self) -> bool {
        self.files.is_some() || self.bytes.is_some()
    }

    /// The oldest files of `files` (oldest first) to delete so the rest fit; never
    /// `current`, the file being written, which counts with its size so far.
    pub fn excess<'a>(
        &self,
        files: &'a [SeriesFile],
        current: Option<(&Path, u64)>,
    ) -> Vec<&'a SeriesFile> {
        let old: Vec<&SeriesFile> = files
            .iter()
            .filter(|f| current.is_none_or(|(p, _)| f.path != p))
            .collect();
        let cur = current.map_or((0, 0), |(_, b)| (1, b));
        let mut count = old.len() as u64 + cur.0;
        let mut total = old.iter().map(|f| f.bytes).sum::<u64>() + cur.1;
        let mut out = Vec::new();
        for f in old {
            let over_files = self.files.is_some_and(|n| count > n);
            let over_bytes = self.bytes.is_some_and(|n| total > n);
            if !(over_files || over_bytes) {
                break;
            }
            count -= 1;
            total -= f.bytes;
            out.push(f);
        }
        out
    }
}

/// A file that tells how far it has been written, through a shared cell, while a writer
/// (CSV's `BufWriter`, MCAP's chunk writer, which seeks back to fill in lengths) owns it.
pub struct SizedFile {
    file: std::fs::File,
    pos: u64,
    end: Rc<Cell<u64>>,
}

impl SizedFile {
    /// Wrap a newly created (empty) file; `end` follows its size.
    pub fn new(file: std::fs::File, end: Rc<Cell<u64>>) -> SizedFile {
        end.set(0);
        SizedFile { file, pos: 0, end }
    }

    /// Flush to the disk: a file closed is complete on it.
    ///
    /// # Errors
    /// What `fsync` says.
    pub fn sync(&self) -> std::io::Result<()> {
        self.file.sync_all()
    }
}

impl Write for SizedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.pos += n as u64;
        self.end.set(self.end.get().max(self.pos));
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for SizedFile {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.file.seek(to)?;
        Ok(self.pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn stamps_are_utc_civil_time() {
        assert_eq!(utc_stamp(UNIX_EPOCH), "19700101T000000Z");
        // 2026-12-15 19:15:00 UTC.
        let t = UNIX_EPOCH + Duration::from_secs(1_797_362_100);
        assert_eq!(utc_stamp(t), "20261215T191500Z");
        // A leap day.
        let t = UNIX_EPOCH + Duration::from_secs(951_782_400 + 3661);
        assert_eq!(utc_stamp(t), "20000229T010101Z");
    }

    #[test]
    fn names_round_trip_and_others_are_ignored() {
        let n = file_name("lab-1", "20261215T191500Z", 3000, "mcap");
        assert_eq!(n, "lab-1-20261215T191500Z-3000.mcap");
        assert_eq!(
            parse_name("lab-1", "mcap", &n),
            Some(("20261215T191500Z".into(), 3000))
        );
        assert_eq!(parse_name("lab", "mcap", &n), None);
        assert_eq!(parse_name("lab-1", "csv", &n), None);
        assert_eq!(parse_name("lab-1", "mcap", "lab-1-x-3.mcap"), None);
        assert_eq!(
            parse_name("lab-1", "mcap", "lab-1-20261215T191500Z-.mcap"),
            None
        );
    }

    #[test]
    fn retention_deletes_the_oldest_and_never_the_current_file() {
        let f = |tick: u64, bytes: u64| SeriesFile {
            path: PathBuf::from(format!("/d/{tick}")),
            stamp: "20261215T191500Z".into(),
            first_tick: tick,
            bytes,
        };
        let files = [f(0, 10), f(1, 10), f(2, 10), f(3, 5)];
        let cur = Some((Path::new("/d/3"), 5));
        let ticks = |r: Retention| -> Vec<u64> {
            r.excess(&files, cur).iter().map(|f| f.first_tick).collect()
        };
        let keep = |files, bytes| Retention { files, bytes };
        assert_eq!(ticks(keep(Some(2), None)), [0, 1]);
        assert_eq!(ticks(keep(None, Some(24))), [0, 1]);
        assert_eq!(ticks(keep(None, Some(25))), [0]);
        assert_eq!(ticks(keep(Some(1), None)), [0, 1, 2]);
        assert_eq!(ticks(keep(None, Some(1))), [0, 1, 2]);
        assert!(ticks(keep(Some(4), Some(35))).is_empty());
        assert!(ticks(Retention::default()).is_empty());
    }
}

//! Fixed-size, NUL-padded UTF-8 text fields.
//!
//! Every text field in a payload is a `[u8; N]` holding UTF-8 followed by NUL bytes up
//! to the end. Writers always leave at least one NUL, so C readers can treat the field
//! as a C string and Python readers can use `bytes(field).split(b"\0", 1)[0]`.
//! Names and parameters are *checked* (too long is an error, since a cut name or a cut
//! `key=value` would mean something else); messages and listings are *truncated* on a
//! `char` boundary.

use crate::error::{IpcError, Result};

/// Writes `text` into `field`, NUL-padded; errors when it does not fit with one NUL after
/// it or when it contains a NUL.
///
/// # Errors
/// [`IpcError::TextTooLong`] or [`IpcError::TextContainsNul`], naming the field.
pub fn write_checked(field: &mut [u8], text: &str, name: &'static str) -> Result<()> {
    let max = field.len().saturating_sub(1);
    if text.len() > max {
        return Err(IpcError::TextTooLong {
            field: name,
            len: text.len(),
            max,
        });
    }
    if text.as_bytes().contains(&0) {
        return Err(IpcError::TextContainsNul { field: name });
    }
    field.fill(0);
    field[..text.len()].copy_from_slice(text.as_bytes());
    Ok(())
}

/// Writes as much of `text` as fits (leaving one NUL), cut on a `char` boundary, and
/// stops at an embedded NUL. Returns `true` when something was cut.
pub fn write_truncated(field: &mut [u8], text: &str) -> bool {
    let text = match text.find('\0') {
        Some(i) => &text[..i],
        None => text,
    };
    let max = field.len().saturating_sub(1);
    let mut end = text.len().min(max);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    field.fill(0);
    field[..end].copy_from_slice(&text.as_bytes()[..end]);
    end < text.len()
}

/// Reads a field written by either writer (or by a foreign one: a field with no NUL is
/// read to its end). Invalid UTF-8 is an error naming the field.
///
/// # Errors
/// [`IpcError::InvalidUtf8`], naming the field.
pub fn read<'a>(field: &'a [u8], name: &'static str) -> Result<&'a str> {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    core::str::from_utf8(&field[..end]).map_err(|e| IpcError::InvalidUtf8 {
        field: name,
        valid_up_to: e.valid_up_to(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checked_write_rejects_overlong_and_nul() {
        let mut f = [0xffu8; 8];
        write_checked(&mut f, "abcdefg", "f").unwrap();
        assert_eq!(&f, b"abcdefg\0");
        assert_eq!(read(&f, "f").unwrap(), "abcdefg");
        assert_eq!(
            write_checked(&mut f, "abcdefgh", "f"),
            Err(IpcError::TextTooLong {
                field: "f",
                len: 8,
                max: 7
            })
        );
        assert_eq!(
            write_checked(&mut f, "a\0b", "f"),
            Err(IpcError::TextContainsNul { field: "f" })
        );
        // A shorter write clears the tail of a longer one.
        write_checked(&mut f, "xy", "f").unwrap();
        assert_eq!(&f, b"xy\0\0\0\0\0\0");
    }

    #[test]
    fn truncation_lands_on_a_char_boundary() {
        // "φθ" is 4 bytes; a 4-byte field holds 3 bytes of text: only "φ" fits whole.
        let mut f = [0u8; 4];
        assert!(write_truncated(&mut f, "φθ"));
        assert_eq!(read(&f, "f").unwrap(), "φ");
        assert!(!write_truncated(&mut f, "ab"));
        assert_eq!(read(&f, "f").unwrap(), "ab");
        assert!(!write_truncated(&mut f, "a\0zz"));
        assert_eq!(read(&f, "f").unwrap(), "a");
    }

    #[test]
    fn invalid_utf8_and_unterminated_fields() {
        let f = [b'o', b'k', 0xff, 0];
        assert_eq!(
            read(&f, "msg"),
            Err(IpcError::InvalidUtf8 {
                field: "msg",
                valid_up_to: 2
            })
        );
        assert_eq!(read(b"full", "f").unwrap(), "full");
    }
}

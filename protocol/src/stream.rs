//! The streaming deframer: bytes in, one result per delimiter out. Bytes accumulate until a
//! `0x00`; a run longer than any frame is dropped whole (one `Oversized` error when its
//! delimiter arrives), so garbage of any length costs one error and never a reallocation.

use crate::frame::{DecodeError, Frame, MAX_ENCODED, decode};

/// Bytes in, frames out; a fixed buffer of one maximal frame, no allocation.
pub struct Deframer {
    buf: [u8; MAX_ENCODED],
    len: usize,
    overflow: bool,
}

impl Default for Deframer {
    fn default() -> Self {
        Self::new()
    }
}

impl Deframer {
    /// An empty deframer.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_ENCODED],
            len: 0,
            overflow: false,
        }
    }

    /// Forget a partial frame (after reopening the port).
    pub fn clear(&mut self) {
        self.len = 0;
        self.overflow = false;
    }

    /// Feed one byte; at a delimiter, the decoded frame or why it was not one. Empty runs
    /// (two delimiters in a row, or one at the start) give nothing.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, DecodeError>> {
        if byte != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let (len, overflow) = (self.len, self.overflow);
        self.clear();
        if overflow {
            return Some(Err(DecodeError::Oversized));
        }
        if len == 0 {
            return None;
        }
        Some(decode(&self.buf[..len]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Command, Payload, encode};

    #[test]
    fn frames_come_out_of_a_stream_with_garbage_between() {
        let f = Frame {
            seq: 5,
            payload: Payload::Command(Command {
                motor_mv: [100, -100],
                flags: 1,
            }),
        };
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&f, &mut out);
        let mut stream = vec![0u8, 0, 0x33, 0x44];
        stream.push(0);
        stream.extend_from_slice(&out[..n]);
        stream.extend(std::iter::repeat_n(0xAA, 500));
        stream.push(0);
        stream.extend_from_slice(&out[..n]);
        let mut d = Deframer::new();
        let results: Vec<_> = stream.iter().filter_map(|b| d.push(*b)).collect();
        assert_eq!(results.len(), 4, "{results:?}");
        assert!(results[0].is_err());
        assert_eq!(results[1], Ok(f));
        assert_eq!(results[2], Err(DecodeError::Oversized));
        assert_eq!(results[3], Ok(f));
    }
}

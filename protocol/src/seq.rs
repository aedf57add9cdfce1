//! Sequence numbers: 16-bit, wrapping. A frame is accepted only if its number is ahead of
//! the last accepted one by less than half the circle; the numbers skipped are counted as
//! gaps, and a number not ahead (a replay, or a frame from before) is refused.

/// What the tracker made of a sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqCheck {
    /// The first number after a reset, or exactly the next one.
    Next,
    /// Ahead, with this many numbers skipped.
    Gap(u16),
    /// Equal to or behind the last accepted number: refuse the frame.
    Replay,
}

/// The receiving side's memory of the last accepted sequence number.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTracker {
    last: Option<u16>,
}

impl SeqTracker {
    /// Forget the last number (after a hello: the other end restarted).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// Check `seq` and, unless it is a replay, accept it as the newest.
    pub fn check(&mut self, seq: u16) -> SeqCheck {
        let Some(last) = self.last else {
            self.last = Some(seq);
            return SeqCheck::Next;
        };
        let ahead = seq.wrapping_sub(last);
        if ahead == 0 || ahead >= 0x8000 {
            return SeqCheck::Replay;
        }
        self.last = Some(seq);
        if ahead == 1 {
            SeqCheck::Next
        } else {
            SeqCheck::Gap(ahead - 1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_replays_and_wrap() {
        let mut t = SeqTracker::default();
        assert_eq!(t.check(65534), SeqCheck::Next);
        assert_eq!(t.check(65535), SeqCheck::Next);
        assert_eq!(t.check(0), SeqCheck::Next);
        assert_eq!(t.check(3), SeqCheck::Gap(2));
        assert_eq!(t.check(3), SeqCheck::Replay);
        assert_eq!(t.check(1), SeqCheck::Replay);
        assert_eq!(t.check(4), SeqCheck::Next);
        t.reset();
        assert_eq!(t.check(100), SeqCheck::Next);
    }
}

//! `poise-protocol`: the wire protocol between `poised` (and `poise fakebot`) and the Balboa
//! bridge firmware, as specified in `firmware/PROTOCOL.md`. Frame types, their byte layout,
//! encoding (CRC-16 then COBS, `0x00`-delimited), a streaming deframer that turns a byte
//! stream into decoded frames or named errors, and the sequence-number check. No I/O and no
//! allocation: everything works on fixed-size stack buffers, so the daemon's reader thread
//! and the tick may call it freely.

#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod frame;
mod seq;
mod stream;

pub use frame::{
    Command, DecodeError, Frame, Hello, MAX_ENCODED, MAX_RAW, Payload, Sensor, cmd_flags, decode,
    decode_raw, encode, frame_type, status_bits,
};
pub use seq::{SeqCheck, SeqTracker};
pub use stream::Deframer;

/// Protocol version carried by the hello frames; both ends refuse other versions.
pub const VERSION: u8 = 1;

/// CRC-16/IBM-3740 (a.k.a. CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no xorout)
/// over the frame's type, sequence number and payload.
pub const CRC: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740);

//! Frame types and their byte layout (little endian), encoding and decoding of one frame.
//!
//! Raw frame: `type u8 | seq u16 | payload | crc u16`, CRC over everything before it; on
//! the wire the raw frame is COBS-encoded and followed by one `0x00` delimiter.

use crate::CRC;

/// The frame types (first byte of a raw frame).
pub mod frame_type {
    /// Robot → PC: protocol version, firmware version, sample period.
    pub const HELLO: u8 = 0x01;
    /// Robot → PC, every sample period: the raw sensor readings.
    pub const SENSOR: u8 = 0x02;
    /// PC → robot: "say hello" (sent after opening the port), with the PC's version.
    pub const HELLO_REQUEST: u8 = 0x11;
    /// PC → robot, every tick: the motor command.
    pub const COMMAND: u8 = 0x12;
}

/// Bits of [`Sensor::status`].
pub mod status_bits {
    /// The motors are driven (the last valid command had the arm bit and is fresh).
    pub const MOTORS_ON: u16 = 1 << 0;
    /// The command watchdog fired: no valid command for 50 ms, motors stopped.
    pub const CMD_TIMEOUT: u16 = 1 << 1;
    /// The IMU did not answer this sample; gyro and accelerometer fields are stale.
    pub const IMU_ERROR: u16 = 1 << 2;
    /// The firmware dropped received bytes (frame error, CRC, overflow) since the last frame.
    pub const RX_ERROR: u16 = 1 << 3;
}

/// Bits of [`Command::flags`].
pub mod cmd_flags {
    /// Drive the motors; without it both motors are off whatever the voltages say.
    pub const ARM: u8 = 1 << 0;
    /// Bits a valid command may set.
    pub const KNOWN: u8 = ARM;
}

/// Largest raw (decoded) frame: header 3 + largest payload + CRC 2.
pub const MAX_RAW: usize = 3 + SENSOR_LEN + 2;
/// Largest encoded frame including its delimiter (COBS adds one byte per 254, plus one).
pub const MAX_ENCODED: usize = MAX_RAW + MAX_RAW / 254 + 2;

const HELLO_LEN: usize = 7;
const SENSOR_LEN: usize = 32;
const HELLO_REQUEST_LEN: usize = 1;
const COMMAND_LEN: usize = 5;

/// The robot's greeting: what it speaks and how fast it samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hello {
    /// Protocol version ([`VERSION`](crate::VERSION) when compatible).
    pub version: u8,
    /// Firmware build number.
    pub firmware: u16,
    /// The robot's sample period \[µs\] (10 000 for 100 Hz).
    pub period_us: u32,
}

/// One sample of the robot's sensors, raw as the chips give them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sensor {
    /// Board time at sampling \[µs\], wrapping.
    pub board_time_us: u32,
    /// Accumulated encoder counts, left and right, wrapping.
    pub encoder: [i32; 2],
    /// Gyro [x, y, z] raw LSB in the body frame of PROTOCOL.md (y = pitch rate).
    pub gyro: [i16; 3],
    /// Accelerometer [x, y, z] raw LSB in the body frame (x forward, z up when upright).
    pub accel: [i16; 3],
    /// Battery voltage \[mV\].
    pub battery_mv: u16,
    /// Firmware state bits ([`status_bits`]).
    pub status: u16,
    /// Sequence number of the last valid command the robot applied.
    pub last_cmd_seq: u16,
    /// Valid commands received since boot, wrapping.
    pub cmds_ok: u16,
}

/// The motor command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Command {
    /// Motor voltage, left and right \[mV\]; the firmware scales by the battery voltage.
    pub motor_mv: [i16; 2],
    /// Command bits ([`cmd_flags`]).
    pub flags: u8,
}

/// The body of a frame, one variant per frame type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Payload {
    /// Robot → host: the greeting, at boot and on request.
    Hello(Hello),
    /// Robot → host: one sensor sample per period.
    Sensor(Sensor),
    /// Host → robot: ask for a hello.
    HelloRequest {
        /// The host's protocol version.
        version: u8,
    },
    /// Host → robot: the motor command.
    Command(Command),
}

/// A decoded frame: its sequence number and payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// 16-bit wrapping sequence number of the sender.
    pub seq: u16,
    /// What the frame carries.
    pub payload: Payload,
}

/// Why bytes were not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// The bytes between two delimiters are not valid COBS.
    Cobs,
    /// More bytes than any frame has before a delimiter.
    Oversized,
    /// Shorter than a header and CRC.
    Truncated {
        /// Bytes received.
        len: usize,
    },
    /// CRC mismatch.
    Crc {
        /// The CRC computed over the received bytes.
        expected: u16,
        /// The CRC the frame carried.
        got: u16,
    },
    /// A frame type byte no version of the protocol defines.
    UnknownType(u8),
    /// The payload length does not match the frame type.
    Length {
        /// The frame type byte.
        frame_type: u8,
        /// The payload length received.
        len: usize,
    },
    /// A field outside its documented range (the name says which).
    Field(&'static str),
}

impl DecodeError {
    /// Counted as a CRC error (the others are framing errors).
    pub fn is_crc(&self) -> bool {
        matches!(self, DecodeError::Crc { .. })
    }
}

impl std::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DecodeError::Cobs => write!(f, "invalid COBS encoding"),
            DecodeError::Oversized => write!(f, "frame longer than {MAX_ENCODED} bytes"),
            DecodeError::Truncated { len } => write!(f, "frame of {len} bytes is truncated"),
            DecodeError::Crc { expected, got } => {
                write!(
                    f,
                    "CRC mismatch: frame says {got:#06x}, bytes give {expected:#06x}"
                )
            }
            DecodeError::UnknownType(t) => write!(f, "unknown frame type {t:#04x}"),
            DecodeError::Length { frame_type, len } => {
                write!(f, "frame type {frame_type:#04x} with a {len}-byte payload")
            }
            DecodeError::Field(name) => write!(f, "field {name} out of range"),
        }
    }
}

impl std::error::Error for DecodeError {}

/// Little-endian writer over a fixed buffer.
struct Put<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Put<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
}

/// Little-endian reader over a slice whose length was checked before.
struct Get<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Get<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        a
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
}

/// The raw frame (header, payload, CRC) into `raw`; its length.
fn encode_raw(frame: &Frame, raw: &mut [u8; MAX_RAW]) -> usize {
    let mut p = Put { buf: raw, at: 0 };
    let t = match frame.payload {
        Payload::Hello(_) => frame_type::HELLO,
        Payload::Sensor(_) => frame_type::SENSOR,
        Payload::HelloRequest { .. } => frame_type::HELLO_REQUEST,
        Payload::Command(_) => frame_type::COMMAND,
    };
    p.bytes(&[t]);
    p.bytes(&frame.seq.to_le_bytes());
    match frame.payload {
        Payload::Hello(h) => {
            p.bytes(&[h.version]);
            p.bytes(&h.firmware.to_le_bytes());
            p.bytes(&h.period_us.to_le_bytes());
        }
        Payload::Sensor(s) => {
            p.bytes(&s.board_time_us.to_le_bytes());
            for e in s.encoder {
                p.bytes(&e.to_le_bytes());
            }
            for g in s.gyro.iter().chain(&s.accel) {
                p.bytes(&g.to_le_bytes());
            }
            p.bytes(&s.battery_mv.to_le_bytes());
            p.bytes(&s.status.to_le_bytes());
            p.bytes(&s.last_cmd_seq.to_le_bytes());
            p.bytes(&s.cmds_ok.to_le_bytes());
        }
        Payload::HelloRequest { version } => p.bytes(&[version]),
        Payload::Command(c) => {
            for m in c.motor_mv {
                p.bytes(&m.to_le_bytes());
            }
            p.bytes(&[c.flags]);
        }
    }
    let crc = CRC.checksum(&p.buf[..p.at]);
    p.bytes(&crc.to_le_bytes());
    p.at
}

/// Encode `frame` for the wire (COBS, then the `0x00` delimiter) into `out`; the number of
/// bytes to send.
pub fn encode(frame: &Frame, out: &mut [u8; MAX_ENCODED]) -> usize {
    let mut raw = [0u8; MAX_RAW];
    let n = encode_raw(frame, &mut raw);
    let m = cobs::encode(&raw[..n], &mut out[..MAX_ENCODED - 1]);
    out[m] = 0;
    m + 1
}

/// Decode one raw frame (already COBS-decoded, without delimiter).
///
/// # Errors
/// [`DecodeError`] naming what is wrong: too short, a CRC mismatch, an unknown type, a
/// length that does not fit the type, a field out of range.
pub fn decode_raw(raw: &[u8]) -> Result<Frame, DecodeError> {
    if raw.len() < 5 {
        return Err(DecodeError::Truncated { len: raw.len() });
    }
    if raw.len() > MAX_RAW {
        return Err(DecodeError::Oversized);
    }
    let (body, crc_bytes) = raw.split_at(raw.len() - 2);
    let got = u16::from_le_bytes([crc_bytes[0], crc_bytes[1]]);
    let expected = CRC.checksum(body);
    if got != expected {
        return Err(DecodeError::Crc { expected, got });
    }
    let t = body[0];
    let seq = u16::from_le_bytes([body[1], body[2]]);
    let payload = &body[3..];
    let want = match t {
        frame_type::HELLO => HELLO_LEN,
        frame_type::SENSOR => SENSOR_LEN,
        frame_type::HELLO_REQUEST => HELLO_REQUEST_LEN,
        frame_type::COMMAND => COMMAND_LEN,
        other => return Err(DecodeError::UnknownType(other)),
    };
    if payload.len() != want {
        return Err(DecodeError::Length {
            frame_type: t,
            len: payload.len(),
        });
    }
    let mut g = Get {
        buf: payload,
        at: 0,
    };
    let payload = match t {
        frame_type::HELLO => Payload::Hello(Hello {
            version: g.u8(),
            firmware: g.u16(),
            period_us: g.u32(),
        }),
        frame_type::SENSOR => Payload::Sensor(Sensor {
            board_time_us: g.u32(),
            encoder: [g.i32(), g.i32()],
            gyro: [g.i16(), g.i16(), g.i16()],
            accel: [g.i16(), g.i16(), g.i16()],
            battery_mv: g.u16(),
            status: g.u16(),
            last_cmd_seq: g.u16(),
            cmds_ok: g.u16(),
        }),
        frame_type::HELLO_REQUEST => Payload::HelloRequest { version: g.u8() },
        _ => {
            let c = Command {
                motor_mv: [g.i16(), g.i16()],
                flags: g.u8(),
            };
            if c.flags & !cmd_flags::KNOWN != 0 {
                return Err(DecodeError::Field("command flags"));
            }
            Payload::Command(c)
        }
    };
    Ok(Frame { seq, payload })
}

/// Decode one COBS-encoded frame (the bytes between two delimiters). `encoded` is copied to
/// a stack buffer first, so the caller's buffer is left as it was.
///
/// # Errors
/// [`DecodeError::Oversized`], [`DecodeError::Cobs`], or what [`decode_raw`] reports.
pub fn decode(encoded: &[u8]) -> Result<Frame, DecodeError> {
    if encoded.len() > MAX_ENCODED - 1 {
        return Err(DecodeError::Oversized);
    }
    let mut buf = [0u8; MAX_ENCODED];
    buf[..encoded.len()].copy_from_slice(encoded);
    let n = cobs::decode_in_place(&mut buf[..encoded.len()]).map_err(|_| DecodeError::Cobs)?;
    decode_raw(&buf[..n])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor() -> Frame {
        Frame {
            seq: 0xBEEF,
            payload: Payload::Sensor(Sensor {
                board_time_us: 123_456_789,
                encoder: [-70_000, 1 << 30],
                gyro: [-1, 0, 32767],
                accel: [-32768, 100, 16384],
                battery_mv: 7400,
                status: status_bits::MOTORS_ON,
                last_cmd_seq: 65535,
                cmds_ok: 9,
            }),
        }
    }

    #[test]
    fn every_frame_type_round_trips() {
        let frames = [
            sensor(),
            Frame {
                seq: 0,
                payload: Payload::Hello(Hello {
                    version: 1,
                    firmware: 0x0102,
                    period_us: 10_000,
                }),
            },
            Frame {
                seq: 7,
                payload: Payload::HelloRequest { version: 1 },
            },
            Frame {
                seq: 65535,
                payload: Payload::Command(Command {
                    motor_mv: [-7200, 7200],
                    flags: cmd_flags::ARM,
                }),
            },
        ];
        for f in frames {
            let mut out = [0u8; MAX_ENCODED];
            let n = encode(&f, &mut out);
            assert_eq!(out[n - 1], 0, "delimiter");
            assert!(!out[..n - 1].contains(&0), "COBS leaves no zero inside");
            assert_eq!(decode(&out[..n - 1]), Ok(f));
        }
    }

    #[test]
    fn the_sensor_frame_has_the_documented_size() {
        let mut out = [0u8; MAX_ENCODED];
        // 3 header + 32 payload + 2 CRC = 37 raw, +1 COBS overhead, +1 delimiter.
        assert_eq!(encode(&sensor(), &mut out), 39);
        assert_eq!(MAX_RAW, 37);
    }

    #[test]
    fn damage_is_named() {
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&sensor(), &mut out) - 1;
        let mut flipped = out;
        flipped[10] ^= 0x04;
        assert!(matches!(
            decode(&flipped[..n]),
            Err(DecodeError::Crc { .. }) | Err(DecodeError::Cobs)
        ));
        assert!(matches!(
            decode(&out[..3]),
            Err(DecodeError::Truncated { .. }) | Err(DecodeError::Cobs)
        ));
        assert_eq!(decode(&[1u8; 60]), Err(DecodeError::Oversized));
        // A valid CRC over an unknown type.
        let raw = [0x7Fu8, 0, 0];
        let crc = CRC.checksum(&raw).to_le_bytes();
        let full = [raw[0], raw[1], raw[2], crc[0], crc[1]];
        assert_eq!(decode_raw(&full), Err(DecodeError::UnknownType(0x7F)));
        let e = DecodeError::Crc {
            expected: 1,
            got: 2,
        };
        assert!(e.to_string().contains("CRC"));
        assert!(e.is_crc());
    }

    #[test]
    fn unknown_command_flags_are_refused() {
        let f = Frame {
            seq: 1,
            payload: Payload::Command(Command {
                motor_mv: [0, 0],
                flags: 0x80,
            }),
        };
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&f, &mut out);
        assert_eq!(
            decode(&out[..n - 1]),
            Err(DecodeError::Field("command flags"))
        );
    }
}

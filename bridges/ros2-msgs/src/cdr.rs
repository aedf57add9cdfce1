//! CDR, as DDS and ROS 2 bags carry a message: a 4-byte encapsulation header (the
//! representation, `CDR_LE` = `00 01` here, then two option bytes), then the plain CDR
//! body, aligned from the body's start.

use byteorder::{BigEndian, LittleEndian};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// The encapsulation header poise writes: plain CDR, little-endian.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR message could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Shorter than the encapsulation header.
    #[error("a CDR message needs a 4-byte encapsulation header, got {0} byte(s)")]
    Short(usize),
    /// A representation other than plain CDR (XCDR2, parameter lists…).
    #[error(
        "encapsulation {0:02x}{1:02x} is not plain CDR (0000 big-endian or 0001 little-endian)"
    )]
    Representation(u8, u8),
    /// The body does not hold the type (too short, a bad string, a bad length).
    #[error("the body does not decode: {0}")]
    Body(#[from] cdr_encoding::Error),
}

/// `value` with the little-endian encapsulation header.
///
/// # Errors
/// [`CdrError::Body`] only for a type serde cannot write as CDR (none of ours).
pub fn to_vec<T: Serialize>(value: &T) -> Result<Vec<u8>, CdrError> {
    let mut out = CDR_LE.to_vec();
    out.extend(cdr_encoding::to_vec::<T, LittleEndian>(value)?);
    Ok(out)
}

/// A message from its bytes, header included (either byte order).
///
/// # Errors
/// [`CdrError`] naming what was wrong.
pub fn from_slice<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::Short(bytes.len()));
    }
    let body = &bytes[4..];
    Ok(match (bytes[0], bytes[1]) {
        (0, 1) => cdr_encoding::from_bytes::<T, LittleEndian>(body)?.0,
        (0, 0) => cdr_encoding::from_bytes::<T, BigEndian>(body)?.0,
        (a, b) => return Err(CdrError::Representation(a, b)),
    })
}

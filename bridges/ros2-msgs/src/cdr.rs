//! CDR, as DDS and ROS 2 bags carry a message: a 4-byte encapsulation header (the
//! representation, `CDR_LE` = `00 01` here, then two option bytes), then the plain CDR
//! body (XCDR1): each primitive aligned to its size from the body's start, a string as
//! its length with the NUL, its bytes and the NUL, a sequence as its count then its
//! elements, a fixed array and a struct as their elements in order.
//!
//! Written here on serde rather than taken from a crate so that `poise` (whose recorder
//! writes ROS 2 bags) stays as it was: the bridge's DDS side uses RustDDS's own, and the
//! tests read both with Cyclone DDS and mcap-ros2-support.

use serde::de::{self, DeserializeOwned, DeserializeSeed, SeqAccess, Visitor};
use serde::ser::{self, Serialize};

/// The encapsulation header poise writes: plain CDR, little-endian.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR message could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Shorter than the encapsulation header.
    #[error("a CDR message needs a 4-byte encapsulation header, got {0} byte(s)")]
    Short(usize),
    /// A representation other than plain little-endian CDR.
    #[error("encapsulation {0:02x}{1:02x} is not plain little-endian CDR (0001)")]
    Representation(u8, u8),
    /// The body ends before the type does.
    #[error("the body ends at byte {len}, but {what} needs {need} more from byte {at}")]
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Where.
        at: usize,
        /// How many bytes it needs.
        need: usize,
        /// The body's length.
        len: usize,
    },
    /// A string that is not UTF-8 or lacks its NUL.
    #[error("the string at byte {0} is not NUL-terminated UTF-8")]
    BadString(usize),
    /// A boolean other than 0 or 1.
    #[error("the boolean at byte {at} is {value}, not 0 or 1")]
    BadBool {
        /// Where.
        at: usize,
        /// Its byte.
        value: u8,
    },
    /// A type CDR has no plain form for here (maps, options, enums with data).
    #[error("CDR cannot carry {0} (not a ROS 2 message field type)")]
    Unsupported(&'static str),
    /// Bytes after the message's end.
    #[error("{0} byte(s) after the message's end")]
    Trailing(usize),
    /// What serde itself said (a derived type's own check).
    #[error("{0}")]
    Serde(String),
}

impl ser::Error for CdrError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        CdrError::Serde(msg.to_string())
    }
}

impl de::Error for CdrError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        CdrError::Serde(msg.to_string())
    }
}

/// `value` with the little-endian encapsulation header.
///
/// # Errors
/// [`CdrError::Unsupported`] for a type that is not a ROS 2 message (none of ours).
pub fn to_vec<T: Serialize>(value: &T) -> Result<Vec<u8>, CdrError> {
    let mut s = Ser { out: Vec::new() };
    value.serialize(&mut s)?;
    let mut out = Vec::with_capacity(4 + s.out.len());
    out.extend_from_slice(&CDR_LE);
    out.extend(s.out);
    Ok(out)
}

/// A message from its bytes, header included (plain CDR, little-endian).
///
/// # Errors
/// [`CdrError`] naming what was wrong.
pub fn from_slice<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::Short(bytes.len()));
    }
    if bytes[..2] != CDR_LE[..2] {
        return Err(CdrError::Representation(bytes[0], bytes[1]));
    }
    let mut d = De {
        body: &bytes[4..],
        at: 0,
    };
    let v = T::deserialize(&mut d)?;
    // Up to 3 bytes of padding may follow (writers pad to 4); more is another message.
    let left = d.body.len() - d.at;
    if left > 3 {
        return Err(CdrError::Trailing(left));
    }
    Ok(v)
}

struct Ser {
    out: Vec<u8>,
}

impl Ser {
    fn put<const N: usize>(&mut self, b: [u8; N]) {
        while !self.out.len().is_multiple_of(N) {
            self.out.push(0);
        }
        self.out.extend_from_slice(&b);
    }

    fn count(&mut self, n: usize) -> Result<(), CdrError> {
        let n = u32::try_from(n).map_err(|_| CdrError::Unsupported("a sequence over 2³² long"))?;
        self.put(n.to_le_bytes());
        Ok(())
    }
}

/// Each primitive as its little-endian bytes, aligned to its size.
macro_rules! put_primitives {
    ($($f:ident $t:ty),*) => {$(
        fn $f(self, v: $t) -> Result<(), CdrError> {
            self.put(v.to_le_bytes());
            Ok(())
        }
    )*};
}

impl ser::Serializer for &mut Ser {
    type Ok = ();
    type Error = CdrError;
    type SerializeSeq = Self;
    type SerializeTuple = Self;
    type SerializeTupleStruct = Self;
    type SerializeTupleVariant = ser::Impossible<(), CdrError>;
    type SerializeMap = ser::Impossible<(), CdrError>;
    type SerializeStruct = Self;
    type SerializeStructVariant = ser::Impossible<(), CdrError>;

    fn serialize_bool(self, v: bool) -> Result<(), CdrError> {
        self.put([u8::from(v)]);
        Ok(())
    }
    put_primitives!(
        serialize_i8 i8, serialize_i16 i16, serialize_i32 i32, serialize_i64 i64,
        serialize_u8 u8, serialize_u16 u16, serialize_u32 u32, serialize_u64 u64,
        serialize_f32 f32, serialize_f64 f64
    );
    fn serialize_char(self, _: char) -> Result<(), CdrError> {
        Err(CdrError::Unsupported("a char"))
    }
    fn serialize_str(self, v: &str) -> Result<(), CdrError> {
        self.count(v.len() + 1)?;
        self.out.extend_from_slice(v.as_bytes());
        self.out.push(0);
        Ok(())
    }
    fn serialize_bytes(self, v: &[u8]) -> Result<(), CdrError> {
        self.count(v.len())?;
        self.out.extend_from_slice(v);
        Ok(())
    }
    fn serialize_none(self) -> Result<(), CdrError> {
        Err(CdrError::Unsupported("an optional"))
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<(), CdrError> {
        Err(CdrError::Unsupported("an optional"))
    }
    fn serialize_unit(self) -> Result<(), CdrError> {
        Ok(())
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), CdrError> {
        Ok(())
    }
    fn serialize_unit_variant(
        self,
        _: &'static str,
        i: u32,
        _: &'static str,
    ) -> Result<(), CdrError> {
        self.serialize_u32(i)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        v: &T,
    ) -> Result<(), CdrError> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<(), CdrError> {
        Err(CdrError::Unsupported("an enum with data"))
    }
    fn serialize_seq(self, len: Option<usize>) -> Result<Self, CdrError> {
        self.count(len.ok_or(CdrError::Unsupported("a sequence of unknown length"))?)?;
        Ok(self)
    }
    fn serialize_tuple(self, _: usize) -> Result<Self, CdrError> {
        Ok(self)
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self, CdrError> {
        Ok(self)
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, CdrError> {
        Err(CdrError::Unsupported("an enum with data"))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, CdrError> {
        Err(CdrError::Unsupported("a map"))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Self, CdrError> {
        Ok(self)
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, CdrError> {
        Err(CdrError::Unsupported("an enum with data"))
    }
}

macro_rules! elements {
    ($($t:ident :: $f:ident),*) => {$(
        impl ser::$t for &mut Ser {
            type Ok = ();
            type Error = CdrError;
            fn $f<T: ?Sized + Serialize>(&mut self, v: &T) -> Result<(), CdrError> {
                v.serialize(&mut **self)
            }
            fn end(self) -> Result<(), CdrError> {
                Ok(())
            }
        }
    )*};
}
elements!(
    SerializeSeq::serialize_element,
    SerializeTuple::serialize_element,
    SerializeTupleStruct::serialize_field
);

impl ser::SerializeStruct for &mut Ser {
    type Ok = ();
    type Error = CdrError;
    fn serialize_field<T: ?Sized + Serialize>(
        &mut self,
        _: &'static str,
        v: &T,
    ) -> Result<(), CdrError> {
        v.serialize(&mut **self)
    }
    fn end(self) -> Result<(), CdrError> {
        Ok(())
    }
}

struct De<'a> {
    body: &'a [u8],
    at: usize,
}

impl De<'_> {
    fn take<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        let at = self.at.next_multiple_of(N);
        let end = at + N;
        let b = self.body.get(at..end).ok_or(CdrError::Truncated {
            what,
            at,
            need: N,
            len: self.body.len(),
        })?;
        self.at = end;
        Ok(b.try_into().expect("N bytes"))
    }

    /// A count, checked against what is left (every element is at least a byte).
    fn count(&mut self, what: &'static str) -> Result<usize, CdrError> {
        let n = u32::from_le_bytes(self.take(what)?) as usize;
        let left = self.body.len() - self.at;
        if n > left {
            return Err(CdrError::Truncated {
                what,
                at: self.at,
                need: n,
                len: self.body.len(),
            });
        }
        Ok(n)
    }
}

struct Elements<'a, 'b> {
    de: &'b mut De<'a>,
    left: usize,
}

impl<'de> SeqAccess<'de> for Elements<'de, '_> {
    type Error = CdrError;
    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, CdrError> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        seed.deserialize(&mut *self.de).map(Some)
    }
    fn size_hint(&self) -> Option<usize> {
        Some(self.left)
    }
}

macro_rules! primitive {
    ($($f:ident $v:ident $t:ty),*) => {$(
        fn $f<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
            visitor.$v(<$t>::from_le_bytes(self.take(stringify!($t))?))
        }
    )*};
}

impl<'de> de::Deserializer<'de> for &mut De<'de> {
    type Error = CdrError;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported(
            "a value of unknown type (CDR is not self-describing)",
        ))
    }
    fn deserialize_bool<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let at = self.at;
        match self.take::<1>("bool")?[0] {
            0 => visitor.visit_bool(false),
            1 => visitor.visit_bool(true),
            value => Err(CdrError::BadBool { at, value }),
        }
    }
    primitive!(
        deserialize_i8 visit_i8 i8, deserialize_i16 visit_i16 i16, deserialize_i32 visit_i32 i32,
        deserialize_i64 visit_i64 i64, deserialize_u8 visit_u8 u8, deserialize_u16 visit_u16 u16,
        deserialize_u32 visit_u32 u32, deserialize_u64 visit_u64 u64,
        deserialize_f32 visit_f32 f32, deserialize_f64 visit_f64 f64
    );
    fn deserialize_char<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("a char"))
    }
    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        self.deserialize_string(visitor)
    }
    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let n = self.count("a string's length")?;
        let at = self.at;
        let b = &self.body[at..at + n];
        self.at += n;
        match b.split_last() {
            Some((0, text)) => std::str::from_utf8(text)
                .map_err(|_| CdrError::BadString(at))
                .and_then(|s| visitor.visit_string(s.to_string())),
            _ => Err(CdrError::BadString(at)),
        }
    }
    fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        self.deserialize_byte_buf(visitor)
    }
    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let n = self.count("a byte sequence's length")?;
        let b = self.body[self.at..self.at + n].to_vec();
        self.at += n;
        visitor.visit_byte_buf(b)
    }
    fn deserialize_option<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("an optional"))
    }
    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        visitor.visit_unit()
    }
    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_unit()
    }
    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_newtype_struct(self)
    }
    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, CdrError> {
        let left = self.count("a sequence's length")?;
        visitor.visit_seq(Elements { de: self, left })
    }
    fn deserialize_tuple<V: Visitor<'de>>(
        self,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_seq(Elements {
            de: self,
            left: len,
        })
    }
    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_seq(Elements {
            de: self,
            left: len,
        })
    }
    fn deserialize_map<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("a map"))
    }
    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, CdrError> {
        visitor.visit_seq(Elements {
            de: self,
            left: fields.len(),
        })
    }
    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        _: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("an enum"))
    }
    fn deserialize_identifier<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported("a field name (CDR has none)"))
    }
    fn deserialize_ignored_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, CdrError> {
        Err(CdrError::Unsupported(
            "a value to skip (CDR is not self-describing)",
        ))
    }
    fn is_human_readable(&self) -> bool {
        false
    }
}

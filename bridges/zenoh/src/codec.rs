//! The two encodings of the bridge's messages, and their decoding on the remote side.
//!
//! - `json` (default): the message of the MCAP channel (`poise_record::mcap`'s builders), as
//!   Zenoh encoding `application/json` with the JSON Schema's title as its schema
//!   (`poise.StateSample`, `poise.GainSet`, `poise.LoopStats`).
//! - `raw`: the `#[repr(C)]` bytes of the shared-memory payload, as Zenoh encoding
//!   `application/octet-stream` with the payload's type name as its schema
//!   (`poise::StateSample::v3`, …): native byte order (little-endian on x86-64 and
//!   ARM), the layout of `poise-ipc`'s payload types.

use crate::session::ZenohError;
use poise_ipc::{GainSet, GainSource, LoopStats, LoopWindow, StateSample};
use poise_record::mcap;
use serde_json::Value;
use zenoh::bytes::Encoding;

/// The payload type name of a state sample (its iceoryx2 `type_name`).
pub const STATE_TYPE: &str = "poise::StateSample::v3";
/// The payload type name of a gain set.
pub const GAINS_TYPE: &str = "poise::GainSet::v1";
/// The payload type name of the loop statistics.
pub const STATS_TYPE: &str = "poise::LoopStats::v1";

/// `--encoding`: how the bridge encodes a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Wire {
    /// The MCAP channel's JSON message (application/json).
    Json,
    /// The payload's `#[repr(C)]` bytes (application/octet-stream; schema = type name).
    Raw,
}

/// A message of one of the three topics.
// By value on purpose: a few hundred bytes at the loop rate, off the loop, no allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// A tick's sample.
    State(StateSample),
    /// A gain set as it took effect.
    Gains(GainSet),
    /// Loop statistics.
    Stats(LoopStats),
}

impl Message {
    /// The topic it is published on.
    pub fn topic(&self) -> &'static str {
        match self {
            Message::State(_) => crate::keys::STATE,
            Message::Gains(_) => crate::keys::GAINS,
            Message::Stats(_) => crate::keys::STATS,
        }
    }

    fn type_name(&self) -> &'static str {
        match self {
            Message::State(_) => STATE_TYPE,
            Message::Gains(_) => GAINS_TYPE,
            Message::Stats(_) => STATS_TYPE,
        }
    }

    fn json_title(&self) -> &'static str {
        match self {
            Message::State(_) => "poise.StateSample",
            Message::Gains(_) => "poise.GainSet",
            Message::Stats(_) => "poise.LoopStats",
        }
    }

    /// The payload bytes and the Zenoh encoding in `wire`.
    pub fn encode(&self, wire: Wire) -> (Vec<u8>, Encoding) {
        match wire {
            Wire::Json => {
                let v = match self {
                    Message::State(s) => mcap::state_json(s),
                    Message::Gains(g) => mcap::gains_json(g),
                    Message::Stats(s) => mcap::stats_json(s),
                };
                (
                    v.to_string().into_bytes(),
                    Encoding::APPLICATION_JSON.with_schema(self.json_title()),
                )
            }
            Wire::Raw => {
                let bytes = match self {
                    Message::State(s) => bytemuck::bytes_of(s).to_vec(),
                    Message::Gains(g) => bytemuck::bytes_of(g).to_vec(),
                    Message::Stats(s) => bytemuck::bytes_of(s).to_vec(),
                };
                (
                    bytes,
                    Encoding::APPLICATION_OCTET_STREAM.with_schema(self.type_name()),
                )
            }
        }
    }

    /// Decode a message of `topic` from its bytes, by its encoding.
    ///
    /// # Errors
    /// [`ZenohError::Decode`] naming the key and what is wrong: an unknown encoding or
    /// schema, a wrong size, bad JSON or a missing field.
    pub fn decode(
        key: &str,
        topic: &str,
        bytes: &[u8],
        encoding: &Encoding,
    ) -> Result<Message, ZenohError> {
        let bad = |problem: String| ZenohError::Decode {
            key: key.to_string(),
            problem,
        };
        // "type/subtype;schema" is all of an encoding the public API shows.
        let text = encoding.to_string();
        let (base, schema) = text.split_once(';').unwrap_or((text.as_str(), ""));
        if base == Encoding::APPLICATION_OCTET_STREAM.to_string() {
            let want = match topic {
                crate::keys::STATE => STATE_TYPE,
                crate::keys::GAINS => GAINS_TYPE,
                crate::keys::STATS => STATS_TYPE,
                _ => return Err(bad(format!("no topic {topic:?}"))),
            };
            if schema != want {
                return Err(bad(format!(
                    "raw payload of type {schema:?}, expected {want:?}"
                )));
            }
            let size = |n: usize| bad(format!("{} bytes, a {want} has {n}", bytes.len()));
            return match topic {
                crate::keys::STATE => bytemuck::try_pod_read_unaligned(bytes)
                    .map(Message::State)
                    .map_err(|_| size(std::mem::size_of::<StateSample>())),
                crate::keys::GAINS => bytemuck::try_pod_read_unaligned(bytes)
                    .map(Message::Gains)
                    .map_err(|_| size(std::mem::size_of::<GainSet>())),
                _ => bytemuck::try_pod_read_unaligned(bytes)
                    .map(Message::Stats)
                    .map_err(|_| size(std::mem::size_of::<LoopStats>())),
            };
        }
        if base != Encoding::APPLICATION_JSON.to_string() {
            return Err(bad(format!(
                "encoding {encoding}: expected application/json or application/octet-stream"
            )));
        }
        let v: Value = serde_json::from_slice(bytes).map_err(|e| bad(format!("not JSON: {e}")))?;
        let what = key.to_string();
        match topic {
            crate::keys::STATE => mcap::state_from_json(&v, &what)
                .map(Message::State)
                .map_err(|e| bad(e.to_string())),
            crate::keys::GAINS => gains_from_json(&v).map(Message::Gains).map_err(bad),
            crate::keys::STATS => stats_from_json(&v).map(Message::Stats).map_err(bad),
            _ => Err(bad(format!("no topic {topic:?}"))),
        }
    }
}

fn i64_field(v: &Value, key: &str) -> Result<i64, String> {
    v.get(key)
        .and_then(Value::as_i64)
        .ok_or_else(|| format!("field {key:?} is missing or not an integer"))
}

fn u64_field(v: &Value, key: &str) -> Result<u64, String> {
    v.get(key)
        .and_then(Value::as_u64)
        .ok_or_else(|| format!("field {key:?} is missing or not a non-negative integer"))
}

/// A gain set from its `/poise/gains` message.
fn gains_from_json(v: &Value) -> Result<GainSet, String> {
    let name = v.get("source").and_then(Value::as_str).unwrap_or("config");
    let source =
        GainSource::from_name(name).ok_or_else(|| format!("unknown gain source {name:?}"))?;
    let values: Vec<f64> = v
        .get("values")
        .and_then(Value::as_array)
        .ok_or("field \"values\" is missing or not an array")?
        .iter()
        .map(|x| {
            x.as_f64()
                .ok_or(format!("a gain value is not a number: {x}"))
        })
        .collect::<Result<_, _>>()?;
    GainSet::new(
        u64_field(v, "gain_id")?,
        u64_field(v, "applied_tick")?,
        source,
        v.get("controller").and_then(Value::as_str).unwrap_or("?"),
        &values,
    )
    .map_err(|e| e.to_string())
}

fn window_from_json(v: &Value, name: &str) -> Result<LoopWindow, String> {
    let w = v.get(name).ok_or(format!("no field {name:?}"))?;
    let mut out = LoopWindow {
        ticks: u64_field(w, "ticks")?,
        overruns: u64_field(w, "overruns")?,
        latency_p50_ns: i64_field(w, "latency_p50_ns")?,
        latency_p99_ns: i64_field(w, "latency_p99_ns")?,
        latency_max_ns: i64_field(w, "latency_max_ns")?,
        compute_max_ns: u64_field(w, "compute_max_ns")?,
        ..LoopWindow::default()
    };
    let h = w
        .get("histogram")
        .and_then(Value::as_array)
        .ok_or(format!("{name}.histogram is missing or not an array"))?;
    if h.len() != out.histogram.len() {
        return Err(format!(
            "{name}.histogram has {} buckets, expected {}",
            h.len(),
            out.histogram.len()
        ));
    }
    for (d, x) in out.histogram.iter_mut().zip(h) {
        *d = x
            .as_u64()
            .ok_or(format!("{name}.histogram holds a non-integer {x}"))?;
    }
    Ok(out)
}

/// Loop statistics from their `/poise/stats` message.
fn stats_from_json(v: &Value) -> Result<LoopStats, String> {
    Ok(LoopStats {
        tick: u64_field(v, "tick")?,
        time_ns: u64_field(v, "time_ns")?,
        period_ns: u64_field(v, "period_ns")?,
        window: window_from_json(v, "window")?,
        total: window_from_json(v, "total")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> StateSample {
        StateSample {
            tick: 42,
            time_ns: 1_234_567_890,
            x: [0.1, -0.002, 1e-9, -0.0],
            r_rad: 0.25,
            u_v: -1.5,
            u_raw_v: f64::NAN,
            gain_id: 3,
            flags: 1,
            wake_latency_ns: -12,
            compute_ns: 800,
            u_fb_v: -1.25,
            x_int: 0.125,
            ..StateSample::default()
        }
    }

    fn same(a: &StateSample, b: &StateSample) -> bool {
        bytemuck::bytes_of(a) == bytemuck::bytes_of(b)
    }

    #[test]
    fn both_encodings_round_trip_bit_for_bit() {
        let s = sample();
        let g = GainSet::new(
            3,
            40,
            GainSource::Cli,
            "lqr",
            &[-1.0, -30.5, -0.7, -2.25, 9.0],
        )
        .unwrap();
        let mut st = LoopStats {
            tick: 100,
            time_ns: 5,
            period_ns: 10_000_000,
            ..LoopStats::default()
        };
        st.window.histogram[3] = 7;
        st.total.latency_p99_ns = 99;
        for wire in [Wire::Json, Wire::Raw] {
            for m in [Message::State(s), Message::Gains(g), Message::Stats(st)] {
                let (bytes, enc) = m.encode(wire);
                let back = Message::decode("poise/r/i/x", m.topic(), &bytes, &enc).unwrap();
                match (m, back) {
                    (Message::State(a), Message::State(b)) => assert!(same(&a, &b), "{wire:?}"),
                    (a, b) => assert_eq!(a, b, "{wire:?}"),
                }
            }
        }
        let (_, enc) = Message::State(s).encode(Wire::Raw);
        assert_eq!(
            enc.to_string(),
            "application/octet-stream;poise::StateSample::v3"
        );
    }

    #[test]
    fn bad_payloads_are_named() {
        let (bytes, enc) = Message::State(sample()).encode(Wire::Raw);
        let e = Message::decode("poise/r/i/state", "state", &bytes[..10], &enc)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("poise/r/i/state") && e.contains("10 bytes"),
            "{e}"
        );
        let e = Message::decode("k", "gains", &bytes, &enc)
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected \"poise::GainSet::v1\""), "{e}");
        let e = Message::decode("k", "state", b"{", &Encoding::APPLICATION_JSON)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not JSON"), "{e}");
        let e = Message::decode("k", "state", b"{}", &Encoding::TEXT_PLAIN)
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected application/json"), "{e}");
        let e = Message::decode("k", "stats", b"{\"tick\": 1}", &Encoding::APPLICATION_JSON)
            .unwrap_err()
            .to_string();
        assert!(e.contains("time_ns"), "{e}");
    }
}

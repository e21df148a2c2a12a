//! The serial protocol from Python: `encode_frame`, a streaming `FrameDecoder`, and the v1 message
//! payloads (`encode_message`, `decode_message`).

use hopper_core::protocol::{
    self, kind, payload_len, FrameError, Message, MessageError, MAX_ENCODED, MAX_PAYLOAD,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

/// One frame on the wire (COBS-encoded, 0x00-terminated) for a message `kind` (0-255), sequence
/// number `seq` (0-65535) and `payload` (at most 64 bytes).
#[pyfunction]
pub fn encode_frame<'py>(
    py: Python<'py>,
    kind: &Bound<'py, PyAny>,
    seq: &Bound<'py, PyAny>,
    payload: &[u8],
) -> PyResult<Bound<'py, PyBytes>> {
    let (kind, seq) = (in_range::<u8>("kind", kind)?, in_range::<u16>("seq", seq)?);
    let mut out = [0u8; MAX_ENCODED];
    let n = protocol::encode_frame(kind, seq, payload, &mut out).map_err(|e| {
        PyValueError::new_err(format!(
            "cannot encode the frame: {} (payload {} bytes)",
            reason(e),
            payload.len()
        ))
    })?;
    Ok(PyBytes::new(py, &out[..n]))
}

/// An integer argument that must fit `T` (a kind: u8, a sequence number: u16), else a
/// ValueError naming it and the range (also for an integer beyond 64 bits, or a bool).
fn in_range<T: TryFrom<i64>>(name: &str, value: &Bound<'_, PyAny>) -> PyResult<T> {
    let max = if std::mem::size_of::<T>() == 1 {
        i64::from(u8::MAX)
    } else {
        i64::from(u16::MAX)
    };
    let fits = (!crate::control::is_bool(value)?)
        .then(|| value.extract::<i64>().ok())
        .flatten()
        .and_then(|v| T::try_from(v).ok());
    match fits {
        Some(v) => Ok(v),
        None => Err(PyValueError::new_err(format!(
            "{name} must be an integer in [0, {max}], got {}",
            value.repr()?
        ))),
    }
}

fn reason(e: FrameError) -> String {
    match e {
        FrameError::TooLong => "too long".into(),
        FrameError::BadCobs => "bad COBS".into(),
        FrameError::TooShort => "too short".into(),
        FrameError::BadCrc => "bad CRC".into(),
        FrameError::BadVersion(v) => format!("unknown version {v}"),
    }
}

/// A streaming frame decoder: `feed(data)` returns the frames completed by `data` as
/// `(kind, seq, payload)` tuples; `good` and `bad` count decoded and rejected packets, and
/// `last_error` says why the last one was rejected.
#[pyclass(name = "FrameDecoder", module = "hopper._core")]
#[derive(Default)]
pub struct PyFrameDecoder {
    inner: protocol::FrameDecoder,
    last_error: Option<String>,
}

#[pymethods]
impl PyFrameDecoder {
    #[new]
    fn new() -> Self {
        PyFrameDecoder::default()
    }

    fn feed<'py>(&mut self, py: Python<'py>, data: &[u8]) -> Vec<(u8, u16, Bound<'py, PyBytes>)> {
        let mut frames = Vec::new();
        for &byte in data {
            match self.inner.push(byte) {
                Some(Ok(frame)) => frames.push((frame.kind, frame.seq, PyBytes::new(py, frame.payload()))),
                Some(Err(e)) => self.last_error = Some(reason(e)),
                None => {}
            }
        }
        frames
    }

    #[getter]
    fn good(&self) -> u64 {
        self.inner.good
    }

    #[getter]
    fn bad(&self) -> u64 {
        self.inner.bad
    }

    #[getter]
    fn last_error(&self) -> Option<String> {
        self.last_error.clone()
    }
}

fn message_error(e: MessageError) -> PyErr {
    PyValueError::new_err(match e {
        MessageError::UnknownKind(k) => format!("kind: {k:#04x} is not a v1 message kind"),
        MessageError::BadLength { kind, len } => format!(
            "payload: {len} bytes for kind {kind:#04x}, which has {} bytes",
            payload_len(kind).unwrap_or(0)
        ),
        MessageError::BadValue { kind, offset } => {
            format!("payload: undefined value at byte {offset} of kind {kind:#04x}")
        }
        MessageError::BufferTooSmall => "payload: buffer too small".into(),
    })
}

/// The fields of each message, in payload order, as (name, width in bytes, signed).
fn fields(kind: u8) -> &'static [(&'static str, u8, bool)] {
    match kind {
        kind::HELLO => &[
            ("protocol_version", 1, false),
            ("role", 1, false),
            ("software_major", 1, false),
            ("software_minor", 1, false),
            ("device_id", 4, false),
        ],
        kind::CONFIGURE => &[
            ("telemetry_rate_hz", 2, false),
            ("watchdog_ms", 2, false),
            ("control_variable", 1, false),
            ("control_min", 4, true),
            ("control_max", 4, true),
        ],
        kind::HEARTBEAT => &[("host_time_ms", 4, false)],
        kind::COMMAND => &[
            ("hop_index", 2, false),
            ("control", 4, true),
            ("setpoint_um", 4, true),
        ],
        kind::TELEMETRY => &[
            ("t_us", 4, false),
            ("stroke_um", 4, true),
            ("body_height_um", 4, true),
            ("valve", 1, false),
            ("flags", 1, false),
            ("hop_index", 2, false),
        ],
        kind::HOP => &[
            ("hop_index", 2, false),
            ("control", 4, true),
            ("setpoint_um", 4, true),
            ("measured_apex_um", 4, true),
            ("apex_t_us", 4, false),
            ("touchdown_t_us", 4, false),
            ("liftoff_t_us", 4, false),
        ],
        kind::FAULT => &[
            ("code", 1, false),
            ("valve", 1, false),
            ("t_us", 4, false),
            ("detail", 2, false),
        ],
        kind::ACK => &[
            ("acked_kind", 1, false),
            ("status", 1, false),
            ("acked_seq", 2, false),
        ],
        _ => &[],
    }
}

/// The payload of message `kind` from its fields (a dict of integers named as in
/// docs/protocol.md), checked by the Rust codec: ranges, enumerated values and the layout.
#[pyfunction]
pub fn encode_message<'py>(
    py: Python<'py>,
    kind: &Bound<'py, PyAny>,
    fields_dict: &Bound<'py, PyDict>,
) -> PyResult<Bound<'py, PyBytes>> {
    let kind = in_range::<u8>("kind", kind)?;
    let len = payload_len(kind).ok_or_else(|| message_error(MessageError::UnknownKind(kind)))?;
    let mut raw = [0u8; MAX_PAYLOAD];
    let mut at = 0;
    for &(name, width, signed) in fields(kind) {
        let value: i64 = match fields_dict.get_item(name)? {
            Some(v) => v.extract()?,
            None => return Err(PyValueError::new_err(format!("{name}: missing field"))),
        };
        let bits = 8 * u32::from(width);
        let (lo, hi) = if signed {
            (-(1i64 << (bits - 1)), (1i64 << (bits - 1)) - 1)
        } else {
            (0, (1i64 << bits) - 1)
        };
        if !(lo..=hi).contains(&value) {
            return Err(PyValueError::new_err(format!(
                "{name}: {value} does not fit {width} bytes"
            )));
        }
        let bytes = value.to_le_bytes();
        raw[at..at + usize::from(width)].copy_from_slice(&bytes[..usize::from(width)]);
        at += usize::from(width);
    }
    debug_assert_eq!(at, len);
    // Round trip through the typed codec: rejects undefined enumerated values.
    let message = Message::decode(kind, &raw[..len]).map_err(message_error)?;
    let mut out = [0u8; MAX_PAYLOAD];
    let n = message.encode(&mut out).map_err(message_error)?;
    Ok(PyBytes::new(py, &out[..n]))
}

/// The fields of a message payload as a dict of integers (names as in docs/protocol.md);
/// ValueError for an unknown kind, a wrong length or an undefined enumerated value.
#[pyfunction]
pub fn decode_message<'py>(
    py: Python<'py>,
    kind: &Bound<'py, PyAny>,
    payload: &[u8],
) -> PyResult<Bound<'py, PyDict>> {
    let kind = in_range::<u8>("kind", kind)?;
    Message::decode(kind, payload).map_err(message_error)?;
    let d = PyDict::new(py);
    let mut at = 0;
    for &(name, width, signed) in fields(kind) {
        let w = usize::from(width);
        let mut bytes = [0u8; 8];
        bytes[..w].copy_from_slice(&payload[at..at + w]);
        let mut value = i64::from_le_bytes(bytes);
        if signed && bytes[w - 1] & 0x80 != 0 {
            value -= 1i64 << (8 * w);
        }
        d.set_item(name, value)?;
        at += w;
    }
    Ok(d)
}

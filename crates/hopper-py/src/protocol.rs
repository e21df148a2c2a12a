//! The serial frame codec from Python: `encode_frame` and a streaming `FrameDecoder`.

use hopper_core::protocol::{self, FrameError, MAX_ENCODED};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;

/// One frame on the wire (COBS-encoded, 0x00-terminated) for a message `kind` (0-255), sequence
/// number `seq` (0-65535) and `payload` (at most 64 bytes).
#[pyfunction]
pub fn encode_frame<'py>(
    py: Python<'py>,
    kind: u8,
    seq: u16,
    payload: &[u8],
) -> PyResult<Bound<'py, PyBytes>> {
    let mut out = [0u8; MAX_ENCODED];
    let n = protocol::encode_frame(kind, seq, payload, &mut out).map_err(|e| {
        PyValueError::new_err(format!(
            "cannot encode the frame: {e:?} (payload {} bytes)",
            payload.len()
        ))
    })?;
    Ok(PyBytes::new(py, &out[..n]))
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

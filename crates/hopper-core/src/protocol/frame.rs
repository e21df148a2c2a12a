//! Frames: header (version, kind, sequence number), payload, CRC; COBS-encoded, 0x00-delimited.

use super::cobs::{cobs_decode, cobs_encode, cobs_max_encoded_len};
use super::crc::crc16_ccitt_false;

/// Version byte of every v1 frame.
pub const PROTOCOL_VERSION: u8 = 1;
/// Largest payload of one frame (bytes).
pub const MAX_PAYLOAD: usize = 64;
const HEADER: usize = 4;
const MAX_RAW: usize = HEADER + MAX_PAYLOAD + 2;
/// Largest frame on the wire, delimiter included.
pub const MAX_ENCODED: usize = cobs_max_encoded_len(MAX_RAW) + 1;

/// A decoded frame: message kind, sequence number and payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    pub kind: u8,
    pub seq: u16,
    len: u8,
    data: [u8; MAX_PAYLOAD],
}

impl Frame {
    /// The payload bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }
}

/// Why a frame was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// The payload exceeds `MAX_PAYLOAD`, or the output buffer is too small.
    TooLong,
    /// The bytes between two delimiters are not valid COBS.
    BadCobs,
    /// Fewer bytes than a header and a CRC.
    TooShort,
    /// The CRC does not match.
    BadCrc,
    /// A version other than `PROTOCOL_VERSION`.
    BadVersion(u8),
}

/// Encodes a frame into `out`, delimiter included; returns the number of bytes written.
pub fn encode_frame(kind: u8, seq: u16, payload: &[u8], out: &mut [u8]) -> Result<usize, FrameError> {
    if payload.len() > MAX_PAYLOAD {
        return Err(FrameError::TooLong);
    }
    let mut raw = [0u8; MAX_RAW];
    let [seq_lo, seq_hi] = seq.to_le_bytes();
    raw[..HEADER].copy_from_slice(&[PROTOCOL_VERSION, kind, seq_lo, seq_hi]);
    raw[HEADER..HEADER + payload.len()].copy_from_slice(payload);
    let body = HEADER + payload.len();
    let crc = crc16_ccitt_false(&raw[..body]);
    raw[body..body + 2].copy_from_slice(&crc.to_le_bytes());
    let n = cobs_encode(&raw[..body + 2], out).ok_or(FrameError::TooLong)?;
    if n >= out.len() {
        return Err(FrameError::TooLong);
    }
    out[n] = 0;
    Ok(n + 1)
}

/// Decodes one COBS packet (the bytes between two delimiters).
pub fn decode_frame(packet: &[u8]) -> Result<Frame, FrameError> {
    let mut raw = [0u8; MAX_RAW];
    if packet.len() > cobs_max_encoded_len(MAX_RAW) {
        return Err(FrameError::TooLong);
    }
    let n = cobs_decode(packet, &mut raw).ok_or(FrameError::BadCobs)?;
    if n < HEADER + 2 {
        return Err(FrameError::TooShort);
    }
    let crc = u16::from_le_bytes([raw[n - 2], raw[n - 1]]);
    if crc16_ccitt_false(&raw[..n - 2]) != crc {
        return Err(FrameError::BadCrc);
    }
    if raw[0] != PROTOCOL_VERSION {
        return Err(FrameError::BadVersion(raw[0]));
    }
    let len = n - 2 - HEADER;
    let mut data = [0u8; MAX_PAYLOAD];
    data[..len].copy_from_slice(&raw[HEADER..HEADER + len]);
    Ok(Frame {
        kind: raw[1],
        seq: u16::from_le_bytes([raw[2], raw[3]]),
        len: len as u8,
        data,
    })
}

/// A streaming decoder: feed bytes as they arrive; every delimiter yields a frame or the reason
/// it was rejected. Runs of garbage longer than a frame are dropped and counted once.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    buf: [u8; MAX_ENCODED],
    len: usize,
    overflow: bool,
    /// Frames decoded.
    pub good: u64,
    /// Packets rejected (bad COBS, CRC, version, length).
    pub bad: u64,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        FrameDecoder {
            buf: [0; MAX_ENCODED],
            len: 0,
            overflow: false,
            good: 0,
            bad: 0,
        }
    }
}

impl FrameDecoder {
    /// Takes one byte; returns a decoded frame (or its error) at each delimiter.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, FrameError>> {
        if byte != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let result = if self.overflow {
            Err(FrameError::TooLong)
        } else if self.len == 0 {
            return None; // back-to-back delimiters: an idle line
        } else {
            decode_frame(&self.buf[..self.len])
        };
        self.len = 0;
        self.overflow = false;
        match result {
            Ok(_) => self.good += 1,
            Err(_) => self.bad += 1,
        }
        Some(result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encode(kind: u8, seq: u16, payload: &[u8]) -> Vec<u8> {
        let mut out = [0u8; MAX_ENCODED];
        let n = encode_frame(kind, seq, payload, &mut out).unwrap();
        out[..n].to_vec()
    }

    #[test]
    fn frames_round_trip_through_the_stream_decoder() {
        let mut decoder = FrameDecoder::default();
        let mut stream = vec![0u8, 0u8];
        for (kind, seq, payload) in [
            (1u8, 0u16, &b""[..]),
            (7, 513, &[0, 1, 0, 2, 0][..]),
            (9, 65535, &[0xAA; 64][..]),
        ] {
            stream.extend(encode(kind, seq, payload));
        }
        let frames: Vec<Frame> = stream
            .iter()
            .filter_map(|&b| decoder.push(b))
            .map(Result::unwrap)
            .collect();
        assert_eq!(frames.len(), 3);
        assert_eq!(
            (frames[1].kind, frames[1].seq, frames[1].payload()),
            (7, 513, &[0, 1, 0, 2, 0][..])
        );
        assert_eq!(frames[2].payload(), &[0xAA; 64]);
        assert_eq!((decoder.good, decoder.bad), (3, 0));
    }

    #[test]
    fn corrupted_and_truncated_frames_are_rejected_and_counted() {
        let good = encode(3, 42, &[1, 2, 3, 4]);
        let mut flipped = good.clone();
        flipped[3] ^= 0x10;
        let truncated = [&good[..good.len() - 3], &[0u8][..]].concat();
        let mut decoder = FrameDecoder::default();
        let results: Vec<_> = [flipped, truncated, good]
            .concat()
            .iter()
            .filter_map(|&b| decoder.push(b))
            .collect();
        assert_eq!(results.len(), 3);
        assert!(results[0].is_err() && results[1].is_err() && results[2].is_ok());
        assert_eq!((decoder.good, decoder.bad), (1, 2));
    }

    #[test]
    fn an_oversized_payload_is_refused() {
        let mut out = [0u8; MAX_ENCODED];
        assert_eq!(
            encode_frame(1, 0, &[0u8; MAX_PAYLOAD + 1], &mut out),
            Err(FrameError::TooLong)
        );
    }
}

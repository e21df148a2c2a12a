//! The serial protocol between host and valve controller (v1): COBS framing, CRC-16/CCITT-FALSE,
//! sequence numbers; allocation-free so that a firmware can use the same code.
//!
//! A frame on the wire is `COBS(version, kind, seq_lo, seq_hi, payload..., crc_lo, crc_hi)`
//! followed by one 0x00 delimiter. The CRC covers everything before it. See `docs/protocol.md`.

mod cobs;
mod crc;
mod frame;
mod messages;

pub use cobs::{cobs_decode, cobs_encode, cobs_max_encoded_len};
pub use crc::crc16_ccitt_false;
pub use frame::{
    decode_frame, encode_frame, Frame, FrameDecoder, FrameError, MAX_ENCODED, MAX_PAYLOAD, PROTOCOL_VERSION,
};
pub use messages::{
    clamp_command, fault, flags, kind, payload_len, status, Ack, Clamps, Command, Configure, Fault,
    Heartbeat, Hello, Hop, Message, MessageError, Telemetry, MISSING_I32, MISSING_U32,
};

//! Message payloads v1: fixed little-endian layouts for every message kind, encoded into and
//! decoded from byte slices without allocation (see `docs/protocol.md` for the field tables).
//!
//! Physical values travel as integers: lengths in micrometres (`_um`), times in microseconds of
//! device time (`_us`, wrapping at 2^32), the per-hop control in micro-units of its variable
//! (micrometres of stroke, or parts per million of duty cycle).

/// Message kind numbers (the frame's `kind` byte).
pub mod kind {
    pub const HELLO: u8 = 0x01;
    pub const CONFIGURE: u8 = 0x02;
    pub const ARM: u8 = 0x03;
    pub const DISARM: u8 = 0x04;
    pub const HEARTBEAT: u8 = 0x05;
    pub const COMMAND: u8 = 0x06;
    pub const TELEMETRY: u8 = 0x07;
    pub const HOP: u8 = 0x08;
    pub const FAULT: u8 = 0x09;
    pub const ACK: u8 = 0x0A;
}

/// A body height or time that is not known (a sensor dropout, a hop without touchdown).
pub const MISSING_I32: i32 = i32::MIN;
/// A device time that is not known.
pub const MISSING_U32: u32 = u32::MAX;

/// Telemetry `flags` bits.
pub mod flags {
    pub const ARMED: u8 = 0x01;
    pub const FAULT: u8 = 0x02;
    pub const GROUND: u8 = 0x04;
    pub const IN_HOP: u8 = 0x08;
}

/// Fault codes.
pub mod fault {
    /// No valid frame within the watchdog time.
    pub const WATCHDOG: u8 = 1;
    /// The robot stopped hopping (no apex within the hop timeout).
    pub const STALLED: u8 = 2;
    /// A sensor reading out of range.
    pub const SENSOR: u8 = 3;
    /// The device could not keep its telemetry rate (samples dropped).
    pub const OVERRUN: u8 = 4;
}

/// Ack status codes.
pub mod status {
    pub const OK: u8 = 0;
    /// Accepted, with a value clamped to its limits.
    pub const CLAMPED: u8 = 1;
    /// Refused: the device is not armed (or a fault is latched).
    pub const NOT_ARMED: u8 = 2;
    /// Refused: the payload is malformed.
    pub const BAD_PAYLOAD: u8 = 3;
    /// Refused: not allowed while armed (configure).
    pub const BUSY: u8 = 4;
    /// Refused: a kind the device does not handle.
    pub const UNKNOWN_KIND: u8 = 5;
}

/// Why a payload could not be decoded or encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageError {
    /// A kind outside 0x01..=0x0A.
    UnknownKind(u8),
    /// The payload length differs from the kind's fixed length.
    BadLength { kind: u8, len: usize },
    /// An enumerated field holds a value that v1 does not define.
    BadValue { kind: u8, offset: usize },
    /// The output buffer is too small.
    BufferTooSmall,
}

/// Hello / version (both directions): who is talking and which software it runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hello {
    pub protocol_version: u8,
    /// 0 host, 1 device.
    pub role: u8,
    pub software_major: u8,
    pub software_minor: u8,
    pub device_id: u32,
}

/// Configure (host -> device, only while disarmed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Configure {
    /// 0: telemetry off; else clamped to 10..=1000.
    pub telemetry_rate_hz: u16,
    /// Clamped to 50..=2000.
    pub watchdog_ms: u16,
    /// 0: the stroke (stroke timing), 1: the duty cycle (touchdown timing).
    pub control_variable: u8,
    /// Limits of the command, intersected with the device's hard limits.
    pub control_min: i32,
    pub control_max: i32,
}

/// Heartbeat (host -> device): keeps the watchdog fed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    pub host_time_ms: u32,
}

/// Command (host -> device, one per hop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Command {
    pub hop_index: u16,
    /// Micro-units of the configured control variable; clamped to the configured limits.
    pub control: i32,
    /// The host's set-point for this hop (um), echoed in the hop report.
    pub setpoint_um: i32,
}

/// Telemetry (device -> host), one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Telemetry {
    pub t_us: u32,
    pub stroke_um: i32,
    /// `MISSING_I32` when the IR reading is missing.
    pub body_height_um: i32,
    /// The commanded valve: 0 closed, 1 supply, 2 exhaust.
    pub valve: u8,
    pub flags: u8,
    pub hop_index: u16,
}

/// Hop (device -> host), at each apex.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hop {
    pub hop_index: u16,
    /// The control applied in this hop (after clamping).
    pub control: i32,
    pub setpoint_um: i32,
    pub measured_apex_um: i32,
    pub apex_t_us: u32,
    pub touchdown_t_us: u32,
    pub liftoff_t_us: u32,
}

/// Fault (device -> host): the valve went to exhaust and the fault is latched until re-armed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fault {
    pub code: u8,
    /// The commanded valve after the fault (2: exhaust).
    pub valve: u8,
    pub t_us: u32,
    /// For a watchdog fault: milliseconds since the last valid frame.
    pub detail: u16,
}

/// Ack (both directions).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    pub acked_kind: u8,
    pub status: u8,
    pub acked_seq: u16,
}

/// One v1 message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    Hello(Hello),
    Configure(Configure),
    Arm,
    Disarm,
    Heartbeat(Heartbeat),
    Command(Command),
    Telemetry(Telemetry),
    Hop(Hop),
    Fault(Fault),
    Ack(Ack),
}

/// The fixed payload length of a kind, or None for an unknown kind.
pub const fn payload_len(kind: u8) -> Option<usize> {
    match kind {
        kind::HELLO => Some(8),
        kind::CONFIGURE => Some(13),
        kind::ARM | kind::DISARM => Some(0),
        kind::HEARTBEAT => Some(4),
        kind::COMMAND => Some(10),
        kind::TELEMETRY => Some(16),
        kind::HOP => Some(26),
        kind::FAULT => Some(8),
        kind::ACK => Some(4),
        _ => None,
    }
}

struct Writer<'a> {
    out: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) {
        self.out[self.at..self.at + bytes.len()].copy_from_slice(bytes);
        self.at += bytes.len();
    }
    fn u8(&mut self, v: u8) {
        self.put(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.put(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.put(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.put(&v.to_le_bytes());
    }
}

struct Reader<'a> {
    data: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut b = [0u8; N];
        b.copy_from_slice(&self.data[self.at..self.at + N]);
        self.at += N;
        b
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
}

impl Message {
    /// The frame kind of this message.
    pub fn kind(&self) -> u8 {
        match self {
            Message::Hello(_) => kind::HELLO,
            Message::Configure(_) => kind::CONFIGURE,
            Message::Arm => kind::ARM,
            Message::Disarm => kind::DISARM,
            Message::Heartbeat(_) => kind::HEARTBEAT,
            Message::Command(_) => kind::COMMAND,
            Message::Telemetry(_) => kind::TELEMETRY,
            Message::Hop(_) => kind::HOP,
            Message::Fault(_) => kind::FAULT,
            Message::Ack(_) => kind::ACK,
        }
    }

    /// Writes the payload into `out`; returns its length.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, MessageError> {
        let len = payload_len(self.kind()).unwrap_or(0);
        if out.len() < len {
            return Err(MessageError::BufferTooSmall);
        }
        let mut w = Writer { out, at: 0 };
        match *self {
            Message::Hello(m) => {
                w.u8(m.protocol_version);
                w.u8(m.role);
                w.u8(m.software_major);
                w.u8(m.software_minor);
                w.u32(m.device_id);
            }
            Message::Configure(m) => {
                w.u16(m.telemetry_rate_hz);
                w.u16(m.watchdog_ms);
                w.u8(m.control_variable);
                w.i32(m.control_min);
                w.i32(m.control_max);
            }
            Message::Arm | Message::Disarm => {}
            Message::Heartbeat(m) => w.u32(m.host_time_ms),
            Message::Command(m) => {
                w.u16(m.hop_index);
                w.i32(m.control);
                w.i32(m.setpoint_um);
            }
            Message::Telemetry(m) => {
                w.u32(m.t_us);
                w.i32(m.stroke_um);
                w.i32(m.body_height_um);
                w.u8(m.valve);
                w.u8(m.flags);
                w.u16(m.hop_index);
            }
            Message::Hop(m) => {
                w.u16(m.hop_index);
                w.i32(m.control);
                w.i32(m.setpoint_um);
                w.i32(m.measured_apex_um);
                w.u32(m.apex_t_us);
                w.u32(m.touchdown_t_us);
                w.u32(m.liftoff_t_us);
            }
            Message::Fault(m) => {
                w.u8(m.code);
                w.u8(m.valve);
                w.u32(m.t_us);
                w.u16(m.detail);
            }
            Message::Ack(m) => {
                w.u8(m.acked_kind);
                w.u8(m.status);
                w.u16(m.acked_seq);
            }
        }
        debug_assert_eq!(w.at, len);
        Ok(len)
    }

    /// Decodes the payload of a frame of kind `kind`. The length must be the kind's fixed
    /// length, and enumerated fields (role, control variable, valve, fault code, ack status)
    /// must hold defined values. A hello's protocol version is left to the handshake, which
    /// can then say which version the other side speaks; reserved telemetry flag bits are
    /// ignored.
    pub fn decode(kind: u8, payload: &[u8]) -> Result<Message, MessageError> {
        let len = payload_len(kind).ok_or(MessageError::UnknownKind(kind))?;
        if payload.len() != len {
            return Err(MessageError::BadLength {
                kind,
                len: payload.len(),
            });
        }
        let bad = |offset| MessageError::BadValue { kind, offset };
        let mut r = Reader { data: payload, at: 0 };
        Ok(match kind {
            kind::HELLO => {
                let m = Hello {
                    protocol_version: r.u8(),
                    role: r.u8(),
                    software_major: r.u8(),
                    software_minor: r.u8(),
                    device_id: r.u32(),
                };
                if m.role > 1 {
                    return Err(bad(1));
                }
                Message::Hello(m)
            }
            kind::CONFIGURE => {
                let m = Configure {
                    telemetry_rate_hz: r.u16(),
                    watchdog_ms: r.u16(),
                    control_variable: r.u8(),
                    control_min: r.i32(),
                    control_max: r.i32(),
                };
                if m.control_variable > 1 {
                    return Err(bad(4));
                }
                Message::Configure(m)
            }
            kind::ARM => Message::Arm,
            kind::DISARM => Message::Disarm,
            kind::HEARTBEAT => Message::Heartbeat(Heartbeat {
                host_time_ms: r.u32(),
            }),
            kind::COMMAND => Message::Command(Command {
                hop_index: r.u16(),
                control: r.i32(),
                setpoint_um: r.i32(),
            }),
            kind::TELEMETRY => {
                let m = Telemetry {
                    t_us: r.u32(),
                    stroke_um: r.i32(),
                    body_height_um: r.i32(),
                    valve: r.u8(),
                    flags: r.u8(),
                    hop_index: r.u16(),
                };
                if m.valve > 2 {
                    return Err(bad(12));
                }
                Message::Telemetry(m)
            }
            kind::HOP => Message::Hop(Hop {
                hop_index: r.u16(),
                control: r.i32(),
                setpoint_um: r.i32(),
                measured_apex_um: r.i32(),
                apex_t_us: r.u32(),
                touchdown_t_us: r.u32(),
                liftoff_t_us: r.u32(),
            }),
            kind::FAULT => {
                let m = Fault {
                    code: r.u8(),
                    valve: r.u8(),
                    t_us: r.u32(),
                    detail: r.u16(),
                };
                if !(fault::WATCHDOG..=fault::OVERRUN).contains(&m.code) {
                    return Err(bad(0));
                }
                if m.valve > 2 {
                    return Err(bad(1));
                }
                Message::Fault(m)
            }
            _ => {
                let m = Ack {
                    acked_kind: r.u8(),
                    status: r.u8(),
                    acked_seq: r.u16(),
                };
                if m.status > status::UNKNOWN_KIND {
                    return Err(bad(1));
                }
                Message::Ack(m)
            }
        })
    }
}

/// The device's hard limits and configured clamps: every commanded value passes through here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Clamps {
    /// Hard limits of the stroke command (um) and of the duty command (ppm).
    pub stroke_um: (i32, i32),
    pub duty_ppm: (i32, i32),
}

impl Clamps {
    /// Clamps a configure message to the device's limits; returns it and whether a value changed.
    pub fn configure(&self, m: Configure) -> (Configure, bool) {
        let rate = match m.telemetry_rate_hz {
            0 => 0,
            r => r.clamp(10, 1000),
        };
        let watchdog = m.watchdog_ms.clamp(50, 2000);
        let (lo, hi) = if m.control_variable == 0 {
            self.stroke_um
        } else {
            self.duty_ppm
        };
        let mut min = m.control_min.clamp(lo, hi);
        let mut max = m.control_max.clamp(lo, hi);
        if min > max {
            core::mem::swap(&mut min, &mut max);
        }
        let out = Configure {
            telemetry_rate_hz: rate,
            watchdog_ms: watchdog,
            control_variable: m.control_variable,
            control_min: min,
            control_max: max,
        };
        (out, out != m)
    }
}

/// Clamps a command's control to the configured limits; returns it and whether it changed.
pub fn clamp_command(m: Command, config: &Configure) -> (Command, bool) {
    let control = m.control.clamp(config.control_min, config.control_max);
    (Command { control, ..m }, control != m.control)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{decode_frame, encode_frame, MAX_ENCODED};

    /// The message test vectors of docs/protocol.md: rows `| name | kind | seq | payload | frame |`
    /// in the section "Message test vectors".
    fn doc_vectors() -> Vec<(u8, u16, Vec<u8>, Vec<u8>)> {
        let doc = include_str!("../../../../docs/protocol.md");
        let section = doc
            .split("## Message test vectors")
            .nth(1)
            .expect("the doc has message test vectors");
        let hex = |s: &str| -> Vec<u8> {
            let s = s.trim().trim_matches('`');
            if s == "(empty)" {
                return Vec::new();
            }
            (0..s.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
                .collect()
        };
        section
            .lines()
            .take_while(|l| !l.starts_with("## "))
            .filter(|l| l.starts_with("| ") && l.contains('`'))
            .map(|l| {
                let cells: Vec<&str> = l.split('|').map(str::trim).collect();
                let kind = u8::from_str_radix(cells[2].trim_start_matches("0x"), 16).unwrap();
                let seq: u16 = cells[3].parse().unwrap();
                (kind, seq, hex(cells[4]), hex(cells[5]))
            })
            .collect()
    }

    #[test]
    fn documented_message_vectors_round_trip() {
        let vectors = doc_vectors();
        assert_eq!(vectors.len(), 10, "one vector per kind");
        for (kind, seq, payload, frame) in vectors {
            let message = Message::decode(kind, &payload).unwrap();
            let mut buf = [0u8; 64];
            let n = message.encode(&mut buf).unwrap();
            assert_eq!(&buf[..n], &payload[..], "kind {kind:#x}");
            let mut wire = [0u8; MAX_ENCODED];
            let m = encode_frame(kind, seq, &payload, &mut wire).unwrap();
            assert_eq!(&wire[..m], &frame[..], "kind {kind:#x}");
            let decoded = decode_frame(&frame[..frame.len() - 1]).unwrap();
            assert_eq!((decoded.kind, decoded.seq), (kind, seq));
            assert_eq!(Message::decode(kind, decoded.payload()).unwrap(), message);
        }
    }

    #[test]
    fn bad_lengths_kinds_and_values_are_rejected() {
        assert_eq!(Message::decode(0x20, &[]), Err(MessageError::UnknownKind(0x20)));
        // A fault code or an ack status that v1 does not define.
        for code in [0u8, 5, 7, 255] {
            let payload = [code, 2, 0xa0, 0x25, 0x26, 0x00, 0xcb, 0x00];
            assert_eq!(
                Message::decode(kind::FAULT, &payload),
                Err(MessageError::BadValue {
                    kind: kind::FAULT,
                    offset: 0
                })
            );
        }
        assert_eq!(
            Message::decode(kind::ACK, &[7, 6, 4, 0]),
            Err(MessageError::BadValue {
                kind: kind::ACK,
                offset: 1
            })
        );
        assert!(Message::decode(kind::ACK, &[7, 5, 4, 0]).is_ok());
        assert_eq!(
            Message::decode(kind::ACK, &[1, 2, 3]),
            Err(MessageError::BadLength {
                kind: kind::ACK,
                len: 3
            })
        );
        let mut t = [0u8; 16];
        t[12] = 3;
        assert!(matches!(
            Message::decode(kind::TELEMETRY, &t),
            Err(MessageError::BadValue { .. })
        ));
        let mut small = [0u8; 4];
        assert_eq!(
            Message::Hop(Hop {
                hop_index: 0,
                control: 0,
                setpoint_um: 0,
                measured_apex_um: 0,
                apex_t_us: 0,
                touchdown_t_us: 0,
                liftoff_t_us: 0
            })
            .encode(&mut small),
            Err(MessageError::BufferTooSmall)
        );
    }

    #[test]
    fn clamps_bound_every_commanded_value() {
        let clamps = Clamps {
            stroke_um: (120_000, 145_000),
            duty_ppm: (0, 1_000_000),
        };
        let (c, changed) = clamps.configure(Configure {
            telemetry_rate_hz: 5000,
            watchdog_ms: 1,
            control_variable: 0,
            control_min: 150_000,
            control_max: 0,
        });
        assert!(changed);
        assert_eq!((c.telemetry_rate_hz, c.watchdog_ms), (1000, 50));
        assert_eq!((c.control_min, c.control_max), (120_000, 145_000));
        let (cmd, clamped) = clamp_command(
            Command {
                hop_index: 3,
                control: 200_000,
                setpoint_um: 0,
            },
            &c,
        );
        assert!(clamped);
        assert_eq!(cmd.control, 145_000);
    }
}

//! The frame decoder fuzzed: random bytes and mutated frames never panic, and every packet is
//! either a valid frame or counted as rejected.

use hopper_core::protocol::{encode_frame, FrameDecoder, MAX_PAYLOAD};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic_and_are_counted(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let mut decoder = FrameDecoder::default();
        let mut yielded = 0u64;
        for &b in &bytes {
            if decoder.push(b).is_some() {
                yielded += 1;
            }
        }
        prop_assert_eq!(decoder.good + decoder.bad, yielded);
    }

    #[test]
    fn single_byte_corruptions_never_pass_as_the_original(
        kind in any::<u8>(), seq in any::<u16>(), payload in proptest::collection::vec(any::<u8>(), 0..MAX_PAYLOAD),
        index in any::<prop::sample::Index>(), flip in 1u8..=255,
    ) {
        let mut out = [0u8; 128];
        let n = encode_frame(kind, seq, &payload, &mut out).unwrap();
        let mut wire = out[..n].to_vec();
        let i = index.index(n - 1); // never the delimiter
        wire[i] ^= flip;
        let mut decoder = FrameDecoder::default();
        for &b in &wire {
            if let Some(Ok(frame)) = decoder.push(b) {
                prop_assert!(!(frame.kind == kind && frame.seq == seq && frame.payload() == payload.as_slice()));
            }
        }
    }
}

/// A million random bytes through one decoder (the fuzzing budget, in one stream).
#[test]
fn a_million_random_bytes() {
    let mut state: u64 = 0x2545_F491_4F6C_DD1D;
    let mut decoder = FrameDecoder::default();
    let mut yielded = 0u64;
    for _ in 0..1_000_000 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        // Bias toward delimiters so that many packets end.
        let byte = if state % 37 == 0 { 0 } else { (state >> 32) as u8 };
        if decoder.push(byte).is_some() {
            yielded += 1;
        }
    }
    assert_eq!(decoder.good + decoder.bad, yielded);
    assert!(yielded > 10_000);
}

/// The test vectors of `docs/protocol.md`, checked against the Rust codec.
#[test]
fn documented_test_vectors() {
    let doc = include_str!("../../../docs/protocol.md");
    let hex = |s: &str| -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    };
    let mut checked = 0;
    for line in doc.lines().filter(|l| l.starts_with("| 0x")) {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() < 6 || !cells[4].starts_with('`') {
            continue; // the message-kind table
        }
        let kind = u8::from_str_radix(cells[1].trim_start_matches("0x"), 16).unwrap();
        let seq = match cells[2].strip_prefix("0x") {
            Some(h) => u16::from_str_radix(h, 16).unwrap(),
            None => cells[2].parse().unwrap(),
        };
        let payload = if cells[3] == "(empty)" {
            Vec::new()
        } else {
            hex(cells[3].trim_matches('`'))
        };
        let frame = hex(cells[4].trim_matches('`'));
        let mut out = [0u8; 128];
        let n = encode_frame(kind, seq, &payload, &mut out).unwrap();
        assert_eq!(&out[..n], frame.as_slice(), "{line}");
        let mut decoder = FrameDecoder::default();
        let decoded: Vec<_> = frame.iter().filter_map(|&b| decoder.push(b)).collect();
        let f = decoded[0].unwrap();
        assert_eq!((f.kind, f.seq, f.payload()), (kind, seq, payload.as_slice()));
        checked += 1;
    }
    assert_eq!(checked, 4);
}

/// A million random (kind, payload) pairs through the message decoder: no panic; every accepted
/// payload has its kind's fixed length and re-encodes to the same bytes.
#[test]
fn a_million_random_message_payloads() {
    use hopper_core::protocol::{payload_len, Message, MessageError};
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let (mut accepted, mut rejected) = (0u64, 0u64);
    let mut payload = [0u8; MAX_PAYLOAD];
    for _ in 0..1_000_000 {
        let r = next();
        // Mostly v1 kinds, with lengths near the right one, and some kinds outside v1.
        let kind = if r % 16 == 0 {
            (r >> 8) as u8
        } else {
            (r % 10) as u8 + 1
        };
        let nominal = payload_len(kind).unwrap_or(8);
        let len = if r % 4 == 0 {
            ((r >> 16) % (MAX_PAYLOAD as u64 + 1)) as usize
        } else {
            nominal
        };
        for chunk in payload[..len].chunks_mut(8) {
            let bytes = next().to_le_bytes();
            chunk.copy_from_slice(&bytes[..chunk.len()]);
        }
        match Message::decode(kind, &payload[..len]) {
            Ok(message) => {
                accepted += 1;
                assert_eq!(message.kind(), kind);
                let mut out = [0u8; MAX_PAYLOAD];
                let n = message.encode(&mut out).unwrap();
                assert_eq!(&out[..n], &payload[..len]);
            }
            Err(MessageError::BufferTooSmall) => panic!("decode never reports a buffer"),
            Err(_) => rejected += 1,
        }
    }
    assert!(accepted > 100_000 && rejected > 100_000, "{accepted} {rejected}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, ..ProptestConfig::default() })]

    /// Random frames through the whole receive path (framing, then the message decoder).
    #[test]
    fn random_frames_decode_to_messages_or_are_rejected(
        kind in 0u8..=12, seq in any::<u16>(), payload in proptest::collection::vec(any::<u8>(), 0..=32),
    ) {
        use hopper_core::protocol::{payload_len, Message, MessageError};
        let mut out = [0u8; 128];
        let n = encode_frame(kind, seq, &payload, &mut out).unwrap();
        let mut decoder = FrameDecoder::default();
        let frame = out[..n].iter().find_map(|&b| decoder.push(b)).unwrap().unwrap();
        match Message::decode(frame.kind, frame.payload()) {
            Ok(m) => prop_assert_eq!(Some(payload.len()), payload_len(m.kind())),
            Err(MessageError::BadValue { .. }) => prop_assert_eq!(payload_len(kind), Some(payload.len())),
            Err(_) => prop_assert_ne!(payload_len(kind), Some(payload.len())),
        }
    }
}

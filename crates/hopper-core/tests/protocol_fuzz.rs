//! The frame decoder fuzzed: random bytes and mutated frames never panic, every packet is
//! yielded once, and random packets are rejected.

use hopper_core::protocol::{encode_frame, FrameDecoder, MAX_ENCODED, MAX_PAYLOAD};
use proptest::prelude::*;
use proptest::test_runner::RngSeed;

/// The packets in `bytes`: runs of non-zero bytes ended by a 0x00 delimiter (an unterminated
/// tail is no packet yet; back-to-back delimiters are an idle line).
fn terminated_packets(bytes: &[u8]) -> u64 {
    let mut packets = 0;
    let mut run = 0usize;
    for &b in bytes {
        if b == 0 {
            packets += u64::from(run > 0);
            run = 0;
        } else {
            run += 1;
        }
    }
    packets
}

proptest! {
    // A fixed seed: a random packet passes the CRC-16 and the version byte with probability
    // about 2^-24, so `good == 0` is checked on a fixed, reproducible set of inputs.
    #![proptest_config(ProptestConfig {
        cases: 20_000,
        rng_seed: RngSeed::Fixed(0x5EED_F00D),
        ..ProptestConfig::default()
    })]

    #[test]
    fn random_bytes_never_panic_and_are_counted(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let mut decoder = FrameDecoder::default();
        let mut yielded = 0u64;
        for &b in &bytes {
            if decoder.push(b).is_some() {
                yielded += 1;
            }
        }
        prop_assert_eq!(yielded, terminated_packets(&bytes));
        prop_assert_eq!(decoder.good, 0);
        prop_assert_eq!(decoder.bad, yielded);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, ..ProptestConfig::default() })]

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
    let mut bytes = Vec::with_capacity(1_000_000);
    for _ in 0..1_000_000 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        // Bias toward delimiters so that many packets end.
        let byte = if state % 37 == 0 { 0 } else { (state >> 32) as u8 };
        bytes.push(byte);
        if decoder.push(byte).is_some() {
            yielded += 1;
        }
    }
    // The stream is fixed by its seed, so a packet passing by chance (about 2^-24 each, over
    // some 27,000 packets) cannot make this flake: the result is the same on every run.
    assert_eq!(yielded, terminated_packets(&bytes));
    assert_eq!((decoder.good, decoder.bad), (0, yielded));
    assert!(yielded > 10_000);
}

/// Well-formed packets (valid COBS, v1 header, random payload) whose CRC is wrong by a random
/// non-zero pattern are all rejected as `BadCrc`; the same packets with their CRC put right
/// all decode, so nothing but the CRC rejects them (no chance involved: the CRC is never right).
#[test]
fn well_formed_packets_with_a_wrong_crc_are_all_rejected() {
    use hopper_core::protocol::{cobs_encode, crc16_ccitt_false, FrameError, PROTOCOL_VERSION};
    let mut state: u64 = 0xD1B5_4A32_D192_ED03;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let packets = 20_000u64;
    let mut wrong = FrameDecoder::default();
    let mut right = FrameDecoder::default();
    for _ in 0..packets {
        let r = next();
        let len = (r % (MAX_PAYLOAD as u64 + 1)) as usize;
        let mut raw = vec![PROTOCOL_VERSION];
        raw.extend((0..3 + len).map(|_| (next() >> 24) as u8));
        let crc = crc16_ccitt_false(&raw);
        let error = ((r >> 16) as u16).max(1);
        for (decoder, crc, wants) in [(&mut wrong, crc ^ error, false), (&mut right, crc, true)] {
            let mut packet = raw.clone();
            packet.extend(crc.to_le_bytes());
            let mut wire = [0u8; MAX_ENCODED];
            let n = cobs_encode(&packet, &mut wire).unwrap();
            let results: Vec<_> = wire[..=n].iter().filter_map(|&b| decoder.push(b)).collect();
            assert_eq!(results.len(), 1);
            if wants {
                assert!(results[0].is_ok(), "{:?}", results[0]);
            } else {
                assert_eq!(results[0], Err(FrameError::BadCrc));
            }
        }
    }
    assert_eq!((wrong.good, wrong.bad), (0, packets));
    assert_eq!((right.good, right.bad), (packets, 0));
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

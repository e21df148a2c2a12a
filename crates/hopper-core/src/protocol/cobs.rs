//! Consistent Overhead Byte Stuffing: removes every 0x00 from a packet (one byte of overhead per
//! 254), so that 0x00 can delimit frames.

/// The largest encoded size of `len` bytes (without the delimiter).
pub const fn cobs_max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Encodes `input` into `out` (at least `cobs_max_encoded_len(input.len())` bytes); returns the
/// encoded length, or None if `out` is too small.
pub fn cobs_encode(input: &[u8], out: &mut [u8]) -> Option<usize> {
    if out.len() < cobs_max_encoded_len(input.len()) {
        return None;
    }
    let mut code_index = 0;
    let mut write = 1;
    let mut code: u8 = 1;
    for &byte in input {
        if byte == 0 {
            out[code_index] = code;
            code_index = write;
            write += 1;
            code = 1;
        } else {
            out[write] = byte;
            write += 1;
            code += 1;
            if code == 0xFF {
                out[code_index] = code;
                code_index = write;
                write += 1;
                code = 1;
            }
        }
    }
    out[code_index] = code;
    Some(write)
}

/// Decodes a COBS packet (without its delimiter) into `out`; returns the decoded length, or None
/// if the packet is malformed (a zero byte, a code running past the end) or `out` is too small.
pub fn cobs_decode(input: &[u8], out: &mut [u8]) -> Option<usize> {
    let mut read = 0;
    let mut write = 0;
    while read < input.len() {
        let code = input[read];
        if code == 0 {
            return None;
        }
        read += 1;
        let run = usize::from(code) - 1;
        if read + run > input.len() || write + run > out.len() {
            return None;
        }
        for &byte in &input[read..read + run] {
            if byte == 0 {
                return None;
            }
        }
        out[write..write + run].copy_from_slice(&input[read..read + run]);
        write += run;
        read += run;
        if code != 0xFF && read < input.len() {
            if write >= out.len() {
                return None;
            }
            out[write] = 0;
            write += 1;
        }
    }
    Some(write)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(data: &[u8]) -> Vec<u8> {
        let mut enc = vec![0u8; cobs_max_encoded_len(data.len())];
        let n = cobs_encode(data, &mut enc).unwrap();
        assert!(!enc[..n].contains(&0));
        let mut dec = vec![0u8; data.len() + 1];
        let m = cobs_decode(&enc[..n], &mut dec).unwrap();
        dec.truncate(m);
        enc.truncate(n);
        assert_eq!(dec, data);
        enc
    }

    #[test]
    fn known_vectors() {
        // From the COBS paper / Wikipedia examples.
        assert_eq!(round_trip(&[0x00]), [0x01, 0x01]);
        assert_eq!(round_trip(&[0x00, 0x00]), [0x01, 0x01, 0x01]);
        assert_eq!(
            round_trip(&[0x11, 0x22, 0x00, 0x33]),
            [0x03, 0x11, 0x22, 0x02, 0x33]
        );
        assert_eq!(
            round_trip(&[0x11, 0x00, 0x00, 0x00]),
            [0x02, 0x11, 0x01, 0x01, 0x01]
        );
        let run: Vec<u8> = (1..=254).collect();
        let enc = round_trip(&run);
        assert_eq!(enc[0], 0xFF);
        assert_eq!(enc.len(), 256);
    }

    #[test]
    fn malformed_packets_are_rejected() {
        let mut out = [0u8; 16];
        assert_eq!(cobs_decode(&[0x05, 0x11], &mut out), None);
        assert_eq!(cobs_decode(&[0x02, 0x00], &mut out), None);
        assert_eq!(cobs_decode(&[0x00], &mut out), None);
    }
}

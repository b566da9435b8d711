//! RFC 3284 §2 integers: base-128, most significant group first, high bit set on every byte
//! but the last.

/// Result of reading one integer from a byte slice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Varint {
    /// The integer and the number of bytes it took.
    Complete(u64, usize),
    /// The slice ended before the integer did; more input may complete it.
    Partial,
    /// The integer does not fit in 64 bits (or has more than 10 bytes).
    Overflow,
}

/// Reads one integer from the start of `input`.
///
/// Ten bytes are enough for any `u64`; a longer run of continuation bytes is an overflow,
/// so a hostile stream of `0x80` bytes cannot keep the reader busy.
#[inline]
pub(crate) fn read(input: &[u8]) -> Varint {
    let mut value: u64 = 0;
    for (i, &byte) in input.iter().enumerate().take(10) {
        if value > (u64::MAX >> 7) {
            return Varint::Overflow;
        }
        value = (value << 7) | u64::from(byte & 0x7f);
        if byte & 0x80 == 0 {
            return Varint::Complete(value, i + 1);
        }
    }
    if input.len() >= 10 { Varint::Overflow } else { Varint::Partial }
}

/// A varint of up to four bytes from `word` (its bytes in little-endian order), without a
/// branch on its length: `None` when it is longer.
#[inline(always)]
pub(crate) fn read4(word: u32) -> Option<(u64, usize)> {
    let ends = !word & 0x8080_8080;
    if ends == 0 {
        return None;
    }
    let n = (ends.trailing_zeros() / 8 + 1) as usize;
    // The first byte is the most significant group: gather the four 7-bit groups of the
    // big-endian word into 28 bits, then drop the groups past the integer's end.
    let x = word.swap_bytes() & 0x7f7f_7f7f;
    let all = (x & 0x7f) | (x >> 1 & 0x3f80) | (x >> 2 & 0x1f_c000) | (x >> 3 & 0xfe0_0000);
    Some((u64::from(all >> (28 - 7 * n as u32)), n))
}

/// Number of bytes `value` takes when written.
#[inline]
pub(crate) fn len(value: u64) -> usize {
    let bits = 64 - (value | 1).leading_zeros() as usize;
    bits.div_ceil(7)
}

/// Appends `value` to `out`.
#[inline]
pub(crate) fn write(out: &mut Vec<u8>, value: u64) {
    let n = len(value);
    for i in (0..n).rev() {
        let group = ((value >> (7 * i)) & 0x7f) as u8;
        out.push(if i == 0 { group } else { group | 0x80 });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc_example_123456789() {
        let mut out = Vec::new();
        write(&mut out, 123_456_789);
        assert_eq!(out, [0xBA, 0xEF, 0x9A, 0x15]);
        assert_eq!(read(&out), Varint::Complete(123_456_789, 4));
    }

    #[test]
    fn round_trips_edges() {
        for value in [0, 1, 127, 128, 16_383, 16_384, u64::from(u32::MAX), u64::MAX] {
            let mut out = Vec::new();
            write(&mut out, value);
            assert_eq!(out.len(), len(value));
            assert_eq!(read(&out), Varint::Complete(value, out.len()));
        }
    }

    #[test]
    fn unterminated_is_partial_then_overflow() {
        assert_eq!(read(&[0x80, 0x80]), Varint::Partial);
        assert_eq!(read(&[]), Varint::Partial);
        assert_eq!(read(&[0x80; 10]), Varint::Overflow);
        assert_eq!(read(&[0xFF; 11]), Varint::Overflow);
    }

    #[test]
    fn four_byte_reads_agree_with_the_general_reader() {
        for value in [0u64, 1, 127, 128, 300, 16_383, 16_384, 2_097_151, 2_097_152, (1 << 28) - 1, 1 << 28] {
            let mut out = Vec::new();
            write(&mut out, value);
            let n = out.len();
            out.extend_from_slice(&[0xAB; 4]);
            let word = u32::from_le_bytes(out[..4].try_into().unwrap());
            let expected = (n <= 4).then_some((value, n));
            assert_eq!(read4(word), expected, "{value}");
        }
    }

    #[test]
    fn beyond_64_bits_is_overflow() {
        // 2^64 needs 65 bits.
        assert_eq!(read(&[0x82, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x00]), Varint::Overflow);
    }
}

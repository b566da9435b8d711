//! The decoding loop for the windows nearly every encoder writes: the default code table
//! (RFC 3284 §5.6) with the three sections apart (not open-vcdiff's interleaved form).
//!
//! The general interpreter (`decoder::execute`) reads any code table, so each opcode costs
//! a lookup of two instruction types and a branch on each. The default table has one shape:
//! an optional ADD or RUN, an optional COPY, and for its last nine opcodes a one-byte ADD after
//! the COPY. This loop executes that shape while every section and the target have room for
//! its fixed-size moves: a short ADD is one 16-byte move whether or not the opcode has one
//! (bytes past the ADD are rewritten by what follows, as in the general loop), and the
//! address of a COPY is decoded and its cache updated without a branch on the mode. Measured
//! with callgrind on bunny 090→100 (2.37 MB of output, 225,000 opcodes): see the README's
//! figures. The last bytes of each section, and windows of other tables, go to the general
//! interpreter, which continues from where this loop stopped.

use super::address_cache::{AddressCache, DEFAULT_SAME_SLOTS};
use super::decoder::copy;
use super::error::DecodeError;
use super::varint::{self, Varint, read4};

/// One opcode of the default table, as this loop executes it. Eight bytes, so that the
/// table is indexed by a shift.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(C, align(8))]
struct Op {
    /// Size of the leading ADD when it takes the 16-byte move (0 when there is none).
    lead: u8,
    /// How the leading instruction runs: the 16-byte move of `lead` bytes, or the checked
    /// path for a RUN and for an ADD whose size is read from the instruction section
    /// (opcodes 0 and 1) or is 17 (opcode 18).
    leading: Lead,
    /// Whether a COPY follows, its size (0: read from the instruction section) and mode.
    copy: bool,
    copy_size: u8,
    mode: u8,
    /// Bytes of the ADD after the COPY (opcodes 247–255: one; else none).
    tail: u8,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Lead {
    /// The 16-byte move (of no bytes, when the opcode has no leading ADD).
    Fast,
    Run,
    /// An ADD of this size (0: read from the instruction section).
    Add(u8),
}

const NONE: Op = Op { lead: 0, leading: Lead::Fast, copy: false, copy_size: 0, mode: 0, tail: 0 };

/// The default table (§5.6) in this loop's terms, in the order `code_table::build_default`
/// lists it; a test checks the two agree opcode by opcode.
const OPS: [Op; 256] = build();

const fn build() -> [Op; 256] {
    let mut ops = [NONE; 256];
    ops[0] = Op { leading: Lead::Run, ..NONE };
    ops[1] = Op { leading: Lead::Add(0), ..NONE };
    let mut size = 1;
    while size <= 16 {
        ops[1 + size] = Op { lead: size as u8, ..NONE };
        size += 1;
    }
    ops[18] = Op { leading: Lead::Add(17), ..NONE };
    let mut i = 19;
    let mut mode = 0;
    while mode < 9 {
        ops[i] = Op { copy: true, copy_size: 0, mode, ..NONE };
        i += 1;
        let mut size = 4;
        while size <= 18 {
            ops[i] = Op { copy: true, copy_size: size, mode, ..NONE };
            i += 1;
            size += 1;
        }
        mode += 1;
    }
    let mut mode = 0;
    while mode < 9 {
        let mut add = 1;
        while add <= 4 {
            let (mut copy, last) = if mode < 6 { (4, 6) } else { (4, 4) };
            while copy <= last {
                ops[i] = Op { lead: add, copy: true, copy_size: copy, mode, ..NONE };
                i += 1;
                copy += 1;
            }
            add += 1;
        }
        mode += 1;
    }
    let mut mode = 0;
    while mode < 9 {
        ops[i] = Op { copy: true, copy_size: 4, mode, tail: 1, ..NONE };
        i += 1;
        mode += 1;
    }
    ops
}

/// Where the loop stopped in each section and in the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct Position {
    pub(crate) inst: usize,
    pub(crate) data: usize,
    pub(crate) addr: usize,
    pub(crate) out: usize,
}

/// Room the loop needs at the top of each opcode: an opcode and a size of up to four bytes;
/// a 16-byte ADD move; four bytes of address; two 16-byte moves into the target (the lead
/// ADD's, then the COPY's from at most 16 bytes further).
const INST_ROOM: usize = 5;
const DATA_ROOM: usize = 16;
const ADDR_ROOM: usize = 4;
const OUT_ROOM: usize = 32;
const SHORT: usize = 16;

/// The four bytes at `bytes[at..]` as one load, or bytes that read as an unfinished varint
/// where fewer are left.
#[inline(always)]
fn word_at(bytes: &[u8], at: usize) -> u32 {
    match bytes.get(at..at.wrapping_add(4)) {
        Some(four) => u32::from_le_bytes(four.try_into().unwrap_or([0x80; 4])),
        None => u32::MAX,
    }
}

/// A size or address integer at `bytes[*at..]`, any length.
#[inline(always)]
fn integer(bytes: &[u8], at: &mut usize) -> Result<u64, DecodeError> {
    if let Some((v, n)) = read4(word_at(bytes, *at)) {
        *at += n;
        return Ok(v);
    }
    match varint::read(bytes.get(*at..).unwrap_or(&[])) {
        Varint::Complete(v, n) => {
            *at += n;
            Ok(v)
        }
        Varint::Partial => Err(DecodeError::SectionOverrun),
        Varint::Overflow => Err(DecodeError::IntegerOverflow),
    }
}

#[inline(always)]
fn size(v: u64) -> Result<usize, DecodeError> {
    usize::try_from(v).map_err(|_| DecodeError::TargetLengthMismatch)
}

/// Executes opcodes of the default table from the start of a window's sections while they
/// and `target` have room, updating `cache` as the general interpreter would; returns where
/// it stopped. A cache of other sizes than the default table's is left to the general
/// interpreter: nothing is done.
pub(crate) fn run(
    cache: &mut AddressCache,
    segment: &[u8],
    target: &mut [u8],
    [inst, data, addrs]: [&[u8]; 3],
) -> Result<Position, DecodeError> {
    let Some((bases, next_slot, same)) = cache.default_parts() else {
        return Ok(Position::default());
    };
    // The near cache and its next slot live in locals for the loop, and go back at the end.
    let mut near = [bases[2], bases[3], bases[4], bases[5]];
    let mut next = *next_slot - 2;
    let (mut ip, mut dp, mut ap, mut out) = (0usize, 0usize, 0usize, 0usize);
    let seg_len = segment.len();
    let target_len = target.len();
    while ip + INST_ROOM <= inst.len()
        && dp + DATA_ROOM <= data.len()
        && ap + ADDR_ROOM <= addrs.len()
        && out + OUT_ROOM <= target_len
    {
        let op = OPS[usize::from(inst[ip])];
        ip += 1;
        match op.leading {
            Lead::Fast => {
                let n = usize::from(op.lead);
                // The room the loop keeps makes both chunks exist; the sized copy is for form.
                match (
                    target.get_mut(out..).and_then(<[u8]>::first_chunk_mut::<SHORT>),
                    data.get(dp..).and_then(<[u8]>::first_chunk::<SHORT>),
                ) {
                    (Some(to), Some(from)) => *to = *from,
                    _ => target[out..out + n].copy_from_slice(&data[dp..dp + n]),
                }
                out += n;
                dp += n;
            }
            Lead::Run => {
                let n = size(integer(inst, &mut ip)?)?;
                let end = out.checked_add(n).filter(|&e| e <= target_len).ok_or(DecodeError::TargetLengthMismatch)?;
                let b = *data.get(dp).ok_or(DecodeError::SectionOverrun)?;
                dp += 1;
                target[out..end].fill(b);
                out = end;
            }
            Lead::Add(fixed) => {
                let n = if fixed == 0 { size(integer(inst, &mut ip)?)? } else { usize::from(fixed) };
                let end = out.checked_add(n).filter(|&e| e <= target_len).ok_or(DecodeError::TargetLengthMismatch)?;
                let from = dp.checked_add(n).and_then(|e| data.get(dp..e)).ok_or(DecodeError::SectionOverrun)?;
                target[out..end].copy_from_slice(from);
                dp += n;
                out = end;
            }
        }
        if op.copy {
            let n = if op.copy_size == 0 { size(integer(inst, &mut ip)?)? } else { usize::from(op.copy_size) };
            let end = out.checked_add(n).filter(|&e| e <= target_len).ok_or(DecodeError::TargetLengthMismatch)?;
            let here = (seg_len + out) as u64;
            let mode = usize::from(op.mode);
            let word = word_at(addrs, ap);
            let is_same = mode >= 6;
            // A same-cache mode reads one byte; the others an integer, which takes the
            // general reader only when it is over four bytes (an address past 256 MiB).
            let (value, len) = match read4(word) {
                Some(v) => std::hint::select_unpredictable(is_same, (u64::from(word & 0xff), 1), v),
                None if is_same => (u64::from(word & 0xff), 1),
                None => {
                    let mut a = ap;
                    let v = integer(addrs, &mut a)?;
                    (v, a - ap)
                }
            };
            ap += len;
            // SELF adds to 0, the near modes to their slot, HERE subtracts from `here`; a
            // negative or overflowing result fails the check against `here` below.
            let base = if mode < 2 { 0 } else { near[mode.wrapping_sub(2) & 3] };
            let near_addr =
                std::hint::select_unpredictable(mode == 1, here.wrapping_sub(value), base.saturating_add(value));
            let from_same = same[(mode.saturating_sub(6) * 256 + (word & 0xff) as usize).min(DEFAULT_SAME_SLOTS - 1)];
            let addr = std::hint::select_unpredictable(is_same, from_same, near_addr);
            if addr >= here {
                return Err(DecodeError::InvalidAddress);
            }
            near[next] = addr;
            next = (next + 1) & 3;
            same[(addr % DEFAULT_SAME_SLOTS as u64) as usize] = addr;
            // Sixteen bytes from the segment or from what was written, whichever holds the
            // address (a coin toss, so chosen without a branch), when they lie wholly in it.
            let (done, rest) = target.split_at_mut(out);
            let in_segment = addr < seg_len as u64;
            let (buf, at): (&[u8], u64) = std::hint::select_unpredictable(
                in_segment,
                (segment, addr),
                (&*done, addr.wrapping_sub(seg_len as u64)),
            );
            let from = usize::try_from(at).ok().and_then(|at| buf.get(at..)).and_then(<[u8]>::first_chunk::<SHORT>);
            match (from, rest.first_chunk_mut::<SHORT>()) {
                (Some(from), Some(to)) if n <= SHORT => *to = *from,
                _ => copy(segment, target, addr, out, n)?,
            }
            out = end;
        }
        if op.tail != 0 {
            // Checked in the general interpreter's order: the target's room, then the data.
            let slot = target.get_mut(out).ok_or(DecodeError::TargetLengthMismatch)?;
            *slot = *data.get(dp).ok_or(DecodeError::SectionOverrun)?;
            dp += 1;
            out += 1;
        }
    }
    bases[2..].copy_from_slice(&near);
    *next_slot = next + 2;
    Ok(Position { inst: ip, data: dp, addr: ap, out })
}

#[cfg(test)]
mod tests {
    use super::super::code_table::{ADD, COPY, CodeTable, NOOP, RUN};
    use super::*;

    #[test]
    fn ops_follow_the_default_table() {
        for (op, e) in CodeTable::default_table().entries.iter().enumerate() {
            let o = OPS[op];
            let (lead_inst, lead_size) = if e.inst1 == COPY { (NOOP, 0) } else { (e.inst1, e.size1) };
            match (lead_inst, o.leading) {
                (NOOP, Lead::Fast) => assert_eq!(o.lead, 0, "opcode {op}"),
                (RUN, Lead::Run) => assert_eq!(lead_size, 0, "opcode {op}"),
                (ADD, Lead::Fast) => {
                    assert_eq!((o.lead, lead_size > 0 && lead_size <= 16), (lead_size, true), "opcode {op}")
                }
                (ADD, Lead::Add(n)) => assert_eq!(n, lead_size, "opcode {op}"),
                other => panic!("opcode {op}: {other:?}"),
            }
            let copy = [(e.inst1, e.size1, e.mode1), (e.inst2, e.size2, e.mode2)].into_iter().find(|c| c.0 == COPY);
            match copy {
                Some((_, s, m)) => assert_eq!((o.copy, o.copy_size, o.mode), (true, s, m), "opcode {op}"),
                None => assert!(!o.copy, "opcode {op}"),
            }
            let tail = if e.inst1 == COPY && e.inst2 == ADD { e.size2 } else { 0 };
            assert_eq!(o.tail, tail, "opcode {op}");
        }
    }
}

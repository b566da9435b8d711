//! Level 1: a greedy parse with one probe of each index per position, in the manner of LZ4
//! and zstd's fast strategy. Each position tries the continuations of the last two copies,
//! then one bucket (four positions, one cache line) of an index of the source and one slot of
//! an index of the target written so far, and takes the candidate that saves the most bytes
//! once its address is priced. Against the row indexes of the higher levels (32 deep at level
//! 2) this gives up the deep searches the number-heavy `point` texts reward, for one cache
//! miss per position: measured on the LOD corpus, twice level 2's speed for deltas about
//! 10 % larger (README, "Figures").

use super::address_cache::AddressCache;
use super::encoder::extend_backwards;
use super::matcher::{MIN_MATCH, Match, common_prefix, copy_cost};
use super::writer::SectionWriter;

/// Bytes hashed per position. Shorter keys find more of the short matches these texts have
/// but fill the one slot a key gets with unrelated positions.
const KEY_LEN: usize = 8;

/// Bits of the target index: 64 KiB, so that it stays in the cache; it remembers recent
/// positions, whose addresses are the cheap ones.
const TARGET_BITS: u32 = 14;

/// A match at least this long (from repeating an earlier copy) is taken without probing.
const NICE_LEN: usize = 32;

/// Positions per bucket of the source index: 16 bytes, within one cache line. Measured on the
/// worst pair (bunny 090→100 `point`): two ways gave 1.152 × xdelta3 -9's size against four
/// ways' 1.082, and keeping any four positions rather than the newest four, 1.079 against 1.031.
const WAYS: usize = 4;

const PRIME: u64 = 0x9E37_79B9_7F4A_7C15;

#[inline(always)]
fn read8(b: &[u8], i: usize) -> u64 {
    u64::from_le_bytes(b[i..i + 8].try_into().unwrap_or([0; 8]))
}

/// A hash index of 32-bit slots, each holding a position (plus one) in the low bits and, in
/// the bits the position does not need, more of the key's hash, which rejects most unrelated
/// positions without touching their bytes. The source's is read in buckets of [`WAYS`]
/// slots; the target's one slot at a time.
#[derive(Debug, Clone)]
pub(crate) struct DirectIndex {
    slots: Vec<u32>,
    shift: u32,
    pos_mask: u32,
}

impl DirectIndex {
    /// An empty index of `2^bits` slots for positions below `len`.
    fn new(len: usize, bits: u32) -> DirectIndex {
        let pos_bits = 64 - (len as u64 + 1).leading_zeros();
        DirectIndex {
            slots: vec![0; 1 << bits],
            shift: 64 - bits,
            pos_mask: if pos_bits >= 32 { u32::MAX } else { (1u32 << pos_bits) - 1 },
        }
    }

    /// Indexes every position of `b` in buckets of [`WAYS`], between one and two slots per
    /// position; a bucket keeps the newest positions that hash to it.
    #[inline(never)] // called once per segment; kept apart so profiles can tell it from the parse
    pub(crate) fn build(b: &[u8]) -> DirectIndex {
        let bits = (b.len().max(1) as u64).next_power_of_two().trailing_zeros().clamp(10, 24);
        let mut index = DirectIndex::new(b.len(), bits);
        // Walking backwards, a bucket keeps the first `WAYS` positions it meets: the newest.
        // A byte per bucket counts them (a table that stays in the cache), so that an
        // insertion stores to the large table without reading it.
        let mut kept = vec![0u8; index.slots.len() / WAYS];
        // Masks the compiler cannot see through are spelled out, so that the loop carries no
        // bounds checks: both tables have a power-of-two length.
        let (bucket_mask, slot_mask) = (kept.len() - 1, index.slots.len() - 1);
        for i in (0..b.len().saturating_sub(KEY_LEN - 1)).rev() {
            let (slot, check) = index.hash(read8(b, i));
            let bucket = (slot / WAYS) & bucket_mask;
            let k = kept[bucket];
            if usize::from(k) < WAYS {
                kept[bucket] = k + 1;
                index.slots[(bucket * WAYS + usize::from(k)) & slot_mask] = check | (i as u32 + 1);
            }
        }
        index
    }

    /// Stores position `i` in `slot`, with its key's check bits.
    #[inline(always)]
    fn put(&mut self, slot: usize, check: u32, i: usize) {
        self.slots[slot] = check | (i as u32 + 1);
    }

    /// Slot number and check bits (outside `pos_mask`, top bit set) of a key.
    #[inline(always)]
    fn hash(&self, key: u64) -> (usize, u32) {
        let h = key.wrapping_mul(PRIME);
        let check = ((h << (64 - self.shift)) >> 32) as u32 | 1 << 31;
        ((h >> self.shift) as usize, check & !self.pos_mask)
    }

    /// The indexed position whose key probably equals `key`.
    #[inline(always)]
    fn get(&self, slot: usize, check: u32) -> Option<usize> {
        let s = self.slots[slot];
        ((s ^ check) & !self.pos_mask == 0).then(|| (s & self.pos_mask) as usize - 1)
    }
}

/// Weighs a copy of `len` bytes from `addr`, written at `here`, against the best so far.
#[inline(always)]
fn offer(best: &mut Match, len: usize, addr: u64, here: u64, cache: &AddressCache) {
    // The address is priced only when the length could win with the cheapest one.
    if len >= MIN_MATCH && len as i64 - 2 > best.gain {
        let encoded = cache.encode(addr, here);
        let gain = len as i64 - copy_cost(len, encoded.cost());
        if gain > best.gain {
            *best = Match { len, addr, gain, encoded: Some(encoded) };
        }
    }
}

/// Writes `target` as copies from `segment` (indexed by `index`) and from itself.
#[inline(never)] // once per window; kept apart so profiles can tell it from the index build
pub(crate) fn encode_window<'a>(
    writer: &mut SectionWriter<'a>,
    segment: &'a [u8],
    index: &DirectIndex,
    target: &'a [u8],
) {
    let seg_len = segment.len() as u64;
    let n = target.len();
    let mut own = DirectIndex::new(n, TARGET_BITS);
    // Displacements (`here − addr`) of the last two copies; before any, the same offset in
    // the source (0: none).
    let mut reps = [seg_len, 0];
    let mut p = 0;
    let mut literal_start = 0;
    while p + KEY_LEN <= n {
        let here = seg_len + p as u64;
        let key = read8(target, p);
        // The best copy found here so far (`gain` 0: none).
        let mut pick = Match { len: 0, addr: 0, gain: 0, encoded: None };
        for rep in reps {
            if rep != 0 && rep <= here {
                let addr = here - rep;
                offer(&mut pick, match_at(segment, target, addr, p), addr, here, &writer.cache);
            }
        }
        // The target index is keyed on 4 bytes: self-matches in these texts are short.
        let (tslot, tcheck) = own.hash(key & 0xffff_ffff);
        if pick.len < NICE_LEN {
            let (sslot, scheck) = index.hash(key);
            let bucket = sslot & !(WAYS - 1);
            for k in 0..WAYS {
                if let Some(q) = index.get(bucket + k, scheck) {
                    offer(&mut pick, common_prefix(&target[p..], &segment[q..]), q as u64, here, &writer.cache);
                }
            }
            if let Some(q) = own.get(tslot, tcheck) {
                offer(&mut pick, common_prefix(&target[p..], &target[q..]), seg_len + q as u64, here, &writer.cache);
            }
        }
        own.put(tslot, tcheck, p);
        if key == (key & 0xff).wrapping_mul(0x0101_0101_0101_0101) {
            let byte = target[p];
            let run = target[p..].iter().take_while(|&&x| x == byte).count();
            if run >= pick.len {
                writer.add(&target[literal_start..p]);
                writer.run(byte, run);
                p += run;
                literal_start = p;
                continue;
            }
        }
        if pick.gain <= 0 {
            p += 1;
            continue;
        }
        extend_backwards(&mut p, &mut pick, literal_start, segment, target);
        writer.add(&target[literal_start..p]);
        let here = seg_len + p as u64;
        debug_assert!(pick.addr >= seg_len || pick.addr + pick.len as u64 <= seg_len, "COPY across the segment's end");
        writer.copy(pick.addr, here, pick.len, pick.encoded);
        let d = here - pick.addr;
        if d != reps[0] {
            reps = [d, reps[0]];
        }
        let end = p + pick.len;
        // The positions a later repeat is most likely to start at: the match's last few.
        for i in end.saturating_sub(3).max(p + 1)..end {
            if i + KEY_LEN <= n {
                let (slot, check) = own.hash(read8(target, i) & 0xffff_ffff);
                own.put(slot, check, i);
            }
        }
        p = end;
        literal_start = p;
    }
    writer.add(&target[literal_start..]);
}

/// Length of the match of `target[p..]` at address `addr` of U (segment ‖ target), which
/// stays within the segment or within the target (RFC 3284 §3).
#[inline(always)]
fn match_at(segment: &[u8], target: &[u8], addr: u64, p: usize) -> usize {
    let seg_len = segment.len() as u64;
    let from = if addr < seg_len { &segment[addr as usize..] } else { &target[(addr - seg_len) as usize..] };
    if from.len() < MIN_MATCH || from[..MIN_MATCH] != target[p..p + MIN_MATCH] {
        return 0;
    }
    common_prefix(&target[p..], from)
}

//! Match finding: hash chains over the source segment and over the target window as it is
//! encoded, plus "repeat" candidates that continue an earlier copy. Candidates are scored by
//! the bytes they save once their address is written the cheapest way the caches allow, so a
//! slightly shorter match with a one-byte address beats a longer one with a four-byte address.

use super::address_cache::{AddressCache, EncodedAddress};

/// Shortest COPY the default code table writes with an implicit size.
pub(crate) const MIN_MATCH: usize = 4;

/// Tuning for one compression level.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tuning {
    /// Candidates examined per position in the source chain keyed on 4 bytes (short matches).
    pub(crate) source_depth: u32,
    /// Candidates examined per position in the source chain keyed on 8 bytes (long matches).
    pub(crate) long_depth: u32,
    /// Candidates examined per position in the target chain.
    pub(crate) target_depth: u32,
    /// Stop searching once a match is at least this long.
    pub(crate) nice_len: usize,
    /// How many following positions are tried before committing to a match (lazy matching).
    pub(crate) lazy: u8,
    /// Insert every position inside emitted matches into the target chain (slower, better).
    pub(crate) insert_inside_matches: bool,
    /// How many recent copy displacements are retried at each position.
    pub(crate) reps: usize,
    /// Candidates examined in the target index keyed on 8 bytes (0: no such index).
    pub(crate) target_long_depth: u32,
    /// Rows of the target indexes: small enough to stay in cache, it remembers recent positions,
    /// the ones whose addresses are cheap.
    pub(crate) target_rows: usize,
    /// Level 1: one probe per position ([`super::fast`]) instead of the row indexes.
    pub(crate) fast: bool,
}

impl Tuning {
    /// The settings of `level` (1–9) for inputs totalling `input_len` bytes. Inputs under
    /// 256 KiB always get level 8's thorough search: it costs them microseconds.
    pub(crate) fn for_level(level: u8, input_len: usize) -> Tuning {
        let level = if input_len <= 256 * 1024 { level.max(8) } else { level };
        // Measured on the LOD corpus with `examples/vcdiff_compare.rs`; see the README. What
        // pays on its number-heavy `point` texts is a deep search of the source's 8-byte index
        // (32 candidates) and indexing every target position, also inside matches. Lazy
        // matching made every level's deltas larger (by 0.5–1.6 %) and its encoding up to twice
        // as slow, so no level uses it; the knob stays for inputs where it may pay.
        let (source_depth, long_depth, target_depth, target_long_depth, nice_len, lazy, reps, target_rows) = match level
        {
            // Level 1 parses with `fast.rs`; these only fill the struct.
            0 | 1 => (0, 4, 4, 0, 32, 0, 2, 1 << 12),
            2 => (0, 32, 4, 0, 32, 0, 4, 1 << 14),
            3 => (0, 32, 8, 0, 32, 0, 4, 1 << 14),
            4 => (0, 32, 8, 8, 64, 0, 4, 1 << 14),
            5 => (0, 32, 16, 0, 64, 0, 4, 1 << 16),
            6 => (0, 64, 32, 8, 128, 0, 4, 1 << 16),
            7 => (32, 64, 32, 16, 256, 0, 4, usize::MAX),
            8 => (64, 64, 64, 32, 512, 0, 4, usize::MAX),
            _ => (128, 128, 128, 64, 1024, 0, 4, usize::MAX),
        };
        Tuning {
            source_depth,
            long_depth,
            target_depth,
            target_long_depth,
            nice_len,
            lazy,
            insert_inside_matches: level >= 2,
            reps,
            target_rows,
            fast: level <= 1,
        }
    }
}

#[inline(always)]
fn read4(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes(b[i..i + 4].try_into().unwrap_or([0; 4]))
}

/// Length of the common prefix of `a` and `b`, eight bytes at a time.
#[inline(always)]
pub(crate) fn common_prefix(a: &[u8], b: &[u8]) -> usize {
    let max = a.len().min(b.len());
    let (a, b) = (&a[..max], &b[..max]);
    let mut n = 0;
    for (x, y) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
        let diff =
            u64::from_le_bytes(x.try_into().unwrap_or([0; 8])) ^ u64::from_le_bytes(y.try_into().unwrap_or([0; 8]));
        if diff != 0 {
            return n + (diff.trailing_zeros() / 8) as usize;
        }
        n += 8;
    }
    n + a[n..].iter().zip(&b[n..]).take_while(|(x, y)| x == y).count()
}

/// A row-organised hash index: each hash selects a row of `width` recent positions, newest
/// first. A slot is 32 bits: the position (plus one) in the low bits, and in the bits the
/// position does not need, more bits of the key's hash, which filter out unrelated positions
/// before the data is touched. A lookup reads one or two cache lines; a linked hash chain
/// would instead take a cache miss per step (measured: 70 % of encode time), and 64-bit slots
/// (position and a full 32-bit check) doubled the memory each probe misses in.
#[derive(Debug, Clone)]
pub(crate) struct RowIndex {
    /// `check | (position + 1)`, zero when empty; `width` entries per row.
    slots: Vec<u32>,
    /// Slot of the newest entry in each row; empty once [`RowIndex::build`] has stored every
    /// row newest first from slot 0, so that a lookup does not take a second cache miss here.
    heads: Vec<u8>,
    row_shift: u32,
    width: usize,
    /// Bits of a slot that hold the position.
    pos_mask: u32,
    /// Bytes hashed per position: 4, or 8 for an index that should only see long matches.
    key_len: usize,
}

impl RowIndex {
    /// An empty index for a buffer of `len` bytes. `width` is rounded to a power of two in
    /// 4..=128.
    pub(crate) fn new(len: usize, key_len: usize, width: usize) -> RowIndex {
        Self::with_max_rows(len, key_len, width, usize::MAX)
    }

    /// As `new`, with at most `max_rows` rows: a table that keeps only recent positions.
    pub(crate) fn with_max_rows(len: usize, key_len: usize, width: usize, max_rows: usize) -> RowIndex {
        let width = width.clamp(4, 128).next_power_of_two();
        // About one slot per position: rows fill up only for frequent keys.
        let rows = (len / width).clamp(16, max_rows.max(16)).next_power_of_two();
        // Positions are below 1 GiB (`MAX_SPAN`), so at least one bit is left for the check.
        let pos_bits = 64 - (len as u64 + 1).leading_zeros();
        RowIndex {
            slots: vec![0; rows * width],
            heads: vec![0; rows],
            row_shift: 64 - rows.trailing_zeros(),
            width,
            pos_mask: if pos_bits >= 32 { u32::MAX } else { (1u32 << pos_bits) - 1 },
            key_len,
        }
    }

    /// Row number and check bits (outside `pos_mask`) of the key at `b[i..]`.
    #[inline(always)]
    fn hash(&self, b: &[u8], i: usize) -> (usize, u32) {
        let key = if self.key_len == 8 {
            u64::from_le_bytes(b[i..i + 8].try_into().unwrap_or([0; 8]))
        } else {
            u64::from(read4(b, i))
        };
        let h = key.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        // The row takes the top bits; the check the 32 below them.
        // The top bit is always set, so that an empty (zero) slot never matches.
        ((h >> self.row_shift) as usize, (((h << (64 - self.row_shift)) >> 32) as u32 | 1 << 31) & !self.pos_mask)
    }

    /// Whether position `i` of a buffer of `len` bytes can be indexed or looked up.
    #[inline(always)]
    fn fits(&self, i: usize, len: usize) -> bool {
        i + self.key_len <= len
    }

    /// Indexes position `i` of `b`.
    #[inline(always)]
    pub(crate) fn insert(&mut self, b: &[u8], i: usize) {
        if self.fits(i, b.len()) {
            debug_assert!(!self.heads.is_empty(), "a built index is read-only");
            let (row, check) = self.hash(b, i);
            let head = (usize::from(self.heads[row]).wrapping_sub(1)) & (self.width - 1);
            self.heads[row] = head as u8;
            self.slots[row * self.width + head] = check | (i as u32 + 1);
        }
    }

    /// Indexes every position of a buffer, keeping the newest `width` of each row (what
    /// inserting them in order would keep), stored newest first.
    pub(crate) fn build(b: &[u8], key_len: usize, width: usize) -> RowIndex {
        let mut index = RowIndex::new(b.len(), key_len, width);
        // Newest first: walk backwards and keep a row's first `width` positions. `heads`
        // counts the positions kept.
        for i in (0..b.len().saturating_sub(key_len - 1)).rev() {
            let (row, check) = index.hash(b, i);
            let kept = usize::from(index.heads[row]);
            if kept < index.width {
                index.heads[row] = kept as u8 + 1;
                index.slots[row * index.width + kept] = check | (i as u32 + 1);
            }
        }
        index.heads = Vec::new();
        index
    }

    /// Calls `f` with each indexed position whose key probably equals `b[at..]`, newest
    /// first, over at most `depth` slots; stops early when `f` returns false.
    #[inline(always)]
    fn for_each(&self, b: &[u8], at: usize, depth: usize, mut f: impl FnMut(usize) -> bool) {
        if !self.fits(at, b.len()) {
            return;
        }
        let (row, check) = self.hash(b, at);
        let base = row * self.width;
        let head = if self.heads.is_empty() { 0 } else { usize::from(self.heads[row]) };
        let mask = self.width - 1;
        let slots = &self.slots[base..base + self.width];
        let keep = !self.pos_mask;
        for k in 0..depth.min(self.width) {
            let slot = slots[(head + k) & mask];
            if slot == 0 {
                break;
            }
            if (slot ^ check) & keep == 0 && !f((slot & self.pos_mask) as usize - 1) {
                break;
            }
        }
    }
}

/// A chosen match: copy `len` bytes from address `addr` of U = segment ‖ target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Match {
    pub(crate) addr: u64,
    pub(crate) len: usize,
    /// Estimated bytes saved compared with adding the same bytes as literals.
    pub(crate) gain: i64,
    /// How `addr` is written given the caches at the time of the search (which hold until the
    /// match is written); `None` once the match was changed.
    pub(crate) encoded: Option<EncodedAddress>,
}

/// The best candidate of a search so far (`gain` 0: none).
#[derive(Clone, Copy)]
struct Best {
    gain: i64,
    len: usize,
    addr: u64,
    encoded: EncodedAddress,
}

/// Estimated cost in bytes of writing a COPY: opcode (often shared with a preceding ADD in
/// the default table, hence counted as one), explicit size when beyond the table's sizes,
/// and the address.
#[inline(always)]
pub(crate) fn copy_cost(len: usize, addr_cost: usize) -> i64 {
    let size_cost = if len <= 18 { 0 } else { super::varint::len(len as u64) };
    (1 + size_cost + addr_cost) as i64
}

/// The two indexes of a source segment, built once and shared by every window using it.
#[derive(Debug, Clone)]
pub(crate) struct SourceIndex {
    short: RowIndex,
    long: RowIndex,
    /// Level 1's index (the row indexes are then empty).
    pub(crate) direct: Option<super::fast::DirectIndex>,
}

impl SourceIndex {
    pub(crate) fn build(segment: &[u8], tuning: &Tuning) -> SourceIndex {
        if tuning.fast {
            return SourceIndex {
                short: RowIndex::build(&[], 4, 4),
                long: RowIndex::build(&[], 8, 4),
                direct: Some(super::fast::DirectIndex::build(segment)),
            };
        }
        SourceIndex {
            direct: None,
            short: RowIndex::build(
                if tuning.source_depth == 0 { &[] } else { segment },
                4,
                tuning.source_depth as usize,
            ),
            long: RowIndex::build(segment, 8, tuning.long_depth as usize),
        }
    }
}

/// The search state for one target window.
pub(crate) struct WindowMatcher<'a> {
    pub(crate) segment: &'a [u8],
    pub(crate) source_index: &'a SourceIndex,
    pub(crate) target: &'a [u8],
    /// Recent target positions by their first 4 bytes (short self-matches)...
    pub(crate) target_index: RowIndex,
    /// ...and by their first 8: in number-heavy text a 4-byte prefix such as `0.03` is so
    /// common that its row only reaches back a few hundred bytes.
    pub(crate) target_long: RowIndex,
    pub(crate) tuning: Tuning,
    /// Displacements (`here − addr`) of the most recent copies, newest first.
    pub(crate) reps: [u64; 4],
}

impl<'a> WindowMatcher<'a> {
    pub(crate) fn new(segment: &'a [u8], source_index: &'a SourceIndex, target: &'a [u8], tuning: Tuning) -> Self {
        WindowMatcher {
            segment,
            source_index,
            target,
            target_index: RowIndex::with_max_rows(target.len(), 4, tuning.target_depth as usize, tuning.target_rows),
            target_long: RowIndex::with_max_rows(
                target.len(),
                8,
                tuning.target_long_depth as usize,
                tuning.target_rows,
            ),
            tuning,
            // Before any copy, try the same offset in the source: right for files that start alike.
            reps: [segment.len() as u64, 0, 0, 0],
        }
    }

    pub(crate) fn remember(&mut self, m: &Match, p: usize) {
        let here = self.segment.len() as u64 + p as u64;
        let d = here - m.addr;
        if self.reps[0] != d {
            let keep = self.reps.iter().position(|&r| r == d).unwrap_or(3);
            self.reps.copy_within(0..keep, 1);
            self.reps[0] = d;
        }
    }

    /// Weighs a COPY of `target[p..]` from `from[q..]` (the segment, or the target before
    /// `p`), at address `addr` of U, against the best so far. A candidate is measured only if
    /// the byte where it would have to reach to win matches; its address is priced only if
    /// its length could win with the cheapest one.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)] // the hot loop's state, passed rather than re-derived
    fn consider(&self, p: usize, from: &[u8], q: usize, addr: u64, here: u64, cache: &AddressCache, best: &mut Best) {
        let t = self.target;
        // Any address costs a byte and the opcode another: to win, `len - 2 > best.gain`.
        let need = (best.gain + 3).max(MIN_MATCH as i64) as usize;
        if q + need > from.len() || p + need > t.len() || from[q + need - 1] != t[p + need - 1] {
            return;
        }
        let len = common_prefix(&t[p..], &from[q..]);
        if len < need {
            return;
        }
        let encoded = cache.encode(addr, here);
        let gain = len as i64 - copy_cost(len, encoded.cost());
        if gain > best.gain {
            *best = Best { gain, len, addr, encoded };
        }
    }

    /// As `consider`, for an address of U.
    #[inline(always)]
    fn consider_addr(&self, p: usize, addr: u64, here: u64, cache: &AddressCache, best: &mut Best) {
        let seg_len = self.segment.len() as u64;
        if addr < seg_len {
            // RFC 3284 §3: a COPY lies wholly in the segment or wholly in the target.
            self.consider(p, self.segment, addr as usize, addr, here, cache, best);
        } else {
            // Overlap is fine: the decoder copies byte by byte in order.
            self.consider(p, self.target, (addr - seg_len) as usize, addr, here, cache, best);
        }
    }

    /// The best match at target position `p`, given the caches as they stand.
    pub(crate) fn find(&self, p: usize, cache: &AddressCache) -> Option<Match> {
        if p + MIN_MATCH > self.target.len() {
            return None;
        }
        let mut best = Best { gain: 0, len: 0, addr: 0, encoded: EncodedAddress { mode: 0, value: 0, is_byte: false } };
        let seg = self.segment;
        let target = self.target;
        let seg_len = seg.len() as u64;
        let here = seg_len + p as u64;
        for &d in &self.reps[..self.tuning.reps] {
            if d != 0 && d <= here {
                self.consider_addr(p, here - d, here, cache, &mut best);
            }
        }
        let nice = self.tuning.nice_len;
        // The target first: on ties its (nearer, cheaper to repeat) candidates win, which
        // measured smaller than preferring the source's.
        let searches = [
            (&self.target_long, self.tuning.target_long_depth, target, seg_len),
            (&self.target_index, self.tuning.target_depth, target, seg_len),
            (&self.source_index.long, self.tuning.long_depth, seg, 0),
            (&self.source_index.short, self.tuning.source_depth, seg, 0),
        ];
        for (index, depth, buf, base) in searches {
            if depth == 0 || best.len >= nice {
                continue;
            }
            index.for_each(target, p, depth as usize, |q| {
                self.consider(p, buf, q, base + q as u64, here, cache, &mut best);
                best.len < nice
            });
        }
        (best.gain > 0).then_some(Match {
            addr: best.addr,
            len: best.len,
            gain: best.gain,
            encoded: Some(best.encoded),
        })
    }

    /// Indexes target position `p` for later self-matches.
    #[inline(always)]
    pub(crate) fn insert(&mut self, p: usize) {
        self.target_index.insert(self.target, p);
        if self.tuning.target_long_depth > 0 {
            self.target_long.insert(self.target, p);
        }
    }
}

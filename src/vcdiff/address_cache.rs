//! The near and same address caches (RFC 3284 §5.1–§5.3), shared by encoder and decoder so
//! that both update them identically.

/// Address mode numbers (§5.3); near modes follow `HERE`, same modes follow the near ones.
pub(crate) const MODE_SELF: u8 = 0;
pub(crate) const MODE_HERE: u8 = 1;

/// Same-cache slots of the default code table (s_same = 3).
pub(crate) const DEFAULT_SAME_SLOTS: usize = 3 * 256;

#[derive(Debug, Clone)]
pub(crate) struct AddressCache {
    /// The base each mode below the same modes adds its value to: 0 for SELF, a slot the
    /// decoder sets to `here` for HERE, then the near cache (so a decode indexes rather than
    /// branches on the mode).
    bases: Vec<u64>,
    /// Index in `bases` of the near slot written next.
    next_slot: usize,
    same: Vec<u64>,
    /// Same-cache slots holding a non-zero address, so that a reset costs what the window
    /// wrote rather than the whole table (a stream of empty windows would otherwise clear
    /// up to 65,280 slots each). Not kept for tables up to the default's size, which a reset
    /// clears whole: 6 KiB, against a list kept on every COPY.
    dirty: Vec<u32>,
    /// `u64::MAX / same.len() + 1`, for `same_slot`.
    same_recip: u64,
}

/// How an address is written: its mode and either a varint value or, for same modes, one byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct EncodedAddress {
    pub(crate) mode: u8,
    pub(crate) value: u64,
    /// Same-cache modes write a single byte instead of a varint.
    pub(crate) is_byte: bool,
}

impl EncodedAddress {
    /// Bytes this address takes in the address section.
    #[inline]
    pub(crate) fn cost(&self) -> usize {
        if self.is_byte { 1 } else { super::varint::len(self.value) }
    }
}

impl AddressCache {
    pub(crate) fn new(near_size: u8, same_size: u8) -> AddressCache {
        AddressCache {
            bases: vec![0; 2 + usize::from(near_size)],
            next_slot: 2,
            same: vec![0; usize::from(same_size) * 256],
            dirty: Vec::new(),
            same_recip: (u64::MAX / (usize::from(same_size) * 256).max(1) as u64).wrapping_add(1),
        }
    }

    /// §5.1: every target window starts with zeroed caches.
    pub(crate) fn reset(&mut self) {
        self.bases.fill(0);
        self.next_slot = 2;
        if !self.tracks_dirty() {
            self.same.fill(0);
        }
        for &slot in &self.dirty {
            self.same[slot as usize] = 0;
        }
        self.dirty.clear();
    }

    /// `addr % same.len()` without a hardware division, which this runs for every COPY and
    /// every candidate the encoder prices: by Lemire's method, with the reciprocal computed in
    /// `new`, for the addresses below 2^32 that real windows have. (A `match` on the default
    /// table's 768 was merged back into one division by the optimiser.)
    #[inline(always)]
    fn same_slot(&self, addr: u64) -> usize {
        match u32::try_from(addr) {
            Ok(a) => {
                ((u128::from(self.same_recip.wrapping_mul(u64::from(a))) * self.same.len() as u128) >> 64) as usize
            }
            Err(_) => (addr % self.same.len() as u64) as usize,
        }
    }

    #[inline(always)]
    pub(crate) fn update(&mut self, addr: u64) {
        if self.bases.len() > 2 {
            self.bases[self.next_slot] = addr;
            // Not `% len`: a runtime divisor is a hardware division on every COPY.
            let next = self.next_slot + 1;
            self.next_slot = if next == self.bases.len() { 2 } else { next };
        }
        if !self.same.is_empty() {
            let slot = self.same_slot(addr);
            if self.tracks_dirty() && self.same[slot] == 0 && addr != 0 {
                self.dirty.push(slot as u32);
            }
            self.same[slot] = addr;
        }
    }

    #[inline(always)]
    fn tracks_dirty(&self) -> bool {
        self.same.len() > DEFAULT_SAME_SLOTS
    }

    /// The storage of a cache of the default table's sizes (4 near slots, 3 × 256 same
    /// slots) as fixed-size arrays, for the decoding loop specialised to them: the bases
    /// (SELF, HERE, the near slots), the next near slot's index in them, and the same cache.
    #[allow(clippy::type_complexity)]
    pub(crate) fn default_parts(&mut self) -> Option<(&mut [u64; 6], &mut usize, &mut [u64; DEFAULT_SAME_SLOTS])> {
        let bases = <&mut [u64; 6]>::try_from(self.bases.as_mut_slice()).ok()?;
        let same = <&mut [u64; DEFAULT_SAME_SLOTS]>::try_from(self.same.as_mut_slice()).ok()?;
        Some((bases, &mut self.next_slot, same))
    }

    fn near(&self) -> &[u64] {
        &self.bases[2..]
    }

    /// First same-cache mode: after SELF, HERE and the near modes.
    #[inline]
    fn same_start(&self) -> usize {
        self.bases.len()
    }

    /// Whether `mode` is a same-cache mode, whose value is one byte rather than a varint.
    #[inline]
    pub(crate) fn reads_byte(&self, mode: u8) -> bool {
        usize::from(mode) >= self.same_start()
    }

    /// Decodes an address written in `mode` with the value read from the address section.
    /// `None` for an unknown mode or an address that would be negative; the caller checks the
    /// result against `here`.
    /// Inlined: it runs for every COPY the decoder reads, and a call costs as much as its body.
    #[inline(always)]
    pub(crate) fn decode(&mut self, mode: u8, here: u64, value: u64) -> Option<u64> {
        let mode = usize::from(mode);
        let addr = if mode < self.same_start() {
            // SELF, HERE and the near modes as one base and a sum or difference, without a
            // branch on the mode: it is unpredictable, and a mispredicted branch per COPY was a
            // fifth of the decode time.
            self.bases[usize::from(MODE_HERE)] = here;
            let base = self.bases[mode];
            let (sum, over) = base.overflowing_add(value);
            let (diff, under) = base.overflowing_sub(value);
            let here_mode = mode == usize::from(MODE_HERE);
            if (here_mode & under) | (!here_mode & over) {
                return None;
            }
            std::hint::select_unpredictable(here_mode, diff, sum)
        } else {
            let slot = (mode - self.same_start()) * 256 + usize::try_from(value).ok()?;
            *self.same.get(slot)?
        };
        self.update(addr);
        Some(addr)
    }

    /// The cheapest way to write `addr` at position `here`, without changing the caches.
    /// Ties go to the lower mode, so output is deterministic.
    #[inline]
    pub(crate) fn encode(&self, addr: u64, here: u64) -> EncodedAddress {
        if !self.same.is_empty() {
            let slot = self.same_slot(addr);
            if self.same[slot] == addr {
                // Tables are validated so that every mode fits in a byte.
                let mode = (self.same_start() + slot / 256) as u8;
                return EncodedAddress { mode, value: (slot % 256) as u64, is_byte: true };
            }
        }
        let mut best = EncodedAddress { mode: MODE_SELF, value: addr, is_byte: false };
        let mut best_cost = super::varint::len(addr);
        // Values below `below` are shorter than the best so far: a comparison per mode rather
        // than a varint length (this runs for most candidates the encoder weighs).
        let mut below = shorter_than(best_cost);
        let mut consider = |mode: u8, value: u64| {
            if value < below {
                best_cost = super::varint::len(value);
                below = shorter_than(best_cost);
                best = EncodedAddress { mode, value, is_byte: false };
            }
        };
        consider(MODE_HERE, here - addr);
        if let Ok(near) = <&[u64; 4]>::try_from(self.near()) {
            // The default table's four near slots, unrolled.
            for (i, &n) in near.iter().enumerate() {
                if addr >= n {
                    consider(2 + i as u8, addr - n);
                }
            }
        } else {
            for (i, &n) in self.near().iter().enumerate() {
                if addr >= n {
                    consider(2 + i as u8, addr - n);
                }
            }
        }
        best
    }
}

/// The values whose varint is shorter than `len` bytes are those below this.
#[inline(always)]
fn shorter_than(len: usize) -> u64 {
    if len <= 1 { 0 } else { 1u64 << (7 * (len - 1)).min(63) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roundtrip(cache_enc: &mut AddressCache, cache_dec: &mut AddressCache, addr: u64, here: u64) -> EncodedAddress {
        let enc = cache_enc.encode(addr, here);
        cache_enc.update(addr);
        assert_eq!(cache_dec.reads_byte(enc.mode), enc.is_byte);
        let got = cache_dec.decode(enc.mode, here, enc.value);
        assert_eq!(got, Some(addr));
        enc
    }

    #[test]
    fn encoder_and_decoder_caches_agree() {
        let (mut e, mut d) = (AddressCache::new(4, 3), AddressCache::new(4, 3));
        let mut here = 1000;
        for addr in [10u64, 500, 11, 999, 500, 10, 700, 3, 1 << 20, 12] {
            here = here.max(addr + 1);
            roundtrip(&mut e, &mut d, addr, here);
            here += 7;
        }
    }

    #[test]
    fn repeated_address_uses_same_cache_byte() {
        let (mut e, mut d) = (AddressCache::new(4, 3), AddressCache::new(4, 3));
        roundtrip(&mut e, &mut d, 123_456, 200_000);
        let second = roundtrip(&mut e, &mut d, 123_456, 300_000);
        assert!(second.is_byte);
        assert_eq!(second.cost(), 1);
    }

    #[test]
    fn nearby_address_uses_near_mode() {
        let (mut e, mut d) = (AddressCache::new(4, 3), AddressCache::new(4, 3));
        roundtrip(&mut e, &mut d, 1_000_000, 2_000_000);
        let near = roundtrip(&mut e, &mut d, 1_000_010, 2_000_000);
        assert_eq!(near.mode, 2);
        assert_eq!(near.value, 10);
    }

    #[test]
    fn same_slot_is_the_remainder() {
        for same in [1u8, 2, 3, 7, 255] {
            let c = AddressCache::new(4, same);
            let n = u64::from(same) * 256;
            for addr in [0u64, 1, 255, 767, 768, 12_345, 1 << 20, u64::from(u32::MAX), 1 << 32, u64::MAX] {
                assert_eq!(c.same_slot(addr) as u64, addr % n, "{addr} % {n}");
            }
        }
    }

    #[test]
    fn bad_mode_is_rejected() {
        let mut d = AddressCache::new(4, 3);
        assert_eq!(d.decode(9, 10, 0), None);
        assert_eq!(d.decode(MODE_HERE, 10, 11), None);
    }
}

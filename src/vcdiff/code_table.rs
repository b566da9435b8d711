//! Instruction code tables (RFC 3284 §5.4–§5.6 and §7).
//!
//! A code table maps each of the 256 opcodes to one or two instructions. The decoder reads
//! it as a plain array; the encoder reads it backwards through [`InstructionMap`] to find
//! the opcode, single or compound, for the instructions it wants to write.

use std::sync::OnceLock;

/// Instruction types (RFC 3284 §5.4).
pub(crate) const NOOP: u8 = 0;
pub(crate) const ADD: u8 = 1;
pub(crate) const RUN: u8 = 2;
pub(crate) const COPY: u8 = 3;

/// Length of the string form of a code table (§7): six columns of 256 bytes.
pub(crate) const STRING_LEN: usize = 6 * 256;

/// One opcode's meaning: up to two instructions, each with a fixed size (0: read from the
/// instruction section) and, for COPY, an address mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct Entry {
    pub(crate) inst1: u8,
    pub(crate) size1: u8,
    pub(crate) mode1: u8,
    pub(crate) inst2: u8,
    pub(crate) size2: u8,
    pub(crate) mode2: u8,
}

/// A complete code table together with the address cache sizes it was built for.
#[derive(Clone, PartialEq, Eq)]
pub(crate) struct CodeTable {
    pub(crate) entries: [Entry; 256],
    pub(crate) near_size: u8,
    pub(crate) same_size: u8,
}

impl std::fmt::Debug for CodeTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CodeTable")
            .field("near_size", &self.near_size)
            .field("same_size", &self.same_size)
            .finish_non_exhaustive()
    }
}

impl CodeTable {
    /// The default code table of RFC 3284 §5.6 (s_near = 4, s_same = 3).
    pub(crate) fn default_table() -> &'static CodeTable {
        static TABLE: OnceLock<CodeTable> = OnceLock::new();
        TABLE.get_or_init(build_default)
    }

    /// Number of address modes: VCD_SELF, VCD_HERE, the near modes and the same modes.
    pub(crate) fn mode_count(&self) -> usize {
        2 + usize::from(self.near_size) + usize::from(self.same_size)
    }

    /// The §7 string form: inst1, inst2, size1, size2, mode1, mode2, each a 256-byte column.
    pub(crate) fn to_string_form(&self) -> Vec<u8> {
        let mut out = vec![0u8; STRING_LEN];
        for (i, e) in self.entries.iter().enumerate() {
            out[i] = e.inst1;
            out[256 + i] = e.inst2;
            out[512 + i] = e.size1;
            out[768 + i] = e.size2;
            out[1024 + i] = e.mode1;
            out[1280 + i] = e.mode2;
        }
        out
    }

    /// Reads the §7 string form; `None` when an instruction type or a COPY mode is out of
    /// range for the given cache sizes, since such a table could not be decoded with.
    pub(crate) fn from_string_form(s: &[u8], near_size: u8, same_size: u8) -> Option<CodeTable> {
        if s.len() != STRING_LEN {
            return None;
        }
        let mut table = CodeTable { entries: [Entry::default(); 256], near_size, same_size };
        let modes = table.mode_count();
        for i in 0..256 {
            let e = Entry {
                inst1: s[i],
                inst2: s[256 + i],
                size1: s[512 + i],
                size2: s[768 + i],
                mode1: s[1024 + i],
                mode2: s[1280 + i],
            };
            for (inst, mode) in [(e.inst1, e.mode1), (e.inst2, e.mode2)] {
                if inst > COPY || (inst == COPY && usize::from(mode) >= modes) {
                    return None;
                }
            }
            table.entries[i] = e;
        }
        Some(table)
    }
}

fn build_default() -> CodeTable {
    let mut entries = [Entry::default(); 256];
    let mut i = 0usize;
    let mut push = |e: Entry| {
        entries[i] = e;
        i += 1;
    };
    let single = |inst, size, mode| Entry { inst1: inst, size1: size, mode1: mode, ..Entry::default() };
    push(single(RUN, 0, 0));
    for size in 0..=17 {
        push(single(ADD, size, 0));
    }
    for mode in 0..9 {
        push(single(COPY, 0, mode));
        for size in 4..=18 {
            push(single(COPY, size, mode));
        }
    }
    let pair = |i1, s1, m1, i2, s2, m2| Entry { inst1: i1, size1: s1, mode1: m1, inst2: i2, size2: s2, mode2: m2 };
    for mode in 0..6 {
        for add in 1..=4 {
            for copy in 4..=6 {
                push(pair(ADD, add, 0, COPY, copy, mode));
            }
        }
    }
    for mode in 6..9 {
        for add in 1..=4 {
            push(pair(ADD, add, 0, COPY, 4, mode));
        }
    }
    for mode in 0..9 {
        push(pair(COPY, 4, mode, ADD, 1, 0));
    }
    debug_assert_eq!(i, 256);
    CodeTable { entries, near_size: 4, same_size: 3 }
}

/// Opcode lookup for the encoder: which opcode writes a given instruction alone, and which
/// compound opcode writes it right after a given single-instruction opcode.
#[derive(Debug, Clone)]
pub(crate) struct InstructionMap {
    /// Indexed by `(inst * modes + mode) * sizes + size`; `NONE` where the table has no entry.
    single: Vec<u16>,
    modes: usize,
    sizes: usize,
    /// For each single opcode, the compound opcodes that start with the same instruction:
    /// `(inst2, mode2, size2, opcode)`. Short lists (at most 12 for the default table).
    compound: Vec<Vec<(u8, u8, u8, u8)>>,
    /// For each single opcode, the largest second size of its compound opcodes: most
    /// instructions are longer (a COPY after an ADD rarely fits the default table's 4 to 6),
    /// and one comparison turns them away without walking the list.
    compound_max: Vec<u8>,
}

const NONE: u16 = u16::MAX;

impl InstructionMap {
    /// The map of the default table, built once.
    pub(crate) fn default_map() -> &'static InstructionMap {
        static MAP: OnceLock<InstructionMap> = OnceLock::new();
        MAP.get_or_init(|| InstructionMap::new(CodeTable::default_table()))
    }

    pub(crate) fn new(table: &CodeTable) -> InstructionMap {
        let modes = table.mode_count();
        let max_size = table.entries.iter().flat_map(|e| [e.size1, e.size2]).max().unwrap_or(0);
        let sizes = usize::from(max_size) + 1;
        let mut single = vec![NONE; 4 * modes * sizes];
        // Lowest opcode wins so that the choice is deterministic whatever the table's order.
        for (op, e) in table.entries.iter().enumerate().rev() {
            if e.inst1 != NOOP && e.inst2 == NOOP {
                let mode = if e.inst1 == COPY { e.mode1 } else { 0 };
                single[(usize::from(e.inst1) * modes + usize::from(mode)) * sizes + usize::from(e.size1)] = op as u16;
            }
        }
        let mut compound = vec![Vec::new(); 256];
        for (op, e) in table.entries.iter().enumerate() {
            if e.inst1 == NOOP || e.inst2 == NOOP {
                continue;
            }
            let mode1 = if e.inst1 == COPY { e.mode1 } else { 0 };
            let first = single[(usize::from(e.inst1) * modes + usize::from(mode1)) * sizes + usize::from(e.size1)];
            if first != NONE {
                let mode2 = if e.inst2 == COPY { e.mode2 } else { 0 };
                compound[usize::from(first)].push((e.inst2, mode2, e.size2, op as u8));
            }
        }
        let compound_max =
            compound.iter().map(|list| list.iter().map(|&(_, _, size, _)| size).max().unwrap_or(0)).collect();
        InstructionMap { single, modes, sizes, compound, compound_max }
    }

    /// The opcode writing `inst` of `size` alone, and whether the size must follow it
    /// explicitly. `None` when the table cannot express the instruction at all.
    #[inline]
    pub(crate) fn single(&self, inst: u8, size: u64, mode: u8) -> Option<(u8, bool)> {
        let base = (usize::from(inst) * self.modes + usize::from(mode)) * self.sizes;
        if size > 0 && (size as usize) < self.sizes {
            let op = self.single[base + size as usize];
            if op != NONE {
                return Some((op as u8, false));
            }
        }
        let op = self.single[base];
        (op != NONE).then_some((op as u8, true))
    }

    /// The compound opcode writing `first` (a single opcode with an implicit size) followed by
    /// `inst` of `size`, when the table has one with an implicit second size.
    #[inline]
    pub(crate) fn compound(&self, first: u8, inst: u8, size: u64, mode: u8) -> Option<u8> {
        if size > u64::from(self.compound_max[usize::from(first)]) {
            return None;
        }
        self.compound[usize::from(first)]
            .iter()
            .find(|&&(i, m, s, _)| i == inst && m == mode && u64::from(s) == size && s != 0)
            .map(|&(_, _, _, op)| op)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_table_matches_rfc_landmarks() {
        let t = CodeTable::default_table();
        assert_eq!(t.entries[0], Entry { inst1: RUN, ..Entry::default() });
        assert_eq!(t.entries[1].inst1, ADD);
        assert_eq!(t.entries[18], Entry { inst1: ADD, size1: 17, ..Entry::default() });
        assert_eq!(t.entries[19], Entry { inst1: COPY, size1: 0, mode1: 0, ..Entry::default() });
        assert_eq!(t.entries[162], Entry { inst1: COPY, size1: 18, mode1: 8, ..Entry::default() });
        assert_eq!(t.entries[163], Entry { inst1: ADD, size1: 1, mode1: 0, inst2: COPY, size2: 4, mode2: 0 });
        assert_eq!(t.entries[234], Entry { inst1: ADD, size1: 4, mode1: 0, inst2: COPY, size2: 6, mode2: 5 });
        assert_eq!(t.entries[235], Entry { inst1: ADD, size1: 1, mode1: 0, inst2: COPY, size2: 4, mode2: 6 });
        assert_eq!(t.entries[246], Entry { inst1: ADD, size1: 4, mode1: 0, inst2: COPY, size2: 4, mode2: 8 });
        assert_eq!(t.entries[247], Entry { inst1: COPY, size1: 4, mode1: 0, inst2: ADD, size2: 1, mode2: 0 });
        assert_eq!(t.entries[255], Entry { inst1: COPY, size1: 4, mode1: 8, inst2: ADD, size2: 1, mode2: 0 });
    }

    #[test]
    fn string_form_round_trips() {
        let t = CodeTable::default_table();
        let s = t.to_string_form();
        assert_eq!(CodeTable::from_string_form(&s, 4, 3).as_ref(), Some(t));
    }

    #[test]
    fn string_form_rejects_modes_beyond_caches() {
        let mut s = CodeTable::default_table().to_string_form();
        s[1024 + 162] = 9; // COPY mode 9 with 4 + 3 caches
        assert!(CodeTable::from_string_form(&s, 4, 3).is_none());
        s[1024 + 162] = 8;
        s[5] = 4; // instruction type 4 does not exist
        assert!(CodeTable::from_string_form(&s, 4, 3).is_none());
    }

    #[test]
    fn map_finds_single_and_compound_opcodes() {
        let m = InstructionMap::default_map();
        assert_eq!(m.single(ADD, 1, 0), Some((2, false)));
        assert_eq!(m.single(ADD, 18, 0), Some((1, true)));
        assert_eq!(m.single(RUN, 7, 0), Some((0, true)));
        assert_eq!(m.single(COPY, 4, 0), Some((20, false)));
        assert_eq!(m.single(COPY, 19, 2), Some((51, true)));
        let (add2, _) = m.single(ADD, 2, 0).unwrap();
        assert_eq!(m.compound(add2, COPY, 5, 1), Some(163 + 12 + 3 + 1));
        assert_eq!(m.compound(add2, COPY, 5, 7), None);
        let (copy4m8, _) = m.single(COPY, 4, 8).unwrap();
        assert_eq!(m.compound(copy4m8, ADD, 1, 0), Some(255));
    }
}

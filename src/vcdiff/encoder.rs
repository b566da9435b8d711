//! The encoder: splits the target into windows, picks each window's source segment, parses
//! it into instructions with [`WindowMatcher`], and writes strict RFC 3284 unless told
//! otherwise.

use super::checksum::adler32;
use super::code_table::{CodeTable, InstructionMap};
use super::header::{FileHeader, VERSION_OPEN_VCDIFF};
use super::matcher::{MIN_MATCH, Match, SourceIndex, Tuning, WindowMatcher};
use super::window::{ChecksumForm, Segment, WindowParts};
use super::writer::SectionWriter;

/// The wire dialect an [`Encoder`] writes.
///
/// ```
/// use tower_delta::vcdiff::{Encoder, Format};
///
/// // What `IM: vcdiff` and every decoder expect:
/// let plain = Encoder::new().encode(b"abc", b"abcd");
/// assert_eq!(plain[3], 0);
///
/// // xdelta3's checksummed form, verified by xdelta3 and by our decoder:
/// let checked = Encoder::new().format(Format::Xdelta3Checksum).encode(b"abc", b"abcd");
/// assert_eq!(checked[3], 0);
/// assert!(checked.len() > plain.len());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Format {
    /// Strict RFC 3284: version 0, no application header, no checksum. The default.
    #[default]
    Rfc3284,
    /// RFC 3284 plus xdelta3's per-window Adler-32 (4 bytes, Win_Indicator bit 0x04).
    Xdelta3Checksum,
    /// open-vcdiff's `S` format, as SDCH uses: optionally interleaved sections (so a decoder
    /// can emit output mid-window) and optionally its checksum (a varint, Adler-32 seeded 0).
    OpenVcdiff {
        /// Write data and addresses inside the instruction section, in stream order.
        interleaved: bool,
        /// Add open-vcdiff's per-window checksum.
        checksum: bool,
    },
}

/// Windows and segments stay below 1 GiB: the match index stores positions in 32 bits.
const MAX_SPAN: usize = 1 << 30;

/// The smallest target window [`Encoder::window_size`] takes (smaller values are raised to it).
pub const MIN_WINDOW_SIZE: usize = 1024;
/// The largest target window [`Encoder::window_size`] takes (larger values are lowered to it).
pub const MAX_WINDOW_SIZE: usize = MAX_SPAN;

/// The encoder's default level: the fastest that keeps every delta of the LOD corpus within
/// 0.95 × xdelta3 -9's size (README, "Figures").
pub const DEFAULT_LEVEL: u8 = 2;

/// A VCDIFF encoder.
///
/// Levels run from 1 (fastest) to 9 (smallest deltas); the default is [`DEFAULT_LEVEL`]. Output is
/// deterministic: the same inputs and settings give the same bytes.
///
/// Memory per call is bounded by the segment and window sizes (16 MiB and 8 MiB by default):
/// the source index takes 4–8 bytes per byte of the segment (8–16 at levels 7–9), and the
/// target's index at most 10 MiB (4–8 bytes per window byte at levels 7–9). A server that
/// encodes large bodies concurrently bounds it with [`Encoder::max_segment_size`] and
/// [`Encoder::window_size`].
///
/// ```
/// use tower_delta::vcdiff::{decode, Encoder};
///
/// let source = b"<point>0.1 0.2 0.3 0.4 0.5 0.6</point>".repeat(20);
/// let mut target = source.clone();
/// target.extend_from_slice(b"<point>0.7 0.8 0.9</point>");
///
/// let delta = Encoder::new().encode(&source, &target);
/// assert!(delta.len() < 60);
/// assert_eq!(decode(&source, &delta)?, target);
///
/// let fast = Encoder::new().level(1).window_size(1 << 20);
/// assert_eq!(decode(&source, &fast.encode(&source, &target))?, target);
/// # Ok::<(), tower_delta::vcdiff::DecodeError>(())
/// ```
#[derive(Debug, Clone)]
pub struct Encoder {
    level: u8,
    format: Format,
    window_size: usize,
    max_segment: usize,
    table: Option<std::sync::Arc<CodeTable>>,
}

impl Default for Encoder {
    fn default() -> Self {
        Encoder {
            level: DEFAULT_LEVEL,
            format: Format::Rfc3284,
            window_size: 8 << 20,
            max_segment: 16 << 20,
            table: None,
        }
    }
}

impl Encoder {
    /// An encoder with the default settings: [`DEFAULT_LEVEL`], strict RFC 3284, 8 MiB windows.
    pub fn new() -> Self {
        Self::default()
    }

    /// Compression level, 1 (fast) to 9 (small); values outside are clamped. Level 1 probes
    /// one candidate of each index per position (on the LOD corpus about twice level 2's
    /// speed, for deltas about 10 % larger); from level 2 up the search deepens. Inputs
    /// under 256 KiB get level 8's search whatever the level: it costs them microseconds.
    pub fn level(mut self, level: u8) -> Self {
        self.level = level.clamp(1, 9);
        self
    }

    /// The wire dialect (default [`Format::Rfc3284`]).
    pub fn format(mut self, format: Format) -> Self {
        self.format = format;
        self
    }

    /// Largest target window, in bytes (default 8 MiB; from 1 KiB to 1 GiB). Decoders cap windows,
    /// commonly at 64 MiB, so larger values hurt interoperability.
    pub fn window_size(mut self, bytes: usize) -> Self {
        self.window_size = bytes.clamp(MIN_WINDOW_SIZE, MAX_WINDOW_SIZE);
        self
    }

    /// Largest source segment a window refers to, in bytes (default 16 MiB; 1 KiB to 1 GiB). A source up to
    /// this size is one segment for every window; a larger one is searched in a segment of
    /// this size around the part that corresponds to the window's position.
    pub fn max_segment_size(mut self, bytes: usize) -> Self {
        self.max_segment = bytes.clamp(1024, MAX_SPAN);
        self
    }

    /// Encodes with an application-defined code table (RFC 3284 §7), carried in the header.
    /// Few decoders read these (open-vcdiff reads them differently), so this exists to test
    /// decoders. Returns `None` when the table cannot write every instruction on its own.
    #[cfg(test)]
    pub(crate) fn code_table(mut self, table: CodeTable) -> Option<Self> {
        let map = InstructionMap::new(&table);
        let modes = table.mode_count() as u8;
        let complete = map.single(super::code_table::ADD, 1 << 20, 0).is_some()
            && map.single(super::code_table::RUN, 1 << 20, 0).is_some()
            && (0..modes).all(|m| map.single(super::code_table::COPY, 1 << 20, m).is_some());
        self.table = Some(std::sync::Arc::new(table));
        complete.then_some(self)
    }

    /// Encodes `target` as a delta against `source`.
    pub fn encode(&self, source: &[u8], target: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(target.len() / 4 + 64);
        self.encode_into(source, target, &mut out);
        out
    }

    /// Appends the delta of `target` against `source` to `out`.
    pub fn encode_into(&self, source: &[u8], target: &[u8], out: &mut Vec<u8>) {
        let tuning = Tuning::for_level(self.level, source.len() + target.len());
        let owned_map;
        let (map, table) = match &self.table {
            Some(t) => {
                owned_map = InstructionMap::new(t);
                let default_string = CodeTable::default_table().to_string_form();
                let table_delta = Encoder::new().encode_windows(&default_string, &t.to_string_form());
                FileHeader::write_with_code_table(out, t, &table_delta);
                (&owned_map, &**t)
            }
            None => {
                let version = if matches!(self.format, Format::OpenVcdiff { .. }) { VERSION_OPEN_VCDIFF } else { 0 };
                FileHeader::write_plain(out, version);
                (InstructionMap::default_map(), CodeTable::default_table())
            }
        };
        self.write_windows(source, target, tuning, map, table, out);
    }

    /// Only the windows, with the default table (the body of a §7 code table).
    fn encode_windows(&self, source: &[u8], target: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let tuning = Tuning::for_level(self.level, source.len() + target.len());
        self.write_windows(source, target, tuning, InstructionMap::default_map(), CodeTable::default_table(), &mut out);
        out
    }

    fn write_windows(
        &self,
        source: &[u8],
        target: &[u8],
        tuning: Tuning,
        map: &InstructionMap,
        table: &CodeTable,
        out: &mut Vec<u8>,
    ) {
        let (interleaved, checksum) = match self.format {
            Format::Rfc3284 => (false, None),
            Format::Xdelta3Checksum => (false, Some(ChecksumForm::FourBytes)),
            Format::OpenVcdiff { interleaved, checksum } => (interleaved, checksum.then_some(ChecksumForm::Varint)),
        };
        let mut writer = SectionWriter::new(map, table.near_size, table.same_size, interleaved);
        // An empty target still gets one (empty, self-contained) window: xdelta3 refuses a
        // file that is a header alone ("nothing to output") and writes this form itself.
        // Otherwise windows are never empty (spec-checklists §1.2 item 21).
        if target.is_empty() {
            let parts =
                WindowParts { segment: Segment::None, target_len: 0, checksum: None, data: &[], inst: &[], addr: &[] };
            parts.write(out);
            return;
        }
        let whole_source = source.len() <= self.max_segment;
        let shared_index = whole_source.then(|| SourceIndex::build(source, &tuning));
        // For a larger source, the segment of the window before (its position and index): the
        // segments start on a grid, so that neighbouring windows share one, and its index is
        // built once rather than for every window.
        let mut previous: Option<(usize, SourceIndex)> = None;
        for (i, chunk) in target.chunks(self.window_size).enumerate() {
            let start = i * self.window_size;
            let (seg_pos, seg) =
                if whole_source { (0, source) } else { self.segment_for(source, target.len(), start, chunk.len()) };
            let index = match &shared_index {
                Some(index) => index,
                None => {
                    if previous.as_ref().is_some_and(|(pos, _)| *pos != seg_pos) {
                        previous = None;
                    }
                    &previous.get_or_insert_with(|| (seg_pos, SourceIndex::build(seg, &tuning))).1
                }
            };
            writer.reset();
            match &index.direct {
                Some(direct) => super::fast::encode_window(&mut writer, seg, direct, chunk),
                None => encode_window(&mut writer, seg, index, chunk, tuning),
            }
            writer.finish();
            let segment = if seg.is_empty() {
                Segment::None
            } else {
                Segment::Source { pos: seg_pos as u64, len: seg.len() as u64 }
            };
            let checksum = checksum.map(|form| {
                let seed = if form == ChecksumForm::Varint { 0 } else { 1 };
                (form, adler32(seed, chunk))
            });
            WindowParts {
                segment,
                target_len: chunk.len() as u64,
                checksum,
                data: &writer.data,
                inst: &writer.inst,
                addr: &writer.addr,
            }
            .write(out);
        }
    }

    /// For a source larger than the segment limit: the segment around the source position
    /// proportional to the window's position in the target, starting on a grid of a quarter
    /// of the segment size (so that it still covers the window's part of the source, and
    /// neighbouring windows share it).
    pub(crate) fn segment_for<'s>(
        &self,
        source: &'s [u8],
        target_len: usize,
        start: usize,
        len: usize,
    ) -> (usize, &'s [u8]) {
        let centre = (start as u128 + len as u128 / 2) * source.len() as u128 / target_len.max(1) as u128;
        let half = self.max_segment / 2;
        let step = (self.max_segment / 4).max(1);
        let begin = ((centre as usize).saturating_sub(half) / step * step).min(source.len() - self.max_segment);
        (begin, &source[begin..begin + self.max_segment])
    }
}

/// Gain of a RUN of `len` bytes: opcode, size, one data byte.
fn run_gain(len: usize) -> i64 {
    len as i64 - 2 - super::varint::len(len as u64) as i64
}

fn run_len(t: &[u8], p: usize) -> usize {
    let b = t[p];
    t[p..].iter().take_while(|&&x| x == b).count()
}

fn encode_window<'a>(
    writer: &mut SectionWriter<'a>,
    segment: &'a [u8],
    index: &SourceIndex,
    target: &'a [u8],
    tuning: Tuning,
) {
    let mut m = WindowMatcher::new(segment, index, target, tuning);
    let seg_len = segment.len() as u64;
    let n = target.len();
    let mut p = 0;
    let mut literal_start = 0;
    // Positions below this are in the target chain.
    let mut indexed = 0;
    while p + MIN_MATCH <= n {
        while indexed < p {
            m.insert(indexed);
            indexed += 1;
        }
        if target[p] == target[p + 1] && target[p] == target[p + 2] && target[p] == target[p + 3] {
            let run = run_len(target, p);
            let gain = run_gain(run);
            let best = m.find(p, &writer.cache);
            if gain > 0 && best.is_none_or(|b| gain >= b.gain) {
                writer.add(&target[literal_start..p]);
                writer.run(target[p], run);
                p += run;
                literal_start = p;
                indexed = indexed.max(p.saturating_sub(MIN_MATCH));
                continue;
            }
        }
        let Some(mut best) = m.find(p, &writer.cache) else {
            p += 1;
            continue;
        };
        // Lazy matching: a better match one byte later is worth a literal.
        for _ in 0..tuning.lazy {
            if best.len >= tuning.nice_len || p + 1 + MIN_MATCH > n {
                break;
            }
            while indexed <= p {
                m.insert(indexed);
                indexed += 1;
            }
            match m.find(p + 1, &writer.cache) {
                Some(next) if next.gain > best.gain + 1 => {
                    p += 1;
                    best = next;
                }
                _ => break,
            }
        }
        extend_backwards(&mut p, &mut best, literal_start, segment, target);
        writer.add(&target[literal_start..p]);
        writer.copy(best.addr, seg_len + p as u64, best.len, best.encoded);
        m.remember(&best, p);
        let end = p + best.len;
        if !tuning.insert_inside_matches {
            // Index only the tail of the match, which is what the next position can reuse.
            indexed = indexed.max(end.saturating_sub(MIN_MATCH * 2));
        }
        p = end;
        literal_start = p;
    }
    writer.add(&target[literal_start..]);
}

/// Grows a match backwards over literals that also precede its source.
pub(crate) fn extend_backwards(p: &mut usize, best: &mut Match, literal_start: usize, segment: &[u8], target: &[u8]) {
    let seg_len = segment.len() as u64;
    while *p > literal_start && best.addr > 0 {
        let prev = best.addr - 1;
        let byte = if best.addr < seg_len {
            segment[prev as usize]
        } else if prev >= seg_len {
            target[(prev - seg_len) as usize]
        } else {
            // Stepping back from the target's first byte would cross into the segment.
            break;
        };
        if byte != target[*p - 1] {
            break;
        }
        *p -= 1;
        best.addr = prev;
        best.len += 1;
        best.encoded = None;
    }
}

//! The decoder: a push-style state machine over windows, and the instruction interpreter.

use super::address_cache::AddressCache;
use super::checksum::adler32;
use super::code_table::{ADD, COPY, CodeTable, NOOP, RUN};
use super::default_loop::{self, Position};
use super::error::DecodeError;
use super::header::{FileHeader, Status, VERSION_OPEN_VCDIFF};
use super::varint::{self, Varint};
use super::window::{ChecksumForm, Segment, WindowHeader};

/// Limits and policy for decoding.
///
/// The limits are checked *before* anything is allocated, so a delta that declares a 4 GiB
/// window costs nothing but an error.
///
/// ```
/// use tower_delta::vcdiff::DecoderConfig;
///
/// let default = DecoderConfig::default();
/// assert_eq!(default.window_limit(), 64 << 20);
///
/// let strict = DecoderConfig::default()
///     .max_window_size(1 << 20)
///     .max_output_size(8 << 20)
///     .allow_target_segments(false);
/// assert_eq!(strict.output_limit(), 8 << 20);
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecoderConfig {
    max_window_size: u64,
    max_output_size: u64,
    allow_target_segments: bool,
    /// Whether windows of the default table take [`default_loop`]; tests turn it off to
    /// check the two interpreters agree.
    specialised: bool,
}

impl Default for DecoderConfig {
    fn default() -> Self {
        DecoderConfig {
            max_window_size: 64 << 20,
            max_output_size: 64 << 20,
            allow_target_segments: true,
            specialised: true,
        }
    }
}

impl DecoderConfig {
    /// Largest target window accepted, in bytes (default 64 MiB).
    pub fn max_window_size(mut self, bytes: u64) -> Self {
        self.max_window_size = bytes;
        self
    }

    /// Largest total output accepted, in bytes (default 64 MiB).
    pub fn max_output_size(mut self, bytes: u64) -> Self {
        self.max_output_size = bytes;
        self
    }

    /// Whether windows may take their source segment from earlier output (VCD_TARGET).
    /// Chromium's SDCH decoder refused them; the default accepts them.
    pub fn allow_target_segments(mut self, allow: bool) -> Self {
        self.allow_target_segments = allow;
        self
    }

    /// Every window through the general interpreter, for tests that compare it with the
    /// specialised loop.
    #[cfg(test)]
    pub(crate) fn general_only(mut self) -> Self {
        self.specialised = false;
        self
    }

    /// The configured window limit.
    pub fn window_limit(&self) -> u64 {
        self.max_window_size
    }

    /// The configured output limit.
    pub fn output_limit(&self) -> u64 {
        self.max_output_size
    }
}

/// Bytes moved into the pending buffer at a time while completing a unit.
const PENDING_PIECE: usize = 64 * 1024;

enum State {
    Header,
    Windows(FileHeader),
    Failed(DecodeError),
}

/// A streaming VCDIFF decoder: push delta bytes as they arrive, get each window's output as
/// soon as the window is complete.
///
/// It reads RFC 3284 deltas (default and application-defined code tables, VCD_SOURCE,
/// VCD_TARGET and self-contained windows), xdelta3's application header and Adler-32
/// checksum, and open-vcdiff's `S` format (interleaved sections, its checksum).
///
/// ```
/// use tower_delta::vcdiff::{Decoder, Encoder};
///
/// let source = b"the quick brown fox jumps over the lazy dog".as_slice();
/// let target = b"the quick brown cat jumps over the lazy dog!".as_slice();
/// let delta = Encoder::new().encode(source, target);
///
/// let mut decoder = Decoder::new(source);
/// let mut streamed = Vec::new();
/// for chunk in delta.chunks(3) {
///     streamed.extend_from_slice(decoder.push(chunk)?);
/// }
/// assert_eq!(decoder.finish()?, target);
/// assert_eq!(streamed, target);
/// # Ok::<(), tower_delta::vcdiff::DecodeError>(())
/// ```
pub struct Decoder<S> {
    source: S,
    config: DecoderConfig,
    state: State,
    /// Input received but not yet decoded: at most one incomplete header or window.
    pending: Vec<u8>,
    output: Vec<u8>,
    cache: AddressCache,
}

impl<S> std::fmt::Debug for Decoder<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Decoder")
            .field("config", &self.config)
            .field("pending", &self.pending.len())
            .field("output", &self.output.len())
            .finish_non_exhaustive()
    }
}

impl<S: AsRef<[u8]>> Decoder<S> {
    /// A decoder for deltas against `source`, with the default limits.
    pub fn new(source: S) -> Self {
        Self::with_config(source, DecoderConfig::default())
    }

    /// A decoder with explicit limits.
    pub fn with_config(source: S, config: DecoderConfig) -> Self {
        Decoder {
            source,
            config,
            state: State::Header,
            pending: Vec::new(),
            output: Vec::new(),
            cache: AddressCache::new(4, 3),
        }
    }

    /// Feeds more delta bytes and returns the output of every window they completed (possibly
    /// empty). After an error the decoder keeps returning that error.
    pub fn push(&mut self, input: &[u8]) -> Result<&[u8], DecodeError> {
        if let State::Failed(e) = &self.state {
            // Nothing more is decoded: what a caller keeps pushing is not kept either.
            self.pending = Vec::new();
            return Err(e.clone());
        }
        let start = self.output.len();
        let mut input = input;
        // Finish an incomplete unit first, feeding it in bounded pieces so that `pending`
        // never holds much more than one window, however large the caller's chunks are.
        while !self.pending.is_empty() && !input.is_empty() {
            let n = input.len().min(PENDING_PIECE);
            self.pending.extend_from_slice(&input[..n]);
            input = &input[n..];
            let pending = std::mem::take(&mut self.pending);
            let result = self.run(&pending);
            self.pending = pending;
            let used = result?;
            self.pending.drain(..used);
        }
        if !input.is_empty() {
            let used = self.run(input)?;
            self.pending.extend_from_slice(&input[used..]);
        }
        // A large window is done: its buffer goes back rather than staying for the decoder's
        // lifetime.
        if self.pending.capacity() > 4 * PENDING_PIECE && self.pending.len() <= PENDING_PIECE {
            self.pending.shrink_to(PENDING_PIECE);
        }
        Ok(&self.output[start..])
    }

    /// Ends the stream and returns the whole output; fails if the input stopped mid-header or
    /// mid-window.
    pub fn finish(self) -> Result<Vec<u8>, DecodeError> {
        match self.state {
            State::Failed(e) => Err(e),
            State::Header => Err(DecodeError::Truncated),
            State::Windows(_) if !self.pending.is_empty() => Err(DecodeError::Truncated),
            State::Windows(_) => Ok(self.output),
        }
    }

    /// Everything decoded so far.
    pub fn output(&self) -> &[u8] {
        &self.output
    }

    /// Decodes as much of `input` as forms complete units; returns the bytes consumed.
    fn run(&mut self, input: &[u8]) -> Result<usize, DecodeError> {
        let result = self.run_inner(input);
        if let Err(e) = &result {
            self.state = State::Failed(e.clone());
        }
        result
    }

    fn run_inner(&mut self, input: &[u8]) -> Result<usize, DecodeError> {
        let mut used = 0;
        loop {
            match &self.state {
                State::Failed(e) => return Err(e.clone()),
                State::Header => match FileHeader::parse(&input[used..], false)? {
                    Status::Partial => return Ok(used),
                    Status::Complete(header, n) => {
                        let (near, same) = match &header.code_table {
                            Some(t) => (t.near_size, t.same_size),
                            None => (4, 3),
                        };
                        self.cache = AddressCache::new(near, same);
                        self.state = State::Windows(header);
                        used += n;
                    }
                },
                State::Windows(header) => {
                    if used == input.len() {
                        return Ok(used);
                    }
                    let form = if header.version == VERSION_OPEN_VCDIFF {
                        ChecksumForm::Varint
                    } else {
                        ChecksumForm::FourBytes
                    };
                    // What is left of the output limit bounds this window too, so that a window
                    // that would pass it is refused on its header, not after it is buffered.
                    let left = self.config.max_output_size.saturating_sub(self.output.len() as u64);
                    let max_window = self.config.max_window_size.min(left);
                    let window = match WindowHeader::parse(&input[used..], form, max_window).map_err(|e| match e {
                        DecodeError::WindowTooLarge { size, .. } if size <= self.config.max_window_size => {
                            DecodeError::OutputTooLarge { limit: self.config.max_output_size }
                        }
                        e => e,
                    })? {
                        Status::Partial => return Ok(used),
                        Status::Complete(w, _) => w,
                    };
                    let table = header.code_table.as_deref().unwrap_or(CodeTable::default_table());
                    let interleaved =
                        header.version == VERSION_OPEN_VCDIFF && window.data.is_empty() && window.addr.is_empty();
                    decode_window(
                        self.source.as_ref(),
                        &mut self.output,
                        &mut self.cache,
                        table,
                        &self.config,
                        &window,
                        &input[used..used + window.total_len],
                        interleaved,
                        form,
                    )?;
                    used += window.total_len;
                }
            }
        }
    }
}

/// Decodes `delta` against `source` in one call.
///
/// ```
/// use tower_delta::vcdiff::{decode, Encoder};
///
/// let delta = Encoder::new().encode(b"hello world", b"hello, world");
/// assert_eq!(decode(b"hello world", &delta)?, b"hello, world");
/// # Ok::<(), tower_delta::vcdiff::DecodeError>(())
/// ```
pub fn decode(source: &[u8], delta: &[u8]) -> Result<Vec<u8>, DecodeError> {
    decode_with_config(source, delta, &DecoderConfig::default())
}

/// Decodes `delta` against `source` in one call, with explicit limits.
///
/// ```
/// use tower_delta::vcdiff::{decode_with_config, DecodeError, DecoderConfig, Encoder};
///
/// let target = vec![7u8; 4096];
/// let delta = Encoder::new().encode(b"", &target);
/// let tight = DecoderConfig::default().max_output_size(1024);
/// assert!(matches!(decode_with_config(b"", &delta, &tight), Err(DecodeError::WindowTooLarge { .. } | DecodeError::OutputTooLarge { .. })));
/// ```
pub fn decode_with_config(source: &[u8], delta: &[u8], config: &DecoderConfig) -> Result<Vec<u8>, DecodeError> {
    let mut decoder = Decoder::with_config(source, config.clone());
    decoder.push(delta)?;
    decoder.finish()
}

/// Decodes the embedded delta of an application-defined code table: a whole file when
/// `with_header`, else bare windows with the default table. Nested code tables are refused,
/// which bounds the recursion.
pub(crate) fn decode_nested(
    source: &[u8],
    delta: &[u8],
    config: &DecoderConfig,
    with_header: bool,
) -> Result<Vec<u8>, DecodeError> {
    let mut decoder = Decoder::with_config(source, config.clone());
    if with_header {
        match FileHeader::parse(delta, true)? {
            Status::Complete(h, n) => {
                decoder.state = State::Windows(h);
                decoder.push(&delta[n..])?;
            }
            _ => return Err(DecodeError::InvalidCodeTable),
        }
    } else {
        decoder.state = State::Windows(FileHeader { version: 0, code_table: None });
        decoder.push(delta)?;
    }
    decoder.finish()
}

#[allow(clippy::too_many_arguments)]
fn decode_window(
    source: &[u8],
    output: &mut Vec<u8>,
    cache: &mut AddressCache,
    table: &CodeTable,
    config: &DecoderConfig,
    window: &WindowHeader,
    bytes: &[u8],
    interleaved: bool,
    form: ChecksumForm,
) -> Result<(), DecodeError> {
    if window.target_len > config.max_window_size {
        return Err(DecodeError::WindowTooLarge { size: window.target_len, limit: config.max_window_size });
    }
    let start = output.len();
    if (start as u64).saturating_add(window.target_len) > config.max_output_size {
        return Err(DecodeError::OutputTooLarge { limit: config.max_output_size });
    }
    let segment_range = |pos: u64, len: u64, available: usize| -> Result<std::ops::Range<usize>, DecodeError> {
        match pos.checked_add(len) {
            Some(end) if end <= available as u64 => Ok(pos as usize..end as usize),
            _ => Err(DecodeError::SegmentOutOfRange),
        }
    };
    let segment_kind = window.segment;
    let seg = match segment_kind {
        Segment::None => 0..0,
        Segment::Source { pos, len } => segment_range(pos, len, source.len())?,
        Segment::Target { pos, len } => {
            if !config.allow_target_segments {
                return Err(DecodeError::TargetSegmentRefused);
            }
            segment_range(pos, len, start)?
        }
    };
    let target_len = usize::try_from(window.target_len)
        .map_err(|_| DecodeError::WindowTooLarge { size: window.target_len, limit: config.max_window_size })?;
    // Grow by doubling, as `Vec` would, so that many small windows cost linear time, but never
    // past the configured limit (which `resize` alone could double the buffer beyond).
    let needed = start + target_len;
    if output.capacity() < needed {
        let limit = usize::try_from(config.max_output_size).unwrap_or(usize::MAX);
        let grown = output.capacity().saturating_mul(2).min(limit).max(needed);
        output
            .try_reserve_exact(grown - output.len())
            .map_err(|_| DecodeError::OutputTooLarge { limit: config.max_output_size })?;
    }
    output.resize(start + target_len, 0);
    let (history, target) = output.split_at_mut(start);
    let segment: &[u8] = match segment_kind {
        Segment::Target { .. } => &history[seg],
        Segment::Source { .. } => &source[seg],
        Segment::None => &[],
    };
    cache.reset();
    let sections = [&bytes[window.inst.clone()], &bytes[window.data.clone()], &bytes[window.addr.clone()]];
    let result = if interleaved {
        execute::<true>(table, cache, segment, target, sections, Position::default())
    } else if config.specialised && std::ptr::eq(table, CodeTable::default_table()) {
        default_loop::run(cache, segment, target, sections)
            .and_then(|at| execute::<false>(table, cache, segment, target, sections, at))
    } else {
        execute::<false>(table, cache, segment, target, sections, Position::default())
    };
    if let Err(e) = result {
        output.truncate(start);
        return Err(e);
    }
    if let Some(expected) = window.checksum {
        let seed = match form {
            ChecksumForm::FourBytes => 1,
            ChecksumForm::Varint => 0,
        };
        let actual = adler32(seed, &output[start..]);
        if actual != expected {
            output.truncate(start);
            return Err(DecodeError::ChecksumMismatch { expected, actual });
        }
    }
    Ok(())
}

/// A section being read: instructions (0), data (1), addresses (2). Interleaved windows read
/// everything from the instruction section.
struct Sections<'a, const INTERLEAVED: bool> {
    bytes: [&'a [u8]; 3],
    pos: [usize; 3],
}

const INST: usize = 0;

impl<'a, const INTERLEAVED: bool> Sections<'a, INTERLEAVED> {
    #[inline(always)]
    fn index(which: usize) -> usize {
        if INTERLEAVED { INST } else { which }
    }

    #[inline(always)]
    fn varint(&mut self, which: usize) -> Result<u64, DecodeError> {
        let i = Self::index(which);
        let bytes = self.bytes[i];
        let pos = self.pos[i];
        // Fast path: an integer of up to four bytes (256 MiB) with four bytes to read, decoded
        // without a branch on its length: the lengths of addresses vary unpredictably, and a
        // mispredicted branch costs more than this arithmetic.
        if let Some(four) = bytes.get(pos..pos.wrapping_add(4))
            && let Some((value, n)) = varint::read4(u32::from_le_bytes(four.try_into().unwrap_or([0x80; 4])))
        {
            self.pos[i] = pos + n;
            return Ok(value);
        }
        match varint::read(bytes.get(pos..).unwrap_or(&[])) {
            Varint::Complete(v, n) => {
                self.pos[i] = pos + n;
                Ok(v)
            }
            Varint::Partial => Err(DecodeError::SectionOverrun),
            Varint::Overflow => Err(DecodeError::IntegerOverflow),
        }
    }

    #[inline(always)]
    fn byte(&mut self, which: usize) -> Result<u8, DecodeError> {
        let i = Self::index(which);
        let b = *self.bytes[i].get(self.pos[i]).ok_or(DecodeError::SectionOverrun)?;
        self.pos[i] += 1;
        Ok(b)
    }

    /// Like `take`, but for `n <= SHORT` returns `SHORT` bytes when the section has them, so
    /// the caller can copy a fixed size.
    #[inline(always)]
    fn take_with_slack(&mut self, which: usize, n: usize) -> Result<&'a [u8], DecodeError> {
        let i = Self::index(which);
        let start = self.pos[i];
        let bytes = self.bytes[i];
        if n <= SHORT
            && let Some(s) = bytes.get(start..start + SHORT)
        {
            self.pos[i] = start + n;
            return Ok(s);
        }
        self.take(which, n)
    }

    #[inline(always)]
    fn take(&mut self, which: usize, n: usize) -> Result<&'a [u8], DecodeError> {
        let i = Self::index(which);
        let start = self.pos[i];
        let bytes = self.bytes[i];
        let s = start.checked_add(n).and_then(|end| bytes.get(start..end)).ok_or(DecodeError::SectionOverrun)?;
        self.pos[i] = start + n;
        Ok(s)
    }

    fn inst_left(&self) -> bool {
        self.pos[INST] < self.bytes[INST].len()
    }

    fn all_consumed(&self) -> bool {
        (0..3).all(|i| self.pos[i] == self.bytes[i].len())
    }
}

const DATA: usize = 1;
/// Copies up to this size take the fixed-size fast path.
const SHORT: usize = 16;
const ADDR: usize = 2;

/// Executes a window's instructions from `at` (where [`default_loop::run`] stopped, or the
/// start) to the end.
fn execute<const INTERLEAVED: bool>(
    table: &CodeTable,
    cache: &mut AddressCache,
    segment: &[u8],
    target: &mut [u8],
    bytes: [&[u8]; 3],
    at: Position,
) -> Result<(), DecodeError> {
    let mut s = Sections::<INTERLEAVED> { bytes, pos: [at.inst, at.data, at.addr] };
    let mut out = at.out;
    while s.inst_left() {
        let op = s.byte(INST)?;
        let entry = &table.entries[usize::from(op)];
        // Read fields one by one: copying the entry into a tuple array made the compiler
        // reload its bytes through the stack with stalled store forwarding (a third of the
        // decode time).
        let (inst1, size1, mode1) = (entry.inst1, entry.size1, entry.mode1);
        let (inst2, size2, mode2) = (entry.inst2, entry.size2, entry.mode2);
        if inst1 != NOOP {
            out = instruction(&mut s, cache, segment, target, out, inst1, size1, mode1)?;
        }
        if inst2 != NOOP {
            out = instruction(&mut s, cache, segment, target, out, inst2, size2, mode2)?;
        }
    }
    if out != target.len() || !s.all_consumed() {
        return Err(DecodeError::TargetLengthMismatch);
    }
    Ok(())
}

/// Executes one instruction writing at `target[out..]`; returns the new output position.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn instruction<const INTERLEAVED: bool>(
    s: &mut Sections<'_, INTERLEAVED>,
    cache: &mut AddressCache,
    segment: &[u8],
    target: &mut [u8],
    out: usize,
    inst: u8,
    fixed: u8,
    mode: u8,
) -> Result<usize, DecodeError> {
    let target_len = target.len();
    let size = if fixed == 0 { s.varint(INST)? } else { u64::from(fixed) };
    let size = usize::try_from(size).map_err(|_| DecodeError::TargetLengthMismatch)?;
    let end = out.checked_add(size).filter(|&e| e <= target_len).ok_or(DecodeError::TargetLengthMismatch)?;
    match inst {
        ADD => {
            let data = s.take_with_slack(DATA, size)?;
            if data.len() == SHORT && out + SHORT <= target_len {
                // Short ADDs dominate literal-heavy deltas: a fixed 16-byte copy is two moves
                // where a sized one is a call. Bytes past `size` are rewritten by the
                // instructions that follow.
                target[out..out + SHORT].copy_from_slice(data);
            } else {
                target[out..end].copy_from_slice(&data[..size]);
            }
        }
        RUN => {
            let b = s.byte(DATA)?;
            target[out..end].fill(b);
        }
        COPY => {
            let here = segment.len() as u64 + out as u64;
            let value = if cache.reads_byte(mode) { u64::from(s.byte(ADDR)?) } else { s.varint(ADDR)? };
            let addr = match cache.decode(mode, here, value) {
                Some(a) if a < here => a,
                _ => return Err(DecodeError::InvalidAddress),
            };
            copy(segment, target, addr, out, size)?;
        }
        _ => return Err(DecodeError::InvalidAddress),
    }
    Ok(end)
}

/// COPY of `size` bytes from address `addr` of U = segment ‖ target to `target[out..]`.
#[inline(always)]
pub(crate) fn copy(segment: &[u8], target: &mut [u8], addr: u64, out: usize, size: usize) -> Result<(), DecodeError> {
    let seg_len = segment.len();
    let target_len = target.len();
    if size <= SHORT && out + SHORT <= target_len {
        // Fixed-size fast path, from the segment or from earlier output; bytes written past
        // `size` are rewritten by what follows. Which of the two a COPY reads from is as
        // unpredictable as a coin toss, so it is chosen without a branch.
        let (done, rest) = target.split_at_mut(out);
        let from_segment = addr + SHORT as u64 <= seg_len as u64;
        let from = addr.wrapping_sub(seg_len as u64);
        let from_target = addr >= seg_len as u64 && from + SHORT as u64 <= out as u64;
        if from_segment | from_target {
            let (buf, at): (&[u8], u64) =
                std::hint::select_unpredictable(from_segment, (segment, addr), (&*done, from));
            let at = at as usize;
            rest[..SHORT].copy_from_slice(&buf[at..at + SHORT]);
            return Ok(());
        }
    }
    let mut out = out;
    let mut size = size;
    let from_target = if addr < seg_len as u64 {
        let a = addr as usize;
        let n = size.min(seg_len - a);
        target[out..out + n].copy_from_slice(&segment[a..a + n]);
        out += n;
        size -= n;
        // RFC 3284 §3 says a COPY lies wholly in the segment or wholly in the target, but
        // open-vcdiff and xdelta3 both accept one running on from the segment into the target,
        // with the obvious meaning; so do we (our encoder never writes one).
        0
    } else {
        addr as usize - seg_len
    };
    if size == 0 {
        return Ok(());
    }
    if from_target >= out {
        return Err(DecodeError::CopyOutOfRange);
    }
    if from_target + size <= out {
        target.copy_within(from_target..from_target + size, out);
        return Ok(());
    }
    // Overlapping copy: what it writes repeats with period `out - from_target`, so the gap
    // stays a multiple of that period and every chunk can copy all of it (doubling each time).
    while size > 0 {
        let n = size.min(out - from_target);
        target.copy_within(from_target..from_target + n, out);
        out += n;
        size -= n;
    }
    Ok(())
}

//! The window header (RFC 3284 §4.2–§4.3), including the two checksum dialects.

use super::error::DecodeError;
use super::header::{Status, need, read_varint};
use super::varint;

pub(crate) const VCD_SOURCE: u8 = 0x01;
pub(crate) const VCD_TARGET: u8 = 0x02;
/// Non-RFC: xdelta3's VCD_ADLER32 (4 raw bytes) or open-vcdiff's VCD_CHECKSUM (a varint).
pub(crate) const VCD_CHECKSUM: u8 = 0x04;

/// Where a window's source segment comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Segment {
    None,
    Source { pos: u64, len: u64 },
    Target { pos: u64, len: u64 },
}

/// How a window's checksum is written, decided by the file's version byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ChecksumForm {
    /// xdelta3: four bytes, big-endian, standard Adler-32.
    FourBytes,
    /// open-vcdiff ('S' files): a varint, Adler-32 seeded with 0.
    Varint,
}

/// A parsed window header; section offsets are relative to the start of the window.
#[derive(Debug, Clone)]
pub(crate) struct WindowHeader {
    pub(crate) segment: Segment,
    pub(crate) target_len: u64,
    pub(crate) checksum: Option<u32>,
    pub(crate) data: std::ops::Range<usize>,
    pub(crate) inst: std::ops::Range<usize>,
    pub(crate) addr: std::ops::Range<usize>,
    /// Total bytes of the window, header included.
    pub(crate) total_len: usize,
}

impl WindowHeader {
    /// Parses the header of the window at the start of `buf`. `Complete` only once the whole
    /// window (all three sections) is in `buf`. The target size is checked against
    /// `max_window` as soon as it has arrived, before a streaming caller buffers the window.
    pub(crate) fn parse(buf: &[u8], form: ChecksumForm, max_window: u64) -> Result<Status<WindowHeader>, DecodeError> {
        let indicator = *need!(buf.first());
        if indicator & !(VCD_SOURCE | VCD_TARGET | VCD_CHECKSUM) != 0
            || indicator & (VCD_SOURCE | VCD_TARGET) == (VCD_SOURCE | VCD_TARGET)
        {
            return Err(DecodeError::InvalidWindowIndicator(indicator));
        }
        let mut pos = 1;
        let segment = if indicator & (VCD_SOURCE | VCD_TARGET) != 0 {
            // §4.2 order: length, then position.
            let len = need!(read_varint(buf, &mut pos)?);
            let seg_pos = need!(read_varint(buf, &mut pos)?);
            if indicator & VCD_SOURCE != 0 {
                Segment::Source { pos: seg_pos, len }
            } else {
                Segment::Target { pos: seg_pos, len }
            }
        } else {
            Segment::None
        };
        let delta_len = need!(read_varint(buf, &mut pos)?);
        let delta_start = pos;
        let mut peek = pos;
        let target_len = need!(read_varint(buf, &mut peek)?);
        if target_len > max_window {
            return Err(DecodeError::WindowTooLarge { size: target_len, limit: max_window });
        }
        // Real encoders spend at most about two delta bytes per target byte; anything far
        // beyond is refused rather than buffered.
        let max_delta_len = target_len.saturating_mul(4).saturating_add(64 * 1024);
        let too_large = DecodeError::DeltaTooLarge { size: delta_len, limit: max_delta_len };
        if delta_len > max_delta_len {
            return Err(too_large);
        }
        let total_len = usize::try_from(delta_len).ok().and_then(|d| delta_start.checked_add(d)).ok_or(too_large)?;
        let delta = need!(buf.get(delta_start..total_len));
        if peek > total_len {
            return Err(DecodeError::LengthMismatch);
        }
        // From here the whole window is present: running out is a length error, not Partial.
        let mut p = peek - delta_start;
        let delta_indicator = *delta.get(p).ok_or(DecodeError::LengthMismatch)?;
        p += 1;
        if delta_indicator != 0 {
            return Err(DecodeError::CompressedSections(delta_indicator));
        }
        let mut field =
            || -> Result<u64, DecodeError> { read_varint(delta, &mut p)?.ok_or(DecodeError::LengthMismatch) };
        let data_len = field()?;
        let inst_len = field()?;
        let addr_len = field()?;
        let checksum = if indicator & VCD_CHECKSUM != 0 {
            Some(match form {
                ChecksumForm::FourBytes => {
                    let bytes = delta.get(p..p + 4).ok_or(DecodeError::LengthMismatch)?;
                    p += 4;
                    u32::from_be_bytes([bytes[0], bytes[1], bytes[2], bytes[3]])
                }
                ChecksumForm::Varint => {
                    let v = read_varint(delta, &mut p)?.ok_or(DecodeError::LengthMismatch)?;
                    u32::try_from(v).map_err(|_| DecodeError::IntegerOverflow)?
                }
            })
        } else {
            None
        };
        let sections =
            data_len.checked_add(inst_len).and_then(|s| s.checked_add(addr_len)).ok_or(DecodeError::LengthMismatch)?;
        if (p as u64).checked_add(sections) != Some(delta_len) {
            return Err(DecodeError::LengthMismatch);
        }
        // The lengths add up to `delta_len`, which fits in memory: these cannot overflow.
        let data_start = delta_start + p;
        let inst_start = data_start + data_len as usize;
        let addr_start = inst_start + inst_len as usize;
        Ok(Status::Complete(
            WindowHeader {
                segment,
                target_len,
                checksum,
                data: data_start..inst_start,
                inst: inst_start..addr_start,
                addr: addr_start..total_len,
                total_len,
            },
            total_len,
        ))
    }
}

/// What the encoder writes for one window.
pub(crate) struct WindowParts<'a> {
    pub(crate) segment: Segment,
    pub(crate) target_len: u64,
    pub(crate) checksum: Option<(ChecksumForm, u32)>,
    pub(crate) data: &'a [u8],
    pub(crate) inst: &'a [u8],
    pub(crate) addr: &'a [u8],
}

impl WindowParts<'_> {
    pub(crate) fn write(&self, out: &mut Vec<u8>) {
        let mut indicator = match self.segment {
            Segment::None => 0,
            Segment::Source { .. } => VCD_SOURCE,
            Segment::Target { .. } => VCD_TARGET,
        };
        if self.checksum.is_some() {
            indicator |= VCD_CHECKSUM;
        }
        out.push(indicator);
        if let Segment::Source { pos, len } | Segment::Target { pos, len } = self.segment {
            varint::write(out, len);
            varint::write(out, pos);
        }
        let checksum_len = match self.checksum {
            None => 0,
            Some((ChecksumForm::FourBytes, _)) => 4,
            Some((ChecksumForm::Varint, c)) => varint::len(u64::from(c)),
        };
        let (d, i, a) = (self.data.len() as u64, self.inst.len() as u64, self.addr.len() as u64);
        let delta_len = varint::len(self.target_len)
            + 1
            + varint::len(d)
            + varint::len(i)
            + varint::len(a)
            + checksum_len
            + self.data.len()
            + self.inst.len()
            + self.addr.len();
        varint::write(out, delta_len as u64);
        varint::write(out, self.target_len);
        out.push(0);
        varint::write(out, d);
        varint::write(out, i);
        varint::write(out, a);
        match self.checksum {
            None => {}
            Some((ChecksumForm::FourBytes, c)) => out.extend_from_slice(&c.to_be_bytes()),
            Some((ChecksumForm::Varint, c)) => varint::write(out, u64::from(c)),
        }
        out.extend_from_slice(self.data);
        out.extend_from_slice(self.inst);
        out.extend_from_slice(self.addr);
    }
}

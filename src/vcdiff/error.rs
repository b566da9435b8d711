//! Typed errors of the VCDIFF codec.

/// Why a delta could not be decoded.
///
/// Every variant is a property of the input (or of the configured limits); the decoder never
/// panics on any input.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The input does not start with the VCDIFF magic bytes `D6 C3 C4`.
    #[error("not a VCDIFF delta (bad magic bytes)")]
    BadMagic,
    /// The version byte is neither 0 (RFC 3284) nor `S` (open-vcdiff's extension).
    #[error("unsupported VCDIFF version byte {0:#04x}")]
    UnsupportedVersion(u8),
    /// The header indicator has bits this decoder does not know.
    #[error("unknown bits in the header indicator {0:#04x}")]
    UnknownHeaderIndicator(u8),
    /// The delta uses a secondary compressor (VCD_DECOMPRESS); none is implemented.
    #[error("secondary compression (compressor id {0}) is not supported")]
    SecondaryCompression(u8),
    /// The delta's sections are flagged as compressed (Delta_Indicator) without a compressor.
    #[error("compressed window sections (delta indicator {0:#04x}) are not supported")]
    CompressedSections(u8),
    /// An application header or code table in the file header is larger than 64 KiB.
    #[error("file header part is too large")]
    HeaderTooLarge,
    /// The application-defined code table (VCD_CODETABLE) is malformed.
    #[error("invalid application-defined code table")]
    InvalidCodeTable,
    /// An integer has more continuation bytes than fit in 64 bits.
    #[error("integer overflows 64 bits")]
    IntegerOverflow,
    /// The window indicator has unknown bits, or both VCD_SOURCE and VCD_TARGET set.
    #[error("invalid window indicator {0:#04x}")]
    InvalidWindowIndicator(u8),
    /// The source segment lies outside the source (VCD_SOURCE) or the decoded target (VCD_TARGET).
    #[error("source segment is out of range")]
    SegmentOutOfRange,
    /// A VCD_TARGET window was met but the decoder was configured to refuse them.
    #[error("VCD_TARGET windows are not allowed by this decoder's configuration")]
    TargetSegmentRefused,
    /// A target window declares more bytes than the configured window limit.
    #[error("target window of {size} bytes exceeds the limit of {limit} bytes")]
    WindowTooLarge {
        /// Declared window size.
        size: u64,
        /// Configured limit.
        limit: u64,
    },
    /// A window's delta is far larger than any encoder writes for its target (more than four
    /// bytes per target byte, plus 64 KiB): refused before it is buffered.
    #[error("window delta of {size} bytes exceeds the {limit} bytes its target size allows")]
    DeltaTooLarge {
        /// Declared delta length.
        size: u64,
        /// Largest delta accepted for the window's target size.
        limit: u64,
    },
    /// The decoded output would exceed the configured total limit.
    #[error("decoded output would exceed the limit of {limit} bytes")]
    OutputTooLarge {
        /// Configured limit.
        limit: u64,
    },
    /// The window's length fields do not add up to its declared delta length.
    #[error("window section lengths do not add up to the delta length")]
    LengthMismatch,
    /// An instruction needs more bytes than its section has left.
    #[error("an instruction reads past the end of its section")]
    SectionOverrun,
    /// The instructions do not produce exactly the declared target window, or leave data unread.
    #[error("instructions do not match the declared target window")]
    TargetLengthMismatch,
    /// A COPY address is not before the current position, or its mode is unknown.
    #[error("invalid COPY address")]
    InvalidAddress,
    /// A COPY crosses the end of the source segment into data not yet decoded.
    #[error("COPY reads beyond the data decoded so far")]
    CopyOutOfRange,
    /// The window's Adler-32 checksum does not match the decoded bytes.
    #[error("window checksum mismatch (expected {expected:#010x}, got {actual:#010x})")]
    ChecksumMismatch {
        /// Checksum carried by the delta.
        expected: u32,
        /// Checksum of the bytes decoded.
        actual: u32,
    },
    /// The input ended in the middle of the header or of a window.
    #[error("delta is truncated")]
    Truncated,
}

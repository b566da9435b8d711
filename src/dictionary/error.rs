//! Typed errors of the RFC 9842 primitives.

/// Why a `dcz` or `dcb` stream could not be made or read.
///
/// Every variant is a property of the input, of the caller's arguments or of the configured
/// limits; nothing here panics on any input.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DictionaryError {
    /// The input is shorter than the coding's header (40 bytes for `dcz`, 36 for `dcb`).
    #[error("input is shorter than the {expected}-byte dictionary header")]
    TooShort {
        /// Length of the coding's header.
        expected: usize,
    },
    /// The header does not start with the coding's magic bytes.
    #[error("not a dictionary-compressed stream (bad magic bytes)")]
    BadMagic,
    /// The hash in the header is not the SHA-256 of the dictionary given.
    #[error("the stream was compressed with another dictionary (hash mismatch)")]
    HashMismatch,
    /// The compressed stream ends before it is complete.
    #[error("the compressed stream is truncated")]
    Truncated,
    /// Bytes follow the end of the compressed stream.
    #[error("bytes follow the end of the compressed stream")]
    TrailingData,
    /// The brotli stream is invalid, or was not made with this dictionary.
    #[error("invalid brotli stream")]
    CorruptBrotli,
    /// The brotli stream uses large-window brotli, which RFC 9842 §4 does not allow.
    #[error("large-window brotli is not allowed in dcb")]
    LargeWindow,
    /// A zstd frame declares a window larger than RFC 9842 §5 allows for this dictionary.
    #[error("zstd window of {window} bytes exceeds the limit of {limit} bytes")]
    WindowTooLarge {
        /// Window size the frame declares.
        window: u64,
        /// Largest window allowed with this dictionary.
        limit: u64,
    },
    /// The decoded output would exceed the caller's limit.
    #[error("decoded output would exceed the limit of {limit} bytes")]
    OutputTooLarge {
        /// The caller's limit.
        limit: usize,
    },
    /// The zstd level or brotli quality is outside the supported range.
    #[error("compression level {0} is out of range")]
    InvalidLevel(i32),
    /// More or fewer bytes were pushed than the content length declared to the encoder.
    #[error("declared content length {declared} but {actual} bytes were given")]
    ContentLengthMismatch {
        /// Length declared when the encoder was made.
        declared: u64,
        /// Bytes pushed so far.
        actual: u64,
    },
    /// zstd reported an error, named by zstd (for example a checksum mismatch).
    #[error("zstd: {0}")]
    Zstd(&'static str),
    /// The brotli encoder refused its input or could not allocate its buffers.
    #[error("the brotli encoder failed")]
    BrotliEncoder,
    /// zstd's dictionary trainer failed (too few or too small samples, for example).
    #[error("dictionary training failed: {0}")]
    Training(String),
}

/// Why an `Available-Dictionary` field (RFC 9842 §2.2) names no usable dictionary.
///
/// None of these is a reason to fail the request: a server that gets any of them answers as if
/// the field were absent, without a dictionary.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AvailableDictionaryError {
    /// The field is not one Structured Field Item (bad syntax, bad base64, or several values).
    #[error("not a structured-field item")]
    Syntax,
    /// The Item is not a byte sequence (a token, a string, a number, ...).
    #[error("not a structured-field byte sequence")]
    NotByteSequence,
    /// The byte sequence is not 32 bytes long, so it is no SHA-256 hash.
    #[error("a {0}-byte value is not a SHA-256 hash")]
    WrongLength(usize),
}

/// Why a `Use-As-Dictionary` (RFC 9842 §2.1) or `Dictionary-ID` (§2.3) value is invalid.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum UseAsDictionaryError {
    /// The field is not a Structured Field of the expected type (Dictionary, or String for
    /// `Dictionary-ID`).
    #[error("not a structured field of the expected type")]
    Syntax,
    /// The required `match` member is absent.
    #[error("the required `match` member is absent")]
    MissingMatch,
    /// A member has the wrong type (`match`, `id` not strings, `match-dest` not an inner list
    /// of strings, `type` not a token).
    #[error("the `{0}` member has the wrong type")]
    WrongType(&'static str),
    /// The `match` pattern has a regular-expression group, which §2.1.1 forbids.
    #[error("the `match` pattern has a regular-expression group")]
    RegexpGroup,
    /// The `id` is longer than the 1024 characters §2.1.3 allows.
    #[error("the id is {0} characters long (at most 1024)")]
    IdTooLong(usize),
    /// A string holds a character a Structured Field String cannot carry (non-ASCII or a
    /// control character).
    #[error("a string has a character outside printable ASCII")]
    InvalidString,
    /// The `type` is not a valid Structured Field Token.
    #[error("the dictionary type is not a valid token")]
    InvalidToken,
}

//! Typed errors of the SDCH primitives.

use super::id::SdchId;
use crate::vcdiff::DecodeError;

/// Why an SDCH dictionary file could not be read, or a [`SdchDictionaryBuilder`] could not
/// write one.
///
/// Line numbers count from 1 over the header block. Everything here is a property of the file
/// (or of the configured [`SdchLimits`]); nothing panics on any input.
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDictionary, SdchDictionaryError};
///
/// let err = SdchDictionary::parse(&b"Path: /m\n\npayload"[..]).unwrap_err();
/// assert_eq!(err, SdchDictionaryError::MissingDomain);
/// ```
///
/// [`SdchDictionaryBuilder`]: super::SdchDictionaryBuilder
/// [`SdchLimits`]: super::SdchLimits
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SdchDictionaryError {
    /// The file is larger than the configured cap (by default Chromium's 1,000,000 bytes).
    #[error("dictionary file of {size} bytes exceeds the limit of {limit} bytes")]
    TooLarge {
        /// Size of the file.
        size: usize,
        /// Configured limit.
        limit: usize,
    },
    /// No empty line ends the header block, so there is no payload.
    #[error("no empty line ends the dictionary header block")]
    NoHeaderEnd,
    /// The header block has more lines than the configured cap.
    #[error("the dictionary header block has more than {limit} lines")]
    TooManyHeaderLines {
        /// Configured limit.
        limit: usize,
    },
    /// A header line has no colon, or its name is empty or not a token.
    #[error("header line {line} is not `Name: value`")]
    MalformedHeaderLine {
        /// The line, counted from 1.
        line: usize,
    },
    /// A header value is empty, ends in whitespace, or holds a control or non-ASCII byte
    /// (a CR among them: the format's lines end in LF alone).
    #[error("header line {line} has an invalid value")]
    InvalidValue {
        /// The line, counted from 1.
        line: usize,
    },
    /// An attribute other than `Port` appears twice.
    #[error("the `{0}` attribute appears more than once")]
    DuplicateAttribute(&'static str),
    /// The required `Domain` attribute is absent.
    #[error("the required `Domain` attribute is absent")]
    MissingDomain,
    /// `Domain` is not a host name (labels of letters, digits, `-` and `_`, one optional
    /// leading dot).
    #[error("`Domain` is not a host name")]
    InvalidDomain,
    /// `Domain` has upper-case letters. Chromium compares it, as written, with the
    /// lower-cased host, so such a dictionary would never be used (the builder lower-cases).
    #[error("`Domain` has upper-case letters, which no host matches")]
    UpperCaseDomain,
    /// `Domain` is a top-level domain, has no inner dot, or is an IP address.
    #[error("`Domain` is a top-level domain or an IP address")]
    TopLevelDomain,
    /// `Path` does not start with `/`.
    #[error("`Path` does not start with `/`")]
    InvalidPath,
    /// `Format-Version` is not `1.0`.
    #[error("`Format-Version` is not 1.0")]
    UnsupportedFormatVersion,
    /// `Max-Age` is not a number of seconds.
    #[error("`Max-Age` is not a number of seconds")]
    InvalidMaxAge,
    /// `Port` is not one port number (0–65535); lists need one `Port` line each.
    #[error("`Port` is not one port number")]
    InvalidPort,
}

/// Why a request is outside a dictionary's scope (SDCH rules 10–12).
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDictionary, SdchScopeError};
///
/// let dict = SdchDictionary::builder("example.com").path("/m").payload(&b"x"[..]).build()?;
/// assert_eq!(dict.can_use("example.org", 80, "/m"), Err(SdchScopeError::DomainMismatch));
/// assert_eq!(dict.can_use("example.com", 80, "/n"), Err(SdchScopeError::PathMismatch));
/// # Ok::<_, tower_delta::dictionary::sdch::SdchDictionaryError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SdchScopeError {
    /// The host does not domain-match `Domain`.
    #[error("the host does not domain-match the dictionary's Domain")]
    DomainMismatch,
    /// The host is `H` followed by `Domain`, and `H` contains a dot.
    #[error("the host has a dotted prefix before the dictionary's Domain")]
    DottedPrefix,
    /// The dictionary lists ports and this one is not among them.
    #[error("the port is not listed by the dictionary")]
    PortMismatch,
    /// The path does not path-match `Path`.
    #[error("the path does not path-match the dictionary's Path")]
    PathMismatch,
}

/// Why an SDCH-encoded body could not be decoded.
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDecodeError, decode_sdch};
///
/// assert_eq!(decode_sdch([], b"short", 1 << 20), Err(SdchDecodeError::TooShort));
/// ```
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SdchDecodeError {
    /// The body is shorter than its 9-byte header (server id and NUL).
    #[error("the body is shorter than the 9-byte SDCH header")]
    TooShort,
    /// The first 8 bytes are not 8 URL-safe base64 characters.
    #[error("the body does not start with a server id")]
    InvalidServerId,
    /// The server id is not followed by a NUL byte.
    #[error("the server id is not followed by a NUL byte")]
    MissingNul,
    /// No dictionary held has this server id.
    #[error("no dictionary has server id {0}")]
    UnknownDictionary(SdchId),
    /// The VCDIFF data is invalid, truncated, has a bad checksum, uses VCD_TARGET windows, or
    /// decodes to more than the limit.
    #[error("vcdiff: {0}")]
    Vcdiff(#[from] DecodeError),
}

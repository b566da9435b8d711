//! Header parsing for RFC 3229 negotiation: entity tags and `If-None-Match` (RFC 9110 §8.8.3,
//! §13.1.2), `A-IM` instance-manipulation lists (RFC 3229 §10.5.3) and `Accept-Encoding`
//! (RFC 9110 §12.5.3) as the dictionary codings read it.
//!
//! The parsers work on raw field values, so they need no HTTP crate: pass every field line of
//! a header, in order (`HeaderMap::get_all(..).iter().map(|v| v.as_bytes())`). They are
//! linear in the input, allocate at most one small vector, stop at configurable caps, and
//! never fail: an element that does not parse is ignored, as RFC 9110 §5.6.1 asks of list
//! recipients, so a malformed header degrades to the normal full response.
//!
//! ```
//! use tower_delta::negotiate::{AcceptIm, IfNoneMatch, ListLimits};
//!
//! let inm = IfNoneMatch::parse([&b"\"v2\", W/\"v1\""[..]], ListLimits::default());
//! let tags: Vec<_> = inm.tags().iter().map(|t| t.opaque()).collect();
//! assert_eq!(tags, [&b"v2"[..], &b"v1"[..]]);
//!
//! let aim = AcceptIm::parse([&b"vcdiff, gzip;q=0.5, identity;q=0"[..]], ListLimits::default());
//! assert!(aim.accepts("VCDIFF"));
//! assert!(!aim.identity_acceptable());
//! ```

mod accept_encoding;
mod etag;
mod im;
pub(crate) mod list;

pub use accept_encoding::AcceptEncoding;
pub use etag::{EntityTag, IfNoneMatch};
pub use im::{AcceptIm, InstanceManipulation};
pub use list::ListLimits;
#[cfg(feature = "layer")]
pub(crate) use list::trim_ows as trim;
#[cfg(feature = "dictionary")]
pub(crate) use list::{Quoting, for_each_element};

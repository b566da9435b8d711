//! VCDIFF (RFC 3284): a generic differencing and compression format.
//!
//! The decoder reads every dialect a real decoder meets: strict RFC 3284 with default or
//! application-defined code tables, xdelta3's application header and Adler-32 checksum, and
//! open-vcdiff's `S` format (interleaved sections, its own checksum). It is push-style and
//! window by window ([`Decoder`]), or one-shot ([`decode`]); its limits ([`DecoderConfig`])
//! are enforced before anything is allocated.
//!
//! The encoder ([`Encoder`]) writes strict RFC 3284 by default, the only form every decoder
//! reads, and finds matches in the source and in the target already written.
//!
//! ```
//! use tower_delta::vcdiff::{decode, Encoder};
//!
//! let v1 = b"coordIndex=\"0 1 2 -1 2 3 0 -1\"";
//! let v2 = b"coordIndex=\"0 1 2 -1 2 3 0 -1 3 4 0 -1\"";
//! let delta = Encoder::new().encode(v1, v2);
//! assert_eq!(decode(v1, &delta)?, v2);
//! # Ok::<(), tower_delta::vcdiff::DecodeError>(())
//! ```

mod address_cache;
mod checksum;
mod code_table;
mod decoder;
mod default_loop;
mod encoder;
mod error;
mod fast;
mod header;
mod matcher;
mod varint;
mod window;
mod writer;

pub use decoder::{Decoder, DecoderConfig, decode, decode_with_config};
pub use encoder::{DEFAULT_LEVEL, Encoder, Format, MAX_WINDOW_SIZE, MIN_WINDOW_SIZE};
pub use error::DecodeError;

#[cfg(test)]
mod tests;

//! tower-delta: delta-encoded HTTP.
//!
//! - [`vcdiff`]: a complete RFC 3284 (VCDIFF) codec.
//! - [`negotiate`]: the header parsers the layers decide with (`If-None-Match`, `A-IM`,
//!   `Accept-Encoding`).
//! - [`delta`] (feature `layer`): RFC 3229 delta encoding as a tower layer, `DeltaLayer`;
//!   [`store`] holds what it has served; [`client`] rebuilds 226 responses.
//! - [`dictionary`]: shared dictionaries, RFC 9842 (`dcz`, `dcb`, and with `layer` the
//!   `DictionaryLayer`) and SDCH ([`dictionary::sdch`]).
//! - [`lod`] (feature `lod`): levels of detail of 3D models, X3D in and out, MPEG-DASH MPD.
//! - [`proxy`] (feature `proxy`): the forwarding service of the reverse-proxy sidecar.
#![deny(unsafe_code)]
#![warn(missing_docs, unreachable_pub)]

#[cfg(feature = "layer")]
pub mod client;
#[cfg(feature = "layer")]
pub mod delta;
#[cfg(feature = "dictionary")]
pub mod dictionary;
#[cfg(feature = "layer")]
mod headers;
#[cfg(feature = "lod")]
pub mod lod;
pub mod negotiate;
#[cfg(feature = "proxy")]
pub mod proxy;
#[cfg(feature = "layer")]
pub mod store;
pub mod vcdiff;

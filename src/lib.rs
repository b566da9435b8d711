//! tower-delta: delta-encoded HTTP.
//!
//! This crate will hold a tower layer speaking RFC 3229 (delta encoding in HTTP) with VCDIFF
//! deltas, shared-dictionary compression (SDCH and RFC 9842), and a level-of-detail server for
//! 3D models. Present now: [`vcdiff`], a complete RFC 3284 codec, and [`negotiate`], the
//! header parsers the RFC 3229 layer decides with.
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

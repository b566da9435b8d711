//! SDCH, Google's Shared Dictionary Compression over HTTP (2008; Chromium until 2017): the
//! primitives, and with feature `layer` a tower middleware that serves dictionaries and
//! encodes responses with them.
//!
//! - [`SdchDictionary`]: reads and (through [`SdchDictionary::builder`]) writes a dictionary
//!   file, gives its [`client_id`](SdchDictionary::client_id) and
//!   [`server_id`](SdchDictionary::server_id), and decides its scope
//!   ([`can_set`](SdchDictionary::can_set), [`can_use`](SdchDictionary::can_use),
//!   [`domain_match`], [`path_match`]).
//! - [`AvailDictionary`]: the `Avail-Dictionary` request field.
//! - [`SdchEncoder`], [`encode_sdch`], [`decode_sdch`], [`split_sdch_body`]: the encoded body,
//!   server id + NUL + VCDIFF against the dictionary payload.
//! - `SdchLayer` (feature `layer`): the middleware.
//!
//! Rule numbers in the docs are those of `spec-checklists.md` §1.3; `rfc-notes/sdch.md` says
//! how each is met and where it is tested.
//!
//! A round trip as server and client see it:
//!
//! ```
//! use tower_delta::dictionary::sdch::{AvailDictionary, SdchDictionary, decode_sdch, encode_sdch};
//! use tower_delta::negotiate::ListLimits;
//!
//! // The server publishes a dictionary for the models under /m.
//! let dict = SdchDictionary::builder("example.com")
//!     .path("/m")
//!     .max_age(86400)
//!     .payload(&b"<X3D><Scene><Shape><IndexedFaceSet coordIndex=\""[..])
//!     .build()?;
//!
//! // A client that stored it names it by client id on a request in its scope.
//! assert_eq!(dict.can_use("example.com", 80, "/m/bunny"), Ok(()));
//! let header = dict.client_id().to_string();
//!
//! // The server finds the dictionary by that id and encodes against its payload.
//! let avail = AvailDictionary::parse([header.as_bytes()], ListLimits::default());
//! assert!(avail.contains(&dict.client_id()));
//! let page = b"<X3D><Scene><Shape><IndexedFaceSet coordIndex=\"0 1 2 -1\"/></Shape></Scene></X3D>";
//! let body = encode_sdch(&dict, page);
//!
//! // The client finds the dictionary by the server id the body starts with.
//! assert_eq!(decode_sdch([&dict], &body, 1 << 20)?, page);
//! # Ok::<_, Box<dyn std::error::Error>>(())
//! ```

mod codec;
mod error;
mod file;
mod id;
mod scope;

pub use codec::{SDCH_HEADER_LEN, SdchEncoder, decode_sdch, encode_sdch, split_sdch_body};
pub use error::{SdchDecodeError, SdchDictionaryError, SdchScopeError};
pub use file::{DEFAULT_MAX_AGE, DEFAULT_MAX_DICTIONARY_SIZE, SdchDictionary, SdchDictionaryBuilder, SdchLimits};
pub use id::{AvailDictionary, SdchId};
pub use scope::{domain_match, path_match};

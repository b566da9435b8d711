//! RFC 9842 negotiation as a tower middleware.

mod secure;

pub use secure::{SecureContext, SecureTransport};

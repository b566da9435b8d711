//! Errors of the client layer.

use crate::vcdiff::DecodeError;

/// Why the client could not produce a response.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DeltaClientError<E> {
    /// The inner service failed.
    #[error("inner service failed")]
    Inner(#[source] E),
    /// The response body failed while it was read.
    #[error("response body failed: {0}")]
    Body(crate::delta::BoxError),
    /// A 226 named a base this client did not offer, or used a manipulation it did not ask for.
    #[error("226 response does not match what was asked for")]
    UnexpectedDelta,
    /// A 304 named none of the instances this client offered (and the caller's request had
    /// no condition of its own, so there is no body to answer it with).
    #[error("304 response names none of the offered instances")]
    UnexpectedNotModified,
    /// The delta did not decode against its base.
    #[error("delta does not decode: {0}")]
    Decode(#[from] DecodeError),
    /// The `vcdiff, gzip` / `vcdiff, deflate` layer did not decompress.
    #[error("compressed delta does not decompress")]
    Decompress,
    /// The reconstruction does not hash to the ETag the server sent.
    #[error("reconstructed instance does not match its ETag")]
    Integrity,
}

impl<E> DeltaClientError<E> {
    /// The server's answer to the offered bases could not be turned into a 200 (as opposed
    /// to the exchange failing).
    pub(crate) fn is_unusable_answer(&self) -> bool {
        matches!(
            self,
            DeltaClientError::UnexpectedDelta
                | DeltaClientError::UnexpectedNotModified
                | DeltaClientError::Decode(_)
                | DeltaClientError::Decompress
                | DeltaClientError::Integrity
        )
    }
}

//! Counters of the proxy's traffic with the upstream, for logs and metrics.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Debug, Default)]
pub(crate) struct ProxyCounters {
    pub(crate) forwarded: AtomicU64,
    pub(crate) connect: AtomicU64,
    pub(crate) timeout: AtomicU64,
    pub(crate) reset: AtomicU64,
    pub(crate) other: AtomicU64,
    pub(crate) bytes_from_upstream: AtomicU64,
}

impl ProxyCounters {
    pub(crate) fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }
}

/// A handle on a [`Proxy`](super::Proxy)'s counters, shared by all its clones.
///
/// ```
/// use tower_delta::proxy::Proxy;
///
/// let proxy = Proxy::new("http://127.0.0.1:8080")?;
/// let stats = proxy.stats();
/// assert_eq!(stats.snapshot().forwarded, 0);
/// # Ok::<(), tower_delta::proxy::ProxyError>(())
/// ```
#[derive(Debug, Clone, Default)]
pub struct ProxyStats(pub(crate) Arc<ProxyCounters>);

/// The counters at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub struct ProxySnapshot {
    /// Requests sent upstream (including those that then failed).
    pub forwarded: u64,
    /// Requests answered 502 because no connection to the upstream could be made.
    pub connect_errors: u64,
    /// Requests answered 504 because the upstream's response head did not arrive in time.
    pub timeouts: u64,
    /// Upstream bodies that broke off before their end.
    pub resets: u64,
    /// Requests answered 502 for any other upstream failure (a close before the response head,
    /// a malformed response).
    pub other_errors: u64,
    /// Body bytes received from the upstream.
    pub bytes_from_upstream: u64,
}

impl ProxyStats {
    /// The current values.
    ///
    /// ```
    /// let stats = tower_delta::proxy::ProxyStats::default();
    /// assert_eq!(stats.snapshot().bytes_from_upstream, 0);
    /// ```
    pub fn snapshot(&self) -> ProxySnapshot {
        let c = &self.0;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ProxySnapshot {
            forwarded: get(&c.forwarded),
            connect_errors: get(&c.connect),
            timeouts: get(&c.timeout),
            resets: get(&c.reset),
            other_errors: get(&c.other),
            bytes_from_upstream: get(&c.bytes_from_upstream),
        }
    }
}

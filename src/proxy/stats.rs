//! Counters of the proxy's traffic with the upstream, for logs and metrics.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Upper bounds of the upstream latency histogram, in seconds (Prometheus `le`), from a
/// loopback origin's fraction of a millisecond to the default 30 s timeout. Fixed, so that
/// histograms of several proxies can be summed.
pub const LATENCY_BUCKETS: [f64; 14] =
    [0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];

#[derive(Debug, Default)]
pub(crate) struct ProxyCounters {
    pub(crate) forwarded: AtomicU64,
    pub(crate) connect: AtomicU64,
    pub(crate) timeout: AtomicU64,
    pub(crate) reset: AtomicU64,
    pub(crate) other: AtomicU64,
    pub(crate) bytes_from_upstream: AtomicU64,
    pub(crate) upgrades: AtomicU64,
    /// Tunnels copying bytes now.
    pub(crate) open_tunnels: AtomicU64,
    /// Woken when the last open tunnel closes.
    tunnels_idle: tokio::sync::Notify,
    /// Non-cumulative counts per bucket; the last one is `+Inf`.
    latency_buckets: [AtomicU64; LATENCY_BUCKETS.len() + 1],
    latency_micros: AtomicU64,
}

impl ProxyCounters {
    pub(crate) fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    /// Counts a tunnel open until the guard is dropped (however its task ends).
    pub(crate) fn open_tunnel(self: &Arc<Self>) -> TunnelGuard {
        Self::add(&self.upgrades, 1);
        self.open_tunnels.fetch_add(1, Ordering::SeqCst);
        TunnelGuard(self.clone())
    }

    pub(crate) fn observe_latency(&self, latency: Duration) {
        let seconds = latency.as_secs_f64();
        let bucket = LATENCY_BUCKETS.iter().position(|&le| seconds <= le).unwrap_or(LATENCY_BUCKETS.len());
        Self::add(&self.latency_buckets[bucket], 1);
        Self::add(&self.latency_micros, u64::try_from(latency.as_micros()).unwrap_or(u64::MAX));
    }
}

/// An open tunnel, counted in [`ProxySnapshot::open_tunnels`] while it lives.
pub(crate) struct TunnelGuard(Arc<ProxyCounters>);

impl Drop for TunnelGuard {
    fn drop(&mut self) {
        if self.0.open_tunnels.fetch_sub(1, Ordering::SeqCst) == 1 {
            self.0.tunnels_idle.notify_waiters();
        }
    }
}

/// The upstream latency histogram at one moment: the time from sending a request to the
/// upstream's response head (or failure), over every forwarded request.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[non_exhaustive]
pub struct LatencySnapshot {
    /// Cumulative counts: `cumulative[i]` requests took at most [`LATENCY_BUCKETS`]`[i]`;
    /// the last entry is every request (`+Inf`).
    pub cumulative: [u64; LATENCY_BUCKETS.len() + 1],
    /// The sum of all latencies, in seconds.
    pub sum_seconds: f64,
}

impl LatencySnapshot {
    /// How many requests were observed.
    ///
    /// ```
    /// assert_eq!(tower_delta::proxy::ProxyStats::default().snapshot().latency.count(), 0);
    /// ```
    pub fn count(&self) -> u64 {
        self.cumulative[LATENCY_BUCKETS.len()]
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
#[derive(Debug, Clone, Copy, PartialEq, Default)]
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
    /// Protocol upgrades (WebSocket and others) tunnelled to the upstream.
    pub upgrades: u64,
    /// Of those, the tunnels still open.
    pub open_tunnels: u64,
    /// Time to the upstream's response head.
    pub latency: LatencySnapshot,
}

impl ProxyStats {
    /// Resolves once no tunnel is open (at once if none is): a graceful shutdown waits for it,
    /// since a tunnel outlives the request that opened it and no connection tracking sees it.
    ///
    /// ```
    /// # tokio::runtime::Runtime::new().unwrap().block_on(async {
    /// let stats = tower_delta::proxy::ProxyStats::default();
    /// stats.tunnels_closed().await;
    /// assert_eq!(stats.snapshot().open_tunnels, 0);
    /// # });
    /// ```
    pub async fn tunnels_closed(&self) {
        loop {
            // Created before the check: a Notified hears notify_waiters from its creation on.
            let idle = self.0.tunnels_idle.notified();
            if self.0.open_tunnels.load(Ordering::SeqCst) == 0 {
                return;
            }
            idle.await;
        }
    }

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
            upgrades: get(&c.upgrades),
            open_tunnels: c.open_tunnels.load(Ordering::SeqCst),
            latency: {
                let mut cumulative = [0; LATENCY_BUCKETS.len() + 1];
                let mut running = 0;
                for (slot, count) in cumulative.iter_mut().zip(&c.latency_buckets) {
                    running += get(count);
                    *slot = running;
                }
                LatencySnapshot { cumulative, sum_seconds: get(&c.latency_micros) as f64 / 1e6 }
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latencies_fall_in_cumulative_buckets() {
        let stats = ProxyStats::default();
        for ms in [0, 3, 3, 40, 60_000] {
            stats.0.observe_latency(Duration::from_millis(ms));
        }
        let l = stats.snapshot().latency;
        assert_eq!(l.count(), 5);
        assert_eq!(l.cumulative[0], 1, "0 ms <= 0.5 ms");
        assert_eq!(l.cumulative[3], 3, "3 ms <= 5 ms");
        assert_eq!(l.cumulative[6], 4, "40 ms <= 50 ms");
        assert_eq!(l.cumulative[LATENCY_BUCKETS.len() - 1], 4, "a minute is beyond 10 s");
        assert!((l.sum_seconds - 60.046).abs() < 1e-9, "{}", l.sum_seconds);
    }

    #[tokio::test]
    async fn tunnels_closed_waits_for_the_last_open_tunnel() {
        let stats = ProxyStats::default();
        let (first, second) = (stats.0.open_tunnel(), stats.0.open_tunnel());
        assert_eq!((stats.snapshot().upgrades, stats.snapshot().open_tunnels), (2, 2));
        let waiting = tokio::spawn({
            let stats = stats.clone();
            async move { stats.tunnels_closed().await }
        });
        drop(first);
        tokio::task::yield_now().await;
        assert!(!waiting.is_finished(), "one tunnel is still open");
        drop(second);
        waiting.await.unwrap();
        assert_eq!(stats.snapshot().open_tunnels, 0);
    }
}

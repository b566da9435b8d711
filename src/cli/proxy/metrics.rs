//! `/metrics`: what the proxy counts, in the Prometheus text exposition format (0.0.4).
//!
//! Written by hand: a few dozen values read from atomics need no registry, and the library's
//! counters stay free of a global recorder. Hit rates are left to the scraper
//! (`rate(tower_delta_delta_bases_total{result="hit"}[5m]) / rate(tower_delta_delta_bases_total[5m])`),
//! as Prometheus prefers counters to precomputed ratios.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};

use tower_delta::delta::DeltaStats;
use tower_delta::dictionary::DictionaryStats;
use tower_delta::proxy::{LATENCY_BUCKETS, ProxyStats};
use tower_delta::store::{MemoryDeltaCache, MemoryDictionaryStore, MemoryStore};

/// Requests by status class and bytes written to clients, counted outside both layers so
/// they describe what clients actually got.
#[derive(Debug, Default)]
pub(super) struct Traffic {
    pub(super) by_class: [AtomicU64; 5],
    pub(super) bytes_to_clients: AtomicU64,
}

/// What the dictionary layer exposes.
pub(super) struct DictionaryObserved {
    pub(super) stats: DictionaryStats,
    pub(super) store: MemoryDictionaryStore,
    pub(super) encoded: MemoryDeltaCache,
}

/// Everything `/metrics` reports.
pub(super) struct Observed {
    pub(super) traffic: Traffic,
    pub(super) delta: DeltaStats,
    pub(super) proxy: ProxyStats,
    pub(super) store: MemoryStore,
    pub(super) store_max_bytes: u64,
    pub(super) cache: MemoryDeltaCache,
    pub(super) dictionary: Option<DictionaryObserved>,
}

/// One exposition being written: each method writes one metric family, `# HELP` and
/// `# TYPE` first.
struct Exposition {
    out: String,
}

impl Exposition {
    fn head(&mut self, name: &str, kind: &str, help: &str) {
        let _ = writeln!(self.out, "# HELP {name} {help}\n# TYPE {name} {kind}");
    }

    /// A family of one unlabelled sample.
    fn single(&mut self, name: &str, kind: &str, help: &str, value: u64) {
        self.head(name, kind, help);
        let _ = writeln!(self.out, "{name} {value}");
    }

    fn counter(&mut self, name: &str, help: &str, value: u64) {
        self.single(name, "counter", help, value);
    }

    fn gauge(&mut self, name: &str, help: &str, value: u64) {
        self.single(name, "gauge", help, value);
    }

    /// A counter family with one label, one sample per value of it.
    fn counters(&mut self, name: &str, help: &str, label: &str, samples: &[(&str, u64)]) {
        self.head(name, "counter", help);
        for (value_of_label, value) in samples {
            let _ = writeln!(self.out, "{name}{{{label}=\"{value_of_label}\"}} {value}");
        }
    }

    /// A histogram from cumulative bucket counts (the last one `+Inf`, which is the count).
    fn histogram(&mut self, name: &str, help: &str, bounds: &[f64], cumulative: &[u64], sum: f64) {
        self.head(name, "histogram", help);
        for (le, count) in bounds.iter().zip(cumulative) {
            let _ = writeln!(self.out, "{name}_bucket{{le=\"{le}\"}} {count}");
        }
        let count = cumulative.last().copied().unwrap_or(0);
        let _ = writeln!(self.out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let _ = writeln!(self.out, "{name}_sum {sum}");
        let _ = writeln!(self.out, "{name}_count {count}");
    }
}

pub(super) async fn render(observed: &Observed) -> String {
    // moka updates weighted sizes and runs evictions lazily: catch up so the gauges are current.
    observed.store.run_pending_tasks().await;
    observed.cache.run_pending_tasks().await;
    if let Some(d) = &observed.dictionary {
        d.store.run_pending_tasks().await;
        d.encoded.run_pending_tasks().await;
    }
    let mut m = Exposition { out: String::new() };
    let t = &observed.traffic;
    let class = |i: usize| t.by_class[i].load(Ordering::Relaxed);
    m.counters(
        "tower_delta_requests_total",
        "Requests answered, by status class.",
        "class",
        &[("1xx", class(0)), ("2xx", class(1)), ("3xx", class(2)), ("4xx", class(3)), ("5xx", class(4))],
    );
    let d = observed.delta.snapshot();
    m.counters(
        "tower_delta_responses_total",
        "Responses by delta-layer outcome: delta (226), not_modified (304), full (200 buffered), passthrough (not eligible), not_acceptable (406).",
        "outcome",
        &[
            ("delta", d.delta),
            ("not_modified", d.not_modified),
            ("full", d.full),
            ("passthrough", d.passthrough),
            ("not_acceptable", d.not_acceptable),
        ],
    );
    m.counter("tower_delta_bytes_saved_total", "Body bytes not sent thanks to 226 responses.", d.bytes_saved);
    m.counters(
        "tower_delta_delta_bases_total",
        "Delta requests by whether an offered base was held in the instance store.",
        "result",
        &[("hit", d.base_hits), ("miss", d.base_misses)],
    );
    m.counters(
        "tower_delta_deltas_total",
        "Deltas by whether they were computed or taken from the delta cache (a cache hit).",
        "source",
        &[("computed", d.deltas_computed), ("cache", d.delta_cache_hits)],
    );
    let p = observed.proxy.snapshot();
    m.counter("tower_delta_upstream_requests_total", "Requests sent to the upstream.", p.forwarded);
    m.counters(
        "tower_delta_upstream_errors_total",
        "Upstream failures by kind.",
        "kind",
        &[("connect", p.connect_errors), ("timeout", p.timeouts), ("reset", p.resets), ("other", p.other_errors)],
    );
    m.histogram(
        "tower_delta_upstream_latency_seconds",
        "Time from sending a request upstream to its response head (or failure).",
        &LATENCY_BUCKETS,
        &p.latency.cumulative,
        p.latency.sum_seconds,
    );
    m.counter("tower_delta_upgrades_total", "Protocol upgrades (WebSocket) tunnelled to the upstream.", p.upgrades);
    m.gauge("tower_delta_upgrades_open", "Tunnels open now; a graceful shutdown waits for them.", p.open_tunnels);
    m.counter("tower_delta_upstream_bytes_total", "Body bytes received from the upstream.", p.bytes_from_upstream);
    m.counter(
        "tower_delta_client_bytes_total",
        "Body bytes handed to client connections.",
        t.bytes_to_clients.load(Ordering::Relaxed),
    );
    m.gauge("tower_delta_store_bytes", "Weighted size of the instance store.", observed.store.weighted_size());
    m.gauge("tower_delta_store_max_bytes", "Bound of the instance store (--store-bytes).", observed.store_max_bytes);
    m.counter(
        "tower_delta_store_evictions_total",
        "Instances dropped from the store for space, age or the per-resource bound.",
        observed.store.evictions(),
    );
    m.gauge("tower_delta_delta_cache_bytes", "Weighted size of the delta cache.", observed.cache.weighted_size());
    m.counter(
        "tower_delta_delta_cache_evictions_total",
        "Deltas dropped from the delta cache for space.",
        observed.cache.evictions(),
    );
    if let Some(dictionary) = &observed.dictionary {
        let x = dictionary.stats.snapshot();
        m.counters(
            "tower_delta_dictionary_responses_total",
            "Responses by dictionary-layer outcome: dcz, dcb, plain (br, zstd or gzip without a dictionary, --compress), identity (eligible, sent uncompressed), passthrough (not eligible).",
            "outcome",
            &[
                ("dcz", x.dcz),
                ("dcb", x.dcb),
                ("plain", x.plain),
                ("identity", x.requests.saturating_sub(x.passthrough + x.dcz + x.dcb + x.plain)),
                ("passthrough", x.passthrough),
            ],
        );
        m.counters(
            "tower_delta_dictionary_lookups_total",
            "Offered dictionaries by whether the store held them (refused: not a secure context, or §9.3.3).",
            "result",
            &[("hit", x.dcz + x.dcb + x.declined), ("miss", x.dictionary_misses), ("refused", x.refused)],
        );
        m.counter("tower_delta_dictionaries_registered_total", "Responses kept as dictionaries.", x.registered);
        m.counter(
            "tower_delta_dictionary_bytes_saved_total",
            "Body bytes not sent thanks to dictionary compression.",
            x.bytes_saved,
        );
        m.gauge(
            "tower_delta_dictionary_store_bytes",
            "Weighted size of the dictionary store.",
            dictionary.store.weighted_size(),
        );
        m.counter(
            "tower_delta_dictionary_store_evictions_total",
            "Dictionaries dropped for space or idleness.",
            dictionary.store.evictions(),
        );
        m.gauge(
            "tower_delta_dictionary_encoded_cache_bytes",
            "Weighted size of the cache of dictionary-compressed bodies.",
            dictionary.encoded.weighted_size(),
        );
    }
    m.out
}

#[cfg(test)]
mod tests {
    use super::Exposition;

    #[test]
    fn a_histogram_has_cumulative_buckets_inf_sum_and_count() {
        let mut m = Exposition { out: String::new() };
        m.histogram("h", "help.", &[0.5, 1.0], &[1, 3, 4], 2.25);
        assert_eq!(
            m.out,
            "# HELP h help.\n# TYPE h histogram\nh_bucket{le=\"0.5\"} 1\nh_bucket{le=\"1\"} 3\n\
             h_bucket{le=\"+Inf\"} 4\nh_sum 2.25\nh_count 4\n"
        );
    }

    #[test]
    fn labelled_counters_share_one_head() {
        let mut m = Exposition { out: String::new() };
        m.counters("c_total", "help.", "kind", &[("a", 1), ("b", 2)]);
        assert_eq!(
            m.out,
            "# HELP c_total help.\n# TYPE c_total counter\nc_total{kind=\"a\"} 1\nc_total{kind=\"b\"} 2\n"
        );
    }
}

//! The proxy's settings: flags and environment variables over an optional TOML file over the
//! defaults.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use super::{
    Dictionaries, DictionaryPattern, ProxyArgs, USE_AS_DICTIONARY_ENV, parse_duration, parse_pattern,
    parse_pattern_list,
};

/// The `--config` file: every setting optional, keys spelt as the flags. Durations, patterns
/// and the `dictionaries` mode are strings, parsed as their flags are.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct File {
    upstream: Option<String>,
    upstream_ca: Option<PathBuf>,
    listen: Option<SocketAddr>,
    admin: Option<SocketAddr>,
    max_body: Option<u64>,
    store_bytes: Option<u64>,
    delta_cache_bytes: Option<u64>,
    upstream_timeout: Option<String>,
    upstream_read_timeout: Option<String>,
    rewrite_host: Option<bool>,
    shutdown_grace: Option<u64>,
    max_connections: Option<u64>,
    threads: Option<u16>,
    dictionaries: Option<String>,
    use_as_dictionary: Option<Vec<String>>,
    dictionary_bytes: Option<u64>,
    dictionary_max_age: Option<u64>,
    compress: Option<bool>,
}

/// What the proxy runs with.
#[derive(Debug)]
pub(super) struct Settings {
    pub(super) upstream: String,
    pub(super) upstream_ca: Option<PathBuf>,
    pub(super) listen: SocketAddr,
    pub(super) admin: SocketAddr,
    pub(super) max_body: u64,
    pub(super) store_bytes: u64,
    pub(super) delta_cache_bytes: u64,
    pub(super) upstream_timeout: Duration,
    pub(super) upstream_read_timeout: Duration,
    pub(super) rewrite_host: bool,
    pub(super) shutdown_grace: u64,
    pub(super) max_connections: usize,
    /// None: tokio's default, one per core.
    pub(super) threads: Option<u16>,
    pub(super) dictionaries: Dictionaries,
    pub(super) use_as_dictionary: Vec<DictionaryPattern>,
    pub(super) dictionary_bytes: u64,
    pub(super) dictionary_max_age: u64,
    pub(super) compress: bool,
}

fn read(path: &Path) -> Result<File, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("--config {}: {e}", path.display()))?;
    toml::from_str(&text).map_err(|e| format!("--config {}: {}", path.display(), toml_error(&text, &e)))
}

/// toml's message ("unknown field `store-byte`, expected one of ...") and its line: toml's
/// own Display quotes the offending lines under it, which would break the one-line rule for
/// errors.
fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let message = e.message().trim_end().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let line = 1 + text.as_bytes()[..span.start.min(text.len())].iter().filter(|&&b| b == b'\n').count();
            format!("line {line}: {message}")
        }
        None => message,
    }
}

/// Flags and environment variables win over the file, the file over the defaults.
pub(super) fn resolve(args: ProxyArgs) -> Result<Settings, String> {
    let file = match &args.config {
        Some(path) => read(path)?,
        None => File::default(),
    };
    let in_file = |key: &str, e: String| format!("--config: {key}: {e}");
    let upstream_timeout = match (args.upstream_timeout, file.upstream_timeout) {
        (Some(d), _) => d,
        (None, Some(text)) => parse_duration(&text).map_err(|e| in_file("upstream-timeout", e))?,
        (None, None) => Duration::from_secs(30),
    };
    let upstream_read_timeout = match (args.upstream_read_timeout, file.upstream_read_timeout) {
        (Some(d), _) => d,
        (None, Some(text)) => parse_duration(&text).map_err(|e| in_file("upstream-read-timeout", e))?,
        (None, None) => Duration::from_secs(60),
    };
    let dictionaries = match (args.dictionaries, file.dictionaries) {
        (Some(d), _) => d,
        (None, Some(text)) => {
            <Dictionaries as clap::ValueEnum>::from_str(&text, false).map_err(|e| in_file("dictionaries", e))?
        }
        (None, None) => Dictionaries::Loopback,
    };
    // The flag, else its environment variable (empty counts as unset, as clap has it for
    // the others), else the file.
    let use_as_dictionary = if !args.use_as_dictionary.is_empty() {
        args.use_as_dictionary
    } else if let Some(text) = std::env::var_os(USE_AS_DICTIONARY_ENV).filter(|t| !t.is_empty()) {
        let text = text.to_str().ok_or_else(|| format!("{USE_AS_DICTIONARY_ENV}: not UTF-8"))?;
        parse_pattern_list(text).map_err(|e| format!("{USE_AS_DICTIONARY_ENV}: {e}"))?
    } else {
        let patterns = file.use_as_dictionary.unwrap_or_default();
        patterns
            .iter()
            .map(|p| parse_pattern(p))
            .collect::<Result<_, _>>()
            .map_err(|e| in_file("use-as-dictionary", e))?
    };
    let upstream = args
        .upstream
        .or(file.upstream)
        .ok_or("no upstream: give --upstream URL, TOWER_DELTA_UPSTREAM or `upstream` in --config")?;
    Ok(Settings {
        upstream,
        upstream_ca: args.upstream_ca.or(file.upstream_ca),
        listen: args.listen.or(file.listen).unwrap_or(SocketAddr::from(([127, 0, 0, 1], 8081))),
        admin: args.admin.or(file.admin).unwrap_or(SocketAddr::from(([127, 0, 0, 1], 9091))),
        max_body: args.max_body.or(file.max_body).unwrap_or(8 << 20),
        store_bytes: args.store_bytes.or(file.store_bytes).unwrap_or(256 << 20),
        delta_cache_bytes: args.delta_cache_bytes.or(file.delta_cache_bytes).unwrap_or(64 << 20),
        upstream_timeout,
        upstream_read_timeout,
        rewrite_host: args.rewrite_host.or(file.rewrite_host).unwrap_or(false),
        shutdown_grace: args.shutdown_grace.or(file.shutdown_grace).unwrap_or(10),
        max_connections: match args.max_connections.or(file.max_connections).unwrap_or(4096) {
            // The flag's range, for the file too (tokio's semaphore panics past about 2^61).
            n @ 1..=1_000_000 => usize::try_from(n).unwrap_or(1_000_000),
            _ => return Err(in_file("max-connections", "must be between 1 and 1000000".into())),
        },
        threads: match args.threads.or(file.threads) {
            Some(0) => return Err(in_file("threads", "must be at least 1".into())),
            threads => threads,
        },
        dictionaries,
        use_as_dictionary,
        dictionary_bytes: args.dictionary_bytes.or(file.dictionary_bytes).unwrap_or(128 << 20),
        dictionary_max_age: args.dictionary_max_age.or(file.dictionary_max_age).unwrap_or(3600),
        compress: args.compress.or(file.compress).unwrap_or(false),
    })
}

#[cfg(test)]
mod tests {
    use super::File;

    #[test]
    fn every_flag_is_a_key_and_unknown_keys_are_named() {
        let all = r#"
            upstream = "http://127.0.0.1:8000"
            upstream-ca = "ca.pem"
            listen = "127.0.0.1:1"
            admin = "127.0.0.1:2"
            max-body = 1
            store-bytes = 2
            delta-cache-bytes = 3
            upstream-timeout = "2s"
            upstream-read-timeout = "3s"
            rewrite-host = true
            shutdown-grace = 4
            threads = 1
            dictionaries = "always"
            use-as-dictionary = ["/a/*"]
            dictionary-bytes = 5
            dictionary-max-age = 6
            compress = true
        "#;
        let file: File = toml::from_str(all).unwrap();
        assert_eq!((file.dictionary_bytes, file.dictionary_max_age), (Some(5), Some(6)));
        assert_eq!((file.upstream_read_timeout.as_deref(), file.compress), (Some("3s"), Some(true)));
        let text = "upstream = \"http://127.0.0.1:8000\"\nstore-byte = 3\n";
        let error = super::toml_error(text, &toml::from_str::<File>(text).unwrap_err());
        assert!(error.starts_with("line 2: unknown field `store-byte`"), "{error}");
        assert_eq!(error.lines().count(), 1, "{error}");
    }
}

//! Subcommands of the `tower-delta` binary.

use clap::error::ErrorKind;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// `println!` for reports: a reader that went away (`tower-delta bench lod … | head`) ends the
/// process quietly, with the status a C tool killed by SIGPIPE has, instead of a panic.
macro_rules! outln {
    () => { $crate::cli::write_line(format_args!("")) };
    ($($arg:tt)*) => { $crate::cli::write_line(format_args!($($arg)*)) };
}

/// What [`outln!`] does.
pub(crate) fn write_line(args: std::fmt::Arguments<'_>) {
    let mut line = args.to_string();
    line.push('\n');
    if let Err(message) = write_stdout(line.as_bytes()) {
        eprintln!("tower-delta: {message}");
        std::process::exit(1);
    }
}

/// Writes `bytes` to standard output and flushes. A reader that went away ends the process
/// quietly with the status a C tool killed by SIGPIPE has, 141: it asked for no more.
pub(crate) fn write_stdout(bytes: &[u8]) -> Result<(), String> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(bytes).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => std::process::exit(141),
        Err(e) => Err(format!("standard output: {e}")),
    }
}

/// Logs for `serve` and `proxy`: on stderr, since stdout carries only the start-up lines
/// scripts read; `RUST_LOG` or `info`; colour only for a person at a terminal (a log file or a
/// collector gets plain text).
pub(crate) fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false)
        .with_ansi(ansi)
        .with_writer(std::io::stderr)
        .init();
}

/// Writes `path` through a temporary file in the same directory renamed into place, so a
/// reader never sees a half-written file and a failure leaves nothing behind. A file it
/// replaces keeps its permissions. Errors name `path`, never the temporary file.
pub(crate) fn replace_file(path: &std::path::Path, bytes: &[u8]) -> Result<(), String> {
    use std::io::Write;
    let what = |e: std::io::Error| format!("{}: {e}", path.display());
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    let name = path.file_name().ok_or_else(|| format!("{}: not a file name", path.display()))?;
    let tmp = dir.join(format!(".{}.tower-delta-{}", name.to_string_lossy(), std::process::id()));
    // `create_new`: a file (or a symlink planted in a shared directory) already under the
    // temporary name is neither followed nor truncated, and is left alone.
    let mut file = std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp).map_err(what)?;
    let result = file
        .write_all(bytes)
        .and_then(|()| match std::fs::metadata(path) {
            Ok(old) => file.set_permissions(old.permissions()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(e),
        })
        .and_then(|()| file.sync_data())
        .and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(what(e));
    }
    Ok(())
}

/// Most listed ratios of a continuous model, however they are given (`serve --ratios`,
/// `lod build --ratios`, `/author`): each is a LOD cut at start-up, kept, announced and, with
/// `--prepare all`, compressed against every other.
pub(crate) const MAX_RATIOS: usize = 32;

/// Whether `ratio` is a face ratio a listed LOD can be cut at: in [0.001, 1], since LOD ids
/// name ratios to the thousandth and a smaller one would round to no faces.
pub(crate) fn valid_ratio(ratio: f64) -> bool {
    ratio.is_finite() && (0.001..=1.0).contains(&ratio)
}

/// One `--ratios` value, for clap.
pub(crate) fn parse_ratio(text: &str) -> Result<f64, String> {
    text.trim()
        .parse::<f64>()
        .ok()
        .filter(|r| valid_ratio(*r))
        .ok_or_else(|| format!("{text:?} is not a ratio of faces in [0.001, 1] (write 0.3 for 30 %)"))
}

/// `--ratios` as a whole: clap checks each value, not how many there are.
pub(crate) fn check_ratio_count(ratios: &[f64]) -> Result<(), String> {
    if ratios.len() > MAX_RATIOS {
        return Err(format!("--ratios lists {} ratios: at most {MAX_RATIOS}", ratios.len()));
    }
    Ok(())
}

mod authoring;
mod bench;
mod bench_dictionaries;
mod lod;
mod player;
mod proxy;
mod serve;
mod signal;
mod tls;
mod vcdiff;

/// Where `serve` and `proxy` use RFC 9842 dictionary compression (`--dictionaries`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Dictionaries {
    /// Requests over HTTPS only (never, on the proxy's plain-HTTP listener).
    Tls,
    /// HTTPS, and plain HTTP to a loopback host (which browsers treat as secure).
    Loopback,
    /// Every request (behind a TLS terminator that accepts nothing else).
    Always,
    /// Never: the dictionary layer is left out.
    Off,
}

impl Dictionaries {
    fn secure_context(self) -> Option<tower_delta::dictionary::SecureContext> {
        use tower_delta::dictionary::SecureContext;
        match self {
            Dictionaries::Tls => Some(SecureContext::Tls),
            Dictionaries::Loopback => Some(SecureContext::TlsOrLoopback),
            Dictionaries::Always => Some(SecureContext::Always),
            Dictionaries::Off => None,
        }
    }
}

/// Delta-encoded HTTP: RFC 3229 deltas, VCDIFF, shared dictionaries, 3D levels of detail.
#[derive(Debug, Parser)]
#[command(name = "tower-delta", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Encode or decode VCDIFF (RFC 3284) deltas.
    #[command(subcommand)]
    Vcdiff(vcdiff::VcdiffCommand),
    /// Serve 3D models' levels of detail over HTTP, with RFC 3229 deltas between LODs.
    Serve(serve::ServeArgs),
    /// Reverse-proxy an origin, adding RFC 3229 deltas to its responses.
    Proxy(proxy::ProxyArgs),
    /// Build discrete LOD directories and MPDs from meshes.
    #[command(subcommand)]
    Lod(lod::LodCommand),
    /// Measure what LOD delivery costs, byte for byte.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

pub(crate) fn run() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return parse_error(&e),
    };
    let result = match cli.command {
        Command::Vcdiff(cmd) => vcdiff::run(cmd),
        Command::Serve(args) => serve::run(args),
        Command::Proxy(args) => proxy::run(args),
        Command::Lod(cmd) => lod::run(cmd),
        Command::Bench(cmd) => bench::run(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("tower-delta: {message}");
            ExitCode::FAILURE
        }
    }
}

/// Help and version go out as clap writes them; anything else is an error, which the rule for
/// every error of this tool keeps to one line on stderr (clap's own adds a usage block and a
/// pointer to --help over four or five).
fn parse_error(e: &clap::Error) -> ExitCode {
    let code = u8::try_from(e.exit_code()).unwrap_or(2);
    match e.kind() {
        ErrorKind::DisplayHelp | ErrorKind::DisplayVersion | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            // Help on a closed pipe has nobody to tell.
            let _ = e.print();
        }
        _ => eprintln!("tower-delta: {}", one_line(&e.to_string())),
    }
    ExitCode::from(code)
}

/// clap's message before its usage block, on one line: the lines of a list (the required
/// arguments missing) and a tip ("a similar argument exists") joined rather than dropped.
fn one_line(rendered: &str) -> String {
    let head = rendered.lines().take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"));
    let mut paragraphs = Vec::new();
    let mut current: Vec<&str> = Vec::new();
    for line in head.map(str::trim).chain([""]) {
        if !line.is_empty() {
            current.push(line);
        } else if !current.is_empty() {
            paragraphs.push(current.join(" "));
            current.clear();
        }
    }
    let text = paragraphs.join("; ");
    text.strip_prefix("error: ").unwrap_or(&text).to_owned()
}

#[cfg(test)]
mod tests {
    use super::{one_line, parse_ratio};

    #[test]
    fn ratios_are_thousandths_up_to_one() {
        for good in ["0.001", "0.3", " 1 ", "1.0"] {
            assert!(parse_ratio(good).is_ok(), "{good}");
        }
        // 0.0005 once passed, rounding to 0.001 in the LOD id, while the help said [0.001, 1].
        for bad in ["0.0005", "0", "-0.3", "1.01", "30", "NaN", "inf", "x"] {
            assert!(parse_ratio(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn clap_errors_become_one_line_without_usage() {
        let rendered = "error: the following required arguments were not provided:\n  --source <SOURCE>\n  --target <TARGET>\n\nUsage: tower-delta vcdiff encode --source <SOURCE> --target <TARGET>\n\nFor more information, try '--help'.\n";
        assert_eq!(
            one_line(rendered),
            "the following required arguments were not provided: --source <SOURCE> --target <TARGET>"
        );
        let rendered = "error: unexpected argument '--levl' found\n\n  tip: a similar argument exists: '--level'\n\nUsage: x\n\nFor more information, try '--help'.\n";
        assert_eq!(one_line(rendered), "unexpected argument '--levl' found; tip: a similar argument exists: '--level'");
    }
}

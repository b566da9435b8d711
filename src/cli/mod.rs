//! Subcommands of the `tower-delta` binary.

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
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|()| out.write_all(b"\n")) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(141);
        }
        eprintln!("tower-delta: standard output: {e}");
        std::process::exit(1);
    }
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
    let cli = Cli::parse();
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

//! `tower-delta vcdiff encode|decode`.

use clap::{Args, Subcommand, ValueEnum};
use std::io::Read;
use std::path::{Path, PathBuf};
use tower_delta::vcdiff::{DEFAULT_LEVEL, Decoder, DecoderConfig, Encoder, Format, MAX_WINDOW_SIZE, MIN_WINDOW_SIZE};

#[derive(Debug, Subcommand)]
pub(crate) enum VcdiffCommand {
    /// Write the VCDIFF delta that turns SOURCE into TARGET.
    Encode(EncodeArgs),
    /// Apply a VCDIFF delta to SOURCE and write the result.
    Decode(DecodeArgs),
}

#[derive(Debug, Args)]
pub(crate) struct EncodeArgs {
    /// The file the delta is taken against (`-` for standard input).
    #[arg(long, short = 's')]
    source: PathBuf,
    /// The file the delta reproduces (`-` for standard input).
    #[arg(long, short = 't')]
    target: PathBuf,
    /// Where to write the delta (`-` or absent: standard output).
    #[arg(long, short = 'o')]
    output: Option<PathBuf>,
    /// 1 (fastest) to 9 (smallest delta).
    #[arg(long, short = 'l', default_value_t = DEFAULT_LEVEL, value_parser = clap::value_parser!(u8).range(1..=9))]
    level: u8,
    /// Add a per-window checksum in the named dialect (default: none, strict RFC 3284).
    #[arg(long, value_enum)]
    checksum: Option<ChecksumArg>,
    /// Largest target window in bytes, from 1024 (1 KiB) to 1073741824 (1 GiB). Decoders
    /// commonly refuse windows over 64 MiB.
    #[arg(long, default_value_t = 8 << 20, value_parser = parse_window_size)]
    window_size: usize,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum ChecksumArg {
    /// xdelta3's 4-byte Adler-32 (verified by `xdelta3 -d`).
    Xdelta3,
    /// open-vcdiff's 'S' format with its checksum and interleaved sections (as SDCH uses).
    OpenVcdiff,
}

#[derive(Debug, Args)]
pub(crate) struct DecodeArgs {
    /// The file the delta was taken against (`-` for standard input).
    #[arg(long, short = 's')]
    source: PathBuf,
    /// The delta (`-` for standard input).
    #[arg(long, short = 'd')]
    delta: PathBuf,
    /// Where to write the result (`-` or absent: standard output). Written only once the
    /// whole delta decoded; a failed decode leaves no file.
    #[arg(long, short = 'o')]
    output: Option<PathBuf>,
    /// Largest decoded output accepted, in bytes; also caps each window.
    #[arg(long, default_value_t = 1 << 30)]
    max_output: u64,
}

/// `--window-size`: the encoder would clamp a value out of range, so a typo (`0`, or a size
/// in MiB) would silently encode with another window than the one asked for.
fn parse_window_size(text: &str) -> Result<usize, String> {
    let bytes: usize = text.trim().parse().map_err(|_| format!("{text:?} is not a number of bytes"))?;
    if (MIN_WINDOW_SIZE..=MAX_WINDOW_SIZE).contains(&bytes) {
        Ok(bytes)
    } else {
        Err(format!("{bytes} is not in {MIN_WINDOW_SIZE}..={MAX_WINDOW_SIZE} (1 KiB to 1 GiB)"))
    }
}

pub(crate) fn run(cmd: VcdiffCommand) -> Result<(), String> {
    match cmd {
        VcdiffCommand::Encode(a) => {
            if is_stdin(&a.source) && is_stdin(&a.target) {
                return Err("--source and --target cannot both be standard input".into());
            }
            let source = read_input(&a.source)?;
            let target = read_input(&a.target)?;
            let format = match a.checksum {
                None => Format::Rfc3284,
                Some(ChecksumArg::Xdelta3) => Format::Xdelta3Checksum,
                Some(ChecksumArg::OpenVcdiff) => Format::OpenVcdiff { interleaved: true, checksum: true },
            };
            let delta =
                Encoder::new().level(a.level).format(format).window_size(a.window_size).encode(&source, &target);
            write_output(a.output.as_deref(), &delta)
        }
        VcdiffCommand::Decode(a) => {
            if is_stdin(&a.source) && is_stdin(&a.delta) {
                return Err("--source and --delta cannot both be standard input".into());
            }
            let source = read_input(&a.source)?;
            let config = DecoderConfig::default().max_output_size(a.max_output).max_window_size(a.max_output);
            let mut decoder = Decoder::with_config(&source[..], config);
            let mut input = open_input(&a.delta)?;
            let mut buf = vec![0u8; 1 << 16];
            loop {
                let n = input.read(&mut buf).map_err(|e| format!("{}: {e}", a.delta.display()))?;
                if n == 0 {
                    break;
                }
                decoder.push(&buf[..n]).map_err(|e| format!("{}: {e}", a.delta.display()))?;
            }
            let output = decoder.finish().map_err(|e| format!("{}: {e}", a.delta.display()))?;
            write_output(a.output.as_deref(), &output)
        }
    }
}

fn is_stdin(p: &Path) -> bool {
    p.as_os_str() == "-"
}

fn open_input(p: &Path) -> Result<Box<dyn Read>, String> {
    if is_stdin(p) {
        Ok(Box::new(std::io::stdin().lock()))
    } else {
        std::fs::File::open(p).map(|f| Box::new(f) as Box<dyn Read>).map_err(|e| format!("{}: {e}", p.display()))
    }
}

fn read_input(p: &Path) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    open_input(p)?.read_to_end(&mut out).map_err(|e| format!("{}: {e}", p.display()))?;
    Ok(out)
}

fn write_output(path: Option<&Path>, bytes: &[u8]) -> Result<(), String> {
    match path {
        Some(p) if !is_stdin(p) => super::replace_file(p, bytes),
        _ => super::write_stdout(bytes),
    }
}

//! Side-by-side comparison of our VCDIFF encoder with xdelta3 and Google's open-vcdiff (separate
//! processes; open-vcdiff built by `bash tests/peers/open-vcdiff.sh`, skipped when absent) and
//! oxidelta (in process), on consecutive LODs of the models in `../shared/models`: whole X3D
//! files and just their `coordIndex` and `point` attribute texts.
//!
//! ```text
//! cargo run --release --example vcdiff_compare [MODELS_DIR] [--quick] [--levels 1,2,3,6,9]
//! ```
//!
//! Prints a markdown table; the README's figures come from it. Every delta is checked by
//! decoding it (ours with xdelta3, theirs with ours) before its size counts.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use tower_delta::vcdiff::{DEFAULT_LEVEL, Encoder, decode};

const LODS: [&str; 6] = ["lod030", "lod040", "lod060", "lod070", "lod090", "lod100"];

struct Pair {
    name: String,
    source: Vec<u8>,
    target: Vec<u8>,
}

fn attribute<'a>(doc: &'a [u8], name: &str) -> &'a [u8] {
    let key = format!(" {name}=\"");
    let text = std::str::from_utf8(doc).expect("X3D is UTF-8");
    let start = text.find(&key).map(|i| i + key.len()).expect("attribute present");
    let end = start + text[start..].find('"').expect("closing quote");
    &doc[start..end]
}

fn pairs(models: &Path, quick: bool) -> Vec<Pair> {
    let mut out = Vec::new();
    for model in ["bunny", "suzanne"] {
        let files: Vec<Vec<u8>> = LODS
            .iter()
            .map(|l| std::fs::read(models.join(model).join("dlod").join(format!("{l}.x3d"))).expect("model file"))
            .collect();
        let steps: Vec<(usize, usize)> =
            if quick { vec![(0, 1), (0, 5)] } else { (0..5).map(|i| (i, i + 1)).chain([(0, 5)]).collect() };
        for (a, b) in steps {
            let label = format!("{model} {}→{}", &LODS[a][3..], &LODS[b][3..]);
            out.push(Pair { name: format!("{label} x3d"), source: files[a].clone(), target: files[b].clone() });
            for attr in ["coordIndex", "point"] {
                out.push(Pair {
                    name: format!("{label} {attr}"),
                    source: attribute(&files[a], attr).to_vec(),
                    target: attribute(&files[b], attr).to_vec(),
                });
            }
        }
    }
    out
}

/// Best of `runs` timings of `f`.
fn time<T>(runs: u32, mut f: impl FnMut() -> T) -> (T, Duration) {
    let mut best = Duration::MAX;
    let mut last = None;
    for _ in 0..runs {
        let start = Instant::now();
        let v = f();
        best = best.min(start.elapsed());
        last = Some(v);
    }
    (last.expect("at least one run"), best)
}

fn xdelta3(dir: &Path, pair: &Pair, args: &[&str]) -> (usize, Duration) {
    let (s, t, d) = (dir.join("s"), dir.join("t"), dir.join("d"));
    std::fs::write(&s, &pair.source).expect("write");
    std::fs::write(&t, &pair.target).expect("write");
    let (status, took) = time(3, || {
        Command::new("xdelta3")
            .args(args)
            .args(["-e", "-f", "-s"])
            .arg(&s)
            .arg(&t)
            .arg(&d)
            .status()
            .expect("xdelta3 runs")
    });
    assert!(status.success());
    let delta = std::fs::read(&d).expect("read");
    assert_eq!(decode(&pair.source, &delta).expect("we decode xdelta3"), pair.target);
    (delta.len(), took)
}

/// open-vcdiff's command line, when `tests/peers/open-vcdiff.sh` has built it.
fn open_vcdiff_exe() -> Option<PathBuf> {
    let exe = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/open-vcdiff/bin/vcdiff");
    exe.exists().then_some(exe)
}

/// open-vcdiff's delta and its best-of-3 time as a process, like xdelta3's: with its defaults
/// (RFC 3284, no matches within the target: `target_matches` is off unless asked for), or
/// with `-target_matches`, which finds more and runs slower.
fn open_vcdiff(exe: &Path, dir: &Path, pair: &Pair, target_matches: bool) -> (usize, Duration) {
    let (s, t, d) = (dir.join("s"), dir.join("t"), dir.join("ov"));
    std::fs::write(&s, &pair.source).expect("write");
    std::fs::write(&t, &pair.target).expect("write");
    let (status, took) = time(3, || {
        let mut command = Command::new(exe);
        command.args(["encode", "-dictionary"]).arg(&s).arg("-target").arg(&t).arg("-delta").arg(&d);
        if target_matches {
            command.arg("-target_matches");
        }
        command.status().expect("open-vcdiff runs")
    });
    assert!(status.success());
    let delta = std::fs::read(&d).expect("read");
    assert_eq!(decode(&pair.source, &delta).expect("we decode open-vcdiff"), pair.target);
    (delta.len(), took)
}

fn xdelta3_decodes(dir: &Path, pair: &Pair, delta: &[u8]) -> bool {
    let (s, d, o) = (dir.join("s"), dir.join("ours"), dir.join("o"));
    std::fs::write(&s, &pair.source).expect("write");
    std::fs::write(&d, delta).expect("write");
    let ok =
        Command::new("xdelta3").args(["-d", "-f", "-s"]).arg(&s).arg(&d).arg(&o).status().is_ok_and(|s| s.success());
    ok && std::fs::read(&o).is_ok_and(|out| out == pair.target)
}

fn mbps(bytes: usize, d: Duration) -> f64 {
    bytes as f64 / d.as_secs_f64() / 1e6
}

/// Our command line as a whole process, timed like the peers': it reads both files and writes
/// the delta. To standard output, redirected to a file: with `-o FILE` the CLI also syncs the
/// file to disk (so that a crash never leaves half a delta), which neither peer does.
fn ours_process(dir: &Path, pair: &Pair, level: u8) -> Duration {
    let exe = std::env::current_exe().expect("own path");
    let cli = exe.parent().and_then(|p| p.parent()).map(|p| p.join("tower-delta")).expect("target dir");
    let (s, t, d) = (dir.join("s"), dir.join("t"), dir.join("ours-cli"));
    std::fs::write(&s, &pair.source).expect("write");
    std::fs::write(&t, &pair.target).expect("write");
    let (status, took) = time(3, || {
        let out = std::fs::File::create(&d).expect("delta file");
        Command::new(&cli)
            .args(["vcdiff", "encode", "-l", &level.to_string(), "-s"])
            .arg(&s)
            .arg("-t")
            .arg(&t)
            .args(["-o", "-"])
            .stdout(out)
            .status()
    });
    assert!(status.is_ok_and(|s| s.success()), "build the CLI first: cargo build --release");
    let delta = std::fs::read(&d).expect("read");
    assert_eq!(decode(&pair.source, &delta).expect("we decode our CLI's delta"), pair.target);
    took
}

fn xdelta3_decode_time(dir: &Path, pair: &Pair, delta: &[u8]) -> Duration {
    let (s, d, o) = (dir.join("s"), dir.join("xd-in"), dir.join("xd-out"));
    std::fs::write(&s, &pair.source).expect("write");
    std::fs::write(&d, delta).expect("write");
    let (status, took) =
        time(3, || Command::new("xdelta3").args(["-d", "-f", "-s"]).arg(&s).arg(&d).arg(&o).status().expect("xdelta3"));
    assert!(status.success());
    took
}

#[derive(Default)]
struct Totals {
    target: usize,
    x9: usize,
    ours: Vec<usize>,
    ox: usize,
    ov: usize,
    ovt: usize,
    t_ov: Duration,
    t_ovt: Duration,
    t_x9: Duration,
    t_ours: Vec<Duration>,
    t_cli: Vec<Duration>,
    t_dec: Duration,
    t_xdec: Duration,
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    let models = args
        .iter()
        .enumerate()
        .find(|&(i, a)| !a.starts_with("--") && (i == 0 || args[i - 1] != "--levels"))
        .map(|(_, a)| a)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/models")));
    let dir = std::env::temp_dir().join(format!("tower-delta-compare-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let levels: Vec<u8> = args
        .iter()
        .position(|a| a == "--levels")
        .and_then(|i| args.get(i + 1))
        .map(|l| l.split(',').map(|n| n.parse().expect("--levels takes numbers 1 to 9")).collect())
        .unwrap_or_else(|| vec![1, 2, 3, 6, 9]);
    // The level whose deltas are decoded and timed, and the CLI runs with: the default.
    let main_level = if levels.contains(&DEFAULT_LEVEL) { DEFAULT_LEVEL } else { levels[0] };

    println!("Delta sizes in bytes; ratios are against xdelta3 -9 -S none -A -n in this run.");
    println!();
    let heads: String = levels.iter().map(|l| format!(" ours -{l} |")).collect();
    let ov_exe = open_vcdiff_exe();
    if ov_exe.is_none() {
        println!("(open-vcdiff not built: bash tests/peers/open-vcdiff.sh; its column is left out)");
        println!();
    }
    let ov_head = if ov_exe.is_some() { " open-vcdiff | open-vcdiff -target_matches |" } else { "" };
    println!("| pair | target | xdelta3 -9 |{heads} oxidelta -9 |{ov_head}");
    println!("|---|---|---|{}---|{}", "---|".repeat(levels.len()), if ov_exe.is_some() { "---|---|" } else { "" });
    let mut t = Totals {
        ours: vec![0; levels.len()],
        t_ours: vec![Duration::ZERO; levels.len()],
        t_cli: vec![Duration::ZERO; levels.len()],
        ..Totals::default()
    };
    let mut worst = vec![0f64; levels.len()];
    for pair in pairs(&models, quick) {
        let (x9, x9_time) = xdelta3(&dir, &pair, &["-9", "-S", "none", "-A", "-n"]);
        let mut cells = Vec::new();
        let mut main_delta = Vec::new();
        for (i, &level) in levels.iter().enumerate() {
            let (d, took) = time(3, || Encoder::new().level(level).encode(&pair.source, &pair.target));
            assert!(xdelta3_decodes(&dir, &pair, &d), "{}: xdelta3 rejects our level-{level} delta", pair.name);
            let r = d.len() as f64 / x9 as f64;
            worst[i] = worst[i].max(r);
            t.ours[i] += d.len();
            t.t_ours[i] += took;
            t.t_cli[i] += ours_process(&dir, &pair, level);
            cells.push(format!("{} ({r:.3})", d.len()));
            if level == main_level {
                main_delta = d;
            }
        }
        let (decoded, td) = time(5, || decode(&pair.source, &main_delta).expect("decode"));
        assert_eq!(decoded, pair.target);
        t.t_dec += td;
        t.t_xdec += xdelta3_decode_time(&dir, &pair, &main_delta);
        let mut ox = Vec::new();
        let opts = oxidelta::engine::EncodeOptions { level: 9, checksum: false, ..Default::default() };
        oxidelta::engine::encode_with_options(&pair.source, &pair.target, &mut ox, &opts).expect("oxidelta encodes");
        assert_eq!(decode(&pair.source, &ox).expect("we decode oxidelta"), pair.target);
        t.target += pair.target.len();
        t.x9 += x9;
        t.ox += ox.len();
        t.t_x9 += x9_time;
        let ov_cell = match &ov_exe {
            Some(exe) => {
                let (ov, took) = open_vcdiff(exe, &dir, &pair, false);
                t.ov += ov;
                t.t_ov += took;
                let (ovt, took) = open_vcdiff(exe, &dir, &pair, true);
                t.ovt += ovt;
                t.t_ovt += took;
                format!(" {ov} ({:.3}) | {ovt} ({:.3}) |", ov as f64 / x9 as f64, ovt as f64 / x9 as f64)
            }
            None => String::new(),
        };
        println!(
            "| {} | {} | {} | {} | {} ({:.3}) |{ov_cell}",
            pair.name,
            pair.target.len(),
            x9,
            cells.join(" | "),
            ox.len(),
            ox.len() as f64 / x9 as f64
        );
    }
    let r = |n: usize| n as f64 / t.x9 as f64;
    let all: Vec<String> = t.ours.iter().map(|&n| format!("{n} ({:.3})", r(n))).collect();
    let ov_all = if ov_exe.is_some() {
        format!(" {} ({:.3}) | {} ({:.3}) |", t.ov, r(t.ov), t.ovt, r(t.ovt))
    } else {
        String::new()
    };
    println!("| **all** | {} | {} | {} | {} ({:.3}) |{ov_all}", t.target, t.x9, all.join(" | "), t.ox, r(t.ox));
    println!();
    let worst: Vec<String> = levels.iter().zip(&worst).map(|(l, w)| format!("level {l} {w:.3}")).collect();
    println!("Worst pair against xdelta3 -9: {}.", worst.join(", "));
    println!();
    println!("Throughput over all pairs, MB of target per second (best of 3 runs each). \"process\": the");
    println!("command line run whole (start, read both files, encode, write the delta), as the peers are;");
    println!("\"in process\": the encoder alone, on inputs in memory.");
    println!();
    let ov_rate = ov_exe.is_some().then(|| mbps(t.target, t.t_ov));
    let vs_ov = |rate: f64| ov_rate.map_or(String::new(), |ov| format!(" {:.2} |", rate / ov));
    let ov_col = if ov_rate.is_some() { " × open-vcdiff |" } else { "" };
    println!("| what | MB/s | × xdelta3 -9 |{ov_col}");
    println!("|---|---|---|{}", if ov_rate.is_some() { "---|" } else { "" });
    let x9_rate = mbps(t.target, t.t_x9);
    println!("| xdelta3 -9 encode (process) | {x9_rate:.1} | 1.0 |{}", vs_ov(x9_rate));
    if let Some(ov) = ov_rate {
        println!("| open-vcdiff encode (process) | {ov:.1} | {:.1} | 1.00 |", ov / x9_rate);
        let ovt = mbps(t.target, t.t_ovt);
        println!("| open-vcdiff -target_matches encode (process) | {ovt:.1} | {:.1} |{}", ovt / x9_rate, vs_ov(ovt));
    }
    for (i, &level) in levels.iter().enumerate() {
        let cli = mbps(t.target, t.t_cli[i]);
        println!(
            "| ours level {level} encode (`tower-delta vcdiff encode`, process) | {cli:.1} | {:.1} |{}",
            cli / x9_rate,
            vs_ov(cli)
        );
        let rate = mbps(t.target, t.t_ours[i]);
        println!("| ours level {level} encode (in process) | {rate:.1} | {:.1} |{}", rate / x9_rate, vs_ov(rate));
    }
    let xdec = mbps(t.target, t.t_xdec);
    let dec = mbps(t.target, t.t_dec);
    println!("| xdelta3 -d of our level-{main_level} deltas (process) | {xdec:.0} | |");
    println!("| ours decode of the same deltas (in process) | {dec:.0} | {:.1} × xdelta3 -d |", dec / xdec);
    let _ = std::fs::remove_dir_all(&dir);
}

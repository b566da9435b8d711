//! `tower-delta bench lod`: what delivering a model's LODs costs, byte for byte.
//!
//! Reproduces the thesis' results table: for each step of a client walking up the LODs, the
//! bytes of the full X3D, of gzip and brotli of it (the peers: what a server without deltas
//! sends), of our VCDIFF delta and of the delta gzipped (`A-IM: vcdiff, gzip`), and the
//! attribute-only variant (the `point` and `coordIndex` texts delta-coded separately).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, Subcommand};
use tower_delta::dictionary::{self, DictionaryHash};
use tower_delta::lod::distance;
use tower_delta::lod::model::{LoadOptions, Lod, Model};
use tower_delta::lod::x3d::{self, GeometryKind};
use tower_delta::vcdiff::Encoder;

mod proxy;

#[derive(Debug, Subcommand)]
pub(crate) enum BenchCommand {
    /// Bytes per LOD step for discrete (as made and aligned) and continuous LODs.
    Lod(LodArgs),
    /// Bytes per LOD step for every scheme: RFC 3229, SDCH (model and trained dictionaries),
    /// RFC 9842 dcz and dcb, and brotli/zstd of the whole file.
    Dictionaries(super::bench_dictionaries::DictionariesArgs),
    /// `tower-delta proxy` in front of nginx against nginx direct: req/s, latency, bytes.
    Proxy(proxy::ProxyArgs),
}

#[derive(Debug, Args)]
pub(crate) struct LodArgs {
    /// Models: a directory of discrete LOD files (or one holding a `dlod/` directory; its
    /// highest LOD is also the source of the continuous LODs), or one mesh file (continuous
    /// only).
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    /// Print JSON instead of Markdown tables.
    #[arg(long)]
    json: bool,
    /// VCDIFF encoder level, 1 to 9.
    #[arg(long, default_value_t = 9, value_parser = clap::value_parser!(u8).range(1..=9))]
    level: u8,
    /// Skip the geometric error (Hausdorff distance) columns, which take a few seconds per model.
    #[arg(long)]
    no_error: bool,
}

pub(crate) fn run(command: BenchCommand) -> Result<(), String> {
    match command {
        BenchCommand::Lod(args) => bench_lod(&args),
        BenchCommand::Dictionaries(args) => super::bench_dictionaries::bench_dictionaries(&args),
        BenchCommand::Proxy(args) => proxy::bench_proxy(&args),
    }
}

#[derive(Clone, Debug, serde::Serialize)]
struct Step {
    from: Option<String>,
    to: String,
    full: usize,
    gzip: usize,
    brotli: usize,
    vcdiff: Option<usize>,
    vcdiff_gzip: Option<usize>,
    attributes_vcdiff_gzip: Option<usize>,
    /// `dcb` against the previous LOD at brotli quality 11 (`serve --dcb-quality 11`): what a
    /// browser holding it as a dictionary would receive.
    dcb: Option<usize>,
    /// The same at `serve`'s on-the-fly quality, [`dictionary::DEFAULT_DCB_QUALITY`] (5).
    dcb_default: Option<usize>,
    /// `dcz` against the previous LOD at `serve`'s on-the-fly zstd level
    /// ([`SERVE_DCZ_LEVEL`]).
    dcz: Option<usize>,
    /// `dcz` at the level `serve` prepares pairs with ([`dictionary::PREPARED_DCZ_LEVEL`]).
    dcz_prepared: Option<usize>,
    /// What `serve` with its defaults sends a browser accepting both codings once the pair is
    /// prepared (consecutive LODs: `--prepare adjacent`): the smaller of `dcb` at quality 11
    /// and `dcz` at 19; for other pairs, `dcz` on the fly.
    served: Option<usize>,
    /// Time the quality-11 `dcb` encode took, ms (`serve` does it once per pair and caches it):
    /// the encode alone, not the hash of the dictionary nor the decode that checks it.
    dcb_ms: Option<f64>,
}

impl Step {
    /// What the step costs a client: the delta gzipped, or for the first load brotli of the file.
    fn sent(&self) -> usize {
        self.vcdiff_gzip.unwrap_or(self.brotli)
    }
}

#[derive(Debug, serde::Serialize)]
struct LodRow {
    id: String,
    faces: usize,
    vertices: usize,
    bytes: usize,
    /// Hausdorff distance to the highest LOD, % of its bounding-box diagonal.
    hausdorff_max_percent: Option<f64>,
    hausdorff_mean_percent: Option<f64>,
}

#[derive(Debug, serde::Serialize)]
struct Variant {
    name: String,
    lods: Vec<LodRow>,
    steps: Vec<Step>,
    /// Σ vcdiff+gzip of the consecutive steps ÷ Σ bytes of their targets, %.
    chain_percent: f64,
    /// The same chain sent as brotli of each target, %.
    chain_brotli_percent: f64,
    /// The same chain sent as gzip of each target, %.
    chain_gzip_percent: f64,
    /// (brotli of the first LOD + Σ consecutive steps) ÷ brotli of the highest LOD.
    progressive_overhead: f64,
    /// The same with every step sent as `dcb` (RFC 9842, the browser's own transport).
    progressive_overhead_dcb: f64,
    /// Σ dcb of the consecutive steps ÷ Σ bytes of their targets, %.
    chain_dcb_percent: f64,
    /// The progressive overhead and chain with `serve`'s default `dcb` quality.
    progressive_overhead_dcb_default: f64,
    chain_dcb_default_percent: f64,
    /// The progressive overhead and chain with `dcz` at `serve`'s default level.
    progressive_overhead_dcz: f64,
    chain_dcz_percent: f64,
    /// The same with what `serve` sends by default once its pairs are prepared.
    progressive_overhead_served: f64,
    chain_served_percent: f64,
    /// The slowest quality-11 `dcb` encode of the consecutive steps, ms.
    dcb_ms_max: f64,
    /// `Model::load` of the mesh file, ms: reading and parsing it, building the progressive
    /// mesh and cutting the listed LODs.
    build_ms: Option<u128>,
    /// The slowest of five cuts at unlisted ratios, X3D text included, ms.
    extract_ms: Option<f64>,
}

#[derive(Debug, serde::Serialize)]
struct Report {
    model: String,
    variants: Vec<Variant>,
}

fn bench_lod(args: &LodArgs) -> Result<(), String> {
    let mut reports = Vec::new();
    for path in &args.paths {
        let report = bench_model(path, args)?;
        if !args.json {
            print_markdown(&report);
        }
        reports.push(report);
    }
    if args.json {
        let text = serde_json::to_string_pretty(&reports).map_err(|e| e.to_string())?;
        outln!("{text}");
    }
    Ok(())
}

fn bench_model(path: &Path, args: &LodArgs) -> Result<Report, String> {
    if !path.exists() {
        return Err(format!("{}: no such file or directory", path.display()));
    }
    let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("model").to_owned();
    let dlod_dir =
        if path.join("dlod").is_dir() { Some(path.join("dlod")) } else { path.is_dir().then(|| path.to_owned()) };
    let mut variants = Vec::new();
    let mut clod_source: Option<PathBuf> = if path.is_file() { Some(path.to_owned()) } else { None };
    let mut ratios = tower_delta::lod::model::DEFAULT_RATIOS.to_vec();
    if let Some(dir) = &dlod_dir {
        let raw = Model::discrete_dir(&name, dir, &LoadOptions { align: false, ..LoadOptions::default() })
            .map_err(|e| e.to_string())?;
        let aligned = Model::discrete_dir(&name, dir, &LoadOptions::default()).map_err(|e| e.to_string())?;
        variants.push(variant("DLOD as made", &raw, args, None)?);
        variants.push(variant("DLOD aligned", &aligned, args, None)?);
        if let Some(highest) = raw.lods().last() {
            let full = highest.faces as f64;
            ratios = raw.lods().iter().map(|l| l.faces as f64 / full).collect();
            clod_source = highest.file.as_ref().map(|f| dir.join(f));
        }
    }
    if let Some(source) = clod_source {
        let options = LoadOptions { ratios, ..LoadOptions::default() };
        let started = Instant::now();
        let model = Model::load(&name, &source, &options).map_err(|e| e.to_string())?;
        let build_ms = started.elapsed().as_millis();
        let mut slowest: f64 = 0.0;
        for ratio in unlisted_ratios(&model, 5)? {
            let started = Instant::now();
            let _ = model.at_ratio(ratio);
            slowest = slowest.max(started.elapsed().as_secs_f64() * 1000.0);
        }
        let mut v = variant("CLOD (progressive mesh)", &model, args, Some(build_ms))?;
        v.extract_ms = Some(slowest);
        variants.push(v);
    }
    Ok(Report { model: name, variants })
}

/// `n` ratios at which `model` holds no LOD yet (neither listed nor cut), so that cutting
/// them measures a cut and not a cache lookup: the target is for any ratio, and the slowest
/// of the cuts is what is reported.
fn unlisted_ratios(model: &Model, n: usize) -> Result<Vec<f64>, String> {
    // Between the usual listed ratios (tenths), each a different cut however the listed ones
    // fall; the lookup below catches a mesh too small to tell them apart.
    let ratios: Vec<f64> = (0..40)
        .map(|k| 0.315 + 0.017 * f64::from(k))
        .filter(|r| *r < 1.0 && model.cached_at_ratio(*r).is_none())
        .take(n)
        .collect();
    if ratios.len() < n {
        return Err(format!("{}: fewer than {n} ratios that are not listed LODs", model.id()));
    }
    Ok(ratios)
}

fn variant(name: &str, model: &Model, args: &LodArgs, build_ms: Option<u128>) -> Result<Variant, String> {
    let lods = model.lods();
    let encoder = Encoder::new().level(args.level);
    let highest = lods.last();
    let lod_rows = lods
        .iter()
        .map(|l| {
            let error = match (args.no_error, highest) {
                (false, Some(h)) => {
                    let a = concat(h);
                    let d = distance::hausdorff(&a, &concat(l));
                    Some((100.0 * d.max / d.diagonal, 100.0 * d.mean / d.diagonal))
                }
                _ => None,
            };
            LodRow {
                id: l.id.clone(),
                faces: l.faces,
                vertices: l.vertices,
                bytes: l.x3d.len(),
                hausdorff_max_percent: error.map(|e| e.0),
                hausdorff_mean_percent: error.map(|e| e.1),
            }
        })
        .collect();
    let mut steps = Vec::new();
    if let Some(first) = lods.first() {
        steps.push(step(None, first, &encoder, false)?);
    }
    for pair in lods.windows(2) {
        steps.push(step(Some(&pair[0]), &pair[1], &encoder, true)?);
    }
    if lods.len() > 2 {
        steps.push(step(lods.first(), &lods[lods.len() - 1], &encoder, false)?);
    }
    let chain: Vec<&Step> = steps.iter().skip(1).take(lods.len().saturating_sub(1)).collect();
    let target_bytes: usize = chain.iter().map(|s| s.full).sum();
    let percent = |f: &dyn Fn(&Step) -> usize| {
        100.0 * chain.iter().map(|s| f(s)).sum::<usize>() as f64 / target_bytes.max(1) as f64
    };
    let first = steps.first().map_or(0, Step::sent);
    let highest_brotli = highest.map_or(1, |h| brotli(h.x3d.as_bytes()).len().max(1)) as f64;
    let progressive_overhead = (first + chain.iter().map(|s| s.sent()).sum::<usize>()) as f64 / highest_brotli;
    let overhead = |f: &dyn Fn(&Step) -> Option<usize>| {
        (first + chain.iter().map(|s| f(s).unwrap_or(s.brotli)).sum::<usize>()) as f64 / highest_brotli
    };
    Ok(Variant {
        name: name.to_owned(),
        progressive_overhead_dcb: overhead(&|s: &Step| s.dcb),
        chain_dcb_percent: percent(&|s: &Step| s.dcb.unwrap_or(s.brotli)),
        progressive_overhead_dcb_default: overhead(&|s: &Step| s.dcb_default),
        chain_dcb_default_percent: percent(&|s: &Step| s.dcb_default.unwrap_or(s.brotli)),
        progressive_overhead_dcz: overhead(&|s: &Step| s.dcz),
        chain_dcz_percent: percent(&|s: &Step| s.dcz.unwrap_or(s.brotli)),
        progressive_overhead_served: overhead(&|s: &Step| s.served),
        chain_served_percent: percent(&|s: &Step| s.served.unwrap_or(s.brotli)),
        dcb_ms_max: chain.iter().filter_map(|s| s.dcb_ms).fold(0.0, f64::max),
        lods: lod_rows,
        chain_percent: percent(&|s: &Step| s.sent()),
        chain_brotli_percent: percent(&|s: &Step| s.brotli),
        chain_gzip_percent: percent(&|s: &Step| s.gzip),
        progressive_overhead,
        steps,
        build_ms,
        extract_ms: None,
    })
}

fn concat(lod: &Lod) -> tower_delta::lod::Mesh {
    let mut all = tower_delta::lod::Mesh::new();
    for m in &lod.meshes {
        let offset = all.vertex_count() as u32;
        for &p in m.positions() {
            all.push_vertex(p);
        }
        for f in m.faces() {
            let corners: Vec<u32> = f.iter().map(|&i| i + offset).collect();
            all.push_face(&corners);
        }
    }
    all
}

fn step(from: Option<&std::sync::Arc<Lod>>, to: &Lod, encoder: &Encoder, prepared: bool) -> Result<Step, String> {
    let target = to.x3d.as_bytes();
    // A coding that fails its round trip is an error of the bench, never a figure: counted
    // as brotli (what the chain falls back to where there is no dictionary) it would pass
    // unnoticed.
    let failed = |what: &str| {
        let from = from.map_or("-", |f| f.id.as_str());
        format!("{what} of {from} → {} failed its round trip", to.id)
    };
    let best = from.map(|f| dcb(f.x3d.as_bytes(), target, 11).ok_or_else(|| failed("dcb q11"))).transpose()?;
    let (dcb_best, dcb_ms) = (best.map(|(bytes, _)| bytes), best.map(|(_, ms)| ms));
    let dcb_default = from
        .map(|f| {
            dcb(f.x3d.as_bytes(), target, dictionary::DEFAULT_DCB_QUALITY).map(|(b, _)| b).ok_or_else(|| failed("dcb"))
        })
        .transpose()?;
    let dcz_default =
        from.map(|f| dcz(f.x3d.as_bytes(), target, SERVE_DCZ_LEVEL).ok_or_else(|| failed("dcz"))).transpose()?;
    let dcz_prepared = from
        .map(|f| dcz(f.x3d.as_bytes(), target, dictionary::PREPARED_DCZ_LEVEL).ok_or_else(|| failed("dcz")))
        .transpose()?;
    let served = if prepared { [dcb_best, dcz_prepared].into_iter().flatten().min() } else { dcz_default };
    let (vcdiff, vcdiff_gzip, attributes) = match from {
        Some(from) => {
            let delta = encoder.encode(from.x3d.as_bytes(), target);
            let attributes = attribute_texts(from)
                .iter()
                .zip(attribute_texts(to).iter())
                .map(|(a, b)| gzip(&encoder.encode(a.as_bytes(), b.as_bytes())).len())
                .sum();
            (Some(delta.len()), Some(gzip(&delta).len()), Some(attributes))
        }
        None => (None, None, None),
    };
    Ok(Step {
        from: from.map(|f| f.id.clone()),
        to: to.id.clone(),
        full: target.len(),
        gzip: gzip(target).len(),
        brotli: brotli(target).len(),
        vcdiff,
        vcdiff_gzip,
        attributes_vcdiff_gzip: attributes,
        dcb: dcb_best,
        dcb_default,
        dcz: dcz_default,
        dcz_prepared,
        served,
        dcb_ms,
    })
}

/// The `point` and `coordIndex` texts of a LOD, as its X3D carries them.
fn attribute_texts(lod: &Lod) -> [String; 2] {
    let mut points = String::new();
    let mut indices = String::new();
    let format = x3d::Document::parse(&lod.x3d, &x3d::Limits::default()).map(|d| d.number_format()).unwrap_or_default();
    for m in &lod.meshes {
        indices.push_str(&x3d::index_text(m, GeometryKind::FaceSet));
        points.push_str(&x3d::point_text(m.positions(), format));
    }
    [points, indices]
}

fn gzip(data: &[u8]) -> Vec<u8> {
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    let _ = encoder.write_all(data);
    encoder.finish().unwrap_or_default()
}

fn brotli(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let params = brotli::enc::BrotliEncoderParams { quality: 11, lgwin: 24, ..Default::default() };
    let _ = brotli::BrotliCompress(&mut &data[..], &mut out, &params);
    out
}

/// The bytes of a `dcb` response (RFC 9842: 36-byte header, then brotli at `quality` with
/// `dictionary` as its custom dictionary), checked by decoding it back, and the ms the encode
/// took (`serve` hashes a dictionary once, when it keeps it); `None` if either fails.
fn dcb(dictionary: &[u8], data: &[u8], quality: u32) -> Option<(usize, f64)> {
    let hash = DictionaryHash::of(dictionary);
    let started = Instant::now();
    let body = dictionary::encode_dcb(dictionary, &hash, data, quality).ok()?;
    let ms = started.elapsed().as_secs_f64() * 1000.0;
    let back = dictionary::decode_dcb(dictionary, &body, data.len()).ok()?;
    (back == data).then_some((body.len(), ms))
}

/// The bench measures what `serve` sends unless told: its own default `--dcz-level`.
use super::serve::SERVE_DCZ_LEVEL;

/// The bytes of a `dcz` response (RFC 9842: 40-byte header, then zstd with `dictionary` as its
/// prefix) at `level`, checked by decoding it back; `None` if either fails.
fn dcz(dictionary: &[u8], data: &[u8], level: i32) -> Option<usize> {
    let body = dictionary::encode_dcz(dictionary, &DictionaryHash::of(dictionary), data, level).ok()?;
    let back = dictionary::decode_dcz(dictionary, &body, data.len()).ok()?;
    (back == data).then_some(body.len())
}

fn print_markdown(report: &Report) {
    let (q, z, zp) = (dictionary::DEFAULT_DCB_QUALITY, SERVE_DCZ_LEVEL, dictionary::PREPARED_DCZ_LEVEL);
    outln!("## {}\n", report.model);
    for v in &report.variants {
        outln!("### {}\n", v.name);
        if let (Some(b), Some(e)) = (v.build_ms, v.extract_ms) {
            outln!(
                "Model loaded (mesh read, progressive mesh built, listed LODs cut) in {b} ms; a LOD cut on request (X3D text included) in at most {e:.1} ms (the slowest of five unlisted ratios).\n"
            );
        }
        outln!("| LOD | faces | vertices | X3D bytes | Hausdorff max / mean (% of diagonal) |");
        outln!("|---|---:|---:|---:|---:|");
        for l in &v.lods {
            let error = match (l.hausdorff_max_percent, l.hausdorff_mean_percent) {
                (Some(m), Some(a)) => format!("{m:.3} / {a:.4}"),
                _ => "–".into(),
            };
            outln!("| {} | {} | {} | {} | {} |", l.id, l.faces, l.vertices, l.bytes, error);
        }
        outln!();
        outln!(
            "| step | full X3D | gzip | brotli | vcdiff | vcdiff+gzip | attributes vcdiff+gzip | vcdiff+gzip saved vs full | dcb q11 (previous LOD as dictionary) | dcb q{q} (on the fly) | dcz {z} (on the fly) | dcz {zp} | serve's default (prepared) |"
        );
        outln!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        for s in &v.steps {
            let label = match &s.from {
                Some(f) => format!("{f} → {}", s.to),
                None => format!("first load {}", s.to),
            };
            let opt = |x: Option<usize>| x.map_or("–".to_owned(), |x| x.to_string());
            // A first load has no delta: what it saves with brotli is not a vcdiff+gzip figure.
            let saved = s
                .vcdiff_gzip
                .map_or("–".to_owned(), |d| format!("{:.1} %", 100.0 * (1.0 - d as f64 / s.full as f64)));
            outln!(
                "| {label} | {} | {} | {} | {} | {} | {} | {saved} | {} | {} | {} | {} | {} |",
                s.full,
                s.gzip,
                s.brotli,
                opt(s.vcdiff),
                opt(s.vcdiff_gzip),
                opt(s.attributes_vcdiff_gzip),
                opt(s.dcb),
                opt(s.dcb_default),
                opt(s.dcz),
                opt(s.dcz_prepared),
                opt(s.served)
            );
        }
        outln!();
        outln!(
            "Chain (consecutive steps), as % of the target files' bytes: vcdiff+gzip **{:.1} %**, dcb q11 **{:.1} %**, dcb q{q} {:.1} %, dcz {z} {:.1} %, serve's default **{:.1} %**, brotli of each file {:.1} %, gzip {:.1} %. Progressive overhead (brotli of the first LOD + all steps ÷ brotli of the highest LOD alone): vcdiff+gzip **{:.3}**, dcb q11 **{:.3}**, dcb q{q} {:.3}, dcz {z} {:.3}, serve's default **{:.3}**. Slowest dcb q11 encode of a step: {:.0} ms.\n",
            v.chain_percent,
            v.chain_dcb_percent,
            v.chain_dcb_default_percent,
            v.chain_dcz_percent,
            v.chain_served_percent,
            v.chain_brotli_percent,
            v.chain_gzip_percent,
            v.progressive_overhead,
            v.progressive_overhead_dcb,
            v.progressive_overhead_dcb_default,
            v.progressive_overhead_dcz,
            v.progressive_overhead_served,
            v.dcb_ms_max
        );
    }
}

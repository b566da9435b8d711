//! `tower-delta bench dictionaries`: what each way of sending "only what changed" costs when a
//! client walks up a model's LODs.
//!
//! Per LOD step, against the previous LOD: RFC 3229 (`vcdiff`, `vcdiff, gzip`), RFC 9842
//! (`dcz`, `dcb`) and, against a dictionary fetched once, SDCH (`sdch, gzip`) with the model's
//! own dictionary (its lowest LOD) and with one trained across every model of the run; beside
//! them brotli and zstd of the whole file, what a server without any of this sends. Every
//! encoded body is decoded back and compared before it is counted.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use clap::Args;
use tower_delta::dictionary::sdch::{SdchDictionary, SdchEncoder, decode_sdch};
use tower_delta::dictionary::{self, DictionaryHash, train_dictionary};
use tower_delta::lod::model::{LoadOptions, Model};
use tower_delta::vcdiff::Encoder;

#[derive(Debug, Args)]
pub(crate) struct DictionariesArgs {
    /// Models: a directory of discrete LOD files (or one holding a `dlod/` directory; its
    /// highest LOD is also the source of the continuous LODs), or one mesh file (continuous
    /// only).
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    /// Print JSON instead of Markdown tables.
    #[arg(long)]
    json: bool,
    /// VCDIFF encoder level (RFC 3229 and SDCH), 1 to 9.
    #[arg(long, default_value_t = 9, value_parser = clap::value_parser!(u8).range(1..=9))]
    level: u8,
    /// zstd level of `dcz` and of the whole-file zstd column.
    #[arg(long, default_value_t = 19, value_parser = clap::value_parser!(i32).range(1..=22))]
    zstd_level: i32,
    /// Brotli quality of `dcb` and of the whole-file brotli column.
    #[arg(long, default_value_t = 11, value_parser = clap::value_parser!(u32).range(2..=11))]
    brotli_quality: u32,
    /// Size cap of each SDCH dictionary, in bytes (Chromium took at most 1,000,000).
    #[arg(long, default_value_t = 1_000_000)]
    sdch_bytes: usize,
}

#[derive(Clone, Debug, Default, serde::Serialize)]
struct Step {
    from: Option<String>,
    to: String,
    full: usize,
    brotli: usize,
    zstd: usize,
    vcdiff: Option<usize>,
    vcdiff_gzip: Option<usize>,
    dcz: Option<usize>,
    dcb: Option<usize>,
    /// `sdch, gzip` against the model's dictionary (its lowest LOD).
    sdch_model: usize,
    /// `sdch, gzip` against the dictionary trained across models.
    sdch_trained: usize,
}

/// One scheme's totals for a walk up every LOD.
#[derive(Clone, Debug, serde::Serialize)]
struct Scheme {
    name: &'static str,
    /// Σ bytes of the steps after the first ÷ Σ bytes of their targets, %.
    chain_percent: f64,
    /// Everything a client downloads for the whole walk (first LOD, every step, and for SDCH the
    /// dictionary, gzipped) ÷ brotli of the highest LOD.
    progressive_overhead: f64,
    /// The dictionary download counted in `progressive_overhead` (SDCH only; the trained one
    /// serves every model, so a client walking several models pays it once).
    dictionary: usize,
}

#[derive(Debug, serde::Serialize)]
struct Variant {
    name: String,
    steps: Vec<Step>,
    schemes: Vec<Scheme>,
    /// gzip of the model's SDCH dictionary file, as the client fetched it.
    sdch_model_dictionary: usize,
}

#[derive(Debug, serde::Serialize)]
struct Report {
    /// gzip of the trained SDCH dictionary file; every model's walk pays it once.
    sdch_trained_dictionary: usize,
    models: Vec<(String, Vec<Variant>)>,
}

/// The LOD chains a model is delivered as: its discrete LODs aligned as `serve` serves them,
/// and continuous LODs cut at the same face ratios from its highest LOD (or from the one mesh).
fn chains(path: &Path) -> Result<Vec<(String, Model)>, String> {
    if !path.exists() {
        return Err(format!("{}: no such file or directory", path.display()));
    }
    let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("model").to_owned();
    let dir = if path.join("dlod").is_dir() { Some(path.join("dlod")) } else { path.is_dir().then(|| path.to_owned()) };
    let mut out = Vec::new();
    let mut source = path.is_file().then(|| path.to_owned());
    let mut ratios = tower_delta::lod::model::DEFAULT_RATIOS.to_vec();
    if let Some(dir) = &dir {
        let aligned = Model::discrete_dir(&name, dir, &LoadOptions::default()).map_err(|e| e.to_string())?;
        if let Some(highest) = aligned.lods().last() {
            let full = highest.faces as f64;
            ratios = aligned.lods().iter().map(|l| l.faces as f64 / full).collect();
            source = highest.file.as_ref().map(|f| dir.join(f));
        }
        out.push((format!("{name}: DLOD aligned"), aligned));
    }
    if let Some(source) = source {
        let options = LoadOptions { ratios, ..LoadOptions::default() };
        out.push((format!("{name}: CLOD"), Model::load(&name, &source, &options).map_err(|e| e.to_string())?));
    }
    Ok(out)
}

pub(crate) fn bench_dictionaries(args: &DictionariesArgs) -> Result<(), String> {
    let mut models = Vec::new();
    for path in &args.paths {
        models.push((path.display().to_string(), chains(path)?));
    }
    let every_lod: Vec<&[u8]> =
        models.iter().flat_map(|(_, c)| c).flat_map(|(_, m)| m.lods()).map(|l| l.x3d.as_bytes()).collect();
    let trained_payload = train_dictionary(every_lod.iter().copied(), args.sdch_bytes.saturating_sub(256))
        .map_err(|e| format!("training the cross-model dictionary: {e}"))?;
    let trained = sdch_dictionary(trained_payload, args.sdch_bytes)?;
    let mut report = Report { sdch_trained_dictionary: gzip(trained.file()).len(), models: Vec::new() };
    for (name, chains) in models {
        let variants = chains
            .iter()
            .map(|(name, model)| variant(name, model, &trained, report.sdch_trained_dictionary, args))
            .collect::<Result<Vec<_>, String>>()?;
        report.models.push((name, variants));
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?);
    } else {
        print_markdown(&report, args);
    }
    Ok(())
}

fn sdch_dictionary(payload: Vec<u8>, cap: usize) -> Result<SdchDictionary, String> {
    // Capped like a client would: the file (headers and payload) at most `cap` bytes.
    let payload = if payload.len() + 64 > cap { payload[..cap.saturating_sub(64)].to_vec() } else { payload };
    SdchDictionary::builder("example.com")
        .path("/models")
        .max_age(86400)
        .payload(payload)
        .build()
        .map_err(|e| e.to_string())
}

fn variant(
    name: &str,
    model: &Model,
    trained: &SdchDictionary,
    trained_cost: usize,
    args: &DictionariesArgs,
) -> Result<Variant, String> {
    let lods = model.lods();
    let lowest = lods.first().ok_or("a model without LODs")?;
    let own = sdch_dictionary(lowest.x3d.as_bytes().to_vec(), args.sdch_bytes)?;
    let vcdiff = Encoder::new().level(args.level);
    let sdch = SdchEncoder::new().level(args.level);
    let mut steps = Vec::new();
    for (i, lod) in lods.iter().enumerate() {
        let target = lod.x3d.as_bytes();
        let from = i.checked_sub(1).map(|j| lods[j].x3d.as_bytes());
        let check = |what: &str, ok: bool| {
            if ok { Ok(()) } else { Err(format!("{name}: {what} of {} did not decode back", lod.id)) }
        };
        let mut step = Step {
            from: i.checked_sub(1).map(|j| lods[j].id.clone()),
            to: lod.id.clone(),
            full: target.len(),
            brotli: brotli(target, args.brotli_quality).len(),
            zstd: zstd::bulk::compress(target, args.zstd_level).map_err(|e| e.to_string())?.len(),
            ..Step::default()
        };
        for (dict, out) in [(&own, &mut step.sdch_model), (trained, &mut step.sdch_trained)] {
            let body = sdch.encode(dict, target);
            check("sdch", decode_sdch([dict], &body, target.len() as u64).is_ok_and(|b| b == target))?;
            *out = gzip(&body).len();
        }
        if let Some(from) = from {
            let delta = vcdiff.encode(from, target);
            check("vcdiff", tower_delta::vcdiff::decode(from, &delta).is_ok_and(|b| b == target))?;
            step.vcdiff = Some(delta.len());
            step.vcdiff_gzip = Some(gzip(&delta).len());
            let hash = DictionaryHash::of(from);
            let dcz = dictionary::encode_dcz(from, &hash, target, args.zstd_level).map_err(|e| e.to_string())?;
            check("dcz", dictionary::decode_dcz(from, &dcz, target.len()).is_ok_and(|b| b == target))?;
            step.dcz = Some(dcz.len());
            let dcb = dictionary::encode_dcb(from, &hash, target, args.brotli_quality).map_err(|e| e.to_string())?;
            check("dcb", dictionary::decode_dcb(from, &dcb, target.len()).is_ok_and(|b| b == target))?;
            step.dcb = Some(dcb.len());
        }
        steps.push(step);
    }
    let own_cost = gzip(own.file()).len();
    let chain = &steps[1.min(steps.len())..];
    let targets: usize = chain.iter().map(|s| s.full).sum::<usize>().max(1);
    let highest = steps.last().map_or(1, |s| s.brotli.max(1)) as f64;
    let first = steps.first().map_or(0, |s| s.brotli);
    // Schemes that diff against the previous LOD start from brotli of the first one; SDCH
    // encodes every LOD, the first included, against its dictionary, fetched once.
    let scheme = |name: &'static str, step: &dyn Fn(&Step) -> usize, start: usize, dictionary: usize| {
        let sum: usize = chain.iter().map(step).sum();
        Scheme {
            name,
            chain_percent: 100.0 * sum as f64 / targets as f64,
            progressive_overhead: (dictionary + start + sum) as f64 / highest,
            dictionary,
        }
    };
    let lowest_as = |f: &dyn Fn(&Step) -> usize| steps.first().map_or(0, f);
    let schemes = vec![
        scheme("brotli of each LOD", &|s| s.brotli, first, 0),
        scheme("zstd of each LOD", &|s| s.zstd, lowest_as(&|s| s.zstd), 0),
        scheme("vcdiff", &|s| s.vcdiff.unwrap_or(s.full), first, 0),
        scheme("vcdiff, gzip", &|s| s.vcdiff_gzip.unwrap_or(s.full), first, 0),
        scheme("SDCH, model dictionary", &|s| s.sdch_model, lowest_as(&|s| s.sdch_model), own_cost),
        scheme("SDCH, trained dictionary", &|s| s.sdch_trained, lowest_as(&|s| s.sdch_trained), trained_cost),
        scheme("dcz", &|s| s.dcz.unwrap_or(s.full), first, 0),
        scheme("dcb", &|s| s.dcb.unwrap_or(s.full), first, 0),
    ];
    Ok(Variant { name: name.to_owned(), steps, schemes, sdch_model_dictionary: own_cost })
}

fn print_markdown(report: &Report, args: &DictionariesArgs) {
    outln!(
        "VCDIFF level {}, zstd level {}, brotli quality {}; SDCH bodies gzipped (`sdch, gzip`); \
         trained SDCH dictionary {} bytes gzipped.\n",
        args.level,
        args.zstd_level,
        args.brotli_quality,
        report.sdch_trained_dictionary
    );
    for (_, variants) in &report.models {
        for v in variants {
            outln!("### {} (model dictionary {} bytes gzipped)\n", v.name, v.sdch_model_dictionary);
            outln!("| step | full | brotli | zstd | vcdiff | vcdiff+gzip | SDCH model | SDCH trained | dcz | dcb |");
            outln!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
            let opt = |o: Option<usize>| o.map_or("–".to_owned(), |n| n.to_string());
            for s in &v.steps {
                let step = match &s.from {
                    Some(f) => format!("{f} → {}", s.to),
                    None => format!("→ {}", s.to),
                };
                outln!(
                    "| {step} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    s.full,
                    s.brotli,
                    s.zstd,
                    opt(s.vcdiff),
                    opt(s.vcdiff_gzip),
                    s.sdch_model,
                    s.sdch_trained,
                    opt(s.dcz),
                    opt(s.dcb)
                );
            }
            outln!("\n| scheme | chain, % of targets | progressive overhead | of which the dictionary |");
            outln!("|---|---:|---:|---:|");
            for s in &v.schemes {
                let dict = if s.dictionary > 0 {
                    format!("{:.3}", s.dictionary as f64 / highest_brotli(v))
                } else {
                    "–".into()
                };
                outln!("| {} | {:.1} | {:.3} | {dict} |", s.name, s.chain_percent, s.progressive_overhead);
            }
            outln!();
        }
    }
}

fn highest_brotli(v: &Variant) -> f64 {
    v.steps.last().map_or(1, |s| s.brotli.max(1)) as f64
}

fn gzip(data: &[u8]) -> Vec<u8> {
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    let _ = encoder.write_all(data);
    encoder.finish().unwrap_or_default()
}

fn brotli(data: &[u8], quality: u32) -> Vec<u8> {
    let mut out = Vec::new();
    let params = brotli::enc::BrotliEncoderParams { quality: quality as i32, lgwin: 24, ..Default::default() };
    let _ = brotli::BrotliCompress(&mut &data[..], &mut out, &params);
    out
}

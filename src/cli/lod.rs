//! `tower-delta lod build|mpd`: LOD directories and their MPDs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};
use tower_delta::lod::model::{LoadOptions, Model};
use tower_delta::lod::x3d::Limits;

#[derive(Debug, Subcommand)]
pub(crate) enum LodCommand {
    /// Cut a discrete LOD directory (X3D files, lods.toml, manifest.mpd) from one mesh, through
    /// a progressive mesh, so consecutive LODs share a prefix of their points.
    Build(BuildArgs),
    /// Write the MPEG-DASH MPD for a directory of LOD files.
    Mpd(MpdArgs),
}

#[derive(Debug, Args)]
pub(crate) struct BuildArgs {
    /// The mesh (.x3d, .obj or .ply).
    input: PathBuf,
    /// The directory to create (must not exist, or be empty).
    #[arg(long, short = 'o')]
    out: PathBuf,
    /// Face ratios of the LODs, comma-separated, each in (0, 1].
    #[arg(long, value_delimiter = ',', default_value = "0.3,0.4,0.6,0.7,0.9,1.0")]
    ratios: Vec<f64>,
    /// Model id used in the MPD (default: the input's file stem).
    #[arg(long)]
    id: Option<String>,
    /// Largest input file, in bytes.
    #[arg(long, default_value_t = 256 << 20)]
    max_file_bytes: u64,
}

#[derive(Debug, Args)]
pub(crate) struct MpdArgs {
    /// The directory of LOD files (.x3d/.obj/.ply, optional lods.toml).
    dir: PathBuf,
    /// Where to write the MPD (`-` for standard output; default DIR/manifest.mpd).
    #[arg(long, short = 'o')]
    out: Option<PathBuf>,
    /// Prefix put before each file name in the BaseURLs.
    #[arg(long, default_value = "")]
    base_url: String,
}

pub(crate) fn run(command: LodCommand) -> Result<(), String> {
    match command {
        LodCommand::Build(args) => build(args),
        LodCommand::Mpd(args) => mpd(args),
    }
}

fn build(args: BuildArgs) -> Result<(), String> {
    if args.ratios.iter().any(|r| !(r.is_finite() && *r > 0.0 && *r <= 1.0)) {
        return Err("every ratio must be in (0, 1]".into());
    }
    let id = args.id.clone().unwrap_or_else(|| stem(&args.input));
    let options = LoadOptions {
        limits: Limits { max_bytes: args.max_file_bytes, ..Limits::default() },
        ratios: args.ratios.clone(),
        ..LoadOptions::default()
    };
    if args.input.is_dir() {
        return Err(format!("{}: expected one mesh file, got a directory", args.input.display()));
    }
    let model = Model::load(&id, &args.input, &options).map_err(|e| e.to_string())?;
    if args.out.exists() && std::fs::read_dir(&args.out).map_err(|e| e.to_string())?.next().is_some() {
        return Err(format!("{}: exists and is not empty", args.out.display()));
    }
    // Everything goes to a sibling directory first and is renamed into place at the end, so a
    // failure leaves no half-written LOD set behind.
    let staging = sibling(&args.out, ".partial");
    let _ = std::fs::remove_dir_all(&staging);
    let result = write_build(&model, &staging).and_then(|()| {
        if args.out.exists() {
            std::fs::remove_dir(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
        }
        std::fs::rename(&staging, &args.out).map_err(|e| format!("{}: {e}", args.out.display()))
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    result?;
    for lod in model.lods() {
        outln!(
            "{}/{}.x3d  {} faces  {} vertices  {} bytes",
            args.out.display(),
            lod.id,
            lod.faces,
            lod.vertices,
            lod.x3d.len()
        );
    }
    Ok(())
}

fn write_build(model: &Model, dir: &Path) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut toml = format!("# Written by tower-delta lod build.\ntitle = {:?}\n", model.title());
    for lod in model.lods() {
        let file = format!("{}.x3d", lod.id);
        std::fs::write(dir.join(&file), lod.x3d.as_bytes()).map_err(|e| format!("{file}: {e}"))?;
        let _ = write!(
            toml,
            "\n[[lod]]\nfile = {file:?}\nid = {:?}\nquality_ranking = {}\nbandwidth = {}\n",
            lod.id, lod.quality_ranking, lod.bandwidth
        );
    }
    std::fs::write(dir.join("lods.toml"), toml).map_err(|e| format!("lods.toml: {e}"))?;
    let manifest = model.manifest(|lod| format!("{}.x3d", lod.id));
    std::fs::write(dir.join("manifest.mpd"), manifest.to_xml()).map_err(|e| format!("manifest.mpd: {e}"))
}

fn mpd(args: MpdArgs) -> Result<(), String> {
    let options = LoadOptions { align: false, ..LoadOptions::default() };
    let model = Model::discrete_dir(&stem(&args.dir), &args.dir, &options).map_err(|e| e.to_string())?;
    let manifest = model.manifest(|lod| format!("{}{}", args.base_url, lod.file.as_deref().unwrap_or(&lod.id)));
    let xml = manifest.to_xml();
    match args.out.as_deref() {
        Some(p) if p == Path::new("-") => super::write_stdout(xml.as_bytes()),
        Some(path) => super::replace_file(path, xml.as_bytes()),
        None => super::replace_file(&args.dir.join("manifest.mpd"), xml.as_bytes()),
    }
}

fn stem(path: &Path) -> String {
    path.file_stem().and_then(|s| s.to_str()).filter(|s| !s.is_empty()).unwrap_or("model").to_owned()
}

fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(suffix);
    path.with_file_name(name)
}

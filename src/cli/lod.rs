//! `tower-delta lod build|mpd`: LOD directories and their MPDs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};
use tower_delta::lod::model::{LoadOptions, Model, valid_id};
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
    /// The directory to create (must not exist, or be an empty directory). It is written
    /// as .NAME.partial-PID beside it and renamed into place, so a failure leaves nothing.
    #[arg(long, short = 'o')]
    out: PathBuf,
    /// Face ratios of the LODs, comma-separated, each in [0.001, 1] (so 0.3, not 30), at
    /// most 32.
    #[arg(long, value_delimiter = ',', default_value = "0.3,0.4,0.6,0.7,0.9,1.0", value_parser = super::parse_ratio)]
    ratios: Vec<f64>,
    /// Model id used in the MPD: 1 to 64 letters, digits, '-', '_' or '.', not starting with
    /// '.' (default: the input's file stem).
    #[arg(long, value_parser = parse_id)]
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

/// The rule `serve --model` and `/author` apply: the id ends up in URLs and file names.
fn parse_id(text: &str) -> Result<String, String> {
    if valid_id(text) {
        Ok(text.to_owned())
    } else {
        Err(format!("model id {text:?} must be 1 to 64 letters, digits, '-', '_' or '.', not starting with '.'"))
    }
}

fn build(args: BuildArgs) -> Result<(), String> {
    super::check_ratio_count(&args.ratios)?;
    let id = args.id.clone().unwrap_or_else(|| stem(&args.input));
    // Before the model: a progressive mesh can take seconds to build only to find the output
    // taken.
    check_out(&args.out)?;
    if args.input.is_dir() {
        return Err(format!("{}: expected one mesh file, got a directory", args.input.display()));
    }
    let options = LoadOptions {
        limits: Limits { max_bytes: args.max_file_bytes, ..Limits::default() },
        ratios: args.ratios.clone(),
        ..LoadOptions::default()
    };
    let model = Model::load(&id, &args.input, &options).map_err(|e| e.to_string())?;
    // Everything goes to a directory of this run's own first and is renamed into place at the
    // end, so a failure leaves no half-written LOD set behind. Its name has the process id
    // and `create_dir` refuses one that exists: whatever is there (another run's staging, a
    // user's directory) is never written into, and never removed.
    let parent = args.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let created_parents = create_parents(parent)?;
    let staging = parent.join(format!(".{}.partial-{}", file_name(&args.out), std::process::id()));
    let result = std::fs::create_dir(&staging).map_err(|e| format!("{}: {e}", staging.display())).and_then(|()| {
        let written = write_build(&model, &staging).and_then(|()| {
            if args.out.is_dir() {
                std::fs::remove_dir(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
            }
            std::fs::rename(&staging, &args.out).map_err(|e| format!("{}: {e}", args.out.display()))
        });
        if written.is_err() {
            let _ = std::fs::remove_dir_all(&staging);
        }
        written
    });
    if result.is_err() {
        // Deepest first; `remove_dir` takes only empty directories.
        for dir in created_parents.iter().rev() {
            let _ = std::fs::remove_dir(dir);
        }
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

/// `--out` must be free: absent, or an empty directory.
fn check_out(out: &Path) -> Result<(), String> {
    match std::fs::metadata(out) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(format!("{}: {e}", out.display())),
        Ok(meta) if !meta.is_dir() => Err(format!("{}: exists and is not a directory", out.display())),
        Ok(_) => match std::fs::read_dir(out).map_err(|e| format!("{}: {e}", out.display()))?.next() {
            Some(_) => Err(format!("{}: exists and is not empty", out.display())),
            None => Ok(()),
        },
    }
}

/// Creates `dir` and its missing ancestors, returning those it created, outermost first, for
/// a failed build to take back.
fn create_parents(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let missing: Vec<PathBuf> =
        dir.ancestors().take_while(|a| !a.as_os_str().is_empty() && !a.exists()).map(Path::to_path_buf).collect();
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    Ok(missing.into_iter().rev().collect())
}

fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(|| "out".to_owned(), |n| n.to_string_lossy().into_owned())
}

fn write_build(model: &Model, dir: &Path) -> Result<(), String> {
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

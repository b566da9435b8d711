//! Brings X3DOM (pinned in `web/package-lock.json`) into the build, for `serve` to embed.
//!
//! Only with the `cli` feature. The files come from, in order: `TOWER_DELTA_X3DOM_DIR` (a
//! directory holding `x3dom.js` and `x3dom.css`, for offline builds), `web/node_modules/x3dom`
//! when a developer ran `npm ci --prefix web` and its version is the locked one, or `npm ci`
//! run here, inside `OUT_DIR` (the source tree is never written to). Where none works (no Node,
//! no registry), the build goes on with a warning, and `serve` says on its viewer page that
//! X3DOM is missing and how to get it; everything else works. No third-party JavaScript is
//! committed to the repository.

use std::env;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

const FILES: [&str; 2] = ["x3dom.js", "x3dom.css"];

fn main() {
    // The whole directory: the manifest, the lock, and a developer's `npm ci --prefix web`.
    println!("cargo:rerun-if-changed=web");
    println!("cargo:rerun-if-env-changed=TOWER_DELTA_X3DOM_DIR");
    if env::var_os("CARGO_FEATURE_CLI").is_none() {
        return;
    }
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let target = out.join("x3dom");
    fs::create_dir_all(&target).expect("create OUT_DIR/x3dom");
    let status = match find_x3dom(&out) {
        Ok((dir, version)) => match copy(&dir, &target) {
            Ok(()) => version,
            Err(e) => missing(&target, &format!("copying X3DOM from {}: {e}", dir.display())),
        },
        Err(reason) => missing(&target, &reason),
    };
    println!("cargo:rustc-env=TOWER_DELTA_X3DOM={status}");
}

/// Empty files (so `include_bytes!` compiles) and the reason, which `serve` shows.
fn missing(target: &Path, reason: &str) -> String {
    println!(
        "cargo:warning=X3DOM not embedded ({reason}); the viewer will say so. Install Node.js and npm, \
         touch web/package-lock.json and rebuild, or set TOWER_DELTA_X3DOM_DIR."
    );
    for file in FILES {
        fs::write(target.join(file), b"").expect("write OUT_DIR/x3dom");
    }
    format!("missing: {}", reason.replace(['\n', '\r'], " "))
}

fn copy(from: &Path, to: &Path) -> std::io::Result<()> {
    for file in FILES {
        fs::copy(from.join(file), to.join(file))?;
    }
    Ok(())
}

/// The locked X3DOM version, read from `web/package-lock.json`.
fn locked_version() -> Result<String, String> {
    let text = fs::read_to_string("web/package-lock.json").map_err(|e| format!("web/package-lock.json: {e}"))?;
    let entry = text.find("\"node_modules/x3dom\"").map(|at| &text[at..]);
    entry.and_then(version_field).ok_or_else(|| "web/package-lock.json does not lock x3dom".to_owned())
}

/// The first `"version": "..."` in `json` (npm writes it as the first field of a package
/// entry; a string search keeps the build script free of dependencies).
fn version_field(json: &str) -> Option<String> {
    let rest = &json[json.find("\"version\"")? + "\"version\"".len()..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start().strip_prefix('"')?;
    Some(rest[..rest.find('"')?].to_owned())
}

fn installed_version(dir: &Path) -> Option<String> {
    version_field(&fs::read_to_string(dir.join("package.json")).ok()?)
}

fn has_files(dir: &Path) -> bool {
    FILES.iter().all(|f| dir.join(f).is_file())
}

/// Where the X3DOM files are, and their version.
fn find_x3dom(out: &Path) -> Result<(PathBuf, String), String> {
    if let Some(dir) = env::var_os("TOWER_DELTA_X3DOM_DIR").map(PathBuf::from) {
        if !has_files(&dir) {
            return Err(format!("TOWER_DELTA_X3DOM_DIR={} has no x3dom.js and x3dom.css", dir.display()));
        }
        let version = installed_version(&dir).unwrap_or_else(|| "from TOWER_DELTA_X3DOM_DIR".to_owned());
        return Ok((dir, version));
    }
    let locked = locked_version()?;
    let developer = Path::new("web/node_modules/x3dom");
    if has_files(developer) && installed_version(developer).as_deref() == Some(locked.as_str()) {
        return Ok((developer.to_owned(), locked));
    }
    // npm ci in OUT_DIR: a copy of the manifest and the lock, nothing else.
    let web = out.join("web");
    let installed = web.join("node_modules/x3dom");
    if has_files(&installed) && installed_version(&installed).as_deref() == Some(locked.as_str()) {
        return Ok((installed, locked));
    }
    fs::create_dir_all(&web).map_err(|e| e.to_string())?;
    for file in ["package.json", "package-lock.json"] {
        fs::copy(Path::new("web").join(file), web.join(file)).map_err(|e| format!("web/{file}: {e}"))?;
    }
    let npm = if cfg!(windows) { "npm.cmd" } else { "npm" };
    let result = Command::new(npm)
        .args(["ci", "--no-audit", "--no-fund", "--ignore-scripts", "--loglevel=error", "--fetch-retries=1"])
        .current_dir(&web)
        .output();
    match result {
        Err(e) => Err(format!("cannot run npm: {e}")),
        Ok(o) if !o.status.success() => {
            let stderr = String::from_utf8_lossy(&o.stderr);
            Err(format!("npm ci failed: {}", stderr.lines().find(|l| !l.trim().is_empty()).unwrap_or("no message")))
        }
        Ok(_) if has_files(&installed) => Ok((installed, locked)),
        Ok(_) => Err("npm ci installed no x3dom.js".to_owned()),
    }
}

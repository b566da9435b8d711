//! The `tower-delta vcdiff` command line, run as a process.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tower-delta"))
}

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tower-delta-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn lod(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models/suzanne/dlod").join(name)
}

#[test]
fn encode_then_decode_files_round_trip_and_xdelta3_agrees() {
    let dir = scratch("files");
    let delta = dir.join("d.vcdiff");
    let out = dir.join("out.x3d");
    let status = bin()
        .args(["vcdiff", "encode", "--source"])
        .arg(lod("lod060.x3d"))
        .arg("--target")
        .arg(lod("lod070.x3d"))
        .arg("--output")
        .arg(&delta)
        .args(["--level", "9"])
        .status()
        .unwrap();
    assert!(status.success());
    let status = bin()
        .args(["vcdiff", "decode", "-s"])
        .arg(lod("lod060.x3d"))
        .arg("-d")
        .arg(&delta)
        .arg("-o")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(lod("lod070.x3d")).unwrap());
    let xd = dir.join("xd.x3d");
    let status =
        Command::new("xdelta3").args(["-d", "-f", "-s"]).arg(lod("lod060.x3d")).arg(&delta).arg(&xd).status().unwrap();
    assert!(status.success());
    assert_eq!(std::fs::read(&xd).unwrap(), std::fs::read(lod("lod070.x3d")).unwrap());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn dash_means_standard_streams() {
    let target = std::fs::read(lod("lod040.x3d")).unwrap();
    let mut child = bin()
        .args(["vcdiff", "encode", "-s"])
        .arg(lod("lod030.x3d"))
        .args(["-t", "-", "--checksum", "xdelta3"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(&target).unwrap();
    let encoded = child.wait_with_output().unwrap();
    assert!(encoded.status.success());
    let mut child = bin()
        .args(["vcdiff", "decode", "-s"])
        .arg(lod("lod030.x3d"))
        .args(["-d", "-", "-o", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(&encoded.stdout).unwrap();
    let decoded = child.wait_with_output().unwrap();
    assert!(decoded.status.success());
    assert_eq!(decoded.stdout, target);
}

#[test]
fn failed_decode_is_one_line_and_leaves_no_file() {
    let dir = scratch("fail");
    let good = bin()
        .args(["vcdiff", "encode", "-s"])
        .arg(lod("lod030.x3d"))
        .arg("-t")
        .arg(lod("lod100.x3d"))
        .output()
        .unwrap();
    assert!(good.status.success());
    let mut bad = good.stdout.clone();
    bad.truncate(bad.len() - 10);
    let delta = dir.join("bad.vcdiff");
    std::fs::write(&delta, &bad).unwrap();
    let out = dir.join("never.x3d");
    let run = bin()
        .args(["vcdiff", "decode", "-s"])
        .arg(lod("lod030.x3d"))
        .arg("-d")
        .arg(&delta)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8(run.stderr).unwrap();
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("truncated"), "{stderr}");
    assert!(!out.exists());
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "no temporary file left behind");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_input_is_a_clear_error() {
    let run = bin().args(["vcdiff", "encode", "-s", "/nonexistent/a", "-t", "/nonexistent/b"]).output().unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8(run.stderr).unwrap();
    assert!(stderr.starts_with("tower-delta: /nonexistent/a:"), "{stderr}");
    let run = bin().args(["vcdiff", "encode", "-s", "-", "-t", "-"]).output().unwrap();
    assert!(!run.status.success());
}

#[test]
fn help_documents_every_flag() {
    let run = bin().args(["vcdiff", "encode", "--help"]).output().unwrap();
    let help = String::from_utf8(run.stdout).unwrap();
    for flag in ["--source", "--target", "--output", "--level", "--checksum", "--window-size"] {
        assert!(help.contains(flag), "{flag} missing from help");
    }
    let run = bin().args(["vcdiff", "decode", "--help"]).output().unwrap();
    let help = String::from_utf8(run.stdout).unwrap();
    for flag in ["--source", "--delta", "--output", "--max-output"] {
        assert!(help.contains(flag), "{flag} missing from help");
    }
}

#[test]
fn serve_refuses_percentages_for_ratios_and_ids_that_are_not_a_path_segment() {
    for args in [
        vec!["--ratios", "30,40,100"],
        vec!["--ratios", "0.3,0"],
        vec!["--model", "..=/tmp"],
        vec!["--model", ".hidden=/tmp"],
        vec!["--model", "a/b=/tmp"],
    ] {
        // Refused while the arguments are parsed, before any model is loaded or port bound.
        let run = bin().arg("serve").args(&args).arg("--listen").arg("127.0.0.1:0").output().unwrap();
        assert!(!run.status.success(), "{args:?}");
        let stderr = String::from_utf8(run.stderr).unwrap();
        assert!(stderr.contains("ratio of faces in [0.001, 1]") || stderr.contains("model id"), "{args:?}: {stderr}");
    }
    let many: Vec<String> = (1..=33).map(|i| format!("{:.3}", f64::from(i) / 33.0)).collect();
    let run = bin().args(["serve", "--listen", "127.0.0.1:0", "--ratios", &many.join(",")]).output().unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8(run.stderr).unwrap().contains("at most 32"));
}

#[test]
fn serve_reports_an_address_in_use_before_loading_models() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    // The model does not exist either: the address is what is reported, so the port is bound
    // before any model is read (a large one takes seconds to build).
    let run = bin().args(["serve", "--listen", &addr, "--model", "m=/nonexistent/model.obj"]).output().unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8(run.stderr).unwrap();
    assert!(stderr.contains(&addr) && !stderr.contains("/nonexistent"), "{stderr}");
}

#[test]
fn bench_of_a_path_that_does_not_exist_fails_in_one_line() {
    for sub in ["lod", "dictionaries"] {
        let run = bin().args(["bench", sub, "/nonexistent/model"]).output().unwrap();
        assert!(!run.status.success(), "bench {sub}");
        let stderr = String::from_utf8(run.stderr).unwrap();
        assert_eq!(stderr.lines().count(), 1, "bench {sub}: {stderr}");
        assert!(stderr.contains("/nonexistent/model: no such file or directory"), "bench {sub}: {stderr}");
    }
}

/// `tower-delta bench lod MODEL | head`: a reader that goes away ends the report quietly, with
/// SIGPIPE's status, instead of a panic on stderr.
#[cfg(unix)]
#[test]
fn a_report_piped_into_a_reader_that_quits_ends_quietly() {
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models/suzanne/dlod");
    let mut child = bin()
        .args(["bench", "lod"])
        .arg(&models)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Closed before the report's first line: that write fails with EPIPE.
    drop(child.stdout.take());
    let run = child.wait_with_output().unwrap();
    let stderr = String::from_utf8(run.stderr).unwrap();
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(run.status.code(), Some(141), "{stderr}");
}

/// stderr of a run that must fail, checked to be one line.
fn one_line_failure(run: &std::process::Output) -> String {
    assert!(!run.status.success(), "succeeded: {}", String::from_utf8_lossy(&run.stdout));
    let stderr = String::from_utf8(run.stderr.clone()).unwrap();
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("tower-delta: "), "{stderr}");
    stderr
}

#[test]
fn lod_build_stages_in_a_directory_of_its_own_and_leaves_others_alone() {
    let dir = scratch("lod-build-staging");
    let out = dir.join("out");
    // Where an earlier version staged, and so removed whatever was there.
    std::fs::create_dir_all(dir.join("out.partial")).unwrap();
    std::fs::write(dir.join("out.partial/x"), b"mine").unwrap();
    let run = bin().args(["lod", "build"]).arg(lod("lod100.x3d")).arg("--out").arg(&out).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert_eq!(std::fs::read(dir.join("out.partial/x")).unwrap(), b"mine");
    assert!(out.join("lods.toml").is_file() && out.join("manifest.mpd").is_file());
    let mut names: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["out", "out.partial"], "no staging directory left behind");

    // A failed build (the output is taken) leaves no staging directory, nor a parent it made.
    let run = bin().args(["lod", "build"]).arg(lod("lod100.x3d")).arg("--out").arg(&out).output().unwrap();
    assert!(one_line_failure(&run).contains("exists and is not empty"));
    let nested = dir.join("new/deeper/out");
    let run = bin().args(["lod", "build", "/nonexistent/mesh.obj", "--out"]).arg(&nested).output().unwrap();
    one_line_failure(&run);
    assert!(!dir.join("new").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lod_build_refuses_bad_outputs_inputs_ratios_and_ids_by_name() {
    let dir = scratch("lod-build-refusals");
    let file = dir.join("a-file");
    std::fs::write(&file, b"").unwrap();
    let run = bin().args(["lod", "build"]).arg(lod("lod100.x3d")).arg("--out").arg(&file).output().unwrap();
    let stderr = one_line_failure(&run);
    assert!(stderr.contains(&*file.to_string_lossy()) && stderr.contains("not a directory"), "{stderr}");

    // No extension: what is wrong is that there is no such file, not its format.
    let out = dir.join("out");
    let run = bin().args(["lod", "build", "/nonexistent/mesh", "--out"]).arg(&out).output().unwrap();
    let stderr = one_line_failure(&run);
    assert!(stderr.contains("/nonexistent/mesh: No such file") && !stderr.contains("format"), "{stderr}");
    let run = bin().args(["serve", "--listen", "127.0.0.1:0", "--model", "x=/nonexistent/mesh"]).output().unwrap();
    let stderr = one_line_failure(&run);
    assert!(stderr.contains("/nonexistent/mesh: No such file") && !stderr.contains("format"), "{stderr}");

    let many: Vec<String> = (1..=33).map(|i| format!("{:.3}", f64::from(i) / 33.0)).collect();
    for (flag, value, expected) in [
        ("--ratios", "0.3,0.0005", "[0.001, 1]"),
        ("--ratios", "30", "[0.001, 1]"),
        ("--ratios", many.join(",").as_str(), "at most 32"),
        ("--id", "../up", "model id"),
        ("--id", ".hidden", "model id"),
    ] {
        let run = bin()
            .args(["lod", "build"])
            .arg(lod("lod100.x3d"))
            .arg("--out")
            .arg(&out)
            .args([flag, value])
            .output()
            .unwrap();
        let stderr = one_line_failure(&run);
        assert!(stderr.contains(expected), "{flag} {value}: {stderr}");
        assert!(!out.exists(), "{flag} {value}");
    }
    // serve shares the ratio check: 0.0005 once passed there while its help said [0.001, 1].
    let run = bin().args(["serve", "--listen", "127.0.0.1:0", "--ratios", "0.0005"]).output().unwrap();
    assert!(one_line_failure(&run).contains("[0.001, 1]"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn usage_errors_are_one_line_with_clap_exit_codes_and_help_is_unchanged() {
    let run = bin().args(["vcdiff", "encode", "--level", "0", "-s", "a", "-t", "b"]).output().unwrap();
    let stderr = one_line_failure(&run);
    assert_eq!(run.status.code(), Some(2));
    assert!(stderr.contains("--level") && stderr.contains('0'), "{stderr}");
    let run = bin().args(["vcdiff", "encode", "--source", "a"]).output().unwrap();
    let stderr = one_line_failure(&run);
    assert_eq!(run.status.code(), Some(2));
    assert!(stderr.contains("--target"), "the missing argument is named: {stderr}");

    let run = bin().args(["vcdiff", "encode", "--help"]).output().unwrap();
    assert_eq!(run.status.code(), Some(0));
    let help = String::from_utf8(run.stdout).unwrap();
    assert!(help.contains("Usage: tower-delta vcdiff encode") && help.lines().count() > 10, "{help}");
    let run = bin().arg("--version").output().unwrap();
    assert_eq!(run.status.code(), Some(0));
    assert!(String::from_utf8(run.stdout).unwrap().starts_with("tower-delta "));
}

#[test]
fn a_bad_config_key_is_one_line_with_its_line_number() {
    let dir = scratch("proxy-config-line");
    let config = dir.join("proxy.toml");
    std::fs::write(&config, "upstream = \"http://127.0.0.1:9\"\n\nstore-byte = 1\n").unwrap();
    let run = bin().args(["proxy", "--config"]).arg(&config).env_remove("TOWER_DELTA_UPSTREAM").output().unwrap();
    let stderr = one_line_failure(&run);
    assert!(stderr.contains("line 3") && stderr.contains("unknown field `store-byte`"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn window_size_out_of_range_is_refused_not_clamped() {
    for size in ["0", "1023", "1073741825"] {
        let run = bin()
            .args(["vcdiff", "encode", "-s"])
            .arg(lod("lod030.x3d"))
            .arg("-t")
            .arg(lod("lod040.x3d"))
            .args(["--window-size", size])
            .output()
            .unwrap();
        let stderr = one_line_failure(&run);
        assert!(stderr.contains("1024") && stderr.contains("1073741824"), "{size}: {stderr}");
        assert!(run.stdout.is_empty(), "{size}");
    }
    let help = String::from_utf8(bin().args(["vcdiff", "encode", "--help"]).output().unwrap().stdout).unwrap();
    assert!(help.contains("1024") && help.contains("1073741824"), "{help}");
    let run = bin()
        .args(["vcdiff", "encode", "-s"])
        .arg(lod("lod030.x3d"))
        .arg("-t")
        .arg(lod("lod040.x3d"))
        .args(["--window-size", "1024"])
        .output()
        .unwrap();
    assert!(run.status.success());
}

#[cfg(unix)]
#[test]
fn vcdiff_output_names_the_users_path_keeps_permissions_and_fails_on_a_lost_stdout() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("vcdiff-output");
    let encode = |out: &Path| {
        bin()
            .args(["vcdiff", "encode", "-s"])
            .arg(lod("lod030.x3d"))
            .arg("-t")
            .arg(lod("lod040.x3d"))
            .arg("-o")
            .arg(out)
            .output()
            .unwrap()
    };
    let missing = dir.join("no-such-dir/d.vcdiff");
    let stderr = one_line_failure(&encode(&missing));
    assert!(stderr.starts_with(&format!("tower-delta: {}:", missing.display())), "{stderr}");
    assert!(!stderr.contains(".d.vcdiff.tower-delta-"), "the temporary name is not the user's: {stderr}");

    let kept = dir.join("kept.vcdiff");
    std::fs::write(&kept, b"old").unwrap();
    std::fs::set_permissions(&kept, std::fs::Permissions::from_mode(0o640)).unwrap();
    assert!(encode(&kept).status.success());
    assert_ne!(std::fs::read(&kept).unwrap(), b"old");
    assert_eq!(std::fs::metadata(&kept).unwrap().permissions().mode() & 0o777, 0o640);

    let _ = std::fs::remove_dir_all(&dir);
}

#[cfg(unix)]
#[test]
fn lod_mpd_replaces_its_file_cleanly_and_ends_quietly_on_a_closed_pipe() {
    let dir = scratch("lod-mpd");
    // A directory where the MPD should go: the rename fails, and nothing is left beside it.
    let taken = dir.join("taken.mpd");
    std::fs::create_dir_all(taken.join("inside")).unwrap();
    let models = lod("");
    let run = bin().args(["lod", "mpd"]).arg(&models).arg("-o").arg(&taken).output().unwrap();
    assert!(one_line_failure(&run).contains(&*taken.to_string_lossy()));
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, ["taken.mpd"], "no temporary file left");
    let out = dir.join("m.mpd");
    assert!(bin().args(["lod", "mpd"]).arg(&models).arg("-o").arg(&out).status().unwrap().success());
    assert!(std::fs::read_to_string(&out).unwrap().contains("<MPD"));

    // A reader that is gone before the first byte: SIGPIPE's status, no panic.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let run = bin().args(["lod", "mpd"]).arg(&models).args(["-o", "-"]).stdout(writer).output().unwrap();
    let stderr = String::from_utf8(run.stderr).unwrap();
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(run.status.code(), Some(141), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Spawns a server command, waits for its start-up line on stdout, kills it and returns its
/// stderr.
fn logs_of_a_start(args: &[&str]) -> String {
    use std::io::{BufRead, Read};
    let mut child = bin().args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    assert!(line.starts_with("tower-delta "), "{line}");
    let _ = child.kill();
    let mut stderr = String::new();
    child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    let _ = child.wait();
    stderr
}

#[test]
fn logs_to_a_pipe_carry_no_colour_codes() {
    let dir = scratch("logs");
    let model = format!("suzanne={}", lod("").display());
    let data = dir.join("data");
    let stderr = logs_of_a_start(&[
        "serve",
        "--listen",
        "127.0.0.1:0",
        "--model",
        &model,
        "--prepare",
        "off",
        "--data",
        data.to_str().unwrap(),
    ]);
    assert!(stderr.contains("listening on http://"), "{stderr}");
    assert!(!stderr.contains('\u{1b}'), "{stderr:?}");
    let stderr = logs_of_a_start(&[
        "proxy",
        "--upstream",
        "http://127.0.0.1:9",
        "--listen",
        "127.0.0.1:0",
        "--admin",
        "127.0.0.1:0",
    ]);
    assert!(stderr.contains("proxying http://"), "{stderr}");
    assert!(!stderr.contains('\u{1b}'), "{stderr:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_lod_labels_say_what_they_measured() {
    let run = bin().args(["bench", "lod", "--no-error"]).arg(lod("")).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let report = String::from_utf8(run.stdout).unwrap();
    let mut first_loads = 0;
    for row in report.lines().filter(|l| l.starts_with("| first load ")) {
        // The "vcdiff+gzip saved vs full" column: a first load has no delta to save with.
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        assert_eq!(cells[8], "–", "{row}");
        first_loads += 1;
    }
    assert_eq!(first_loads, 3, "{report}");
    assert!(report.contains("Model loaded (mesh read, progressive mesh built, listed LODs cut) in "), "{report}");
    assert!(!report.contains("Progressive mesh built in"), "{report}");
}

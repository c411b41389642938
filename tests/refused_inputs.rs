//! A command whose every input is refused fails, naming each file and why, instead of
//! printing a summary of nothing; a path that does not exist is named.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bad_clips(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wbumi-refused-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("dance")).unwrap();
    std::fs::write(d.join("dance/header_only.csv"), "frame,root_translateX\n").unwrap();
    std::fs::write(d.join("dance/not_a_zip.npz"), b"PK\x03\x04 truncated").unwrap();
    d
}

fn fails_naming(args: &[&str], dir: &Path, expect: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_wbumi"))
        .args(args)
        .arg(dir)
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "{args:?} succeeded on refused inputs:\n{stdout}"
    );
    assert!(
        !stdout.contains("0/0"),
        "{args:?} printed a summary of nothing:\n{stdout}"
    );
    for e in expect {
        assert!(err.contains(e), "{args:?}: {e:?} not in:\n{err}");
    }
}

#[test]
fn every_clip_refused_fails_with_each_reason() {
    let d = bad_clips("all");
    let each = [
        "every one of the 2 clips",
        "header_only.csv: ",
        "not_a_zip.npz: ",
    ];
    fails_naming(&["bench-trackers", "--motion"], &d, &each);
    fails_naming(&["check-references", "--motion"], &d, &each);
    fails_naming(&["offline", "--max-clips", "1", "--data"], &d, &each);
    fails_naming(
        &[
            "train",
            "generator",
            "--steps",
            "1",
            "--out",
            "/nonexistent/never-written",
            "--data",
        ],
        &d,
        &each,
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_missing_path_or_an_empty_folder_is_named() {
    let d = bad_clips("missing");
    fails_naming(
        &["bench-trackers", "--motion"],
        &d.join("no-such-folder"),
        &["no-such-folder: no such file or folder"],
    );
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails_naming(
        &["check-references", "--motion"],
        &empty,
        &["no motion clips"],
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_clip_with_no_frames_is_refused_naming_its_file() {
    let (model, table) = wbumi::robot::load_g1().unwrap();
    let clip = wbumi::generator::synth::Synthesizer::new(&model, &table)
        .unwrap()
        .clip(1, 0)
        .unwrap();
    let d = bad_clips("frames");
    for name in ["empty_bones.csv", "empty_g1.csv"] {
        let f = d.join(name);
        if name.contains("bones") {
            wbumi::motion::bones::write(&clip, &f).unwrap();
        } else {
            wbumi::motion::g1csv::write(&clip, &f).unwrap();
        }
        // the header (BONES-SEED) or nothing (G1 CSV) left
        let text = std::fs::read_to_string(&f).unwrap();
        let header = if name.contains("bones") {
            text.lines().next().unwrap().to_string() + "\n"
        } else {
            String::new()
        };
        std::fs::write(&f, header).unwrap();
        let e = wbumi::motion::read_motion(&f, Some(30.0))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(name) && (e.contains("no frames") || e.contains("empty file")),
            "{e}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

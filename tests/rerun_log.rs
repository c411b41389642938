//! The `.rrd` recordings (needs `--features rerun`): written, then read back with the
//! `rerun` command-line tool of each release named in `WBUMI_RERUN_CLI` (paths separated by
//! `:`; the `rerun-sdk` wheel ships it), which verifies the file, and lists the entities and
//! counts the chunks. With `WBUMI_REQUIRE_RERUN_CLI=1` (CI) a missing tool fails the test.
#![cfg(feature = "rerun")]

use std::path::{Path, PathBuf};
use std::process::Command;

use wbumi::control::GravityFeedForward;
use wbumi::deploy::episode::{self, EpisodeOptions};
use wbumi::log::rerun_rrd::RerunRecorder;
use wbumi::robot::load_g1;
use wbumi::sim::SimConfig;
use wbumi::trackers::{make_tracker, TrackerKind};

#[test]
fn a_replay_is_recorded_to_rrd() {
    let (model, table) = load_g1().unwrap();
    let mut synth = wbumi::generator::synth::Synthesizer::new(&model, &table).unwrap();
    let clip = synth.clip(9, 1).unwrap();
    let path = std::env::temp_dir().join(format!("wbumi-rrd-{}/rollout.rrd", std::process::id()));
    let mut rec = RerunRecorder::create(&path, &model).unwrap();
    let mut tracker = make_tracker(
        TrackerKind::Pd,
        &model,
        &table,
        GravityFeedForward::Stance,
        0.02,
    )
    .unwrap();
    let opts = EpisodeOptions {
        seconds: 0.5,
        ..Default::default()
    };
    episode::replay_observed(
        &model,
        &table,
        &SimConfig::fast(),
        tracker.as_mut(),
        &clip,
        &opts,
        &mut |t| {
            rec.record(&t).unwrap();
        },
    )
    .unwrap();
    rec.finish().unwrap();
    let len = std::fs::metadata(&path).unwrap().len();
    assert!(len > 10_000, "{} has {len} bytes", path.display());
    let head = std::fs::read(&path).unwrap();
    assert_eq!(&head[..4], b"RRF2", "rrd magic");
    read_back(
        &path,
        &[
            "world/robot/pelvis",
            "world/reference/pelvis",
            "plots/tilt_deg",
        ],
    );
    std::fs::remove_dir_all(path.parent().unwrap()).ok();
}

/// A closed-loop rollout (robot, ghost, objects, EE targets, plots) goes to an .rrd through
/// the same recorders `wbumi rollout --rerun` uses.
#[test]
fn a_rollout_is_recorded_to_rrd() {
    let (model, table) = load_g1().unwrap();
    let mut scenario = wbumi::scenario::find_scenario("ball_toss").unwrap();
    scenario.duration_s = 0.5;
    let variant = wbumi::deploy::Variant::named("ik").unwrap();
    let sim = SimConfig::fast();
    let path = std::env::temp_dir().join(format!(
        "wbumi-rrd-rollout-{}/rollout.rrd",
        std::process::id()
    ));
    let mut rec =
        wbumi::log::RolloutRecorders::create(&model, &scenario, None, Some(&path), false).unwrap();
    let setup = wbumi::deploy::RolloutSetup {
        model: &model,
        table: &table,
        sim: &sim,
        tracker: TrackerKind::Pd,
        balance_gains: None,
        scenario: &scenario,
        variant: &variant,
        seed: 3,
        control_hz: 50.0,
    };
    let r = wbumi::deploy::run_rollout(
        &setup,
        Some(&mut |t: &wbumi::deploy::RolloutTick<'_>| rec.record(t)),
    );
    assert!(r.upright, "{r:?}");
    assert_eq!(rec.finish().unwrap(), vec![path.clone()]);
    let len = std::fs::metadata(&path).unwrap().len();
    assert!(len > 10_000, "{} has {len} bytes", path.display());
    read_back(
        &path,
        &[
            "world/robot/pelvis",
            "world/reference/left_wrist_yaw_link",
            "world/ee/targets",
            "world/objects/ball",
            "plots/ee_position_error_cm/right",
        ],
    );
    std::fs::remove_dir_all(path.parent().unwrap()).ok();
}

/// The `rerun` executables named in `WBUMI_RERUN_CLI`.
fn rerun_clis() -> Vec<PathBuf> {
    let clis: Vec<PathBuf> = std::env::var("WBUMI_RERUN_CLI")
        .unwrap_or_default()
        .split(':')
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .collect();
    if clis.is_empty() {
        assert!(
            std::env::var("WBUMI_REQUIRE_RERUN_CLI").as_deref() != Ok("1"),
            "WBUMI_REQUIRE_RERUN_CLI=1 but WBUMI_RERUN_CLI names no rerun executable"
        );
        eprintln!("WBUMI_RERUN_CLI unset: the recording is not read back");
    }
    clis
}

fn run(cli: &Path, args: &[&str]) -> String {
    let out = Command::new(cli)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", cli.display()));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "{} {}: {}\n{text}",
        cli.display(),
        args.join(" "),
        out.status
    );
    text
}

/// Each tool verifies `rrd`, finds every entity of `entities` in it, sees one chunk per
/// time-varying entity (not one per 200 ms of wall time) and the default blueprint.
fn read_back(rrd: &Path, entities: &[&str]) {
    for cli in rerun_clis() {
        let file = rrd.to_str().expect("a UTF-8 temp path");
        let version = run(&cli, &["--version"]);
        eprintln!("{}", version.lines().next().unwrap_or(""));
        run(&cli, &["rrd", "verify", file]);
        let listing = run(&cli, &["rrd", "print", "-v", file]);
        for e in entities {
            assert!(
                listing.contains(&format!("/{e}")),
                "{}: no entity {e} in `rerun rrd print -v`:\n{listing}",
                rrd.display()
            );
        }
        let stats = run(&cli, &["rrd", "stats", file]);
        let (temporal, on_sim_time) = chunk_counts(&stats);
        assert!(
            temporal > 50,
            "{}: {temporal} time-varying entities",
            rrd.display()
        );
        assert_eq!(
            on_sim_time,
            temporal,
            "{}: {on_sim_time} chunks on sim_time for {temporal} time-varying entities \
             (one chunk each where the rows fit)",
            rrd.display()
        );
        // the default blueprint: a viewport, the time panel, the 3D view and five plots
        let views = stats
            .lines()
            .filter(|l| l.trim_start().starts_with("/view/") && !l.contains("ViewContents"))
            .count();
        assert!(
            stats.contains("/viewport:") && stats.contains("/time_panel:") && views == 6,
            "{}: no default blueprint of 6 views ({views})",
            rrd.display()
        );
        eprintln!(
            "{}: {temporal} entities over time, {on_sim_time} chunks",
            rrd.display()
        );
    }
}

/// From `rerun rrd stats`: the entities that change over time (the per-entity listing less
/// the blueprint's, the recording's properties and the static shapes) and the chunks on the
/// `sim_time` timeline.
fn chunk_counts(stats: &str) -> (usize, usize) {
    let section = |title: &str| -> Vec<&str> {
        stats
            .lines()
            .skip_while(|l| l.trim() != title)
            .skip(2)
            .take_while(|l| !l.trim().is_empty())
            .collect()
    };
    let blueprint_or_static = |e: &str| {
        [
            "/view/",
            "/container/",
            "/viewport",
            "/time_panel",
            "/__properties",
        ]
        .iter()
        .any(|p| e.starts_with(p))
            || e.rsplit('/')
                .next()
                .is_some_and(|last| last.starts_with("shape"))
    };
    let temporal = section("Num chunks per entity")
        .iter()
        .filter_map(|l| l.rsplit_once(':').map(|(e, _)| e.trim()))
        .filter(|e| !blueprint_or_static(e))
        .count();
    let on_sim_time = section("Num chunks per index")
        .iter()
        .find_map(|l| l.trim().strip_prefix("sim_time:"))
        // digits grouped by a (thin) space: "2 325"
        .and_then(|n| {
            n.chars()
                .filter(char::is_ascii_digit)
                .collect::<String>()
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no sim_time line in `rerun rrd stats`:\n{stats}"));
    (temporal, on_sim_time)
}

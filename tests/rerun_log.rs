//! The `.rrd` recording is written and non-empty (needs `--features rerun`).
#![cfg(feature = "rerun")]

use wbumi::control::{make_tracker, GravityFeedForward, TrackerKind};
use wbumi::log::rerun_rrd::RerunRecorder;
use wbumi::robot::load_g1;
use wbumi::sim::episode::{self, EpisodeOptions};
use wbumi::sim::SimConfig;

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
    std::fs::remove_dir_all(path.parent().unwrap()).ok();
}

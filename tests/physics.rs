//! The G1 in rapier: it stands under PD, falls when it should, and is deterministic.

use wbumi::control::{GravityFeedForward, PdTracker};
use wbumi::robot::{load_g1, ActuatorTable};
use wbumi::sim::episode::{self, EpisodeOptions};
use wbumi::sim::{RobotSim, SimConfig};

fn stand(
    config: &SimConfig,
    table: &ActuatorTable,
    ff: GravityFeedForward,
    seconds: f64,
) -> episode::EpisodeSummary {
    let (model, _) = load_g1().unwrap();
    let mut tracker = PdTracker::new(&model, table, ff);
    let opts = EpisodeOptions {
        seconds,
        ..Default::default()
    };
    episode::stand(&model, table, config, &mut tracker, &opts).unwrap()
}

#[test]
fn g1_stands_ten_seconds_in_both_physics_modes() {
    let (_, table) = load_g1().unwrap();
    for config in [SimConfig::accurate(), SimConfig::fast()] {
        let s = stand(&config, &table, GravityFeedForward::Stance, 10.0);
        assert!(!s.fell, "{}: fell at {:?}", config.name, s.fall_time_s);
        assert!((s.seconds - 10.0).abs() < 1e-6);
        assert!(
            s.pelvis_max_deviation_m < 0.03,
            "{}: pelvis moved {} m",
            config.name,
            s.pelvis_max_deviation_m
        );
        assert!(
            s.horizontal_drift_m < 0.02,
            "{}: drift {} m",
            config.name,
            s.horizontal_drift_m
        );
        assert!(
            s.max_tilt_deg < 2.0,
            "{}: tilt {}",
            config.name,
            s.max_tilt_deg
        );
        assert!(s.max_torque_ratio <= 1.0 + 1e-12);
    }
}

#[test]
fn soft_ankles_topple_the_g1() {
    // The toppling stiffness m g h is ~226 N m/rad shared by two ankles (shared notes): with
    // ankle kp 40 and no feed-forward the G1 must fall. A harness where it stays up is wrong.
    let (_, mut table) = load_g1().unwrap();
    for j in table.joints.iter_mut().filter(|j| j.name.contains("ankle")) {
        j.kp = 40.0;
        j.kd = 1.0;
    }
    let s = stand(&SimConfig::accurate(), &table, GravityFeedForward::Off, 6.0);
    assert!(s.fell, "ankle kp 40 should not hold the G1: {s:?}");
    assert!(s.fall_time_s.unwrap() < 6.0);
}

#[test]
fn same_inputs_give_the_same_numbers() {
    let (_, table) = load_g1().unwrap();
    let a = stand(&SimConfig::fast(), &table, GravityFeedForward::Stance, 2.0);
    let b = stand(&SimConfig::fast(), &table, GravityFeedForward::Stance, 2.0);
    assert_eq!(
        a.pelvis_max_deviation_m.to_bits(),
        b.pelvis_max_deviation_m.to_bits()
    );
    assert_eq!(a.joint_rms_rad.to_bits(), b.joint_rms_rad.to_bits());
}

#[test]
fn bad_settings_are_errors_not_panics() {
    let (model, table) = load_g1().unwrap();
    let init = episode::standing_configuration(&model, &table);
    let mut c = SimConfig::accurate();
    c.dt = -1.0;
    let e = RobotSim::new(&model, &table, &c, &init)
        .err()
        .expect("negative dt is refused");
    assert!(e.to_string().contains("dt"), "{e}");
    let mut c = SimConfig::accurate();
    c.dt = 0.003; // does not divide the 20 ms control period
    let mut tracker = PdTracker::new(&model, &table, GravityFeedForward::Off);
    let e =
        episode::stand(&model, &table, &c, &mut tracker, &EpisodeOptions::default()).unwrap_err();
    assert!(e.to_string().contains("divide"), "{e}");
}

#[test]
fn simulated_mass_equals_the_model_mass() {
    let (model, table) = load_g1().unwrap();
    let init = episode::standing_configuration(&model, &table);
    let mut sim = RobotSim::new(&model, &table, &SimConfig::accurate(), &init).unwrap();
    sim.step().unwrap();
    assert!(
        (sim.robot_mass() - model.total_mass()).abs() < 1e-3,
        "{}",
        sim.robot_mass()
    );
    assert_eq!(sim.num_bodies(), 30);
    // the teleported state is the commanded one
    let m = sim.measure();
    for (a, b) in m.config.q.iter().zip(&init.q) {
        assert!((a - b).abs() < 1e-3);
    }
}

#[test]
fn balance_tracker_holds_stance_and_a_slow_weight_shift() {
    use wbumi::control::{make_tracker, TrackerKind};
    use wbumi::motion::Motion;
    let (model, table) = load_g1().unwrap();
    let config = SimConfig::accurate();
    let mut tracker = make_tracker(
        TrackerKind::Balance,
        &model,
        &table,
        GravityFeedForward::Stance,
        0.02,
    )
    .unwrap();
    let s = episode::stand(
        &model,
        &table,
        &config,
        tracker.as_mut(),
        &EpisodeOptions {
            seconds: 5.0,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(!s.fell && s.pelvis_max_deviation_m < 0.03, "{s:?}");
    // a synthesized weight shift (CoM onto one foot over 1.3-2 s and back)
    let mut synth = wbumi::generator::synth::Synthesizer::new(&model, &table).unwrap();
    let clip: Motion = (0..200)
        .map(|i| synth.clip(3, i).unwrap())
        .find(|m| m.category.as_deref() == Some("weight_shift"))
        .expect("a weight shift among 200 clips");
    let mut tracker = make_tracker(
        TrackerKind::Balance,
        &model,
        &table,
        GravityFeedForward::Stance,
        0.02,
    )
    .unwrap();
    let (s, _) = episode::replay(
        &model,
        &table,
        &config,
        tracker.as_mut(),
        &clip,
        &EpisodeOptions::default(),
    )
    .unwrap();
    assert!(!s.fell, "{}: fell at {:?}", clip.name, s.fall_time_s);
    assert!(s.max_torque_ratio <= 1.0 + 1e-12);
}

#[test]
fn root_assist_is_off_by_default_and_reported_when_on() {
    use wbumi::control::{make_tracker, TrackerKind};
    use wbumi::sim::RootAssistGains;
    let (model, table) = load_g1().unwrap();
    let mut synth = wbumi::generator::synth::Synthesizer::new(&model, &table).unwrap();
    let walk = (0..200)
        .map(|i| synth.clip(4, i).unwrap())
        .find(|m| m.category.as_deref() == Some("carry_walk"))
        .expect("a walk among 200 clips");
    let run = |assist: Option<RootAssistGains>| {
        let mut tracker = make_tracker(
            TrackerKind::Pd,
            &model,
            &table,
            GravityFeedForward::Stance,
            0.02,
        )
        .unwrap();
        let opts = EpisodeOptions {
            seconds: 8.0,
            root_assist: assist,
            ..Default::default()
        };
        episode::replay(
            &model,
            &table,
            &SimConfig::accurate(),
            tracker.as_mut(),
            &walk,
            &opts,
        )
        .unwrap()
        .0
    };
    assert!(EpisodeOptions::default().root_assist.is_none());
    let plain = run(None);
    assert!(!plain.root_assist && plain.root_assist_max_force_n == 0.0);
    let held = run(Some(RootAssistGains::default()));
    assert!(
        held.root_assist && held.root_assist_mean_force_n > 1.0,
        "{held:?}"
    );
    assert!(
        !held.fell,
        "with the assist the walk plays through: {held:?}"
    );
}

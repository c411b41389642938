//! The G1 in rapier: it stands under PD, falls when it should, and is deterministic.

use wbumi::control::{GravityFeedForward, PdTracker};
use wbumi::deploy::episode::{self, EpisodeOptions};
use wbumi::robot::{load_g1, ActuatorTable};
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
        assert!(never_saturated(&s), "{s:?}");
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
    use wbumi::motion::Motion;
    use wbumi::trackers::{make_tracker, TrackerKind};
    let (model, table) = load_g1().unwrap();
    let config = SimConfig::accurate();
    let s = stand_with(TrackerKind::Balance, &config, 5.0);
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
    assert!(never_saturated(&s), "{s:?}");
}

#[test]
fn root_assist_is_off_by_default_and_reported_when_on() {
    use wbumi::sim::RootAssistGains;
    use wbumi::trackers::{make_tracker, TrackerKind};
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

#[test]
fn standing_feet_measure_the_weight_under_the_soles() {
    use wbumi::robot::{g1_frames, standing::standing_configuration};
    let (model, table) = load_g1().unwrap();
    let init = standing_configuration(&model, &table);
    let mut sim = RobotSim::new(&model, &table, &SimConfig::accurate(), &init).unwrap();
    let mut tracker = PdTracker::new(&model, &table, GravityFeedForward::Stance);
    use wbumi::interface::Tracker;
    let reference = wbumi::motion::Reference {
        config: init.clone(),
        qd: vec![0.0; model.ndof()],
    };
    for _ in 0..500 {
        let m = sim.measure();
        sim.apply_command(&tracker.command(&reference, &m));
        sim.step().unwrap();
    }
    let m = sim.measure();
    let weight = model.total_mass() * 9.81;
    let total: f64 = m.feet.iter().map(|f| f.normal_force_n).sum();
    assert!(
        (total - weight).abs() < 0.05 * weight,
        "{total} N vs {weight} N"
    );
    let fk = model.forward_kinematics(&m.config);
    for (foot, name) in m
        .feet
        .iter()
        .zip([g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE])
    {
        assert!(
            (foot.normal_force_n - 0.5 * weight).abs() < 0.15 * weight,
            "{name}: {} N",
            foot.normal_force_n
        );
        // the centre of pressure lies on the sole, inside its contact rectangle
        let sole = fk.poses[model.link_index(name).unwrap()];
        let local = sole.inverse_transform_point(&nalgebra::Point3::from(foot.cop));
        assert!(
            local.x.abs() <= 0.086 && local.y.abs() <= 0.031 && local.z.abs() < 0.01,
            "{name}: CoP at {local:?} in the sole frame"
        );
    }
}

#[test]
fn foot_sensors_filter_a_landing_s_impact_but_keep_its_impulse() {
    use wbumi::robot::standing::standing_configuration;
    use wbumi::sim::FOOT_SENSOR_TIME_CONSTANT_S;
    let (model, table) = load_g1().unwrap();
    let mut init = standing_configuration(&model, &table);
    init.base.translation.vector.z += 0.03;
    let config = SimConfig::accurate();
    let mut sim = RobotSim::new(&model, &table, &config, &init).unwrap();
    let mut tracker = PdTracker::new(&model, &table, GravityFeedForward::Stance);
    use wbumi::interface::Tracker;
    let reference = wbumi::motion::Reference {
        config: init.clone(),
        qd: vec![0.0; model.ndof()],
    };
    // drop the robot 3 cm onto its feet and compare one step's contact impulses (what the
    // ground pushed) with the sensors' reading, over 0.3 s
    let (mut raw_max, mut sensed_max) = (0.0f64, 0.0f64);
    let (mut raw_impulse, mut sensed_impulse) = (0.0, 0.0);
    let mut sensed = 0.0;
    for _ in 0..150 {
        let m = sim.measure();
        sim.apply_command(&tracker.command(&reference, &m));
        sim.step().unwrap();
        let raw: f64 = sim.ground_contacts().iter().map(|c| c.normal_force_n).sum();
        sensed = sim.foot_contacts().iter().map(|f| f.normal_force_n).sum();
        raw_max = raw_max.max(raw);
        sensed_max = sensed_max.max(sensed);
        raw_impulse += raw * config.dt;
        sensed_impulse += sensed * config.dt;
    }
    let weight = model.total_mass() * 9.81;
    // the landing's peak (4.8 kN in one 2 ms step, 15 weights) reads as less than half
    assert!(
        raw_max > 5.0 * weight && sensed_max < 0.5 * raw_max,
        "peak {raw_max} N in one step, sensed {sensed_max} N"
    );
    // but no impulse is lost: what the sensors have not yet shown is the filter's charge,
    // time constant x reading
    let held = FOOT_SENSOR_TIME_CONSTANT_S * sensed;
    assert!(
        (raw_impulse - sensed_impulse - held).abs() < 0.02 * raw_impulse,
        "impulse {raw_impulse} N s, sensed {sensed_impulse} + {held} N s"
    );
    assert!(
        (sensed - weight).abs() < 0.05 * weight,
        "{sensed} N vs {weight} N"
    );
}

/// The first clip of `category` among the synthesizer's clips of `seed`.
fn synth_clip(seed: u64, category: &str) -> wbumi::motion::Motion {
    let (model, table) = load_g1().unwrap();
    let mut synth = wbumi::generator::synth::Synthesizer::new(&model, &table).unwrap();
    (0..300)
        .map(|i| synth.clip(seed, i).unwrap())
        .find(|m| m.category.as_deref() == Some(category))
        .unwrap_or_else(|| panic!("a {category} among 300 clips"))
}

/// Whether no joint's torque ever reached its effort limit: the PD law clamps there, so a
/// saturated joint's ratio is exactly 1.
fn never_saturated(s: &episode::EpisodeSummary) -> bool {
    s.max_torque_ratio < 1.0
}

/// `kind` replaying `clip` (none: holding the standing pose) for `seconds` in `config`'s
/// physics.
fn play_with(
    kind: wbumi::trackers::TrackerKind,
    config: &SimConfig,
    clip: Option<&wbumi::motion::Motion>,
    seconds: f64,
) -> episode::EpisodeSummary {
    let (model, table) = load_g1().unwrap();
    let mut tracker =
        wbumi::trackers::make_tracker(kind, &model, &table, GravityFeedForward::Stance, 0.02)
            .unwrap();
    let opts = EpisodeOptions {
        seconds,
        ..Default::default()
    };
    match clip {
        Some(clip) => {
            episode::replay(&model, &table, config, tracker.as_mut(), clip, &opts)
                .unwrap()
                .0
        }
        None => episode::stand(&model, &table, config, tracker.as_mut(), &opts).unwrap(),
    }
}

fn stand_with(
    kind: wbumi::trackers::TrackerKind,
    config: &SimConfig,
    seconds: f64,
) -> episode::EpisodeSummary {
    play_with(kind, config, None, seconds)
}

fn replay_with(
    kind: wbumi::trackers::TrackerKind,
    config: &SimConfig,
    clip: &wbumi::motion::Motion,
    seconds: f64,
) -> episode::EpisodeSummary {
    play_with(kind, config, Some(clip), seconds)
}

#[test]
fn balance_tracker_plays_squats_and_low_picks_in_both_physics_modes() {
    use wbumi::trackers::TrackerKind;
    for category in ["low_reach", "pick_place"] {
        let clip = synth_clip(3, category);
        for config in [SimConfig::accurate(), SimConfig::fast()] {
            let s = replay_with(TrackerKind::Balance, &config, &clip, f64::INFINITY);
            assert!(
                !s.fell,
                "{} ({}, {} physics): fell at {:?}",
                clip.name, category, config.name, s.fall_time_s
            );
            assert!(never_saturated(&s), "{s:?}");
        }
    }
}

#[test]
fn balance_tracker_takes_the_first_step_of_a_walk() {
    // the first step of a synthesized walk (weight onto one foot, the other lifted and set
    // down ahead, within 5 s): the balancing tracker's load-distributing feed-forward and
    // force control carry the robot through it; PD with the minimum-norm stance
    // feed-forward (an even split whatever the CoM does) tips over at the lift-off
    use wbumi::trackers::TrackerKind;
    let clip = synth_clip(3, "carry_walk");
    let pd = replay_with(TrackerKind::Pd, &SimConfig::accurate(), &clip, 5.0);
    let balance = replay_with(TrackerKind::Balance, &SimConfig::accurate(), &clip, 5.0);
    assert!(pd.fell, "PD {pd:?}");
    assert!(!balance.fell, "balance fell at {:?}", balance.fall_time_s);
}

#[test]
fn the_look_ahead_com_plan_lets_a_synthesized_turn_play_through() {
    // a 20 s turn in place: with the CoM planned along the reference ahead (its pendulum
    // ZMP inside the soles) the balance tracker plays it through; the same gains without a
    // look-ahead (the reference's CoM and its pendulum ZMP, whose weight transfers end at
    // the sole's edge) fall (at 9.5 s). (The 16 s turn this test used before the tracker
    // re-planted slipped soles now plays through either way; of 81 synthesized walks 53
    // fall without the look-ahead, 1 with it.)
    use wbumi::control::BalanceTracker;
    let (model, table) = load_g1().unwrap();
    let mut synth = wbumi::generator::synth::Synthesizer::new(&model, &table).unwrap();
    let clip = synth.clip(3, 31).unwrap();
    assert_eq!(clip.category.as_deref(), Some("carry_turn"));
    let run = |look_ahead_s: f64| {
        let mut tracker = BalanceTracker::new(&model, &table, 0.02).unwrap();
        tracker.gains.look_ahead_s = look_ahead_s;
        let opts = EpisodeOptions {
            seconds: f64::INFINITY,
            ..Default::default()
        };
        episode::replay(
            &model,
            &table,
            &SimConfig::accurate(),
            &mut tracker,
            &clip,
            &opts,
        )
        .unwrap()
        .0
    };
    let planned = run(BalanceTracker::new(&model, &table, 0.02)
        .unwrap()
        .gains
        .look_ahead_s);
    let unplanned = run(0.0);
    assert!(
        // (a joint does reach its effort limit on this turn: the torques are not checked)
        !planned.fell,
        "with the look-ahead: fell at {:?}",
        planned.fall_time_s
    );
    assert!(unplanned.fell, "without a look-ahead: {unplanned:?}");
}

#[test]
fn tsid_tracker_stands_and_plays_a_low_reach() {
    // the torque-level realization of the stabilizer (experimental; on the dynamic clips
    // and the walks it falls more than `balance`, see the README) holds a standing pose and
    // a quasi-static squat to a low shelf, with its torques within the effort limits
    use wbumi::trackers::TrackerKind;
    let config = SimConfig::accurate();
    let s = stand_with(TrackerKind::Tsid, &config, 5.0);
    assert_eq!(s.tracker, "tsid");
    assert!(!s.fell && s.pelvis_max_deviation_m < 0.03, "{s:?}");
    let clip = synth_clip(3, "low_reach");
    let s = replay_with(TrackerKind::Tsid, &config, &clip, f64::INFINITY);
    assert!(!s.fell, "{}: fell at {:?}", clip.name, s.fall_time_s);
    assert!(never_saturated(&s), "{s:?}");
}

/// A standing robot holding a ball: closing attaches it (it stays with the hand), opening
/// releases it (it falls); a drawer pushed by nothing stays open, its opening is reported.
#[test]
fn grippers_hold_and_release_and_drawers_report_their_opening() {
    let (model, table) = load_g1().unwrap();
    let stand = wbumi::robot::standing::standing_configuration(&model, &table);
    let rh = model
        .link_index(wbumi::robot::g1_frames::RIGHT_HAND)
        .unwrap();
    let hand = model.forward_kinematics(&stand).poses[rh]
        .translation
        .vector;
    let text = format!(
        r#"
name = "t"
duration_s = 1.0
[[objects]]
name = "ball"
shape = "sphere"
radius = 0.03
position = [{}, {}, {}]
body = "dynamic"
mass_kg = 0.1
[[objects]]
name = "far_ball"
shape = "sphere"
radius = 0.03
position = [1.5, 0.0, 0.03]
body = "dynamic"
mass_kg = 0.1
[[objects]]
name = "cabinet"
shape = "box"
size = [0.3, 0.4, 0.4]
position = [2.0, 0.0, 0.2]
body = "fixed"
[[objects]]
name = "drawer"
shape = "box"
size = [0.3, 0.3, 0.1]
position = [2.0, 0.0, 0.5]
body = "drawer"
mass_kg = 1.0
slide = {{ parent = "cabinet", axis = [-1.0, 0.0, 0.0], travel_m = 0.25, open_m = 0.1 }}
"#,
        hand.x, hand.y, hand.z
    );
    let scenario =
        wbumi::scenario::Scenario::from_toml_str(&text, std::path::Path::new("t.toml")).unwrap();
    let mut sim = RobotSim::new(&model, &table, &SimConfig::fast(), &stand).unwrap();
    sim.add_scene(&scenario).unwrap();
    let mut tracker = wbumi::trackers::make_tracker(
        wbumi::trackers::TrackerKind::Pd,
        &model,
        &table,
        wbumi::control::GravityFeedForward::Stance,
        0.02,
    )
    .unwrap();
    let reference = wbumi::interface::Reference {
        config: stand.clone(),
        qd: vec![0.0; model.ndof()],
    };
    let ball = sim.object_index("ball").unwrap();
    assert_eq!(sim.gripper_close(1, rh, 0.05), Some(ball));
    assert_eq!(sim.held_object(1), Some(ball));
    // the left hand is far from every object
    let lh = model
        .link_index(wbumi::robot::g1_frames::LEFT_HAND)
        .unwrap();
    assert_eq!(sim.gripper_close(0, lh, 0.05), None);
    let mut run = |sim: &mut RobotSim, steps: usize| {
        for _ in 0..steps {
            let cmd = tracker.command(&reference, &sim.measure());
            sim.apply_command(&cmd);
            for _ in 0..4 {
                sim.step().unwrap();
            }
        }
    };
    run(&mut sim, 25);
    let d =
        (sim.object_pose(ball).translation.vector - sim.link_pose(rh).translation.vector).norm();
    assert!(d < 0.01, "held ball drifted {d} m from the hand");
    assert_eq!(sim.gripper_open(1), Some(ball));
    assert_eq!(sim.held_object(1), None);
    run(&mut sim, 25);
    let z = sim.object_pose(ball).translation.vector.z;
    assert!(z < 0.1, "released ball should have fallen, z = {z}");
    let drawer = sim.object_index("drawer").unwrap();
    let open = sim.drawer_opening(drawer).unwrap();
    assert!((open - 0.1).abs() < 0.01, "drawer opening {open}");
    assert!(sim.drawer_opening(ball).is_none());
}

//! Tests of the balancing tracker.

use super::soles::plan_zmp;
use super::*;
use crate::robot::{load_g1, standing::standing_configuration};
use nalgebra::UnitQuaternion;

#[test]
fn perfect_tracking_commands_the_reference() {
    // measured == reference, both at rest: the stabilizer has nothing to correct, so the
    // joint targets are the reference's (up to the IK's regularization)
    let (model, table) = load_g1().unwrap();
    let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
    let mut cfg = standing_configuration(&model, &table);
    let ls = model.dof_index("left_shoulder_pitch_joint").unwrap();
    cfg.q[ls] = -0.5;
    cfg.q[model.dof_index("right_elbow_joint").unwrap()] = 0.3;
    for k in 0..50 {
        let r = Reference {
            config: cfg.clone(),
            qd: vec![0.0; model.ndof()],
        };
        let m = MeasuredState {
            time: k as f64 * 0.02,
            config: cfg.clone(),
            base_lin_vel: Vector3::zeros(),
            base_ang_vel: Vector3::zeros(),
            qd: vec![0.0; model.ndof()],
            feet: Default::default(),
        };
        let c = tr.command(&r, &m);
        for (a, b) in c.q.iter().zip(&cfg.q) {
            assert!(
                (a - b).abs() < 0.01,
                "tick {k}: command {a} vs reference {b}"
            );
        }
        assert!(c.tau_ff.iter().zip(tr.effort()).all(|(t, e)| t.abs() <= *e));
    }
}

#[test]
fn look_ahead_samples_are_reused_only_while_the_reference_is_unchanged() {
    // one tracker keeps its look-ahead samples from tick to tick, the other recomputes
    // them every tick: over a reference that moves (and is replaced halfway, as a
    // closed-loop merge does) both command the same, bit for bit
    let (model, table) = load_g1().unwrap();
    let stand = standing_configuration(&model, &table);
    let ls = model.dof_index("left_shoulder_pitch_joint").unwrap();
    let lh = model.dof_index("left_hip_roll_joint").unwrap();
    let reference_at = |t: f64, replaced: bool| {
        let mut c = stand.clone();
        c.q[ls] = -0.6 * (0.7 * t).sin();
        c.base.translation.vector.y += 0.03 * (1.3 * t).sin();
        if replaced {
            c.q[lh] += 0.05 * t;
        }
        Reference {
            config: c,
            qd: vec![0.0; model.ndof()],
        }
    };
    let mut cached = BalanceTracker::new(&model, &table, 0.02).unwrap();
    let mut fresh = BalanceTracker::new(&model, &table, 0.02).unwrap();
    let mut reused = 0;
    for k in 0..60 {
        let t = k as f64 * 0.02;
        let replaced = k >= 30;
        let m = MeasuredState {
            time: t,
            config: stand.clone(),
            base_lin_vel: Vector3::zeros(),
            base_ang_vel: Vector3::zeros(),
            qd: vec![0.0; model.ndof()],
            feet: Default::default(),
        };
        let before: Vec<f64> = cached.ahead.iter().map(|s| s.time).collect();
        cached.look_ahead(t, &|s| reference_at(s, replaced));
        reused += cached
            .ahead
            .iter()
            .filter(|s| before.contains(&s.time))
            .count();
        fresh.ahead.clear();
        fresh.look_ahead(t, &|s| reference_at(s, replaced));
        let r = reference_at(t, replaced);
        assert_eq!(cached.command(&r, &m), fresh.command(&r, &m), "tick {k}");
    }
    assert!(reused > 0, "the cache was never used");
}

/// The robot at rest in `config` at control tick `k` (50 Hz), its feet reading `forces`
/// (N).
fn at_rest(k: usize, config: Configuration, forces: [f64; 2]) -> MeasuredState {
    MeasuredState {
        time: k as f64 * 0.02,
        qd: vec![0.0; config.q.len()],
        config,
        base_lin_vel: Vector3::zeros(),
        base_ang_vel: Vector3::zeros(),
        feet: forces.map(|f| crate::interface::FootContact {
            normal_force_n: f,
            cop: Vector3::zeros(),
        }),
    }
}

#[test]
fn a_sole_that_skims_the_ground_is_not_planted_until_it_presses_on_it() {
    // both reference soles in stance and both measured soles at ground height; the left
    // foot reads the weight, the right none: only the left is a foothold, until the right
    // presses too. Without force readings at all, the height decides.
    let (model, table) = load_g1().unwrap();
    let cfg = standing_configuration(&model, &table);
    let r = Reference {
        config: cfg.clone(),
        qd: vec![0.0; model.ndof()],
    };
    let measured = |k: usize, forces: [f64; 2]| at_rest(k, cfg.clone(), forces);
    let planted = |tr: &BalanceTracker| tr.balance_telemetry().map(|t| t.planted);
    let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
    tr.command(&r, &measured(0, [320.0, 0.0]));
    assert_eq!(planted(&tr), Some([true, false]));
    tr.command(&r, &measured(1, [320.0, 5.0]));
    assert_eq!(planted(&tr), Some([true, false]), "5 N is a skim");
    tr.command(&r, &measured(2, [200.0, 120.0]));
    assert_eq!(planted(&tr), Some([true, true]));
    let mut blind = BalanceTracker::new(&model, &table, 0.02).unwrap();
    blind.command(&r, &measured(0, [0.0, 0.0]));
    assert_eq!(planted(&blind), Some([true, true]));
}

#[test]
fn a_stance_sole_that_slipped_is_held_where_it_now_stands() {
    // both soles planted; then the left foot turns 0.05 rad on the ground (its hip yaw
    // joint reads 0.05 more, the pelvis has not moved). Held at its old pose, the IK
    // would turn the foot back against the other, which friction does not allow;
    // planted again, the command keeps the feet's relative yaw (the pelvis turns with
    // the anchor, which averages the feet). A foot that turns while it reads no force
    // is lifting or tipping, not slipping: it is held
    let (model, table) = load_g1().unwrap();
    let stand = standing_configuration(&model, &table);
    let r = Reference {
        config: stand.clone(),
        qd: vec![0.0; model.ndof()],
    };
    let yaw = model.dof_index("left_hip_yaw_joint").unwrap();
    let other = model.dof_index("right_hip_yaw_joint").unwrap();
    let measured = |k: usize, turn: f64, forces: [f64; 2]| {
        let mut config = stand.clone();
        config.q[yaw] += turn;
        at_rest(k, config, forces)
    };
    let commanded_turn = |gains: BalanceGains, forces: [f64; 2]| {
        let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
        tr.gains = gains;
        for k in 0..5 {
            tr.command(&r, &measured(k, 0.0, [160.0, 160.0]));
        }
        let c = tr.command(&r, &measured(5, 0.05, forces));
        // the commanded yaw of the left foot relative to the right
        (c.q[yaw] - stand.q[yaw]) - (c.q[other] - stand.q[other])
    };
    let replanted = commanded_turn(BalanceGains::default(), [160.0, 160.0]);
    let held = commanded_turn(
        BalanceGains {
            replant_m: f64::INFINITY,
            replant_yaw_rad: f64::INFINITY,
            ..BalanceGains::default()
        },
        [160.0, 160.0],
    );
    let unloaded = commanded_turn(BalanceGains::default(), [0.0, 320.0]);
    assert!((replanted - 0.05).abs() < 0.01, "replanted: {replanted}");
    assert!(held.abs() < 0.02, "held at the old pose: {held}");
    assert!(
        unloaded.abs() < 0.02,
        "a foot off the ground is held: {unloaded}"
    );
}

/// `stand` with the right foot lifted 11 cm (hip pitch −0.5 rad, knee +1 rad).
fn right_foot_lifted(model: &RobotModel, stand: &Configuration) -> Configuration {
    let mut lifted = stand.clone();
    for (joint, delta) in [("right_hip_pitch_joint", -0.5), ("right_knee_joint", 1.0)] {
        lifted.q[model.dof_index(joint).unwrap()] += delta;
    }
    lifted
}

#[test]
fn the_telemetry_shows_where_each_sole_was_sent_and_where_the_ik_put_it() {
    // standing on both feet, the reference lifts the right foot: the left is planted and
    // held where it stands, the right is sent where the reference puts it (the anchor is
    // the identity: the reference's left sole is the measured one), and the IK reaches
    // both
    let (model, table) = load_g1().unwrap();
    let stand = standing_configuration(&model, &table);
    let lifted = right_foot_lifted(&model, &stand);
    let fk_ref = model.forward_kinematics(&lifted);
    let fk_stand = model.forward_kinematics(&stand);
    let sole = |fk: &crate::robot::LinkPoses, name: &str| {
        fk.poses[model.link_index(name).unwrap()].translation.vector
    };
    let right_ref = sole(&fk_ref, g1_frames::RIGHT_SOLE);
    // planted flat on the ground (z = 0) under the measured sole
    let left_stand = sole(&fk_stand, g1_frames::LEFT_SOLE).xy().push(0.0);
    assert!(
        right_ref.z > 0.06,
        "the reference lifts the foot: {right_ref}"
    );
    let r = Reference {
        config: lifted,
        qd: vec![0.0; model.ndof()],
    };
    let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
    // (the reference's 11 cm lift, all at once, takes the IK a number of ticks: it moves
    // a leg joint at most ik_max_leg_step_rad per iteration, and at most two iterations
    // more than ik_iterations a tick)
    let most = (tr.gains.ik_iterations + 2) as f64 * tr.gains.ik_max_leg_step_rad;
    let mut prev: Option<Vec<f64>> = None;
    for k in 0..30 {
        let c = tr.command(&r, &at_rest(k, stand.clone(), [320.0, 0.0]));
        if let Some(p) = prev {
            for &d in tr.leg_dofs.iter().flatten() {
                let (a, b) = (c.q[d], p[d]);
                assert!(
                    (a - b).abs() <= most + 1e-9,
                    "tick {k}, joint {d}: {b} -> {a}"
                );
            }
        }
        prev = Some(c.q);
    }
    let t = tr.balance_telemetry().unwrap();
    assert_eq!(t.planted, [true, false]);
    let dist = |a: [f64; 3], b: &Vector3<f64>| (Vector3::from(a) - b).norm();
    assert!(
        dist(t.sole_targets[0], &left_stand) < 1e-9,
        "{:?}",
        t.sole_targets[0]
    );
    assert!(
        dist(t.sole_targets[1], &right_ref) < 1e-9,
        "{:?}",
        t.sole_targets[1]
    );
    let solved = t.sole_solved.expect("the IK solved");
    // the solved soles are where the joint targets put them on the solved pelvis
    let [p, rpy] = t.pelvis_solved.expect("the IK solved");
    let on_solved = model.forward_kinematics(&Configuration {
        base: Isometry3::from_parts(
            Vector3::from(p).into(),
            UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        ),
        q: prev.expect("commanded"),
    });
    for (s, name) in [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE]
        .iter()
        .enumerate()
    {
        assert!(
            dist(solved[s], &sole(&on_solved, name)) < 1e-9,
            "{name}: {:?}",
            solved[s]
        );
    }
    assert!(dist(solved[0], &left_stand) < 1e-4, "{:?}", solved[0]);
    assert!(
        dist(solved[1], &right_ref) < 1e-4,
        "{:?} vs {right_ref}",
        solved[1]
    );
}

/// A sole pose at height `z` (m), pitched `pitch` (rad) about its toe edge's line.
fn sole_at(z: f64, pitch: f64) -> Isometry3<f64> {
    let toe = Vector3::new(SOLE_HALF_LENGTH_M, 0.0, 0.0);
    let r = UnitQuaternion::from_euler_angles(0.0, pitch, 0.0);
    // the toe edge stays at height z: the origin is where the turned toe vector ends
    let origin = Vector3::new(0.0, 0.0, z) + toe - r * toe;
    Isometry3::from_parts(origin.into(), r)
}

#[test]
fn a_sole_leaves_stance_when_it_lifts_however_slowly_but_not_when_it_tips() {
    let g = BalanceGains::default();
    // the left sole rises flat at 0.05 m/s (below the 0.2 m/s speed rule) and comes down
    // again; the right stands
    let mut d = StanceDetector::default();
    let mut left = Vec::new();
    for k in 0..60 {
        let z = 0.001 * (if k < 30 { k } else { 60 - k }) as f64;
        left.push((
            z,
            d.update(
                &[sole_at(z, 0.0), sole_at(0.0, 0.0)],
                [0.05, 0.0],
                Vector2::zeros(),
                &g,
            ),
        ));
    }
    let off = left
        .iter()
        .position(|(_, s)| !s[0])
        .expect("the lift leaves stance");
    let back = off
        + left[off..]
            .iter()
            .position(|(_, s)| s[0])
            .expect("and comes back");
    assert!(
        (left[off].0 - g.contact_lift_m).abs() < 1.5e-3 && left[off].0 < g.contact_height_m,
        "left stance at {} m",
        left[off].0
    );
    assert!(
        left[back].0 < g.contact_lift_m,
        "came back at {} m",
        left[back].0
    );
    assert!(left.iter().all(|(_, s)| s[1]), "the right stood throughout");
    // the left sole tips onto its toe (heel up to 0.3 rad: its frame 2.5 cm up), slowly:
    // it stands
    let mut d = StanceDetector::default();
    for k in 0..30 {
        let tipped = sole_at(0.0, 0.01 * k as f64);
        let s = d.update(
            &[tipped, sole_at(0.0, 0.0)],
            [0.04, 0.0],
            Vector2::zeros(),
            &g,
        );
        assert!(
            s[0],
            "tipped {} rad: frame at {} m",
            0.01 * k as f64,
            tipped.translation.z
        );
    }
    assert!(sole_at(0.0, 0.29).translation.z > g.contact_lift_m);
}

#[test]
fn the_last_standing_sole_stays_in_stance_through_a_wobble_but_not_in_flight() {
    let g = BalanceGains::default();
    let (up, down) = (sole_at(0.1, 0.0), sole_at(0.0, 0.0));
    let slid = sole_pose(0.006, 0.0, 0.0);
    // single support: the standing sole slides 6 mm in the reference for a tick (as a
    // synthesized walk's standing foot does) and comes back
    let c = Vector2::zeros();
    let mut d = StanceDetector::default();
    assert_eq!(d.update(&[down, up], [0.0, 0.5], c, &g), [true, false]);
    assert_eq!(d.update(&[slid, up], [0.3, 0.5], c, &g), [true, false]);
    assert_eq!(d.update(&[down, up], [0.3, 0.5], c, &g), [true, false]);
    // with the other sole standing and carrying the weight, the sliding one leaves
    // stance (and is back once slow)
    let right = sole_pose(0.0, -0.2, 0.0);
    let on_right = Vector2::new(0.0, -0.2);
    let mut d = StanceDetector::default();
    d.update(&[down, right], [0.0, 0.0], on_right, &g);
    assert_eq!(
        d.update(&[slid, right], [0.3, 0.0], on_right, &g),
        [false, true]
    );
    assert_eq!(
        d.update(&[slid, right], [0.0, 0.0], on_right, &g),
        [true, true]
    );
    // both soles off the ground: a flight phase, no stance
    let mut d = StanceDetector::default();
    d.update(&[down, up], [0.0, 0.5], c, &g);
    assert_eq!(d.update(&[up, up], [0.5, 0.5], c, &g), [false, false]);
}

#[test]
fn a_stance_sole_leaves_when_it_slides_or_spins_not_when_it_jitters_or_pivots() {
    let g = BalanceGains::default();
    let still = sole_pose(0.0, -0.2, 0.0);
    // the weight on the still sole: the moving one carries none of it
    let on_still = Vector2::new(0.0, -0.2);
    let run_with = |path: &dyn Fn(usize) -> Isometry3<f64>, speed: f64, com: Vector2<f64>| {
        let mut d = StanceDetector::default();
        d.update(&[path(0), still], [0.0, 0.0], com, &g);
        (1..50).find(|&k| !d.update(&[path(k), still], [speed, 0.0], com, &g)[0])
    };
    let run = |path: &dyn Fn(usize) -> Isometry3<f64>, speed: f64| run_with(path, speed, on_still);
    // the generator's jitter: ±4 mm from tick to tick (0.4 m/s, twice the speed that
    // brings a sole into stance), not adding up: it stands
    let jitter = |k: usize| sole_pose(if k % 2 == 1 { 0.004 } else { 0.0 }, 0.0, 0.0);
    assert_eq!(run(&jitter, 0.4), None);
    // a slow slide (1 mm a tick, 0.05 m/s) leaves once it has gone 5 mm
    let slide = |k: usize| sole_pose(0.001 * k as f64, 0.0, 0.0);
    let off = run(&slide, 0.05).expect("the slide leaves stance");
    assert!(
        (0.001 * off as f64 - g.contact_slide_m).abs() < 1.5e-3,
        "{off}"
    );
    // a spin about the sole's centre moves every corner: it leaves
    let spin = |k: usize| sole_pose(0.0, 0.0, 0.01 * k as f64);
    assert!(run(&spin, 0.05).is_some());
    // a sole that carries weight in the reference (here 3/4 of it: the CoM a quarter of
    // the way to the still sole) slides or spins in place: it stands (a dancer's twist)
    let loaded = Vector2::new(0.0, -0.05);
    assert_eq!(run_with(&slide, 0.05, loaded), None);
    assert_eq!(run_with(&spin, 0.05, loaded), None);
    // ... and leaves once the weight has passed to the other sole
    let light = Vector2::new(0.0, -0.16);
    assert!(run_with(&slide, 0.05, light).is_some());
    // a pivot about the heel's outer corner keeps that corner: it stands
    let heel = Vector3::new(-SOLE_HALF_LENGTH_M, -SOLE_HALF_WIDTH_M, 0.0);
    let pivot = |k: usize| {
        let r = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01 * k as f64);
        Isometry3::from_parts((heel - r * heel).into(), r)
    };
    assert_eq!(run(&pivot, 0.05), None);
}

#[test]
fn a_wobble_of_the_standing_foot_is_balanced_not_played_with_plain_pd() {
    // the reference stands on its left foot, the right lifted; for one tick its standing
    // sole moves 6 mm (0.3 m/s). That tick is a balancing tick (its telemetry is written)
    // with the left foot still planted, not the plain-PD fallback of a tick without a
    // stance sole, which commands the bare reference
    let (model, table) = load_g1().unwrap();
    let stand = standing_configuration(&model, &table);
    let lifted = right_foot_lifted(&model, &stand);
    let reference = |dx: f64| {
        let mut config = lifted.clone();
        config.base.translation.vector.x += dx;
        Reference {
            config,
            qd: vec![0.0; model.ndof()],
        }
    };
    let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
    for k in 0..3 {
        tr.command(&reference(0.0), &at_rest(k, stand.clone(), [320.0, 0.0]));
    }
    let wobble = reference(0.006);
    let c = tr.command(&wobble, &at_rest(3, stand.clone(), [320.0, 0.0]));
    let t = tr.balance_telemetry().unwrap();
    assert!(
        (t.time - 0.06).abs() < 1e-9,
        "telemetry of tick {}",
        t.time / 0.02
    );
    assert_eq!((t.stance, t.planted), ([true, false], [true, false]));
    assert_ne!(c.q, wobble.config.q, "the bare reference");
    // the reference in the air (both soles 10 cm up): no stance, plain PD on it
    let mut flying = lifted.clone();
    flying.base.translation.vector.z += 0.1;
    let flying = Reference {
        config: flying,
        qd: vec![0.0; model.ndof()],
    };
    let c = tr.command(&flying, &at_rest(4, stand.clone(), [320.0, 0.0]));
    assert_eq!(c.q, flying.config.q);
    assert!((tr.balance_telemetry().unwrap().time - 0.06).abs() < 1e-9);
}

#[test]
fn a_loaded_sole_is_let_go_smoothly_and_an_unloaded_one_at_once() {
    // the reference stands on both feet, the measured right foot turned 0.1 rad on the
    // ground, so the two soles' parts in the anchor differ by that turn; after half a
    // second, the weight shared about evenly, the reference lifts its right foot 11 cm in
    // one tick. Let go at once, the anchor jumps to the left sole's and the right sole's
    // target to the reference's, 11 cm up; let go over lift_blend_s (0.2 s), both move
    // about a tenth of the way at the lift tick and all of it within a second. A sole
    // that carried less than lift_load_share is let go at once
    let (model, table) = load_g1().unwrap();
    let stand = standing_configuration(&model, &table);
    let lifted = right_foot_lifted(&model, &stand);
    let mut turned = stand.clone();
    turned.q[model.dof_index("right_hip_yaw_joint").unwrap()] += 0.1;
    let reference = |config: &Configuration| Reference {
        config: config.clone(),
        qd: vec![0.0; model.ndof()],
    };
    let anchor_yaw = |tr: &BalanceTracker| tr.anchor.rotation.euler_angles().2;
    let right_target =
        |tr: &BalanceTracker| Vector3::from(tr.balance_telemetry().unwrap().sole_targets[1]);
    // (anchor yaw, right sole target) before the lift, at the lift tick, a second later
    let run = |gains: BalanceGains| {
        let mut tr = BalanceTracker::new(&model, &table, 0.02).unwrap();
        tr.gains = gains;
        for k in 0..25 {
            tr.command(
                &reference(&stand),
                &at_rest(k, turned.clone(), [160.0, 160.0]),
            );
        }
        let mut seen = vec![(anchor_yaw(&tr), right_target(&tr))];
        for k in 25..76 {
            tr.command(
                &reference(&lifted),
                &at_rest(k, turned.clone(), [320.0, 0.0]),
            );
            if k == 25 || k == 75 {
                seen.push((anchor_yaw(&tr), right_target(&tr)));
            }
        }
        seen
    };
    let smooth = run(BalanceGains::default());
    let at_once = run(BalanceGains {
        lift_blend_s: 0.0,
        ..BalanceGains::default()
    });
    let unloaded = run(BalanceGains {
        lift_load_share: 0.6,
        ..BalanceGains::default()
    });
    let (yaw_before, held) = smooth[0];
    assert!(
        (0.03..0.07).contains(&yaw_before),
        "anchor yaw {yaw_before}"
    );
    assert_eq!(at_once[0], smooth[0]);
    // let go at once: the left sole's anchor (the reference's left sole is the measured
    // one) and the reference's lifted sole
    let (yaw, target) = at_once[1];
    assert!(yaw.abs() < 1e-3, "anchor yaw at once {yaw}");
    assert!(target.z > 0.1 && held.z.abs() < 0.01, "{target} {held}");
    // let go smoothly
    let (yaw, target) = smooth[1];
    assert!(
        (yaw - yaw_before).abs() < 0.15 * yaw_before,
        "anchor yaw at the lift {yaw}"
    );
    assert!(
        (target - held).norm() < 0.02,
        "swing target at the lift {target} from {held}"
    );
    let (yaw, target) = smooth[2];
    assert!(yaw.abs() < 2e-3, "anchor yaw a second on {yaw}");
    assert!(
        (target - at_once[2].1).norm() < 2e-3,
        "swing target a second on {target}"
    );
    assert_eq!(unloaded, at_once);
}

#[test]
fn a_gains_file_may_leave_gains_out_but_not_misspell_them() {
    let g: BalanceGains = toml::from_str("k_zmp = 1.1\nlook_ahead_s = 0.0\n").unwrap();
    let want = BalanceGains {
        k_zmp: 1.1,
        look_ahead_s: 0.0,
        ..BalanceGains::default()
    };
    assert_eq!(g, want);
    let e = toml::from_str::<BalanceGains>("k_zmpp = 1.1\n").unwrap_err();
    assert!(e.to_string().contains("k_zmpp"), "{e}");
    let e = toml::from_str::<BalanceGains>("k_zmp = \"high\"\n").unwrap_err();
    assert!(e.to_string().contains("k_zmp"), "{e}");
}

#[test]
fn the_plan_keeps_its_zmp_further_inside_two_soles_than_inside_one() {
    // a CoM 10 cm ahead of the toes and 10 cm to the left of the left of two soles side
    // by side, with both soles down and with the left alone
    let (l, r) = (sole_pose(0.0, 0.1, 0.0), sole_pose(0.0, -0.1, 0.0));
    let com = Vector2::new(SOLE_HALF_LENGTH_M + 0.1, 0.2);
    let g = BalanceGains::default();
    assert!(g.plan_margin_double_m > g.plan_margin_m);
    let two = plan_zmp(com, &[l, r], &g);
    let one = plan_zmp(com, &[l], &g);
    assert!((two.x - (SOLE_HALF_LENGTH_M - g.plan_margin_double_m)).abs() < 1e-12);
    assert!((one.x - (SOLE_HALF_LENGTH_M - g.plan_margin_m)).abs() < 1e-12);
    // from the sole's half width on, a sole's rectangle is its centre line
    assert!((two.y - 0.1).abs() < 1e-12, "{two:?}");
    assert!((one.y - (0.1 + SOLE_HALF_WIDTH_M - g.plan_margin_m)).abs() < 1e-12);
}

fn sole_pose(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        nalgebra::Translation3::new(x, y, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
    )
}

#[test]
fn the_zmp_is_split_by_where_it_lies_between_the_soles() {
    let soles = [
        (1, sole_pose(0.0, 0.1, 0.0)),
        (2, sole_pose(0.0, -0.1, 0.0)),
    ];
    // a quarter of the way from the left sole: 3/4 of the weight on it
    let loads = distribute_zmp(&soles, Vector2::new(0.01, 0.05), 0.005);
    assert_eq!(loads.len(), 2);
    assert!((loads[0].share - 0.75).abs() < 1e-12 && (loads[1].share - 0.25).abs() < 1e-12);
    // the part of the ZMP off the segment goes into both centres of pressure
    assert!((loads[0].cop - Vector2::new(0.01, 0.1)).norm() < 1e-12);
    assert!((loads[1].cop - Vector2::new(0.01, -0.1)).norm() < 1e-12);
    // beyond a sole: all of the weight on it, its centre of pressure clamped to the sole
    let loads = distribute_zmp(&soles, Vector2::new(0.3, 0.2), 0.005);
    assert_eq!(loads[0].share, 1.0);
    assert!((loads[0].cop.x - (SOLE_HALF_LENGTH_M - 0.005)).abs() < 1e-12);
    assert!((loads[0].cop.y - (0.1 + SOLE_HALF_WIDTH_M - 0.005)).abs() < 1e-12);
    // one sole, turned 90 degrees: the clamp follows the sole's axes
    let one = [(1, sole_pose(0.5, 0.0, std::f64::consts::FRAC_PI_2))];
    let loads = distribute_zmp(&one, Vector2::new(0.6, 0.2), 0.0);
    assert_eq!(loads[0].share, 1.0);
    assert!((loads[0].cop - Vector2::new(0.5 + SOLE_HALF_WIDTH_M, 0.085)).norm() < 1e-9);
    assert!(distribute_zmp(&[], Vector2::zeros(), 0.0).is_empty());
}

#[test]
fn prescribed_sole_loads_put_the_weight_on_the_loaded_leg() {
    use crate::control::pd::{loaded_stance_torques, quasi_static_torques, SoleLoad};
    let (model, table) = load_g1().unwrap();
    let cfg = standing_configuration(&model, &table);
    let fk = model.forward_kinematics(&cfg);
    let com = model.center_of_mass(&fk).xy();
    let [l, r] =
        [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE].map(|n| model.link_index(n).unwrap());
    let knee = |side: &str| model.dof_index(&format!("{side}_knee_joint")).unwrap();
    // everything on the left sole, at the CoM's ground projection
    let jc = model.com_jacobian(&fk);
    let tau = loaded_stance_torques(
        &model,
        &fk,
        &jc,
        &[SoleLoad {
            link: l,
            share: 1.0,
            cop: com,
        }],
        9.81,
    );
    let t_left = tau[knee("left")].abs();
    let t_right = tau[knee("right")].abs();
    assert!(
        t_left > 10.0 && t_right < 2.0,
        "loaded knee {t_left} N m, unloaded knee {t_right} N m"
    );
    // split evenly with the centres of pressure under the soles' line through the CoM:
    // the two legs carry mirror torques, as the minimum-norm split of the stance
    // feed-forward gives for this symmetric pose
    let half = |link: usize| {
        let p = fk.poses[link].translation.vector.xy();
        SoleLoad {
            link,
            share: 0.5,
            cop: Vector2::new(com.x, p.y),
        }
    };
    let even = loaded_stance_torques(&model, &fk, &jc, &[half(l), half(r)], 9.81);
    let qs = quasi_static_torques(&model, &cfg, &[l, r], 9.81).unwrap();
    for side in ["left", "right"] {
        let k = knee(side);
        assert!(
            (even[k] - qs[k]).abs() < 0.05 * qs[k].abs() + 0.2,
            "{side} knee: loaded {} vs minimum-norm {}",
            even[k],
            qs[k]
        );
    }
}

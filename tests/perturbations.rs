//! Each perturbation of a scenario's `[perturbations]` reaches the rollout: it changes what
//! happens, the same seed gives the same rollout, a hard push knocks the robot over (a typed
//! fall), and an unperturbed scenario runs as before.

use wbumi::deploy::{run_rollout, RolloutResult, RolloutSetup, Variant};
use wbumi::robot::load_g1;
use wbumi::scenario::{find_scenario, EncoderNoise, ImuNoise, Perturbations, PushSpec};
use wbumi::sim::{PhysicsPreset, SimConfig};
use wbumi::trackers::TrackerKind;

fn rollout(p: &Perturbations, seed: u64) -> RolloutResult {
    let (model, table) = load_g1().unwrap();
    let mut scenario = find_scenario("ball_toss").unwrap();
    scenario.perturbations = p.clone();
    let sim = SimConfig::of(PhysicsPreset::Fast);
    let variant = Variant::named("ik").unwrap();
    run_rollout(
        &RolloutSetup {
            model: &model,
            table: &table,
            sim: &sim,
            tracker: TrackerKind::Pd,
            balance_gains: None,
            scenario: &scenario,
            variant: &variant,
            seed,
            control_hz: 50.0,
        },
        None,
    )
}

fn push(force: f64, seconds: f64) -> Perturbations {
    Perturbations {
        push: Some(PushSpec {
            force_n: [force, force],
            duration_s: [seconds, seconds],
            count: 1,
            window_s: Some([1.5, 1.5]),
        }),
        ..Default::default()
    }
}

#[test]
fn every_perturbation_changes_the_rollout_and_repeats_with_its_seed() {
    let nominal = rollout(&Perturbations::default(), 3);
    let m0 = nominal.metrics.clone().unwrap();
    assert!(nominal.upright, "{:?}", nominal.failure);
    let cases: Vec<(&str, Perturbations)> = vec![
        ("push", push(60.0, 0.15)),
        (
            "latency spike",
            Perturbations {
                latency_spike: Some([3.0, 3.0]),
                ..Default::default()
            },
        ),
        (
            "planner noise",
            Perturbations {
                planner_noise_scale: Some(2.0),
                ..Default::default()
            },
        ),
        (
            "friction",
            Perturbations {
                friction: Some([0.4, 0.4]),
                ..Default::default()
            },
        ),
        (
            "mass",
            Perturbations {
                mass_scale: Some([0.9, 1.1]),
                ..Default::default()
            },
        ),
        (
            "encoder noise",
            Perturbations {
                encoder_noise: Some(EncoderNoise {
                    position_rad: 0.01,
                    velocity_rad_s: 0.1,
                }),
                ..Default::default()
            },
        ),
        (
            "IMU noise",
            Perturbations {
                imu_noise: Some(ImuNoise {
                    tilt_rad: 0.01,
                    gyro_rad_s: 0.05,
                }),
                ..Default::default()
            },
        ),
        (
            "dropped tick",
            Perturbations {
                dropped_ticks: 5,
                ..Default::default()
            },
        ),
    ];
    for (what, p) in &cases {
        let a = rollout(p, 3);
        let b = rollout(p, 3);
        assert_eq!(a.metrics, b.metrics, "{what}: the same seed differs");
        assert_eq!(a.failure, b.failure, "{what}");
        let m = a.metrics.clone().unwrap();
        assert!(
            m != m0 || a.upright != nominal.upright,
            "{what}: the rollout is the nominal one ({m:?})"
        );
        eprintln!(
            "{what}: upright {} EE pos {:.3} cm (nominal {:.3}), foot slip {:?} cm/s (nominal {:?})",
            a.upright, m.ee_pos_cm, m0.ee_pos_cm, m.foot_slip_cm_s, m0.foot_slip_cm_s
        );
    }
    // an unperturbed scenario is the nominal rollout, bit for bit
    assert_eq!(
        rollout(&Perturbations::default(), 3).metrics,
        nominal.metrics
    );
}

#[test]
fn a_hard_push_knocks_the_pd_tracker_over() {
    let r = rollout(&push(400.0, 0.5), 3);
    assert!(!r.upright, "stayed up under 400 N for 0.5 s");
    assert!(
        matches!(r.failure, Some(wbumi::deploy::RolloutFailure::Fell { .. })),
        "{:?}",
        r.failure
    );
    let t = r.fall_time_s.unwrap();
    assert!(t > 1.5, "fell at {t} s, before the push");
}

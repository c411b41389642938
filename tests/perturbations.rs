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

fn suite_file(dir: &std::path::Path, perturbations: &str) -> std::path::PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("robust.toml");
    std::fs::write(
        &path,
        format!(
            "name = \"robust\"\nscenarios = [\"ball_toss\"]\nvariants = [\"ik\"]\nrollouts = 2\n\
             physics = \"fast\"\ntrackers = [\"pd\"]\n{perturbations}"
        ),
    )
    .unwrap();
    path
}

#[test]
fn a_suites_perturbations_make_cells_that_share_seeds_and_a_robustness_report() {
    use wbumi::bench::suite::{report_markdown, run_suite, SuiteSpec};
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-robust-{}", std::process::id()));
    let cases = "[[perturbation]]\nname = \"none\"\n\n\
        [[perturbation]]\nname = \"push-10\"\nfamily = \"push (N)\"\nmagnitude = 10\n\
        with = { push = { force_n = [10, 10], duration_s = [0.15, 0.15], window_s = [1.5, 1.5] } }\n\n\
        [[perturbation]]\nname = \"push-500\"\nfamily = \"push (N)\"\nmagnitude = 500\n\
        with = { push = { force_n = [500, 500], duration_s = [0.5, 0.5], window_s = [1.5, 1.5] } }\n";
    let spec = SuiteSpec::find(suite_file(&dir, cases).to_str().unwrap()).unwrap();
    let run = run_suite(&spec, &model, &table, 2, &|_, _| {}).unwrap();
    let names: Vec<&str> = run
        .summary
        .cells
        .iter()
        .map(|c| c.scenario.as_str())
        .collect();
    assert_eq!(
        names,
        ["ball_toss~none", "ball_toss~push-10", "ball_toss~push-500"]
    );
    // rollout i meets the same seed under every perturbation, and the nominal copy is the
    // plain scenario's rollout
    for i in 0..2 {
        let seeds: Vec<u64> = run
            .rollouts
            .iter()
            .filter(|r| r.index == i)
            .map(|r| r.seed)
            .collect();
        assert!(seeds.windows(2).all(|w| w[0] == w[1]), "{seeds:?}");
        assert_eq!(
            seeds[0],
            wbumi::bench::suite::rollout_seed(spec.seed, "ball_toss", i)
        );
    }
    let cell = |n: &str| run.summary.cells.iter().find(|c| c.scenario == n).unwrap();
    assert_eq!(cell("ball_toss~none").upright.successes, 2);
    assert_eq!(cell("ball_toss~push-500").upright.successes, 0);
    let report = report_markdown(&run.summary, None);
    assert!(report.contains("## Robustness"), "{report}");
    assert!(report.contains("| `push-500` | 0/0/2 |"), "{report}");
    assert!(
        report.contains("| `pd` | 1 of 1 | 100 % | 0 % | **500** |"),
        "{report}"
    );
    // bad declarations are refused, naming the field
    for (bad, field) in [
        ("[[perturbation]]\nname = \"a~b\"\n", "perturbation[0].name"),
        (
            "[[perturbation]]\nname = \"a\"\n[[perturbation]]\nname = \"a\"\n",
            "perturbation[1].name",
        ),
        (
            "[[perturbation]]\nname = \"slippery\"\nwith = { friction = [1.0, 0.2] }\n",
            "perturbation[0].with.friction",
        ),
        (
            "[[perturbation]]\nname = \"a\"\nfamily = \"f\"\n",
            "perturbation[0].magnitude",
        ),
        (
            "[[perturbation]]\nname = \"wind\"\nwith = { wind = 3 }\n",
            "wind",
        ),
    ] {
        let e = SuiteSpec::find(suite_file(&dir, bad).to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains(field), "{bad}: {e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

//! MCAP recordings read back with the `mcap` crate: channels, schemas, counts, timestamps,
//! and decodable payloads (protobuf frame transforms, JSON channels).

use std::collections::BTreeMap;

use prost::Message;
use wbumi::control::GravityFeedForward;
use wbumi::deploy::episode::{self, EpisodeOptions};
use wbumi::log::mcap::{FrameTransforms, TOPICS};
use wbumi::log::McapRecorder;
use wbumi::robot::load_g1;
use wbumi::sim::SimConfig;
use wbumi::trackers::{make_tracker, TrackerKind};

/// Replays the first second of synthesized clip 9/0 with `kind` in the fast physics,
/// showing every control tick to `observer`.
fn replay_one_second(
    model: &wbumi::robot::RobotModel,
    table: &wbumi::robot::ActuatorTable,
    kind: TrackerKind,
    observer: &mut dyn FnMut(episode::TickRecord<'_>),
) -> episode::EpisodeSummary {
    let mut synth = wbumi::generator::synth::Synthesizer::new(model, table).unwrap();
    let clip = synth.clip(9, 0).unwrap();
    let mut tracker = make_tracker(kind, model, table, GravityFeedForward::Stance, 0.02).unwrap();
    let opts = EpisodeOptions {
        seconds: 1.0,
        ..Default::default()
    };
    episode::replay_observed(
        model,
        table,
        &SimConfig::fast(),
        tracker.as_mut(),
        &clip,
        &opts,
        observer,
    )
    .unwrap()
    .0
}

#[test]
fn a_recorded_replay_reads_back() {
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-mcap-{}", std::process::id()));
    let path = dir.join("rollout.mcap");
    let mut rec = McapRecorder::create(&path, &model).unwrap();
    let mut ticks = 0usize;
    replay_one_second(&model, &table, TrackerKind::Pd, &mut |t| {
        rec.record(&t);
        ticks += 1;
    });
    rec.finish().unwrap();
    assert_eq!(ticks, 50);

    let bytes = std::fs::read(&path).unwrap();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut last: BTreeMap<String, u64> = BTreeMap::new();
    let mut schemas: BTreeMap<String, String> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.clone();
        let schema = m.channel.schema.as_ref().unwrap();
        schemas.insert(topic.clone(), schema.name.clone());
        if let Some(&prev) = last.get(&topic) {
            assert!(m.log_time > prev, "{topic}: timestamps must increase");
        }
        last.insert(topic.clone(), m.log_time);
        *counts.entry(topic.clone()).or_default() += 1;
        match topic.as_str() {
            "/tf_objects" => {
                let tf = FrameTransforms::decode(m.data.as_ref()).unwrap();
                assert!(tf
                    .transforms
                    .iter()
                    .all(|t| t.child_frame_id.starts_with("objects/")));
            }
            "/tf" | "/tf_reference" => {
                assert_eq!(m.channel.message_encoding, "protobuf");
                let tf = FrameTransforms::decode(m.data.as_ref()).unwrap();
                assert_eq!(tf.transforms.len(), model.links.len());
                assert!(tf.transforms.iter().all(|t| t.parent_frame_id == "world"));
                let prefix = if topic == "/tf" {
                    "robot/"
                } else {
                    "reference/"
                };
                assert!(tf.transforms[0].child_frame_id.starts_with(prefix));
            }
            _ => {
                assert_eq!(m.channel.message_encoding, "json");
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                assert!(v["time_s"].is_number());
                if topic == "/joint_states" {
                    assert_eq!(v["q"].as_array().unwrap().len(), 29);
                }
            }
        }
    }
    // PD has no stabilizer: no /balance
    assert!(!counts.contains_key("/balance"), "PD has no stabilizer");
    for t in TOPICS
        .iter()
        .filter(|t| !["/tf_objects", "/ee"].contains(t))
    {
        assert_eq!(counts.get(*t).copied(), Some(50), "{t}: {counts:?}");
    }
    assert_eq!(schemas["/tf"], "foxglove.FrameTransforms");
    assert_eq!(schemas["/joint_states"], "wbumi.JointStates");
    std::fs::remove_dir_all(&dir).ok();
}

/// A closed-loop rollout's recording carries every channel, the scene objects and the EE
/// targets, once per control tick.
#[test]
fn a_recorded_rollout_has_every_channel() {
    let (model, table) = load_g1().unwrap();
    let scenario = wbumi::scenario::find_scenario("shelf_pnp").unwrap();
    let mut scenario = scenario.clone();
    scenario.duration_s = 1.0;
    let variant = wbumi::deploy::Variant::named("ik").unwrap();
    let sim = SimConfig::fast();
    let dir = std::env::temp_dir().join(format!("wbumi-mcap-rollout-{}", std::process::id()));
    let path = dir.join("rollout.mcap");
    let mut rec =
        wbumi::log::RolloutRecorders::create(&model, &scenario, Some(&path), None, false).unwrap();
    let setup = wbumi::deploy::RolloutSetup {
        model: &model,
        table: &table,
        sim: &sim,
        tracker: TrackerKind::Pd,
        balance_gains: None,
        scenario: &scenario,
        variant: &variant,
        seed: 1,
        control_hz: 50.0,
    };
    let r = wbumi::deploy::run_rollout(
        &setup,
        Some(&mut |t: &wbumi::deploy::RolloutTick<'_>| rec.record(t)),
    );
    assert!(r.upright, "{r:?}");
    assert_eq!(rec.finish().unwrap(), vec![path.clone()]);
    // recording does not change the rollout: the bench's unobserved run gives the same result
    let unobserved = wbumi::deploy::run_rollout(&setup, None);
    assert_eq!(
        serde_json::to_string(&unobserved).unwrap(),
        serde_json::to_string(&r).unwrap()
    );
    let bytes = std::fs::read(&path).unwrap();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut objects = 0;
    let mut schemas: BTreeMap<String, String> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        schemas.insert(
            m.channel.topic.clone(),
            m.channel.schema.as_ref().unwrap().name.clone(),
        );
        if m.channel.topic == "/tf_objects" {
            objects = FrameTransforms::decode(m.data.as_ref())
                .unwrap()
                .transforms
                .len();
        }
        if m.channel.topic == "/ee" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(
                v["target"]["right"]["position"].as_array().unwrap().len(),
                3
            );
            assert_eq!(
                v["look_ahead"].as_array().unwrap().len(),
                8,
                "8 look-ahead samples"
            );
        }
    }
    for t in &TOPICS {
        assert_eq!(counts.get(*t).copied(), Some(50), "{t}: {counts:?}");
    }
    assert!(!counts.contains_key("/balance"), "PD has no stabilizer");
    assert_eq!(objects, scenario.objects.len());
    assert_eq!(schemas["/tf_objects"], "foxglove.FrameTransforms");
    assert_eq!(schemas["/ee"], "wbumi.EeFrame");
    std::fs::remove_dir_all(&dir).ok();
}

/// A replay with the balancing tracker records its stabilizer (`/balance`) every tick: the
/// figures are the tracker's (CoM and DCM near the soles, the weight shared out), and
/// recording them does not change the episode.
#[test]
fn a_balance_replay_records_the_stabilizer() {
    let (model, table) = load_g1().unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-mcap-balance-{}", std::process::id()));
    let path = dir.join("balance.mcap");
    let mut rec = McapRecorder::create(&path, &model).unwrap();
    let recorded = replay_one_second(&model, &table, TrackerKind::Balance, &mut |t| {
        assert!(
            t.telemetry.is_some(),
            "the balance tracker reports every tick here"
        );
        rec.record(&t)
    });
    rec.finish().unwrap();
    let plain = replay_one_second(&model, &table, TrackerKind::Balance, &mut |_| {});
    assert_eq!(recorded.fell, plain.fell);
    assert_eq!(recorded.joint_rms_rad, plain.joint_rms_rad);
    let bytes = std::fs::read(&path).unwrap();
    let mut n = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != "/balance" {
            continue;
        }
        assert_eq!(m.channel.schema.as_ref().unwrap().name, "wbumi.Balance");
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let xy = |k: &str| -> [f64; 2] {
            let a = v[k].as_array().unwrap_or_else(|| panic!("{k}: {v}"));
            [a[0].as_f64().unwrap(), a[1].as_f64().unwrap()]
        };
        let soles = v["soles"].as_array().unwrap();
        let mid =
            [0, 1].map(|i| (soles[0][i].as_f64().unwrap() + soles[1][i].as_f64().unwrap()) / 2.0);
        // standing at the clip's start: CoM, DCM and desired ZMP within 10 cm of the feet
        for k in ["com", "dcm", "com_ref", "zmp_desired"] {
            let p = xy(k);
            let d = ((p[0] - mid[0]).powi(2) + (p[1] - mid[1]).powi(2)).sqrt();
            assert!(d < 0.1, "{k} {p:?} is {d} m from the feet {mid:?}");
        }
        // where the IK was told to put each sole, and where its solution put it (x, y, z),
        // and where it put the pelvis (x, y, z; roll, pitch, yaw)
        for k in ["sole_targets", "sole_solved", "pelvis_solved"] {
            let pair = v[k].as_array().unwrap_or_else(|| panic!("{k}: {v}"));
            assert_eq!(pair.len(), 2, "{k}");
            for p in pair {
                let p = p.as_array().unwrap();
                assert!(
                    p.len() == 3 && p.iter().all(|c| c.as_f64().is_some()),
                    "{k}: {v}"
                );
            }
        }
        let share: f64 = v["share"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_f64().unwrap())
            .sum();
        assert!(
            (share - 1.0).abs() < 1e-9,
            "the weight is shared out: {share}"
        );
        n += 1;
    }
    assert_eq!(n, 50);
    std::fs::remove_dir_all(&dir).ok();
}

//! MCAP recordings read back with the `mcap` crate: channels, schemas, counts, timestamps,
//! and decodable payloads (protobuf frame transforms, JSON channels).

use std::collections::BTreeMap;

use prost::Message;
use wbumi::control::{make_tracker, GravityFeedForward, TrackerKind};
use wbumi::log::mcap::{FrameTransforms, TOPICS};
use wbumi::log::McapRecorder;
use wbumi::robot::load_g1;
use wbumi::sim::episode::{self, EpisodeOptions};
use wbumi::sim::SimConfig;

#[test]
fn a_recorded_replay_reads_back() {
    let (model, table) = load_g1().unwrap();
    let mut synth = wbumi::generator::synth::Synthesizer::new(&model, &table).unwrap();
    let clip = synth.clip(9, 0).unwrap();
    let dir = std::env::temp_dir().join(format!("wbumi-mcap-{}", std::process::id()));
    let path = dir.join("rollout.mcap");
    let mut rec = McapRecorder::create(&path, &model).unwrap();
    let mut tracker = make_tracker(
        TrackerKind::Pd,
        &model,
        &table,
        GravityFeedForward::Stance,
        0.02,
    )
    .unwrap();
    let opts = EpisodeOptions {
        seconds: 1.0,
        ..Default::default()
    };
    let mut ticks = 0usize;
    episode::replay_observed(
        &model,
        &table,
        &SimConfig::fast(),
        tracker.as_mut(),
        &clip,
        &opts,
        &mut |t| {
            rec.record(&t);
            ticks += 1;
        },
    )
    .unwrap();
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
    for t in TOPICS {
        assert_eq!(counts.get(t).copied(), Some(50), "{t}: {counts:?}");
    }
    assert_eq!(objects, scenario.objects.len());
    assert_eq!(schemas["/tf_objects"], "foxglove.FrameTransforms");
    assert_eq!(schemas["/ee"], "wbumi.EeFrame");
    std::fs::remove_dir_all(&dir).ok();
}

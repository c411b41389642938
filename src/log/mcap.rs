//! MCAP recordings of an episode, readable by Foxglove and Rerun.
//!
//! Channels (all timestamps are simulated time in nanoseconds):
//!
//! | topic | encoding | schema | content |
//! | --- | --- | --- | --- |
//! | `/tf` | protobuf | `foxglove.FrameTransforms` | `world → robot/<link>` for every link of the executed robot |
//! | `/tf_reference` | protobuf | `foxglove.FrameTransforms` | `world → reference/<link>` for the reference ("ghost") robot |
//! | `/joint_states` | json | `wbumi.JointStates` | joint names, measured q and qd, reference q, commanded q and feed-forward |
//! | `/contacts` | json | `wbumi.Contacts` | robot-ground contact points and normal forces |
//! | `/metrics` | json | `wbumi.FrameMetrics` | per-tick pelvis height, tilt, root-relative MPJPE |
//! | `/balance` | json | `wbumi.Balance` | the balancing tracker's stance, CoM, DCM, planned and desired ZMP, sole loads and centres of pressure ([`crate::control::BalanceTelemetry`]; only with that tracker, registered at its first record) |
//!
//! The protobuf schema is a `FileDescriptorSet` built with `prost-types` for the Foxglove
//! messages (and `google.protobuf.Timestamp`), as MCAP's protobuf profile requires.

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::Path;

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

use crate::deploy::episode::{frame_mpjpe_root_relative_cm, tilt_deg, TickRecord};
use crate::robot::RobotModel;

/// Errors while recording.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The MCAP library failed.
    #[error("{file}: mcap: {message}")]
    Mcap {
        /// The file.
        file: String,
        /// The library's message.
        message: String,
    },
    /// An I/O failure.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: String,
        /// The error.
        source: std::io::Error,
    },
    /// A recording format this build does not include.
    #[error("{file}: {message}")]
    Feature {
        /// The file asked for.
        file: String,
        /// What is missing and how to get it.
        message: String,
    },
}

/// `google.protobuf.Timestamp`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Timestamp {
    /// Seconds.
    #[prost(int64, tag = "1")]
    pub seconds: i64,
    /// Nanoseconds.
    #[prost(int32, tag = "2")]
    pub nanos: i32,
}

/// `foxglove.Vector3`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct PbVector3 {
    /// x.
    #[prost(double, tag = "1")]
    pub x: f64,
    /// y.
    #[prost(double, tag = "2")]
    pub y: f64,
    /// z.
    #[prost(double, tag = "3")]
    pub z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct PbQuaternion {
    /// x.
    #[prost(double, tag = "1")]
    pub x: f64,
    /// y.
    #[prost(double, tag = "2")]
    pub y: f64,
    /// z.
    #[prost(double, tag = "3")]
    pub z: f64,
    /// w.
    #[prost(double, tag = "4")]
    pub w: f64,
}

/// `foxglove.FrameTransform`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FrameTransform {
    /// Time of the transform.
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    /// Parent frame.
    #[prost(string, tag = "2")]
    pub parent_frame_id: String,
    /// Child frame.
    #[prost(string, tag = "3")]
    pub child_frame_id: String,
    /// Translation of the child in the parent.
    #[prost(message, optional, tag = "4")]
    pub translation: Option<PbVector3>,
    /// Rotation of the child in the parent.
    #[prost(message, optional, tag = "5")]
    pub rotation: Option<PbQuaternion>,
}

/// `foxglove.FrameTransforms`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FrameTransforms {
    /// The transforms.
    #[prost(message, repeated, tag = "1")]
    pub transforms: Vec<FrameTransform>,
}

fn field(
    name: &str,
    number: i32,
    ty: Type,
    type_name: Option<&str>,
    repeated: bool,
) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(if repeated {
            Label::Repeated
        } else {
            Label::Optional
        } as i32),
        r#type: Some(ty as i32),
        type_name: type_name.map(String::from),
        json_name: Some(name.into()),
        ..Default::default()
    }
}

fn message(name: &str, fields: Vec<FieldDescriptorProto>) -> DescriptorProto {
    DescriptorProto {
        name: Some(name.into()),
        field: fields,
        ..Default::default()
    }
}

/// The `FileDescriptorSet` of `foxglove.FrameTransforms` and everything it uses.
pub fn frame_transforms_descriptor() -> Vec<u8> {
    let timestamp = FileDescriptorProto {
        name: Some("google/protobuf/timestamp.proto".into()),
        package: Some("google.protobuf".into()),
        message_type: vec![message(
            "Timestamp",
            vec![
                field("seconds", 1, Type::Int64, None, false),
                field("nanos", 2, Type::Int32, None, false),
            ],
        )],
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    let foxglove = FileDescriptorProto {
        name: Some("foxglove/FrameTransforms.proto".into()),
        package: Some("foxglove".into()),
        dependency: vec!["google/protobuf/timestamp.proto".into()],
        message_type: vec![
            message(
                "Vector3",
                vec![
                    field("x", 1, Type::Double, None, false),
                    field("y", 2, Type::Double, None, false),
                    field("z", 3, Type::Double, None, false),
                ],
            ),
            message(
                "Quaternion",
                vec![
                    field("x", 1, Type::Double, None, false),
                    field("y", 2, Type::Double, None, false),
                    field("z", 3, Type::Double, None, false),
                    field("w", 4, Type::Double, None, false),
                ],
            ),
            message(
                "FrameTransform",
                vec![
                    field(
                        "timestamp",
                        1,
                        Type::Message,
                        Some(".google.protobuf.Timestamp"),
                        false,
                    ),
                    field("parent_frame_id", 2, Type::String, None, false),
                    field("child_frame_id", 3, Type::String, None, false),
                    field(
                        "translation",
                        4,
                        Type::Message,
                        Some(".foxglove.Vector3"),
                        false,
                    ),
                    field(
                        "rotation",
                        5,
                        Type::Message,
                        Some(".foxglove.Quaternion"),
                        false,
                    ),
                ],
            ),
            message(
                "FrameTransforms",
                vec![field(
                    "transforms",
                    1,
                    Type::Message,
                    Some(".foxglove.FrameTransform"),
                    true,
                )],
            ),
        ],
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    FileDescriptorSet {
        file: vec![timestamp, foxglove],
    }
    .encode_to_vec()
}

/// JSON schemas of the JSON channels, by schema name.
pub fn json_schemas() -> BTreeMap<&'static str, serde_json::Value> {
    let num_array = serde_json::json!({"type": "array", "items": {"type": "number"}});
    let mut m = BTreeMap::new();
    m.insert(
        "wbumi.JointStates",
        serde_json::json!({
            "type": "object",
            "properties": {
                "time_s": {"type": "number"},
                "names": {"type": "array", "items": {"type": "string"}},
                "q": num_array, "qd": num_array, "q_ref": num_array, "q_cmd": num_array, "tau_ff": num_array
            },
            "required": ["time_s", "names", "q", "qd", "q_ref", "q_cmd", "tau_ff"]
        }),
    );
    m.insert(
        "wbumi.Contacts",
        serde_json::json!({
            "type": "object",
            "properties": {
                "time_s": {"type": "number"},
                "points": {"type": "array", "items": {"type": "object", "properties": {
                    "position": num_array, "normal_force_n": {"type": "number"}}}}
            },
            "required": ["time_s", "points"]
        }),
    );
    let pose = serde_json::json!({"type": "object", "properties": {
        "position": num_array, "quaternion_xyzw": num_array}});
    m.insert(
        "wbumi.EeFrame",
        serde_json::json!({
            "type": "object",
            "properties": {
                "time_s": {"type": "number"},
                "target": {"type": "object", "properties": {"left": pose, "right": pose}},
                "executed": {"type": "object", "properties": {"left": pose, "right": pose}},
                "position_error_cm": num_array,
                "look_ahead": {"type": "array", "items": {"type": "array", "items": num_array}}
            },
            "required": ["time_s", "target", "executed", "position_error_cm", "look_ahead"]
        }),
    );
    m.insert(
        "wbumi.FrameMetrics",
        serde_json::json!({
            "type": "object",
            "properties": {
                "time_s": {"type": "number"},
                "pelvis_height_m": {"type": "number"},
                "tilt_deg": {"type": "number"},
                "mpjpe_root_relative_cm": {"type": "number"}
            },
            "required": ["time_s", "pelvis_height_m", "tilt_deg", "mpjpe_root_relative_cm"]
        }),
    );
    m
}

/// Channel topics written by [`McapRecorder`] whatever the tracker; a tracker's own
/// telemetry record adds its topic ([`crate::interface::Telemetry::topic`]: `/balance`).
pub const TOPICS: [&str; 7] = [
    "/tf",
    "/tf_reference",
    "/tf_objects",
    "/ee",
    "/joint_states",
    "/contacts",
    "/metrics",
];

/// Writes the ticks of an episode to an MCAP file.
pub struct McapRecorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    file: String,
    model: RobotModel,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
    error: Option<LogError>,
    /// (temporary file, final file) for recorders made by [`McapRecorder::create`].
    rename: Option<(std::path::PathBuf, std::path::PathBuf)>,
}

impl McapRecorder<std::io::BufWriter<std::fs::File>> {
    /// Creates `path` (its folder too) and writes the schemas and channels. The recording is
    /// written to a temporary sibling and renamed into place by [`McapRecorder::finish`], so a
    /// crash never leaves a truncated file under the requested name.
    pub fn create(path: &Path, model: &RobotModel) -> Result<Self, LogError> {
        let file = path.display().to_string();
        if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).map_err(|source| LogError::Io {
                file: file.clone(),
                source,
            })?;
        }
        let tmp = path.with_extension(format!("mcap.tmp{}", std::process::id()));
        let f = std::fs::File::create(&tmp).map_err(|source| LogError::Io {
            file: file.clone(),
            source,
        })?;
        let mut r = Self::new(std::io::BufWriter::new(f), file, model)?;
        r.rename = Some((tmp, path.to_path_buf()));
        Ok(r)
    }
}

impl<W: Write + Seek> McapRecorder<W> {
    /// A recorder over any seekable writer; `file` names it in errors.
    pub fn new(w: W, file: String, model: &RobotModel) -> Result<Self, LogError> {
        let err = |e: mcap::McapError| LogError::Mcap {
            file: file.clone(),
            message: e.to_string(),
        };
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(format!("wbumi {}", env!("CARGO_PKG_VERSION")))
            .compression(None)
            .create(w)
            .map_err(err)?;
        let tf = writer
            .add_schema(
                "foxglove.FrameTransforms",
                "protobuf",
                &frame_transforms_descriptor(),
            )
            .map_err(err)?;
        let none = BTreeMap::new();
        let mut channels = BTreeMap::new();
        channels.insert(
            "/tf",
            writer
                .add_channel(tf, "/tf", "protobuf", &none)
                .map_err(err)?,
        );
        for topic in ["/tf_reference", "/tf_objects"] {
            channels.insert(
                topic,
                writer
                    .add_channel(tf, topic, "protobuf", &none)
                    .map_err(err)?,
            );
        }
        let schemas = json_schemas();
        for (topic, schema) in [
            ("/joint_states", "wbumi.JointStates"),
            ("/contacts", "wbumi.Contacts"),
            ("/metrics", "wbumi.FrameMetrics"),
            ("/ee", "wbumi.EeFrame"),
        ] {
            let data = serde_json::to_vec(&schemas[schema]).expect("schema serializes");
            let id = writer
                .add_schema(schema, "jsonschema", &data)
                .map_err(err)?;
            channels.insert(
                topic,
                writer.add_channel(id, topic, "json", &none).map_err(err)?,
            );
        }
        Ok(Self {
            writer,
            file,
            model: model.clone(),
            channels,
            sequence: 0,
            error: None,
            rename: None,
        })
    }

    /// Registers the channel of a telemetry record's topic at its first tick; false after an
    /// error.
    fn telemetry_channel(&mut self, record: &dyn crate::interface::Telemetry) -> bool {
        if self.error.is_some() {
            return false;
        }
        if self.channels.contains_key(record.topic()) {
            return true;
        }
        let schema = serde_json::to_vec(&record.schema()).expect("schema serializes");
        let channel = self
            .writer
            .add_schema(record.schema_name(), "jsonschema", &schema)
            .and_then(|id| {
                self.writer
                    .add_channel(id, record.topic(), "json", &BTreeMap::new())
            });
        match channel {
            Ok(id) => {
                self.channels.insert(record.topic(), id);
                true
            }
            Err(e) => {
                self.error = Some(LogError::Mcap {
                    file: self.file.clone(),
                    message: e.to_string(),
                });
                false
            }
        }
    }

    fn write(&mut self, topic: &'static str, time_ns: u64, data: &[u8]) {
        if self.error.is_some() {
            return;
        }
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        if let Err(e) = self.writer.write_to_known_channel(&header, data) {
            self.error = Some(LogError::Mcap {
                file: self.file.clone(),
                message: e.to_string(),
            });
        }
    }

    fn transforms(
        &self,
        prefix: &str,
        cfg: &crate::robot::Configuration,
        stamp: &Timestamp,
    ) -> FrameTransforms {
        let fk = self.model.forward_kinematics(cfg);
        FrameTransforms {
            transforms: self
                .model
                .links
                .iter()
                .zip(&fk.poses)
                .map(|(l, p)| frame_transform(stamp, &format!("{prefix}/{}", l.name), p))
                .collect(),
        }
    }

    /// Records one control tick.
    pub fn record(&mut self, tick: &TickRecord<'_>) {
        let t = tick.measured.time;
        let (ns, stamp) = stamp_of(t);
        let tf = self
            .transforms("robot", &tick.measured.config, &stamp)
            .encode_to_vec();
        self.write("/tf", ns, &tf);
        let tf_ref = self
            .transforms("reference", &tick.reference.config, &stamp)
            .encode_to_vec();
        self.write("/tf_reference", ns, &tf_ref);
        let names = self.model.dof_names();
        let js = serde_json::json!({
            "time_s": t, "names": names, "q": tick.measured.config.q, "qd": tick.measured.qd,
            "q_ref": tick.reference.config.q, "q_cmd": tick.command.q, "tau_ff": tick.command.tau_ff,
        });
        self.write("/joint_states", ns, &serde_json::to_vec(&js).expect("json"));
        let contacts = serde_json::json!({
            "time_s": t,
            "points": tick.contacts.iter().map(|c| serde_json::json!({
                "position": [c.position.x, c.position.y, c.position.z], "normal_force_n": c.normal_force_n})).collect::<Vec<_>>(),
        });
        self.write(
            "/contacts",
            ns,
            &serde_json::to_vec(&contacts).expect("json"),
        );
        let mpjpe = frame_mpjpe_root_relative_cm(
            &self.model,
            &tick.measured.config,
            &tick.reference.config,
        );
        let base = tick.measured.config.base;
        let tilt = tilt_deg(&base);
        let metrics = serde_json::json!({
            "time_s": t, "pelvis_height_m": base.translation.vector.z, "tilt_deg": tilt, "mpjpe_root_relative_cm": mpjpe,
        });
        self.write("/metrics", ns, &serde_json::to_vec(&metrics).expect("json"));
        if let Some(record) = tick.telemetry {
            let mut v = record.to_json();
            // the tick's time, as every channel has it (the record's own is the tick it was
            // computed at: earlier when this tick did not compute one)
            v["time_s"] = serde_json::json!(t);
            let topic = record.topic();
            if self.telemetry_channel(record) {
                self.write(topic, ns, &serde_json::to_vec(&v).expect("json"));
            }
        }
    }

    /// Records what a closed-loop rollout adds to a tick: the scene objects' frames
    /// (`/tf_objects`, frames `objects/<name>`) and the EE targets, executed EE poses and
    /// look-ahead samples (`/ee`).
    pub fn record_rollout(&mut self, tick: &crate::deploy::RolloutTick<'_>) {
        let t = tick.tick.measured.time;
        let (ns, stamp) = stamp_of(t);
        if !tick.objects.is_empty() {
            let tf = FrameTransforms {
                transforms: tick
                    .objects
                    .iter()
                    .map(|(name, p)| frame_transform(&stamp, &format!("objects/{name}"), p))
                    .collect(),
            }
            .encode_to_vec();
            self.write("/tf_objects", ns, &tf);
        }
        let pose = |p: &nalgebra::Isometry3<f64>| {
            let v = p.translation.vector;
            let q = p.rotation.quaternion();
            serde_json::json!({"position": [v.x, v.y, v.z], "quaternion_xyzw": [q.i, q.j, q.k, q.w]})
        };
        let tg = &tick.ee_targets;
        let ex = &tick.ee_executed;
        let err = [
            100.0 * (tg.left.translation.vector - ex[0].translation.vector).norm(),
            100.0 * (tg.right.translation.vector - ex[1].translation.vector).norm(),
        ];
        let ee = serde_json::json!({
            "time_s": t,
            "target": {"left": pose(&tg.left), "right": pose(&tg.right)},
            "executed": {"left": pose(&ex[0]), "right": pose(&ex[1])},
            "position_error_cm": err,
            "look_ahead": tick.look_ahead.iter().map(|s| [[s[0].x, s[0].y, s[0].z], [s[1].x, s[1].y, s[1].z]]).collect::<Vec<_>>(),
        });
        self.write("/ee", ns, &serde_json::to_vec(&ee).expect("json"));
    }

    /// Finishes the file (summary and footer) and moves it into place.
    pub fn finish(mut self) -> Result<(), LogError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.writer.finish().map_err(|e| LogError::Mcap {
            file: self.file.clone(),
            message: e.to_string(),
        })?;
        drop(self.writer);
        if let Some((tmp, dst)) = self.rename.take() {
            std::fs::rename(&tmp, &dst).map_err(|source| LogError::Io {
                file: self.file.clone(),
                source,
            })?;
        }
        Ok(())
    }
}

fn frame_transform(stamp: &Timestamp, child: &str, p: &nalgebra::Isometry3<f64>) -> FrameTransform {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    FrameTransform {
        timestamp: Some(stamp.clone()),
        parent_frame_id: "world".into(),
        child_frame_id: child.to_string(),
        translation: Some(PbVector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        rotation: Some(PbQuaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

/// A sim time (s) as MCAP log time (ns) and a protobuf timestamp.
fn stamp_of(t: f64) -> (u64, Timestamp) {
    let ns = (t * 1e9).round().max(0.0) as u64;
    let stamp = Timestamp {
        seconds: (ns / 1_000_000_000) as i64,
        nanos: (ns % 1_000_000_000) as i32,
    };
    (ns, stamp)
}

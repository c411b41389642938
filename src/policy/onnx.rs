//! An ONNX policy file: its metadata, its declared inputs and outputs, and inference on
//! tract (pure Rust, CPU).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tract_onnx::pb::ModelProto;

use super::PolicyError;
use crate::onnx::OnnxGraph;
pub use crate::onnx::{TensorSpec, NON_PORTABLE_X86_FEATURES};
use crate::robot::RobotModel;

/// The metadata a holosoma policy file carries (JSON strings in `metadata_props`).
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyMetadata {
    /// Joint names in the order of the policy's joint vectors.
    pub dof_names: Vec<String>,
    /// Proportional gain per policy joint (N·m/rad).
    pub kp: Vec<f64>,
    /// Derivative gain per policy joint (N·m·s/rad).
    pub kd: Vec<f64>,
    /// The URDF text the policy was trained on (tracking files).
    pub robot_urdf: Option<String>,
    /// Per-joint (or one) action scale, when the file states it.
    pub action_scale: Option<Vec<f64>>,
    /// Command ranges (locomotion files): name -> (low, high).
    pub command_ranges: BTreeMap<String, (f64, f64)>,
    /// Every other key with its raw value, for reports.
    pub other_keys: Vec<String>,
}

/// A loaded, checked, runnable ONNX policy.
pub struct OnnxPolicy {
    /// The file it came from.
    pub path: PathBuf,
    /// The graph's inputs, in the order [`OnnxPolicy::run`] takes them.
    pub inputs: Vec<TensorSpec>,
    /// The graph's outputs, in the order [`OnnxPolicy::run`] returns them.
    pub outputs: Vec<TensorSpec>,
    /// The file's metadata.
    pub metadata: PolicyMetadata,
    /// Rows of the constant table the output `joint_pos` is gathered from (the length of
    /// the clip a tracking file embeds); none for other files.
    pub clip_frames: Option<usize>,
    graph: OnnxGraph,
}

impl std::fmt::Debug for OnnxPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxPolicy")
            .field("path", &self.path)
            .field("inputs", &self.inputs)
            .field("outputs", &self.outputs)
            .finish_non_exhaustive()
    }
}

fn parse_metadata(file: &Path, proto: &ModelProto) -> Result<PolicyMetadata, PolicyError> {
    let mut raw: BTreeMap<String, String> = BTreeMap::new();
    for e in &proto.metadata_props {
        raw.insert(e.key.clone(), e.value.clone());
    }
    let meta_err = |key: &str, message: String| PolicyError::Metadata {
        file: file.to_path_buf(),
        key: key.to_string(),
        message,
    };
    let json = |key: &str| -> Result<serde_json::Value, PolicyError> {
        let text = raw
            .get(key)
            .ok_or_else(|| meta_err(key, "missing".into()))?;
        serde_json::from_str(text).map_err(|e| meta_err(key, format!("not JSON: {e}")))
    };
    let dof_names: Vec<String> = serde_json::from_value(json("dof_names")?)
        .map_err(|e| meta_err("dof_names", format!("not a list of strings: {e}")))?;
    let numbers = |key: &str| -> Result<Vec<f64>, PolicyError> {
        let v: Vec<f64> = serde_json::from_value(json(key)?)
            .map_err(|e| meta_err(key, format!("not a list of numbers: {e}")))?;
        if v.len() != dof_names.len() {
            return Err(meta_err(
                key,
                format!("{} values for {} dof_names", v.len(), dof_names.len()),
            ));
        }
        if let Some((i, x)) = v
            .iter()
            .enumerate()
            .find(|(_, x)| !(x.is_finite() && **x >= 0.0))
        {
            return Err(meta_err(
                key,
                format!("[{i}] = {x} is not a finite gain >= 0"),
            ));
        }
        Ok(v)
    };
    let kp = numbers("kp")?;
    let kd = numbers("kd")?;
    let robot_urdf = match raw.get("robot_urdf") {
        Some(_) => Some(
            serde_json::from_value::<String>(json("robot_urdf")?)
                .map_err(|e| meta_err("robot_urdf", format!("not a string: {e}")))?,
        ),
        None => None,
    };
    let mut command_ranges = BTreeMap::new();
    if raw.contains_key("command_ranges") {
        if let serde_json::Value::Object(map) = json("command_ranges")? {
            for (k, v) in map {
                let pair: (f64, f64) = serde_json::from_value(v).map_err(|e| {
                    meta_err(
                        "command_ranges",
                        format!("{k}: not a [low, high] pair: {e}"),
                    )
                })?;
                command_ranges.insert(k, pair);
            }
        }
    }
    let action_scale = match raw.get("action_scale") {
        None => None,
        Some(text) => {
            // a JSON number or list, or comma-separated numbers (the package reads both)
            let parsed: Result<Vec<f64>, String> =
                match serde_json::from_str::<serde_json::Value>(text) {
                    Ok(serde_json::Value::Number(n)) => Ok(vec![n.as_f64().unwrap_or(f64::NAN)]),
                    Ok(v @ serde_json::Value::Array(_)) => {
                        serde_json::from_value(v).map_err(|e| e.to_string())
                    }
                    _ => text
                        .split(',')
                        .map(|t| t.trim().parse::<f64>().map_err(|e| format!("{t:?}: {e}")))
                        .collect(),
                };
            let v = parsed.map_err(|e| meta_err("action_scale", e))?;
            if v.is_empty() || v.iter().any(|x| !x.is_finite()) {
                return Err(meta_err("action_scale", "empty or not finite".into()));
            }
            Some(v)
        }
    };
    let known = [
        "dof_names",
        "kp",
        "kd",
        "robot_urdf",
        "command_ranges",
        "action_scale",
    ];
    let other_keys = raw
        .keys()
        .filter(|k| !known.contains(&k.as_str()))
        .cloned()
        .collect();
    Ok(PolicyMetadata {
        dof_names,
        kp,
        kd,
        robot_urdf,
        action_scale,
        command_ranges,
        other_keys,
    })
}

/// Rows of the constant table (an initializer or a `Constant` node) that a `Gather` node
/// indexes to produce `output`.
fn gathered_rows(graph: &tract_onnx::pb::GraphProto, output: &str) -> Option<usize> {
    let gather = graph
        .node
        .iter()
        .find(|n| n.op_type == "Gather" && n.output.first().map(String::as_str) == Some(output))?;
    let table = gather.input.first()?;
    if let Some(init) = graph.initializer.iter().find(|t| &t.name == table) {
        return init.dims.first().map(|&d| d as usize);
    }
    let constant = graph
        .node
        .iter()
        .find(|n| n.op_type == "Constant" && n.output.first() == Some(table))?;
    let value = constant.attribute.iter().find(|a| a.name == "value")?;
    value.t.as_ref()?.dims.first().map(|&d| d as usize)
}

impl OnnxPolicy {
    /// Reads, parses and optimizes `path`. Fails, naming the file and what is wrong, when it
    /// is not an ONNX model, lacks the metadata, has non-f32 or non-fixed inputs or outputs,
    /// or cannot be run by tract.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, PolicyError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| crate::onnx::OnnxError::Io {
            file: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// [`OnnxPolicy::load`] from bytes already read (`path` names them in errors). A panic
    /// inside tract on a malformed model is caught and reported as the file's error.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self, PolicyError> {
        let (graph, proto) = OnnxGraph::from_bytes(path, bytes)?;
        let metadata = parse_metadata(path, &proto)?;
        let clip_frames = proto
            .graph
            .as_ref()
            .and_then(|g| gathered_rows(g, "joint_pos"));
        Ok(Self {
            path: graph.path.clone(),
            inputs: graph.inputs.clone(),
            outputs: graph.outputs.clone(),
            metadata,
            clip_frames,
            graph,
        })
    }

    /// Index of the input named `name`.
    pub fn input_index(&self, name: &str) -> Option<usize> {
        self.graph.input_index(name)
    }

    /// Index of the output named `name`.
    pub fn output_index(&self, name: &str) -> Option<usize> {
        self.graph.output_index(name)
    }

    /// Checks that the file has an input or output `name` of exactly `shape`.
    pub fn expect_tensor(
        &self,
        output: bool,
        name: &str,
        shape: &[usize],
    ) -> Result<(), PolicyError> {
        Ok(self.graph.expect_tensor(output, name, shape)?)
    }

    /// Runs the graph on `inputs` (one flat f32 slice per declared input, in order) and
    /// returns every output flattened. A non-finite output is an error naming it.
    pub fn run(&self, inputs: &[&[f32]]) -> Result<Vec<Vec<f32>>, PolicyError> {
        Ok(self.graph.run(inputs)?)
    }
}

/// Maps a policy's joint vector onto a robot model's degrees of freedom by joint name.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMap {
    /// `model_dof[i]`: the model dof of policy joint `i`.
    pub model_dof: Vec<usize>,
}

impl JointMap {
    /// Maps every name in `dof_names` onto `model`. The policy must name each of the model's
    /// degrees of freedom exactly once: a missing, unknown or repeated joint is refused,
    /// naming it.
    pub fn new(file: &Path, dof_names: &[String], model: &RobotModel) -> Result<Self, PolicyError> {
        let err = |message: String| PolicyError::Joints {
            file: file.to_path_buf(),
            message,
        };
        let mut model_dof = Vec::with_capacity(dof_names.len());
        let mut seen = vec![false; model.ndof()];
        let unknown: Vec<&str> = dof_names
            .iter()
            .filter(|n| model.dof_index(n).is_none())
            .map(|s| s.as_str())
            .collect();
        if !unknown.is_empty() {
            return Err(err(format!(
                "dof_names has joints {} lacks: {unknown:?}",
                model.source.display()
            )));
        }
        for n in dof_names {
            let d = model.dof_index(n).expect("checked above");
            if seen[d] {
                return Err(err(format!("dof_names lists {n} twice")));
            }
            seen[d] = true;
            model_dof.push(d);
        }
        let names = model.dof_names();
        let missing: Vec<&str> = seen
            .iter()
            .enumerate()
            .filter(|(_, s)| !**s)
            .map(|(d, _)| names[d])
            .collect();
        if !missing.is_empty() {
            return Err(err(format!(
                "dof_names lacks joints of {}: {missing:?}",
                model.source.display()
            )));
        }
        Ok(Self { model_dof })
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.model_dof.len()
    }

    /// Whether it maps no joint.
    pub fn is_empty(&self) -> bool {
        self.model_dof.is_empty()
    }

    /// A model-ordered vector in policy order.
    pub fn to_policy(&self, model_values: &[f64]) -> Vec<f64> {
        self.model_dof.iter().map(|&d| model_values[d]).collect()
    }

    /// A policy-ordered vector in model order.
    pub fn to_model(&self, policy_values: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; policy_values.len()];
        for (i, &d) in self.model_dof.iter().enumerate() {
            out[d] = policy_values[i];
        }
        out
    }
}

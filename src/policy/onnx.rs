//! An ONNX policy file: its metadata, its declared inputs and outputs, and inference on
//! tract (pure Rust, CPU).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tract_onnx::pb::ModelProto;
use tract_onnx::prelude::*;

use super::PolicyError;
use crate::robot::RobotModel;

/// What an ONNX input or output is declared as: name and fixed shape (all f32).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// The tensor's name in the graph.
    pub name: String,
    /// Its shape; every dimension must be fixed.
    pub shape: Vec<usize>,
}

impl TensorSpec {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    /// Whether it has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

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
    plan: std::sync::Arc<TypedRunnableModel>,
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

fn tensor_specs(
    file: &Path,
    values: &[tract_onnx::pb::ValueInfoProto],
    skip: &dyn Fn(&str) -> bool,
) -> Result<Vec<TensorSpec>, PolicyError> {
    let mut specs = Vec::new();
    for v in values.iter().filter(|v| !skip(&v.name)) {
        let bad = |message: String| PolicyError::Shape {
            file: file.to_path_buf(),
            tensor: v.name.clone(),
            message,
        };
        let ty = match v.r#type.as_ref().and_then(|t| t.value.as_ref()) {
            Some(tract_onnx::pb::type_proto::Value::TensorType(t)) => t,
            _ => return Err(bad("not a tensor".into())),
        };
        // 1 = FLOAT in ONNX's TensorProto.DataType
        if ty.elem_type != 1 {
            return Err(bad(format!("element type {} is not f32 (1)", ty.elem_type)));
        }
        let dims = ty.shape.as_ref().map(|s| &s.dim[..]).unwrap_or(&[]);
        let mut shape = Vec::with_capacity(dims.len());
        for (i, d) in dims.iter().enumerate() {
            match &d.value {
                Some(tract_onnx::pb::tensor_shape_proto::dimension::Value::DimValue(n))
                    if *n > 0 =>
                {
                    shape.push(*n as usize)
                }
                other => {
                    return Err(bad(format!(
                        "dimension {i} is not a fixed size ({other:?}); wbumi runs batch-1 policies of fixed shape"
                    )))
                }
            }
        }
        specs.push(TensorSpec {
            name: v.name.clone(),
            shape,
        });
    }
    Ok(specs)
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
        let bytes = std::fs::read(path).map_err(|e| PolicyError::Io {
            file: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// [`OnnxPolicy::load`] from bytes already read (`path` names them in errors). A panic
    /// inside tract on a malformed model is caught and reported as the file's error.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self, PolicyError> {
        std::panic::catch_unwind(|| Self::from_bytes_unguarded(path, bytes)).unwrap_or_else(|p| {
            let message = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown".into());
            Err(PolicyError::Onnx {
                file: path.to_path_buf(),
                message: format!("tract failed on the model (a malformed graph?): {message}"),
            })
        })
    }

    fn from_bytes_unguarded(path: &Path, bytes: &[u8]) -> Result<Self, PolicyError> {
        use_portable_kernels();
        let onnx_err = |message: String| PolicyError::Onnx {
            file: path.to_path_buf(),
            message,
        };
        let framework = tract_onnx::onnx();
        let proto = framework
            .proto_model_for_read(&mut &bytes[..])
            .map_err(|e| onnx_err(format!("not an ONNX model: {e}")))?;
        let graph = proto
            .graph
            .as_ref()
            .ok_or_else(|| onnx_err("the model has no graph".into()))?;
        let initializers: std::collections::HashSet<&str> =
            graph.initializer.iter().map(|t| t.name.as_str()).collect();
        let inputs = tensor_specs(path, &graph.input, &|n| initializers.contains(n))?;
        let outputs = tensor_specs(path, &graph.output, &|_| false)?;
        let metadata = parse_metadata(path, &proto)?;
        let clip_frames = gathered_rows(graph, "joint_pos");
        let mut model = framework
            .model_for_proto_model(&proto)
            .map_err(|e| onnx_err(format!("{e:#}")))?;
        for (i, spec) in inputs.iter().enumerate() {
            model
                .set_input_fact(i, f32::fact(&spec.shape).into())
                .map_err(|e| onnx_err(format!("input {}: {e:#}", spec.name)))?;
        }
        let plan = model
            .into_optimized()
            .and_then(|m| m.into_runnable())
            .map_err(|e| onnx_err(format!("tract cannot run it: {e:#}")))?;
        Ok(Self {
            path: path.to_path_buf(),
            inputs,
            outputs,
            metadata,
            clip_frames,
            plan,
        })
    }

    /// Index of the input named `name`.
    pub fn input_index(&self, name: &str) -> Option<usize> {
        self.inputs.iter().position(|s| s.name == name)
    }

    /// Index of the output named `name`.
    pub fn output_index(&self, name: &str) -> Option<usize> {
        self.outputs.iter().position(|s| s.name == name)
    }

    /// Checks that the file has an input or output `name` of exactly `shape`.
    pub fn expect_tensor(
        &self,
        output: bool,
        name: &str,
        shape: &[usize],
    ) -> Result<(), PolicyError> {
        let (list, what) = if output {
            (&self.outputs, "output")
        } else {
            (&self.inputs, "input")
        };
        let names: Vec<&str> = list.iter().map(|s| s.name.as_str()).collect();
        match list.iter().find(|s| s.name == name) {
            None => Err(PolicyError::Shape {
                file: self.path.clone(),
                tensor: name.to_string(),
                message: format!("the file has no {what} of this name (its {what}s: {names:?})"),
            }),
            Some(s) if s.shape != shape => Err(PolicyError::Shape {
                file: self.path.clone(),
                tensor: name.to_string(),
                message: format!("expected shape {shape:?}, the file declares {:?}", s.shape),
            }),
            Some(_) => Ok(()),
        }
    }

    /// Runs the graph on `inputs` (one flat f32 slice per declared input, in order) and
    /// returns every output flattened. A non-finite output is an error naming it.
    pub fn run(&self, inputs: &[&[f32]]) -> Result<Vec<Vec<f32>>, PolicyError> {
        let run_err = |message: String| PolicyError::Inference {
            file: self.path.clone(),
            message,
        };
        if inputs.len() != self.inputs.len() {
            return Err(run_err(format!(
                "{} inputs given, the graph takes {}",
                inputs.len(),
                self.inputs.len()
            )));
        }
        let mut tv: TVec<TValue> = tvec!();
        for (spec, data) in self.inputs.iter().zip(inputs) {
            if data.len() != spec.len() {
                return Err(run_err(format!(
                    "input {}: {} values for shape {:?}",
                    spec.name,
                    data.len(),
                    spec.shape
                )));
            }
            let t = tract_ndarray::ArrayD::from_shape_vec(spec.shape.clone(), data.to_vec())
                .map_err(|e| run_err(e.to_string()))?;
            tv.push(Tensor::from(t).into());
        }
        let out = self.plan.run(tv);
        clear_upper_vector_state();
        let out = out.map_err(|e| run_err(format!("{e:#}")))?;
        let mut result = Vec::with_capacity(out.len());
        for (spec, t) in self.outputs.iter().zip(out.iter()) {
            let view = t
                .to_plain_array_view::<f32>()
                .map_err(|e| run_err(format!("output {}: {e:#}", spec.name)))?;
            let v: Vec<f32> = view.iter().copied().collect();
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(PolicyError::NonFinite {
                    file: self.path.clone(),
                    tensor: spec.name.clone(),
                    index: i,
                });
            }
            result.push(v);
        }
        Ok(result)
    }
}

/// Clears the upper halves of the AVX registers after tract's kernels. Without it the
/// physics that runs next (rapier, compiled for SSE) pays for the dirty upper vector state
/// on every instruction: measured here (AMD EPYC, 2 cores), a rapier G1 step between
/// inferences took 2.3 times as long (373 -> 873 µs).
/// The x86_64 features whose kernels tract may not pick (see [`use_portable_kernels`]).
pub const NON_PORTABLE_X86_FEATURES: &str =
    "-avx,-avx2,-fma,-f16c,-avx512f,-avx512vnni,-avx512fp16,-avxvnni,-amx-int8,-amx-bf16";

/// tract picks its kernels by what the CPU has (AVX-512, AVX2 with FMA, ...) and they round
/// differently; a closed loop amplifies a last-bit difference into a different rollout, so
/// the same seed gave other numbers on another machine. Unless the environment sets
/// `TRACT_CPU_ISA` itself, the policies run on tract's portable kernels, the same on every
/// x86_64 machine. Measured when it was chosen (AMD EPYC, `wbumi policy walk`): 130 µs per
/// policy tick instead of 78 with AVX2/FMA, 2.6 ms per simulated second of the physics' 130.
/// `TRACT_CPU_ISA=+avx` (any value) keeps tract's own choice. Takes effect before tract first
/// looks at the CPU, which is the first policy loaded in the process; other architectures
/// keep tract's choice.
fn use_portable_kernels() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if cfg!(target_arch = "x86_64") && std::env::var_os("TRACT_CPU_ISA").is_none() {
            tract_onnx::prelude::tract_linalg::knobs::TRACT_CPU_ISA
                .set(Some(NON_PORTABLE_X86_FEATURES.to_string()));
        }
    });
}

fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx")]
        unsafe fn zero_upper() {
            std::arch::x86_64::_mm256_zeroupper();
        }
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX (checked above); vzeroupper only clears the upper
            // register halves, which hold no live value between Rust statements.
            unsafe { zero_upper() }
        }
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

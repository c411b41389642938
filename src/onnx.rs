//! An ONNX graph of fixed-shape f32 tensors, run on tract (pure Rust, CPU): what the
//! learned trackers ([`crate::policy`]) and a bring-your-own generator
//! ([`crate::generator::onnx`]) load. Reading checks what every user needs (an ONNX model
//! with a graph, f32 inputs and outputs of fixed shape, runnable by tract) and keeps the
//! file's `metadata_props` for the user to interpret.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tract_onnx::pb::ModelProto;
use tract_onnx::prelude::*;

/// Errors of reading or running an ONNX file; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// The file cannot be read.
    #[error("{file}: {message}")]
    Io {
        /// The file.
        file: PathBuf,
        /// What failed.
        message: String,
    },
    /// The file is not a model tract can run.
    #[error("{file}: {message}")]
    Onnx {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An input or output does not have the shape or type wbumi needs.
    #[error("{file}: tensor {tensor}: {message}")]
    Shape {
        /// The file.
        file: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// What differs.
        message: String,
    },
    /// Inference failed.
    #[error("{file}: inference: {message}")]
    Inference {
        /// The file.
        file: PathBuf,
        /// What failed.
        message: String,
    },
    /// The graph returned a NaN or infinity.
    #[error("{file}: output {tensor}[{index}] is not finite")]
    NonFinite {
        /// The file.
        file: PathBuf,
        /// The output's name.
        tensor: String,
        /// The first non-finite element.
        index: usize,
    },
}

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

/// A loaded, runnable ONNX graph.
pub struct OnnxGraph {
    /// The file it came from.
    pub path: PathBuf,
    /// The graph's inputs, in the order [`OnnxGraph::run`] takes them.
    pub inputs: Vec<TensorSpec>,
    /// The graph's outputs, in the order [`OnnxGraph::run`] returns them.
    pub outputs: Vec<TensorSpec>,
    /// The file's `metadata_props`.
    pub metadata: BTreeMap<String, String>,
    plan: std::sync::Arc<TypedRunnableModel>,
}

impl std::fmt::Debug for OnnxGraph {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxGraph")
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
) -> Result<Vec<TensorSpec>, OnnxError> {
    let mut specs = Vec::new();
    for v in values.iter().filter(|v| !skip(&v.name)) {
        let bad = |message: String| OnnxError::Shape {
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
                        "dimension {i} is not a fixed size ({other:?}); wbumi runs batch-1 graphs of fixed shape"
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

impl OnnxGraph {
    /// Reads, parses and optimizes `path`. Fails, naming the file and what is wrong, when it
    /// is not an ONNX model, has non-f32 or non-fixed inputs or outputs, or cannot be run by
    /// tract.
    pub fn load(path: impl AsRef<Path>) -> Result<(Self, ModelProto), OnnxError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| OnnxError::Io {
            file: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// [`OnnxGraph::load`] from bytes already read (`path` names them in errors); also
    /// returns the parsed file. A panic inside tract on a malformed model is caught and
    /// reported as the file's error.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<(Self, ModelProto), OnnxError> {
        std::panic::catch_unwind(|| Self::from_bytes_unguarded(path, bytes)).unwrap_or_else(|p| {
            let message = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown".into());
            Err(OnnxError::Onnx {
                file: path.to_path_buf(),
                message: format!("tract failed on the model (a malformed graph?): {message}"),
            })
        })
    }

    fn from_bytes_unguarded(path: &Path, bytes: &[u8]) -> Result<(Self, ModelProto), OnnxError> {
        use_portable_kernels();
        let onnx_err = |message: String| OnnxError::Onnx {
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
        let metadata = proto
            .metadata_props
            .iter()
            .map(|e| (e.key.clone(), e.value.clone()))
            .collect();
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
        Ok((
            Self {
                path: path.to_path_buf(),
                inputs,
                outputs,
                metadata,
                plan,
            },
            proto,
        ))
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
    ) -> Result<(), OnnxError> {
        let (list, what) = if output {
            (&self.outputs, "output")
        } else {
            (&self.inputs, "input")
        };
        let names: Vec<&str> = list.iter().map(|s| s.name.as_str()).collect();
        match list.iter().find(|s| s.name == name) {
            None => Err(OnnxError::Shape {
                file: self.path.clone(),
                tensor: name.to_string(),
                message: format!("the file has no {what} of this name (its {what}s: {names:?})"),
            }),
            Some(s) if s.shape != shape => Err(OnnxError::Shape {
                file: self.path.clone(),
                tensor: name.to_string(),
                message: format!("expected shape {shape:?}, the file declares {:?}", s.shape),
            }),
            Some(_) => Ok(()),
        }
    }

    /// Runs the graph on `inputs` (one flat f32 slice per declared input, in order) and
    /// returns every output flattened. A non-finite output is an error naming it.
    pub fn run(&self, inputs: &[&[f32]]) -> Result<Vec<Vec<f32>>, OnnxError> {
        let run_err = |message: String| OnnxError::Inference {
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
                return Err(OnnxError::NonFinite {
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

/// The x86_64 features whose kernels tract may not pick (see [`use_portable_kernels`]).
pub const NON_PORTABLE_X86_FEATURES: &str =
    "-avx,-avx2,-fma,-f16c,-avx512f,-avx512vnni,-avx512fp16,-avxvnni,-amx-int8,-amx-bf16";

/// tract picks its kernels by what the CPU has (AVX-512, AVX2 with FMA, ...) and they round
/// differently; a closed loop amplifies a last-bit difference into a different rollout, so
/// the same seed gave other numbers on another machine. Unless the environment sets
/// `TRACT_CPU_ISA` itself, graphs run on tract's portable kernels, the same on every x86_64
/// machine. Measured when it was chosen (AMD EPYC, `wbumi policy walk`): 130 µs per policy
/// tick instead of 78 with AVX2/FMA, 2.6 ms per simulated second of the physics' 130.
/// `TRACT_CPU_ISA=+avx` (any value) keeps tract's own choice. Takes effect before tract first
/// looks at the CPU, which is the first graph loaded in the process; other architectures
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

/// Clears the upper halves of the AVX registers after tract's kernels. Without it the
/// physics that runs next (rapier, compiled for SSE) pays for the dirty upper vector state
/// on every instruction: measured here (AMD EPYC, 2 cores), a rapier G1 step between
/// inferences took 2.3 times as long (373 -> 873 µs).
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

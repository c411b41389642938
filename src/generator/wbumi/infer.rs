//! Streaming inference: per primitive, the history is kept fixed and the future integrated
//! from seeded Gaussian noise with 8 uniform Euler steps of the learned velocity field; the
//! second primitive takes the last H frames of the first as its history and the EE window
//! advanced by F frames, in its own anchored frame.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::data::Standardizer;
use super::data::{
    context_rows, encode_oracle, history_ankles_and_contacts, OracleMode, ALIGNED, CONTEXT,
};
use super::guidance::{guide_rows, guide_rows_whole_body, ArmChains};
use super::onnx::OnnxVelocityField;
use super::repr::{decode_body, encode_body, encode_ee, Anchor, BODY_DIM};
use super::sampler::Sampler;
use super::sampling::{integrate, smoothing_matrix, GuidanceBody, Guide, SamplingSettings};
use super::train::{history_mask, load, Checkpoint};
use crate::generator::{
    EeFrame, Generator, GeneratorError, GeneratorInput, GeneratorOutput, HISTORY, LOOK_AHEAD,
    PRIMITIVE, PRIMITIVES_PER_REPLAN,
};
use crate::ik::{IkError, IkSolver, IkWeights};
use crate::robot::{g1_frames, Configuration, RobotModel};

pub use super::sampling::ODE_STEPS;

/// The folder of the shipped checkpoint (`models/generator/small`).
pub fn default_checkpoint_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/generator/small")
}

/// The velocity field a [`WbumiGenerator`] integrates.
enum Field {
    /// The native DiT in its sampling form (the checkpoint's DiT at the Euler grid's times).
    Native(Box<Sampler>),
    /// A bring-your-own ONNX file.
    Onnx(Box<OnnxVelocityField>),
}

/// The learned WB-UMI generator.
pub struct WbumiGenerator {
    field: Field,
    /// The native checkpoint's figures (none for an ONNX file).
    checkpoint: Option<Checkpoint>,
    standardizer: Standardizer,
    oracle: bool,
    sampling: SamplingSettings,
    robot: RobotModel,
    ankles: [usize; 2],
    /// The arms EE guidance moves (none on a robot without two 7-dof arms: no guidance).
    arms: Option<ArmChains>,
    /// Whether the look-ahead context is given (false: the no-look-ahead variant, the
    /// look-ahead tokens set to their mean as in look-ahead dropout during training).
    pub look_ahead: bool,
    name: String,
}

impl WbumiGenerator {
    /// Loads the checkpoint folder, or the velocity-field ONNX file (a `.onnx` path, see
    /// [`super::onnx`]), at `path` for `robot`.
    pub fn load(path: &Path, robot: &RobotModel, look_ahead: bool) -> Result<Self, GeneratorError> {
        let (field, checkpoint, standardizer, oracle, sampling) =
            if path.extension().is_some_and(|e| e == "onnx") {
                let f = OnnxVelocityField::load(path)
                    .map_err(|e| GeneratorError::Input(format!("WB-UMI velocity field: {e}")))?;
                let (st, oracle, sampling) = (f.standardizer.clone(), f.oracle, f.sampling);
                (Field::Onnx(Box::new(f)), None, st, oracle, sampling)
            } else {
                let (model, c) = load(path).map_err(|e| {
                    GeneratorError::Input(format!("WB-UMI checkpoint {}: {e}", path.display()))
                })?;
                let sampler = Sampler::new(&model, c.sampling.euler_steps).map_err(Self::err)?;
                let (st, oracle, sampling) =
                    (c.standardizer.clone(), c.options.config.oracle, c.sampling);
                (
                    Field::Native(Box::new(sampler)),
                    Some(c),
                    st,
                    oracle,
                    sampling,
                )
            };
        let link = |n: &str| {
            robot
                .link_index(n)
                .ok_or_else(|| GeneratorError::Input(format!("model has no frame {n}")))
        };
        Ok(Self {
            field,
            checkpoint,
            standardizer,
            oracle,
            sampling,
            robot: robot.clone(),
            ankles: [link(g1_frames::LEFT_ANKLE)?, link(g1_frames::RIGHT_ANKLE)?],
            arms: ArmChains::g1(robot),
            look_ahead,
            name: if look_ahead {
                "wbumi".into()
            } else {
                "wbumi-no-lookahead".into()
            },
        })
    }

    /// The native checkpoint's figures (none for an ONNX velocity field).
    pub fn checkpoint(&self) -> Option<&Checkpoint> {
        self.checkpoint.as_ref()
    }

    /// How primitives are integrated.
    pub fn sampling(&self) -> SamplingSettings {
        self.sampling
    }

    fn err(e: candle_core::Error) -> GeneratorError {
        GeneratorError::Input(format!("WB-UMI model: {e}"))
    }

    /// One primitive: `history` (H frames), `ee` (H + F + K frames from the first history
    /// frame); returns the F future frames.
    pub fn primitive(
        &self,
        history: &[Configuration],
        ee: &[EeFrame],
        seed: u64,
    ) -> Result<Vec<Configuration>, GeneratorError> {
        self.primitive_with_oracle(history, ee, None, seed)
    }

    /// Whether the checkpoint takes the oracle root / feet conditions.
    pub fn has_oracle_inputs(&self) -> bool {
        self.oracle
    }

    /// [`Self::primitive`] with the oracle conditions (offline evaluation): `oracle` holds
    /// the ground-truth root and joints and the ankle positions (world) of the same H + F + K
    /// frames as `ee`, and the conditions to give.
    pub fn primitive_with_oracle(
        &self,
        history: &[Configuration],
        ee: &[EeFrame],
        oracle: Option<(&[Configuration], &[[Vector3<f64>; 2]], OracleMode)>,
        seed: u64,
    ) -> Result<Vec<Configuration>, GeneratorError> {
        if oracle.is_some_and(|o| o.2 != OracleMode::None) && !self.has_oracle_inputs() {
            return Err(GeneratorError::Input(
                "this checkpoint was trained without oracle inputs".into(),
            ));
        }
        let st = &self.standardizer;
        let dev = Device::Cpu;
        let anchor = Anchor::of(&history[0].base);
        // history contacts from FK (ankle height and speed at 30 Hz)
        let (_, contacts) = history_ankles_and_contacts(&self.robot, self.ankles, history);
        let body = encode_body(history, &contacts, None, &anchor);
        let hands: Vec<[Isometry3<f64>; 2]> = ee.iter().map(|e| [e.left, e.right]).collect();
        let ee_all = encode_ee(&hands, &hands[0], None, &anchor);
        let ee_rows = context_rows(&ee_all);
        let (oracle_rows, mode) = match oracle {
            Some((frames, ankles, mode)) if mode != OracleMode::None => {
                (context_rows(&encode_oracle(frames, ankles, &anchor)), mode)
            }
            _ => (Vec::new(), OracleMode::None),
        };
        let cd = if self.oracle {
            super::data::COND_DIM_ORACLE
        } else {
            super::repr::EE_DIM
        };
        let mut ctx = st.condition(&ee_rows, &oracle_rows, mode, self.oracle);
        if !self.look_ahead {
            for v in &mut ctx[ALIGNED * cd..] {
                *v = 0.0;
            }
        }
        let ee_t = Tensor::from_vec(ctx[..ALIGNED * cd].to_vec(), (ALIGNED, cd), &dev)
            .map_err(Self::err)?;
        let ctx_t = Tensor::from_vec(ctx, (CONTEXT, cd), &dev).map_err(Self::err)?;
        let hist_t =
            Tensor::from_vec(st.body(&body), (HISTORY, BODY_DIM), &dev).map_err(Self::err)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nf = ALIGNED - HISTORY;
        let noise: Vec<f32> = (0..nf * BODY_DIM)
            .map(|_| Distribution::<f64>::sample(&StandardNormal, &mut rng) as f32)
            .collect();
        let z_f = Tensor::from_vec(noise, (nf, BODY_DIM), &dev).map_err(Self::err)?;
        let mask = history_mask(1, &dev)
            .and_then(|m| Ok(m.get(0)?))
            .map_err(|e| GeneratorError::Input(e.to_string()))?;
        // EE guidance toward the targets of the F frames (their world hand poses)
        let targets = guidance_targets(
            &hands[..HISTORY + nf],
            self.sampling.guidance_smoothing_frames,
        );
        let mut solver = match (self.sampling.guidance_body, self.sampling.ee_guidance > 0.0) {
            (GuidanceBody::WholeBody, true) => Some(
                IkSolver::new(
                    &self.robot,
                    history[HISTORY - 1].q.clone(),
                    IkWeights::default(),
                )
                .map_err(|e| GeneratorError::Input(format!("whole-body guidance: {e}")))?,
            ),
            _ => None,
        };
        let mut guide_fn = |x_hat: Tensor, _k: usize| -> candle_core::Result<Tensor> {
            let mut rows = st.unbody(&x_hat.flatten_all()?.to_vec1::<f32>()?);
            self.guide(
                solver.as_mut(),
                &mut rows,
                &anchor,
                &targets,
                &history[HISTORY - 1],
            )
            .map_err(|e| candle_core::Error::Msg(format!("whole-body guidance: {e}")))?;
            Tensor::from_vec(st.body(&rows), (nf, BODY_DIM), &Device::Cpu)
        };
        let guide: Option<Guide<'_>> = (self.sampling.ee_guidance > 0.0).then_some(&mut guide_fn);
        let z_f = match &self.field {
            Field::Native(sampler) => {
                // the cross-attention keys and values and the condition's input projection
                // are the same for all Euler steps of the primitive
                let prep = sampler.prepare(&ee_t, &mask, &ctx_t).map_err(Self::err)?;
                integrate(
                    &self.sampling,
                    &hist_t,
                    z_f,
                    &mut |z, k| sampler.velocity(&prep, z, k),
                    guide,
                )
            }
            Field::Onnx(f) => {
                let flat = |t: &Tensor| t.flatten_all().and_then(|t| t.to_vec1::<f32>());
                let (cond, m, c) = (
                    flat(&ee_t).map_err(Self::err)?,
                    flat(&mask).map_err(Self::err)?,
                    flat(&ctx_t).map_err(Self::err)?,
                );
                let steps = self.sampling.euler_steps;
                let mut failure = None;
                let mut velocity = |z: &Tensor, k: usize| {
                    let tau = k as f32 / steps as f32;
                    match f.velocity(&flat(z)?, &cond, &m, &c, tau) {
                        Ok(v) => Tensor::from_vec(v, (ALIGNED, BODY_DIM), &Device::Cpu),
                        Err(e) => {
                            let message = e.to_string();
                            failure = Some(e);
                            Err(candle_core::Error::Msg(message))
                        }
                    }
                };
                let r = integrate(&self.sampling, &hist_t, z_f, &mut velocity, guide);
                if let Some(e) = failure {
                    return Err(GeneratorError::Input(format!("WB-UMI velocity field: {e}")));
                }
                r
            }
        }
        .map_err(Self::err)?;
        let flat: Vec<f32> = z_f
            .flatten_all()
            .and_then(|t| t.to_vec1())
            .map_err(Self::err)?;
        if let Some(i) = flat.iter().position(|v| !v.is_finite()) {
            return Err(GeneratorError::NonFinite {
                name: self.name.clone(),
                frame: i / BODY_DIM,
            });
        }
        let rows = st.unbody(&flat);
        Ok(decode_body(&rows, &anchor)
            .into_iter()
            .map(|(c, _)| c)
            .collect())
    }

    /// One Euler step's EE guidance on raw body rows (`guidance_iterations` steps toward
    /// `targets`): whole-body with `solver`, else of the arms; `last` is the history's last
    /// frame.
    fn guide(
        &self,
        mut solver: Option<&mut IkSolver>,
        rows: &mut [[f64; BODY_DIM]],
        anchor: &Anchor,
        targets: &[[Isometry3<f64>; 2]],
        last: &Configuration,
    ) -> Result<(), IkError> {
        let gain = self.sampling.ee_guidance;
        for _ in 0..self.sampling.guidance_iterations {
            match (solver.as_deref_mut(), &self.arms) {
                (Some(solver), _) => {
                    guide_rows_whole_body(&self.robot, solver, rows, anchor, targets, last, gain)?
                }
                (None, Some(arms)) => {
                    guide_rows(&self.robot, arms, rows, anchor, targets, &last.q, gain)
                }
                (None, None) => break,
            }
        }
        Ok(())
    }
}

impl Generator for WbumiGenerator {
    fn name(&self) -> &str {
        &self.name
    }

    fn generate(&mut self, input: &GeneratorInput<'_>) -> Result<GeneratorOutput, GeneratorError> {
        input.validate()?;
        let clock = Instant::now();
        let window = HISTORY + PRIMITIVE + LOOK_AHEAD;
        let ee_at = |start: usize| -> Vec<EeFrame> {
            (start..start + window)
                .map(|i| input.ee_targets[i.min(input.ee_targets.len() - 1)])
                .collect()
        };
        let mut primitives = Vec::with_capacity(PRIMITIVES_PER_REPLAN);
        let mut history: Vec<Configuration> = input.history.to_vec();
        for p in 0..PRIMITIVES_PER_REPLAN {
            let prim = self.primitive(
                &history,
                &ee_at(p * PRIMITIVE),
                input.seed.wrapping_add(p as u64),
            )?;
            let mut all = history.clone();
            all.extend(prim.iter().cloned());
            history = all[all.len() - HISTORY..].to_vec();
            primitives.push(prim);
        }
        Ok(GeneratorOutput {
            primitives,
            wall_s: clock.elapsed().as_secs_f64(),
        })
    }
}

/// The hand targets EE guidance pulls the F future frames toward: the aligned EE condition
/// (`aligned`, H history and F future frames), its positions smoothed by the local-linear
/// Gaussian fit of the clean estimate over the window (σ = `sigma` frames; 0: as given), so
/// that frame-to-frame noise in the targets does not reach the hands. Orientations as given.
fn guidance_targets(aligned: &[[Isometry3<f64>; 2]], sigma: f64) -> Vec<[Isometry3<f64>; 2]> {
    let future = aligned[HISTORY..].to_vec();
    if sigma <= 0.0 {
        return future;
    }
    let n = aligned.len();
    let m = smoothing_matrix(n, sigma);
    future
        .iter()
        .enumerate()
        .map(|(i, t)| {
            [0, 1].map(|h| {
                let p: nalgebra::Vector3<f64> = (0..n)
                    .map(|j| m[i * n + j] * aligned[j][h].translation.vector)
                    .sum();
                Isometry3::from_parts(p.into(), t[h].rotation)
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::wbumi::model::DitConfig;
    use crate::robot::{load_g1, standing::standing_configuration};

    #[test]
    fn guidance_targets_are_the_future_frames_with_their_noise_smoothed_away() {
        let n = HISTORY + 32;
        // a straight reach with a 4 mm frame-to-frame alternation on top
        let aligned: Vec<[Isometry3<f64>; 2]> = (0..n)
            .map(|i| {
                let wobble = if i % 2 == 0 { 0.004 } else { -0.004 };
                let p = |y: f64| Isometry3::translation(0.3 + 0.01 * i as f64, y, 0.8 + wobble);
                [p(0.2), p(-0.2)]
            })
            .collect();
        let raw = guidance_targets(&aligned, 0.0);
        assert_eq!(raw.len(), 32);
        assert_eq!(raw[0][1], aligned[HISTORY][1]);
        let smooth = guidance_targets(&aligned, 1.0);
        for (i, t) in smooth.iter().enumerate().skip(2).take(26) {
            let p = t[1].translation.vector;
            assert!(
                (p.x - (0.3 + 0.01 * (HISTORY + i) as f64)).abs() < 1e-9,
                "the trend is kept"
            );
            assert!(
                (p.z - 0.8).abs() < 0.001,
                "frame {i}: the alternation stays ({} m)",
                p.z
            );
        }
    }

    #[test]
    fn generates_two_seeded_primitives_of_f_frames() {
        let (model, table) = load_g1().unwrap();
        let dir = std::env::temp_dir().join(format!("wbumi-infer-{}", std::process::id()));
        let cfg = DitConfig {
            depth: 1,
            width: 32,
            heads: 2,
            ..DitConfig::small()
        };
        super::super::train::write_untrained(&cfg, &dir).unwrap();
        let mut g = WbumiGenerator::load(&dir, &model, true).unwrap();
        let stand = standing_configuration(&model, &table);
        let fk = model.forward_kinematics(&stand);
        let lh = model.link_index(g1_frames::LEFT_HAND).unwrap();
        let rh = model.link_index(g1_frames::RIGHT_HAND).unwrap();
        let history = vec![stand.clone(); HISTORY];
        let ee = vec![
            EeFrame {
                left: fk.poses[lh],
                right: fk.poses[rh]
            };
            HISTORY + 2 * PRIMITIVE + LOOK_AHEAD
        ];
        let input = GeneratorInput {
            history: &history,
            ee_targets: &ee,
            support: None,
            time_s: 0.0,
            seed: 5,
        };
        let a = g.generate(&input).unwrap();
        assert_eq!(a.primitives.len(), 2);
        assert!(a.primitives.iter().all(|p| p.len() == PRIMITIVE));
        assert!(a
            .primitives
            .iter()
            .flatten()
            .all(|c| c.q.iter().all(|v| v.is_finite())));
        let b = g.generate(&input).unwrap();
        assert_eq!(
            a.primitives[1][31].q, b.primitives[1][31].q,
            "same seed, same motion"
        );
        let c = g.generate(&GeneratorInput { seed: 6, ..input }).unwrap();
        assert_ne!(
            a.primitives[0][0].q, c.primitives[0][0].q,
            "another seed, other noise"
        );
        // a missing checkpoint is an error naming the folder, not a panic
        let e = WbumiGenerator::load(&dir.join("nope"), &model, true)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("nope"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}

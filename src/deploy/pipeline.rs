//! The deployment's reference pipeline: the EE planner (the DP stand-in) observes and
//! replans, the generator is called at each replanning boundary on the history (measured
//! state mixed in with feedback) and the EE window, and its generation is merged into the
//! reference stream once its latency is over.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use super::{EePlanner, ReferenceSource, ReferenceStream, RolloutFailure, Variant};
use crate::generator::ik_reference::IkGenerator;
use crate::generator::{
    EeFrame, Generator, GeneratorInput, SupportSchedule, FPS, HISTORY, LOOK_AHEAD, PRIMITIVE,
};
use crate::interface::MeasuredState;
use crate::robot::{Configuration, RobotModel};

/// Mixes measured joints and base tilt into a reference history frame (eq.
/// `eq:deployment-feedback`): joints and roll/pitch measured, root position and yaw reference
/// (the paper's mask); with `root`, the root position and yaw measured too.
pub fn feedback_frame(
    reference: &Configuration,
    measured: &Configuration,
    root: bool,
) -> Configuration {
    if root {
        return measured.clone();
    }
    let yaw_ref = reference.base.rotation.euler_angles().2;
    let yaw_meas = measured.base.rotation.euler_angles().2;
    let tilt = UnitQuaternion::from_euler_angles(0.0, 0.0, -yaw_meas) * measured.base.rotation;
    let rotation = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_ref) * tilt;
    Configuration {
        base: Isometry3::from_parts(reference.base.translation, rotation),
        q: measured.q.clone(),
    }
}

/// A generation waiting out its latency.
struct PendingGeneration {
    available_s: f64,
    first_frame: i64,
    frames: Vec<Configuration>,
}

/// The whole-body generator a reference source calls at each replanning boundary (none for
/// the direct-EE IK and the replay).
pub(super) fn make_generator(
    model: &RobotModel,
    variant: &Variant,
    initial: &Configuration,
) -> Result<Option<Box<dyn Generator>>, RolloutFailure> {
    Ok(match variant.source {
        ReferenceSource::Ik => Some(Box::new(
            IkGenerator::new(model, initial.q.clone()).map_err(RolloutFailure::generator)?,
        )),
        ReferenceSource::Wbumi { look_ahead } => Some(Box::new(
            crate::generator::wbumi::WbumiGenerator::load(
                &variant.checkpoint_dir(),
                model,
                look_ahead,
            )
            .map_err(RolloutFailure::generator)?,
        )),
        ReferenceSource::DirectEe | ReferenceSource::Replay => None,
    })
}

/// The deployment's reference pipeline: the EE planner (the DP stand-in), the generator
/// called at each replanning boundary, and the reference stream its generations are merged
/// into after their latency.
pub(super) struct Pipeline {
    pub(super) planner: EePlanner,
    support: SupportSchedule,
    generator: Option<Box<dyn Generator>>,
    pub(super) stream: ReferenceStream,
    /// Frame n -> measured at frame n.
    pub(super) measured_frames: Vec<Configuration>,
    /// Frame n -> the EE target issued at frame n.
    ee_log: Vec<EeFrame>,
    pending: Option<PendingGeneration>,
    next_boundary: i64,
    /// The look-ahead samples of the last generator call.
    pub(super) look_ahead: Vec<[Vector3<f64>; 2]>,
    /// The generator calls' wall time so far (s).
    pub(super) gen_wall: f64,
    /// A latency spike not yet taken: from this time (s) on, the next generator call's
    /// output arrives after this factor times its latency.
    pub(super) latency_spike: Option<(f64, f64)>,
}

impl Pipeline {
    /// A pipeline whose reference holds `initial` until the first generation is in.
    pub(super) fn new(
        planner: EePlanner,
        support: SupportSchedule,
        generator: Option<Box<dyn Generator>>,
        initial: &Configuration,
    ) -> Self {
        Self {
            planner,
            support,
            generator,
            stream: ReferenceStream::holding(initial, -(HISTORY as i64), (2 * PRIMITIVE) as i64),
            measured_frames: Vec::new(),
            ee_log: Vec::new(),
            pending: None,
            next_boundary: 0,
            look_ahead: Vec::new(),
            gen_wall: 0.0,
            latency_spike: None,
        }
    }

    /// Brings the pipeline to the control tick at `t`: the planner observes and replans,
    /// the frames passed are logged, the generator is called at a boundary, a generation
    /// whose latency is over is merged. Returns the wall time (s) of the generator call made
    /// at this tick, if one was.
    pub(super) fn advance(
        &mut self,
        t: f64,
        measured: &MeasuredState,
        model: &RobotModel,
        hands: [usize; 2],
        variant: &Variant,
        seed: u64,
    ) -> Result<Option<f64>, RolloutFailure> {
        // the DP stand-in observes the hands from the measured state (10 Hz)
        if self.planner.observation_due(t) {
            let fk = model.forward_kinematics(&measured.config);
            self.planner
                .observe(t, [fk.poses[hands[0]], fk.poses[hands[1]]]);
        }
        self.planner.update(t);
        // frames passed since the last tick
        let frame_now = (t * FPS + 1e-9).floor() as i64;
        while (self.measured_frames.len() as i64) <= frame_now {
            let n = self.measured_frames.len() as f64;
            self.measured_frames.push(measured.config.clone());
            self.ee_log.push(self.planner.target(n / FPS));
        }
        // replanning boundary: call the generator on the state of that frame
        let mut call_wall_s = None;
        if let Some(generator) = self.generator.as_mut() {
            if frame_now >= self.next_boundary {
                let replan = Replan {
                    boundary: self.next_boundary,
                    frame_now,
                    stream: &self.stream,
                    measured_frames: &self.measured_frames,
                    ee_log: &self.ee_log,
                    planner: &self.planner,
                    support: &self.support,
                };
                let (mut generation, samples, wall_s) =
                    replan.generate(generator.as_mut(), variant, seed)?;
                if let Some((at, factor)) = self.latency_spike {
                    if t + 1e-9 >= at {
                        let issued = self.next_boundary as f64 / FPS;
                        generation.available_s =
                            issued + (generation.available_s - issued) * factor;
                        self.latency_spike = None;
                    }
                }
                self.gen_wall += wall_s;
                call_wall_s = Some(wall_s);
                self.pending = Some(generation);
                self.look_ahead = samples;
                self.next_boundary += PRIMITIVE as i64;
            }
        }
        if self
            .pending
            .as_ref()
            .is_some_and(|p| p.available_s <= t + 1e-9)
        {
            let p = self.pending.take().expect("checked");
            // the first frame not yet reached by playback
            let first_exec = (t * FPS).floor() as i64 + 1;
            self.stream
                .merge(p.first_frame, &p.frames, first_exec, variant.blend_frames);
        }
        Ok(call_wall_s)
    }
}

/// What a replanning boundary's generator call reads: the reference so far, the measured
/// frames, the EE targets issued and planned, the support schedule.
struct Replan<'a> {
    boundary: i64,
    frame_now: i64,
    stream: &'a ReferenceStream,
    measured_frames: &'a [Configuration],
    ee_log: &'a [EeFrame],
    planner: &'a EePlanner,
    support: &'a SupportSchedule,
}

impl Replan<'_> {
    /// Calls the generator on the state of the boundary frame: the generation (available
    /// after the variant's latency, or the call's own), the look-ahead samples shown, and
    /// the call's wall time (s).
    fn generate(
        &self,
        generator: &mut dyn Generator,
        variant: &Variant,
        seed: u64,
    ) -> Result<(PendingGeneration, Vec<[Vector3<f64>; 2]>, f64), RolloutFailure> {
        let nb = self.boundary;
        let history: Vec<Configuration> = (nb - HISTORY as i64 + 1..=nb)
            .map(|j| {
                let r = self.stream.frame(j).clone();
                if variant.feedback {
                    let m = &self.measured_frames[j.max(0) as usize];
                    feedback_frame(&r, m, variant.feedback_root)
                } else {
                    r
                }
            })
            .collect();
        // H + 2F + K frames: the second primitive's window is advanced by F
        let ee: Vec<EeFrame> = (nb - HISTORY as i64 + 1..=nb + (2 * PRIMITIVE + LOOK_AHEAD) as i64)
            .map(|j| {
                if j <= self.frame_now {
                    self.ee_log[j.max(0) as usize]
                } else {
                    self.planner.target(j as f64 / FPS)
                }
            })
            .collect();
        let look_ahead = (0..LOOK_AHEAD / crate::generator::LOOK_AHEAD_STRIDE)
            .map(|k| {
                let e = &ee[HISTORY + PRIMITIVE + k * crate::generator::LOOK_AHEAD_STRIDE];
                [e.left.translation.vector, e.right.translation.vector]
            })
            .collect();
        let input = GeneratorInput {
            history: &history,
            ee_targets: &ee,
            support: Some(self.support),
            time_s: nb as f64 / FPS,
            seed: seed ^ (nb as u64).wrapping_mul(0x2545_f491_4f6c_dd1d),
        };
        let out = generator
            .generate(&input)
            .map_err(|e| RolloutFailure::generator(format!("generator at frame {nb}: {e}")))?;
        let latency = variant.latency_s.unwrap_or(out.wall_s);
        let generation = PendingGeneration {
            available_s: nb as f64 / FPS + latency,
            first_frame: nb + 1,
            frames: out.primitives.into_iter().flatten().collect(),
        };
        Ok((generation, look_ahead, out.wall_s))
    }
}

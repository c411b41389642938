//! Rerun recordings (`.rrd`), behind the `rerun` cargo feature.
//!
//! Entities, on the `sim_time` timeline:
//! - `world/robot/<link>`: the executed robot, one transform per link and tick, with the
//!   model's primitive shapes logged once (static) as children;
//! - `world/reference/<link>`: the reference ("ghost") robot, translucent;
//! - `world/contacts`: robot-ground contact points, radius growing with the normal force;
//! - `plots/...`: pelvis height, tilt, root-relative MPJPE, and `q` vs `q_ref` of the left
//!   ankle roll and knee (the paper's reference-vs-execution plot).

use std::path::Path;

use super::mcap::LogError;
use crate::deploy::episode::TickRecord;
use crate::robot::{Geometry, RobotModel};

/// Writes the ticks of an episode to a Rerun `.rrd` file.
pub struct RerunRecorder {
    rec: rerun::RecordingStream,
    model: RobotModel,
    file: String,
    plotted: Vec<(usize, String)>,
}

fn err(file: &str, e: impl std::fmt::Display) -> LogError {
    LogError::Mcap {
        file: file.to_string(),
        message: format!("rerun: {e}"),
    }
}

fn pose_transform(p: &nalgebra::Isometry3<f64>) -> rerun::Transform3D {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    rerun::Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

/// The default layout: the 3D scene (robot, ghost, objects, EE targets) beside the error
/// and joint plots, the time panel expanded on `sim_time`.
pub fn default_blueprint() -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{
        Blueprint, Horizontal, Spatial3DView, TimePanel, TimeSeriesView, Vertical,
    };
    let plot = |name: &str, origin: &str| TimeSeriesView::new(name).with_origin(origin);
    Blueprint::new(
        Horizontal::new([
            Spatial3DView::new("scene").with_origin("world").into(),
            Vertical::new([
                plot("EE position error (cm)", "plots/ee_position_error_cm").into(),
                plot("pelvis height (m)", "plots/pelvis_height_m").into(),
                plot("tilt (deg)", "plots/tilt_deg").into(),
                plot("left knee q vs q_ref (rad)", "plots/left_knee_joint").into(),
                plot(
                    "left ankle roll q vs q_ref (rad)",
                    "plots/left_ankle_roll_joint",
                )
                .into(),
            ])
            .into(),
        ])
        .with_column_shares([3.0, 2.0]),
    )
    .with_time_panel(TimePanel::new().with_timeline("sim_time"))
}

/// A stream with [`default_blueprint`] as its layout. For a file (`compact`), each entity's
/// rows are batched into few large chunks (a whole recording in one chunk per entity where it
/// fits 8 MiB) instead of one every 200 ms of wall time; a live viewer keeps Rerun's default.
fn builder(compact: bool) -> rerun::RecordingStreamBuilder {
    let mut batching = rerun::log::ChunkBatcherConfig::DEFAULT;
    if compact {
        batching.flush_tick = std::time::Duration::MAX;
        batching.flush_num_bytes = 8 << 20;
    }
    rerun::RecordingStreamBuilder::new("wbumi")
        .batcher_config(batching)
        .with_default_blueprint(default_blueprint())
}

impl RerunRecorder {
    /// Creates the file and logs the robot's and the ghost's shapes.
    pub fn create(path: &Path, model: &RobotModel) -> Result<Self, LogError> {
        let file = path.display().to_string();
        if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).map_err(|source| LogError::Io {
                file: file.clone(),
                source,
            })?;
        }
        let rec = builder(true).save(path).map_err(|e| err(&file, e))?;
        Self::from_stream(rec, file, model)
    }

    /// Spawns a Rerun viewer (the `rerun` executable on PATH) and streams to it.
    pub fn spawn(model: &RobotModel) -> Result<Self, LogError> {
        let file = "<rerun viewer>".to_string();
        let rec = builder(false).spawn().map_err(|e| err(&file, e))?;
        Self::from_stream(rec, file, model)
    }

    fn from_stream(
        rec: rerun::RecordingStream,
        file: String,
        model: &RobotModel,
    ) -> Result<Self, LogError> {
        for (prefix, alpha) in [("world/robot", 255u8), ("world/reference", 70u8)] {
            for link in &model.links {
                for (i, shape) in link.visuals.iter().enumerate() {
                    let entity = format!("{prefix}/{}/shape_{i}", link.name);
                    let rgba = shape.rgba.unwrap_or([0.6, 0.6, 0.6, 1.0]);
                    let color = if prefix.ends_with("reference") {
                        rerun::Color::from_unmultiplied_rgba(80, 160, 255, alpha)
                    } else {
                        rerun::Color::from_unmultiplied_rgba(
                            (rgba[0] * 255.0) as u8,
                            (rgba[1] * 255.0) as u8,
                            (rgba[2] * 255.0) as u8,
                            alpha,
                        )
                    };
                    rec.log_static(entity.as_str(), &pose_transform(&shape.origin))
                        .map_err(|e| err(&file, e))?;
                    let r = match &shape.geometry {
                        Geometry::Box { half_extents: h } => rec.log_static(
                            entity.as_str(),
                            &rerun::Boxes3D::from_half_sizes([[
                                h.x as f32, h.y as f32, h.z as f32,
                            ]])
                            .with_colors([color]),
                        ),
                        Geometry::Sphere { radius } => rec.log_static(
                            entity.as_str(),
                            &rerun::Ellipsoids3D::from_radii([*radius as f32]).with_colors([color]),
                        ),
                        Geometry::Capsule { radius, length } => rec.log_static(
                            entity.as_str(),
                            &rerun::Capsules3D::from_lengths_and_radii(
                                [*length as f32],
                                [*radius as f32],
                            )
                            .with_translations([[0.0, 0.0, -(*length as f32) / 2.0]])
                            .with_colors([color]),
                        ),
                        Geometry::Cylinder { radius, length } => rec.log_static(
                            entity.as_str(),
                            &rerun::Cylinders3D::from_lengths_and_radii(
                                [*length as f32],
                                [*radius as f32],
                            )
                            .with_colors([color]),
                        ),
                        Geometry::Mesh { .. } => Ok(()),
                    };
                    r.map_err(|e| err(&file, e))?;
                }
            }
        }
        let plotted = ["left_ankle_roll_joint", "left_knee_joint"]
            .iter()
            .filter_map(|n| model.dof_index(n).map(|d| (d, n.to_string())))
            .collect();
        Ok(Self {
            rec,
            model: model.clone(),
            file,
            plotted,
        })
    }

    /// Records one control tick.
    pub fn record(&mut self, tick: &TickRecord<'_>) -> Result<(), LogError> {
        let f = &self.file;
        self.rec.set_duration_secs("sim_time", tick.measured.time);
        for (prefix, cfg) in [
            ("world/robot", &tick.measured.config),
            ("world/reference", &tick.reference.config),
        ] {
            let fk = self.model.forward_kinematics(cfg);
            for (link, pose) in self.model.links.iter().zip(&fk.poses) {
                self.rec
                    .log(format!("{prefix}/{}", link.name), &pose_transform(pose))
                    .map_err(|e| err(f, e))?;
            }
        }
        let pts: Vec<[f32; 3]> = tick
            .contacts
            .iter()
            .map(|c| {
                [
                    c.position.x as f32,
                    c.position.y as f32,
                    c.position.z as f32,
                ]
            })
            .collect();
        let radii: Vec<f32> = tick
            .contacts
            .iter()
            .map(|c| 0.005 + (c.normal_force_n as f32 / 2000.0).min(0.03))
            .collect();
        self.rec
            .log(
                "world/contacts",
                &rerun::Points3D::new(pts).with_radii(radii),
            )
            .map_err(|e| err(f, e))?;
        let base = tick.measured.config.base;
        let tilt = (base.rotation * nalgebra::Vector3::z())
            .z
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        self.rec
            .log(
                "plots/pelvis_height_m",
                &rerun::Scalars::single(base.translation.vector.z),
            )
            .map_err(|e| err(f, e))?;
        self.rec
            .log("plots/tilt_deg", &rerun::Scalars::single(tilt))
            .map_err(|e| err(f, e))?;
        for (d, name) in &self.plotted {
            self.rec
                .log(
                    format!("plots/{name}/q"),
                    &rerun::Scalars::single(tick.measured.config.q[*d]),
                )
                .map_err(|e| err(f, e))?;
            self.rec
                .log(
                    format!("plots/{name}/q_ref"),
                    &rerun::Scalars::single(tick.reference.config.q[*d]),
                )
                .map_err(|e| err(f, e))?;
        }
        Ok(())
    }

    /// Logs the scene objects' shapes once (static), as `world/objects/<name>`.
    pub fn log_scene(&mut self, scenario: &crate::scenario::Scenario) -> Result<(), LogError> {
        let f = &self.file;
        for o in &scenario.objects {
            let entity = format!("world/objects/{}/shape", o.name);
            let c = o.color;
            let color = rerun::Color::from_unmultiplied_rgba(
                (c[0] * 255.0) as u8,
                (c[1] * 255.0) as u8,
                (c[2] * 255.0) as u8,
                (c[3] * 255.0) as u8,
            );
            let r = match o.shape.as_str() {
                "box" => {
                    let s = o.size.unwrap_or([0.1; 3]);
                    self.rec.log_static(
                        entity.as_str(),
                        &rerun::Boxes3D::from_half_sizes([[
                            (s[0] / 2.0) as f32,
                            (s[1] / 2.0) as f32,
                            (s[2] / 2.0) as f32,
                        ]])
                        .with_colors([color]),
                    )
                }
                "cylinder" => {
                    let (r, h) = (o.radius.unwrap_or(0.03), o.height.unwrap_or(0.1));
                    self.rec.log_static(
                        entity.as_str(),
                        &rerun::Cylinders3D::from_lengths_and_radii([h as f32], [r as f32])
                            .with_colors([color]),
                    )
                }
                _ => self.rec.log_static(
                    entity.as_str(),
                    &rerun::Ellipsoids3D::from_radii([o.radius.unwrap_or(0.05) as f32])
                        .with_colors([color]),
                ),
            };
            r.map_err(|e| err(f, e))?;
        }
        Ok(())
    }

    /// Records what a closed-loop rollout adds to a tick: object poses, the EE targets and
    /// executed EE points, the look-ahead samples and the EE position errors.
    pub fn record_rollout(
        &mut self,
        tick: &crate::deploy::RolloutTick<'_>,
    ) -> Result<(), LogError> {
        let f = &self.file;
        for (name, pose) in &tick.objects {
            self.rec
                .log(format!("world/objects/{name}"), &pose_transform(pose))
                .map_err(|e| err(f, e))?;
        }
        let p3 = |v: &nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        let tg = [tick.ee_targets.left, tick.ee_targets.right];
        self.rec
            .log(
                "world/ee/targets",
                &rerun::Points3D::new(tg.iter().map(|p| p3(&p.translation.vector)))
                    .with_radii([0.015, 0.015])
                    .with_colors([rerun::Color::from_rgb(255, 60, 60); 2]),
            )
            .map_err(|e| err(f, e))?;
        self.rec
            .log(
                "world/ee/executed",
                &rerun::Points3D::new(tick.ee_executed.iter().map(|p| p3(&p.translation.vector)))
                    .with_radii([0.01, 0.01])
                    .with_colors([rerun::Color::from_rgb(60, 220, 60); 2]),
            )
            .map_err(|e| err(f, e))?;
        let la: Vec<[f32; 3]> = tick
            .look_ahead
            .iter()
            .flat_map(|s| [p3(&s[0]), p3(&s[1])])
            .collect();
        self.rec
            .log(
                "world/ee/look_ahead",
                &rerun::Points3D::new(la)
                    .with_radii([0.007])
                    .with_colors([rerun::Color::from_rgb(255, 200, 40)]),
            )
            .map_err(|e| err(f, e))?;
        for (h, name) in ["left", "right"].iter().enumerate() {
            let e =
                100.0 * (tg[h].translation.vector - tick.ee_executed[h].translation.vector).norm();
            self.rec
                .log(
                    format!("plots/ee_position_error_cm/{name}"),
                    &rerun::Scalars::single(e),
                )
                .map_err(|e| err(f, e))?;
        }
        Ok(())
    }

    /// Flushes the file.
    pub fn finish(self) -> Result<(), LogError> {
        self.rec.flush_blocking().map_err(|e| err(&self.file, e))
    }
}

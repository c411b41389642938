//! The motion stage: one [`Motion`] type for G1 whole-body clips, with readers and writers for
//! the formats users bring (Unitree LAFAN1 / g1_moves CSV, BeyondMimic / holosoma npz,
//! BONES-SEED G1 CSV) and resampling to the paper's 30 Hz.

pub mod bones;
pub mod g1csv;
pub mod npy;
pub mod npz;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::robot::{Configuration, G1_DOF};

pub use npy::NpyArray;

/// Errors from reading or writing motion files. Each names the file and where in it.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// An I/O failure.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A malformed value in a text file.
    #[error("{file}:{line}:{column}: {message}")]
    Text {
        /// The file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column (field index for CSV).
        column: usize,
        /// What is wrong.
        message: String,
    },
    /// A malformed or missing entry of an archive (npz) or header.
    #[error("{file}: {key}: {message}")]
    Field {
        /// The file.
        file: PathBuf,
        /// The key, array or column.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A motion that is not valid as a whole (no frames, bad fps, ...).
    #[error("motion \"{name}\": {message}")]
    Invalid {
        /// The motion's name.
        name: String,
        /// What is wrong.
        message: String,
    },
}

/// The trajectory of one object (box, bottle, ...) that moves with a clip.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectTrack {
    /// The object's name.
    pub name: String,
    /// World position per frame (m).
    pub pos: Vec<Vector3<f64>>,
    /// World orientation per frame, as stored in the file (not renormalized).
    pub quat: Vec<Quaternion<f64>>,
}

/// A G1 whole-body clip: root pose and 29 joint positions per frame, at a fixed rate.
///
/// Quaternions are kept exactly as read (files store them rounded); use
/// [`Motion::root_rotation`] for a normalized rotation. `extras` holds every further array of
/// an npz file untouched, so a read and a write reproduce the file's content bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// Clip name (by default the file stem).
    pub name: String,
    /// Action category (dance, karate, reach, ...) if known.
    pub category: Option<String>,
    /// Where it came from (format and file).
    pub source: String,
    /// Frames per second.
    pub fps: f64,
    /// Root (pelvis) position per frame, world (m).
    pub root_pos: Vec<Vector3<f64>>,
    /// Root orientation per frame, world, as stored.
    pub root_quat: Vec<Quaternion<f64>>,
    /// Joint positions per frame, Unitree order (rad).
    pub joint_pos: Vec<[f64; G1_DOF]>,
    /// Objects moving with the clip.
    pub objects: Vec<ObjectTrack>,
    /// Further arrays of the source file (npz), kept for a faithful write.
    pub extras: BTreeMap<String, NpyArray>,
}

/// A whole-body reference at one instant: root pose and joints, with joint velocities. This
/// is what generators produce and trackers follow.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    /// Reference root pose and joint positions.
    pub config: Configuration,
    /// Reference joint velocities (rad/s).
    pub qd: Vec<f64>,
}

/// Tolerance on |q| - 1 for stored quaternions.
pub const QUAT_NORM_TOL: f64 = 1e-3;

impl Motion {
    /// An empty clip read from `path` in `format` (name = file stem, source = `format:path`).
    pub fn empty_from_file(path: &Path, format: &str, fps: f64) -> Self {
        Self {
            name: path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("motion")
                .to_string(),
            category: None,
            source: format!("{format}:{}", path.display()),
            fps,
            root_pos: Vec::new(),
            root_quat: Vec::new(),
            joint_pos: Vec::new(),
            objects: Vec::new(),
            extras: BTreeMap::new(),
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.root_pos.len()
    }

    /// True when there are no frames.
    pub fn is_empty(&self) -> bool {
        self.root_pos.is_empty()
    }

    /// Duration (s) from the first to the last frame.
    pub fn duration(&self) -> f64 {
        if self.len() < 2 {
            0.0
        } else {
            (self.len() - 1) as f64 / self.fps
        }
    }

    /// Checks lengths, rate, finiteness and quaternion norms.
    pub fn validate(&self) -> Result<(), MotionError> {
        let invalid = |message: String| MotionError::Invalid {
            name: self.name.clone(),
            message,
        };
        if self.is_empty() {
            return Err(invalid("has no frames".into()));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(invalid(format!("fps must be positive, got {}", self.fps)));
        }
        let n = self.len();
        if self.root_quat.len() != n || self.joint_pos.len() != n {
            return Err(invalid(format!(
                "track lengths differ: root_pos {}, root_quat {}, joint_pos {}",
                n,
                self.root_quat.len(),
                self.joint_pos.len()
            )));
        }
        for (k, q) in self.root_quat.iter().enumerate() {
            if (q.norm() - 1.0).abs() > QUAT_NORM_TOL || !q.coords.iter().all(|v| v.is_finite()) {
                return Err(invalid(format!(
                    "frame {k}: root quaternion norm {} is not 1",
                    q.norm()
                )));
            }
        }
        for (k, (p, j)) in self.root_pos.iter().zip(&self.joint_pos).enumerate() {
            if !p.iter().chain(j.iter()).all(|v| v.is_finite()) {
                return Err(invalid(format!("frame {k}: non-finite value")));
            }
        }
        for o in &self.objects {
            if o.pos.len() != n || o.quat.len() != n {
                return Err(invalid(format!(
                    "object \"{}\": track length differs",
                    o.name
                )));
            }
        }
        Ok(())
    }

    /// The root rotation of frame `k`, normalized.
    pub fn root_rotation(&self, k: usize) -> UnitQuaternion<f64> {
        UnitQuaternion::from_quaternion(self.root_quat[k])
    }

    /// The configuration of frame `k`.
    pub fn frame(&self, k: usize) -> Configuration {
        Configuration {
            base: Isometry3::from_parts(
                Translation3::from(self.root_pos[k]),
                self.root_rotation(k),
            ),
            q: self.joint_pos[k].to_vec(),
        }
    }

    /// The configuration at time `t` (s), clamped to the clip: root position and joints
    /// interpolated linearly, root rotation by slerp.
    pub fn sample(&self, t: f64) -> Configuration {
        let (k, a) = self.locate(t);
        if a == 0.0 {
            return self.frame(k);
        }
        let p = self.root_pos[k].lerp(&self.root_pos[k + 1], a);
        let r = self.root_rotation(k).slerp(&self.root_rotation(k + 1), a);
        let q = self.joint_pos[k]
            .iter()
            .zip(&self.joint_pos[k + 1])
            .map(|(x, y)| x + (y - x) * a)
            .collect();
        Configuration {
            base: Isometry3::from_parts(Translation3::from(p), r),
            q,
        }
    }

    /// Joint velocities at time `t` (rad/s): the slope of the interpolated segment.
    pub fn joint_velocity(&self, t: f64) -> Vec<f64> {
        if self.len() < 2 {
            return vec![0.0; G1_DOF];
        }
        let (k, _) = self.locate(t);
        let k = k.min(self.len() - 2);
        self.joint_pos[k]
            .iter()
            .zip(&self.joint_pos[k + 1])
            .map(|(x, y)| (y - x) * self.fps)
            .collect()
    }

    /// The reference (configuration and joint velocity) at time `t`.
    pub fn reference(&self, t: f64) -> Reference {
        Reference {
            config: self.sample(t),
            qd: self.joint_velocity(t),
        }
    }

    fn locate(&self, t: f64) -> (usize, f64) {
        let n = self.len();
        let mut x = (t * self.fps).max(0.0);
        // times that land on a frame up to rounding (k / fps) take that frame exactly
        if (x - x.round()).abs() < 1e-9 {
            x = x.round();
        }
        if n < 2 || x >= (n - 1) as f64 {
            return (n.saturating_sub(1), 0.0);
        }
        let k = x.floor() as usize;
        (k, x - k as f64)
    }

    /// The clip resampled to `fps` (root slerp, joints and objects interpolated). Extras,
    /// which are tied to the source rate, are dropped.
    pub fn resample(&self, fps: f64) -> Result<Motion, MotionError> {
        self.validate()?;
        if !(fps.is_finite() && fps > 0.0) {
            return Err(MotionError::Invalid {
                name: self.name.clone(),
                message: format!("target fps must be positive, got {fps}"),
            });
        }
        let n_out = (self.duration() * fps + 1e-9).floor() as usize + 1;
        let mut out = Motion {
            name: self.name.clone(),
            category: self.category.clone(),
            source: self.source.clone(),
            fps,
            root_pos: Vec::with_capacity(n_out),
            root_quat: Vec::with_capacity(n_out),
            joint_pos: Vec::with_capacity(n_out),
            objects: self
                .objects
                .iter()
                .map(|o| ObjectTrack {
                    name: o.name.clone(),
                    pos: Vec::with_capacity(n_out),
                    quat: Vec::with_capacity(n_out),
                })
                .collect(),
            extras: BTreeMap::new(),
        };
        for i in 0..n_out {
            let t = i as f64 / fps;
            let c = self.sample(t);
            out.root_pos.push(c.base.translation.vector);
            out.root_quat.push(*c.base.rotation.quaternion());
            let mut q = [0.0; G1_DOF];
            q.copy_from_slice(&c.q);
            out.joint_pos.push(q);
            let (k, a) = self.locate(t);
            for (src, dst) in self.objects.iter().zip(out.objects.iter_mut()) {
                if a == 0.0 {
                    dst.pos.push(src.pos[k]);
                    dst.quat.push(src.quat[k]);
                } else {
                    dst.pos.push(src.pos[k].lerp(&src.pos[k + 1], a));
                    let r0 = UnitQuaternion::from_quaternion(src.quat[k]);
                    let r1 = UnitQuaternion::from_quaternion(src.quat[k + 1]);
                    dst.quat.push(*r0.slerp(&r1, a).quaternion());
                }
            }
        }
        Ok(out)
    }
}

/// The motion file formats wbumi reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MotionFormat {
    /// Unitree LAFAN1 retargeting / g1_moves CSV: 36 columns, no header, quaternion xyzw.
    G1Csv,
    /// BeyondMimic / holosoma npz: `fps`, `joint_pos` (T x 36, quaternion wxyz), ...
    Npz,
    /// BONES-SEED G1 CSV: header row, cm, extrinsic XYZ Euler degrees, joint `_dof` degrees.
    BonesCsv,
}

impl MotionFormat {
    /// Guesses the format from the file: `.npz`, a CSV with a header row (BONES-SEED), or a
    /// headerless CSV (G1).
    pub fn detect(path: &Path) -> Result<Self, MotionError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        match ext.as_str() {
            "npz" => Ok(Self::Npz),
            "csv" => {
                let text = crate::files::read_text(path).map_err(|source| MotionError::Io {
                    file: path.to_path_buf(),
                    source,
                })?;
                let first = text.lines().next().unwrap_or("");
                let has_header = first
                    .split(',')
                    .next()
                    .map(|f| f.trim().parse::<f64>().is_err())
                    .unwrap_or(false);
                Ok(if has_header {
                    Self::BonesCsv
                } else {
                    Self::G1Csv
                })
            }
            _ => Err(MotionError::Field {
                file: path.to_path_buf(),
                key: "extension".into(),
                message: "expected .csv or .npz".into(),
            }),
        }
    }

    /// The dataset's default rate for formats that do not store it.
    pub fn default_fps(self) -> Option<f64> {
        match self {
            // Unitree's LAFAN1 retargeting is 30 fps; the g1_moves clips are 60 fps.
            Self::G1Csv => Some(30.0),
            Self::Npz => None,
            Self::BonesCsv => Some(120.0),
        }
    }
}

/// Reads a motion file of any supported format. `fps` overrides the format's default for
/// files that do not store their rate.
pub fn read_motion(path: &Path, fps: Option<f64>) -> Result<Motion, MotionError> {
    let format = MotionFormat::detect(path)?;
    let fps = fps.or(format.default_fps());
    let m = match format {
        MotionFormat::G1Csv => g1csv::read(path, fps.unwrap_or(30.0)),
        MotionFormat::Npz => npz::read(path),
        MotionFormat::BonesCsv => bones::read(path, fps.unwrap_or(120.0)),
    };
    // a motion invalid as a whole is named by its file
    m.map_err(|e| match e {
        MotionError::Invalid { message, .. } => MotionError::Field {
            file: path.to_path_buf(),
            key: "motion".into(),
            message,
        },
        other => other,
    })
}

/// Writes a file atomically: to a temporary sibling, then renamed into place.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), MotionError> {
    let io = |source| MotionError::Io {
        file: path.to_path_buf(),
        source,
    };
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(d) = dir {
        std::fs::create_dir_all(d).map_err(io)?;
    }
    let tmp = path.with_extension(format!(
        "{}.tmp{}",
        path.extension().and_then(|e| e.to_str()).unwrap_or(""),
        std::process::id()
    ));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
pub(crate) fn synthetic_motion(frames: usize, fps: f64) -> Motion {
    let mut m = Motion {
        name: "synthetic".into(),
        category: Some("test".into()),
        source: "test".into(),
        fps,
        root_pos: vec![],
        root_quat: vec![],
        joint_pos: vec![],
        objects: vec![],
        extras: BTreeMap::new(),
    };
    for k in 0..frames {
        let t = k as f64 / fps;
        m.root_pos.push(Vector3::new(
            0.1 * t,
            -0.05 * t,
            0.75 + 0.01 * (3.0 * t).sin(),
        ));
        m.root_quat
            .push(*UnitQuaternion::from_euler_angles(0.05 * t.sin(), 0.02, 0.3 * t).quaternion());
        let mut q = [0.0; G1_DOF];
        for (i, v) in q.iter_mut().enumerate() {
            *v = 0.3 * ((i as f64 + 1.0) * 0.7 * t).sin();
        }
        m.joint_pos.push(q);
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_interpolates_and_clamps() {
        let m = synthetic_motion(10, 10.0);
        let a = m.sample(0.25);
        let expect = (m.joint_pos[2][3] + m.joint_pos[3][3]) / 2.0;
        assert!((a.q[3] - expect).abs() < 1e-12);
        assert_eq!(m.sample(-1.0), m.frame(0));
        assert_eq!(m.sample(99.0), m.frame(9));
    }

    #[test]
    fn resample_keeps_the_frames_that_coincide() {
        let m = synthetic_motion(121, 60.0);
        let r = m.resample(30.0).unwrap();
        assert_eq!(r.len(), 61);
        for k in 0..r.len() {
            assert_eq!(r.joint_pos[k], m.joint_pos[2 * k]);
            assert!((r.root_pos[k] - m.root_pos[2 * k]).norm() < 1e-12);
            assert!(r.root_rotation(k).angle_to(&m.root_rotation(2 * k)) < 1e-9);
        }
        // 120 -> 30 halves twice; 50 -> 30 lands between frames
        let m50 = synthetic_motion(101, 50.0);
        let r30 = m50.resample(30.0).unwrap();
        assert_eq!(r30.len(), 61);
        let mid = m50.sample(1.0 / 30.0);
        assert!((r30.joint_pos[1][0] - mid.q[0]).abs() < 1e-12);
    }

    #[test]
    fn invalid_motions_are_errors() {
        let mut m = synthetic_motion(5, 30.0);
        m.root_quat[2] = Quaternion::new(2.0, 0.0, 0.0, 0.0);
        assert!(m.validate().unwrap_err().to_string().contains("frame 2"));
        let mut m = synthetic_motion(5, 30.0);
        m.fps = 0.0;
        assert!(m.validate().is_err());
        let mut m = synthetic_motion(5, 30.0);
        m.joint_pos[1][4] = f64::NAN;
        assert!(m.validate().is_err());
    }
}

//! BONES-SEED G1 CSV: a header row, then one frame per line at 120 fps. Columns are found by
//! name (any order, unknown columns ignored): `root_translateX/Y/Z` (cm), `root_rotateX/Y/Z`
//! (extrinsic XYZ Euler angles, degrees: R = Rz(z) Ry(y) Rx(x)) and one `<joint>_dof` column
//! per G1 joint (degrees), where `<joint>` is the Unitree name with or without its `_joint`
//! suffix (`left_knee_joint_dof` or `left_knee_dof`). An optional `Frame` column is ignored.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};

use super::{write_atomic, Motion, MotionError};
use crate::robot::{G1_DOF, G1_JOINT_NAMES};

const ROOT_T: [&str; 3] = ["root_translateX", "root_translateY", "root_translateZ"];
const ROOT_R: [&str; 3] = ["root_rotateX", "root_rotateY", "root_rotateZ"];

/// Reads a BONES-SEED G1 CSV at `fps` (120 for the dataset).
pub fn read(path: &Path, fps: f64) -> Result<Motion, MotionError> {
    let text = crate::files::read_text(path).map_err(|source| MotionError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    parse(&text, path, fps)
}

/// Parses BONES-SEED text.
pub fn parse(text: &str, path: &Path, fps: f64) -> Result<Motion, MotionError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or_else(|| MotionError::Text {
        file: path.to_path_buf(),
        line: 1,
        column: 1,
        message: "empty file: expected a header row".into(),
    })?;
    let names: Vec<&str> = header.split(',').map(|s| s.trim()).collect();
    let find = |want: &str| names.iter().position(|n| *n == want);
    let missing = |key: String| MotionError::Field {
        file: path.to_path_buf(),
        key,
        message: "column missing from the header row".into(),
    };
    let mut root_cols = [0usize; 6];
    for (i, want) in ROOT_T.iter().chain(ROOT_R.iter()).enumerate() {
        root_cols[i] = find(want).ok_or_else(|| missing(want.to_string()))?;
    }
    let mut joint_cols = [0usize; G1_DOF];
    for (d, j) in G1_JOINT_NAMES.iter().enumerate() {
        let long = format!("{j}_dof");
        let short = format!("{}_dof", j.trim_end_matches("_joint"));
        joint_cols[d] = find(&long)
            .or_else(|| find(&short))
            .ok_or_else(|| missing(long))?;
    }
    let mut m = Motion::empty_from_file(path, "bones_csv", fps);
    let mut row = vec![0.0f64; names.len()];
    for (li, line) in lines {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != names.len() {
            return Err(MotionError::Text {
                file: path.to_path_buf(),
                line: li + 1,
                column: fields.len().min(names.len()) + 1,
                message: format!(
                    "expected {} columns like the header, found {}",
                    names.len(),
                    fields.len()
                ),
            });
        }
        for (c, f) in fields.iter().enumerate() {
            let needed = root_cols.contains(&c) || joint_cols.contains(&c);
            if !needed {
                continue;
            }
            row[c] = f
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| MotionError::Text {
                    file: path.to_path_buf(),
                    line: li + 1,
                    column: c + 1,
                    message: format!("{}: \"{}\" is not a finite number", names[c], f.trim()),
                })?;
        }
        m.root_pos.push(Vector3::new(
            row[root_cols[0]] / 100.0,
            row[root_cols[1]] / 100.0,
            row[root_cols[2]] / 100.0,
        ));
        let (rx, ry, rz) = (
            row[root_cols[3]].to_radians(),
            row[root_cols[4]].to_radians(),
            row[root_cols[5]].to_radians(),
        );
        m.root_quat
            .push(*UnitQuaternion::from_euler_angles(rx, ry, rz).quaternion());
        let mut q = [0.0; G1_DOF];
        for d in 0..G1_DOF {
            q[d] = row[joint_cols[d]].to_radians();
        }
        m.joint_pos.push(q);
    }
    m.validate()?;
    Ok(m)
}

/// Formats a motion as BONES-SEED CSV (with a `Frame` column).
pub fn to_string(m: &Motion) -> String {
    let mut s = String::from("Frame");
    for n in ROOT_T.iter().chain(ROOT_R.iter()) {
        let _ = write!(s, ",{n}");
    }
    for j in G1_JOINT_NAMES {
        let _ = write!(s, ",{j}_dof");
    }
    s.push('\n');
    for k in 0..m.len() {
        let p = m.root_pos[k] * 100.0;
        let (rx, ry, rz) = m.root_rotation(k).euler_angles();
        let _ = write!(
            s,
            "{k},{},{},{},{},{},{}",
            p.x,
            p.y,
            p.z,
            rx.to_degrees(),
            ry.to_degrees(),
            rz.to_degrees()
        );
        for v in &m.joint_pos[k] {
            let _ = write!(s, ",{}", v.to_degrees());
        }
        s.push('\n');
    }
    s
}

/// Writes a motion as BONES-SEED CSV (atomically).
pub fn write(m: &Motion, path: &Path) -> Result<(), MotionError> {
    m.validate()?;
    write_atomic(path, to_string(m).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::synthetic_motion;

    #[test]
    fn round_trip_within_unit_conversion() {
        let m = synthetic_motion(30, 120.0);
        let back = parse(&to_string(&m), Path::new("b.csv"), 120.0).unwrap();
        for k in 0..m.len() {
            assert!((back.root_pos[k] - m.root_pos[k]).norm() < 1e-12);
            assert!(back.root_rotation(k).angle_to(&m.root_rotation(k)) < 1e-9);
            for d in 0..G1_DOF {
                assert!((back.joint_pos[k][d] - m.joint_pos[k][d]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn header_and_values_are_checked() {
        let e = parse("Frame,root_translateX\n0,1\n", Path::new("h.csv"), 120.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("h.csv: root_translateY: column missing"), "{e}");
        let m = synthetic_motion(2, 120.0);
        let text = to_string(&m).replacen("\n0,", "\n0,oops", 1);
        let e = parse(&text, Path::new("v.csv"), 120.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("v.csv:2:2:") && e.contains("root_translateX"),
            "{e}"
        );
    }
}

//! Unitree LAFAN1-retarget / g1_moves CSV: one frame per line, no header, 36 comma-separated
//! columns: root x y z (m), root quaternion x y z w, then the 29 joint angles (rad) in
//! Unitree order. The rate is not stored (Unitree's LAFAN1 set is 30 fps, g1_moves 60 fps).

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Quaternion, Vector3};

use super::{write_atomic, Motion, MotionError};
use crate::robot::G1_DOF;

/// Number of columns of a G1 CSV row.
pub const COLUMNS: usize = 7 + G1_DOF;

/// Reads a G1 CSV file at the given rate.
pub fn read(path: &Path, fps: f64) -> Result<Motion, MotionError> {
    let text = crate::files::read_text(path).map_err(|source| MotionError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    parse(&text, path, fps)
}

/// Parses G1 CSV text; `path` names the file in errors and gives the clip's name.
pub fn parse(text: &str, path: &Path, fps: f64) -> Result<Motion, MotionError> {
    let err = |line: usize, column: usize, message: String| MotionError::Text {
        file: path.to_path_buf(),
        line,
        column,
        message,
    };
    let mut m = Motion::empty_from_file(path, "g1_csv", fps);
    let mut row = [0.0f64; COLUMNS];
    for (li, line) in text.lines().enumerate() {
        let line_no = li + 1;
        if line.trim().is_empty() {
            continue;
        }
        let mut n = 0;
        for (ci, field) in line.split(',').enumerate() {
            if ci >= COLUMNS {
                return Err(err(
                    line_no,
                    ci + 1,
                    format!("expected {COLUMNS} columns, found more"),
                ));
            }
            let v: f64 = field.trim().parse().map_err(|_| {
                err(
                    line_no,
                    ci + 1,
                    format!("\"{}\" is not a number", field.trim()),
                )
            })?;
            if !v.is_finite() {
                return Err(err(line_no, ci + 1, format!("{v} is not finite")));
            }
            row[ci] = v;
            n = ci + 1;
        }
        if n != COLUMNS {
            return Err(err(
                line_no,
                n + 1,
                format!("expected {COLUMNS} columns, found {n}"),
            ));
        }
        let quat = Quaternion::new(row[6], row[3], row[4], row[5]);
        if (quat.norm() - 1.0).abs() > super::QUAT_NORM_TOL {
            return Err(err(
                line_no,
                4,
                format!(
                    "root quaternion (x y z w in columns 4-7) has norm {:.6}, expected 1",
                    quat.norm()
                ),
            ));
        }
        m.root_pos.push(Vector3::new(row[0], row[1], row[2]));
        m.root_quat.push(quat);
        let mut q = [0.0; G1_DOF];
        q.copy_from_slice(&row[7..]);
        m.joint_pos.push(q);
    }
    if m.is_empty() {
        return Err(err(1, 1, "the file has no frames".into()));
    }
    m.validate()?;
    Ok(m)
}

/// Formats a motion as G1 CSV. Values are written in Rust's shortest round-trip form, so
/// reading the text back gives the same bits.
pub fn to_string(m: &Motion) -> String {
    let mut s = String::with_capacity(m.len() * COLUMNS * 12);
    for k in 0..m.len() {
        let p = &m.root_pos[k];
        let q = &m.root_quat[k];
        let _ = write!(s, "{},{},{},{},{},{},{}", p.x, p.y, p.z, q.i, q.j, q.k, q.w);
        for v in &m.joint_pos[k] {
            let _ = write!(s, ",{v}");
        }
        s.push('\n');
    }
    s
}

/// Writes a motion as G1 CSV (atomically).
pub fn write(m: &Motion, path: &Path) -> Result<(), MotionError> {
    m.validate()?;
    write_atomic(path, to_string(m).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::synthetic_motion;

    #[test]
    fn round_trip_is_bit_exact() {
        let m = synthetic_motion(50, 30.0);
        let text = to_string(&m);
        let back = parse(&text, Path::new("synthetic.csv"), 30.0).unwrap();
        assert_eq!(back.joint_pos, m.joint_pos);
        assert_eq!(back.root_pos, m.root_pos);
        assert_eq!(back.root_quat, m.root_quat);
        assert_eq!(to_string(&back), text);
    }

    #[test]
    fn errors_name_line_and_column() {
        let m = synthetic_motion(3, 30.0);
        let mut text = to_string(&m);
        text = text.replacen(",", ",abc", 1);
        let e = parse(&text, Path::new("x.csv"), 30.0)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.csv:1:2:"), "{e}");
        let short = "1,2,3\n";
        let e = parse(short, Path::new("s.csv"), 30.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("s.csv:1:") && e.contains("found 3"), "{e}");
        let lines: Vec<String> = to_string(&m).lines().map(String::from).collect();
        let mut bad_q: Vec<String> = lines.clone();
        let mut f: Vec<&str> = lines[1].split(',').collect();
        f[6] = "3.0";
        bad_q[1] = f.join(",");
        let e = parse(&bad_q.join("\n"), Path::new("q.csv"), 30.0)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("q.csv:2:4:") && e.contains("norm"), "{e}");
        let e = parse("", Path::new("e.csv"), 30.0).unwrap_err().to_string();
        assert!(e.contains("no frames"), "{e}");
    }
}

//! BeyondMimic / holosoma `.npz` motion files: `fps` (1), `joint_pos` (T x 36: root xyz,
//! root quaternion **wxyz**, 29 joints), `joint_vel` (T x 35: root linear velocity, root
//! angular velocity in the **world** frame, 29 joint velocities), and optionally
//! `body_pos_w`, `body_quat_w` (wxyz), velocities, `joint_names`, `body_names`, and
//! `object_pos_w` / `object_quat_w` for a manipulated object. Arrays wbumi does not
//! interpret are kept in [`Motion::extras`] and written back unchanged.
//!
//! BeyondMimic's and mjlab's own files write `joint_pos` as (T, 29) instead, in the order
//! of their `joint_names`, with the root in `body_pos_w[:, pelvis]` / `body_quat_w[:,
//! pelvis]` (wxyz); [`read`] reads both layouts, [`write`] writes holosoma's.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::Path;

use nalgebra::{Quaternion, Vector3};

use super::npy::{NpyArray, NpyData};
use super::{write_atomic, Motion, MotionError, ObjectTrack};
use crate::robot::{G1_DOF, G1_JOINT_NAMES};

/// An error of the key (array or entry) `key` of the npz `path`.
fn field_error(path: &Path) -> impl Fn(&str, String) -> MotionError + '_ {
    move |key, message| MotionError::Field {
        file: path.to_path_buf(),
        key: key.to_string(),
        message,
    }
}

/// Reads all arrays of an npz archive.
pub fn read_arrays(path: &Path) -> Result<BTreeMap<String, NpyArray>, MotionError> {
    let file = std::fs::File::open(path).map_err(|source| MotionError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    let field = field_error(path);
    let mut zip = zip::ZipArchive::new(file)
        .map_err(|e| field("archive", format!("not a zip/npz archive: {e}")))?;
    let mut out = BTreeMap::new();
    for i in 0..zip.len() {
        let mut entry = zip
            .by_index(i)
            .map_err(|e| field("archive", format!("entry {i}: {e}")))?;
        let name = entry
            .name()
            .map_err(|e| field("archive", format!("entry {i}: {e}")))?
            .to_string();
        let key = name.strip_suffix(".npy").unwrap_or(&name).to_string();
        let mut bytes = Vec::with_capacity(entry.size() as usize);
        entry
            .read_to_end(&mut bytes)
            .map_err(|e| field(&key, e.to_string()))?;
        let arr = NpyArray::from_bytes(&bytes).map_err(|e| field(&key, e.to_string()))?;
        out.insert(key, arr);
    }
    Ok(out)
}

/// Writes arrays as an npz archive (stored, like `numpy.savez`), atomically.
pub fn write_arrays(path: &Path, arrays: &BTreeMap<String, NpyArray>) -> Result<(), MotionError> {
    let field = field_error(path);
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        let mut zip = zip::ZipWriter::new(&mut buf);
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            .large_file(false);
        for (key, arr) in arrays {
            let bytes = arr.to_bytes().map_err(|e| field(key, e.to_string()))?;
            zip.start_file(format!("{key}.npy"), opts)
                .map_err(|e| field(key, e.to_string()))?;
            zip.write_all(&bytes)
                .map_err(|e| field(key, e.to_string()))?;
        }
        zip.finish().map_err(|e| field("archive", e.to_string()))?;
    }
    write_atomic(path, &buf.into_inner())
}

fn take_f64(
    arrays: &mut BTreeMap<String, NpyArray>,
    path: &Path,
    key: &str,
    cols: Option<u64>,
) -> Result<Option<(Vec<u64>, Vec<f64>)>, MotionError> {
    let Some(arr) = arrays.remove(key) else {
        return Ok(None);
    };
    let v = arr.to_f64().ok_or_else(|| MotionError::Field {
        file: path.to_path_buf(),
        key: key.into(),
        message: "expected a numeric array".into(),
    })?;
    if let Some(c) = cols {
        if arr.shape.len() != 2 || arr.shape[1] != c {
            return Err(MotionError::Field {
                file: path.to_path_buf(),
                key: key.into(),
                message: format!("expected shape (T, {c}), got {:?}", arr.shape),
            });
        }
    }
    if let Some(bad) = v.iter().position(|x| !x.is_finite()) {
        return Err(MotionError::Field {
            file: path.to_path_buf(),
            key: key.into(),
            message: format!("element {bad} is not finite"),
        });
    }
    Ok(Some((arr.shape, v)))
}

/// `q` when it is a unit quaternion; else what is wrong with frame `k`'s `what`.
fn unit_root_quaternion(
    q: Quaternion<f64>,
    k: usize,
    what: &str,
) -> Result<Quaternion<f64>, String> {
    if (q.norm() - 1.0).abs() > super::QUAT_NORM_TOL {
        return Err(format!("frame {k}: {what} has norm {}", q.norm()));
    }
    Ok(q)
}

/// A clip's root positions, root orientations (wxyz) and joints (Unitree order).
type RootAndJoints = (Vec<Vector3<f64>>, Vec<Quaternion<f64>>, Vec<[f64; G1_DOF]>);

/// holosoma's layout: `joint_pos` (T, 36) = root xyz, root quaternion wxyz, 29 joints in
/// Unitree order (checked against `joint_names` when the file has it).
fn root_in_joints_layout(
    arrays: &mut BTreeMap<String, NpyArray>,
    path: &Path,
) -> Result<RootAndJoints, MotionError> {
    let field = field_error(path);
    if let Some(names) = arrays.get("joint_names").and_then(|a| a.strings()) {
        let expected: Vec<&str> = G1_JOINT_NAMES.to_vec();
        let got: Vec<&str> = names.iter().map(|s| s.as_str()).collect();
        if got != expected {
            return Err(field(
                "joint_names",
                format!("expected the 29 G1 joints in Unitree order, got {got:?}"),
            ));
        }
    }
    if let Some(a) = arrays.get("joint_pos") {
        if a.shape.len() != 2 || a.shape[1] != 7 + G1_DOF as u64 {
            return Err(field(
                "joint_pos",
                format!(
                    "expected shape (T, 36) (holosoma: root and joints) or (T, 29) (BeyondMimic: \
                     joints, the root in body_pos_w), got {:?}",
                    a.shape
                ),
            ));
        }
    }
    let (_, jp) = take_f64(arrays, path, "joint_pos", Some(7 + G1_DOF as u64))?
        .ok_or_else(|| field("joint_pos", "missing".into()))?;
    let n = jp.len() / (7 + G1_DOF);
    if n == 0 {
        return Err(field("joint_pos", "has no frames".into()));
    }
    let mut out: RootAndJoints = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..n {
        let r = &jp[k * 36..(k + 1) * 36];
        out.0.push(Vector3::new(r[0], r[1], r[2]));
        let q = Quaternion::new(r[3], r[4], r[5], r[6]);
        out.1.push(
            unit_root_quaternion(q, k, "root quaternion (wxyz, columns 3-6)")
                .map_err(|m| field("joint_pos", m))?,
        );
        let mut j = [0.0; G1_DOF];
        j.copy_from_slice(&r[7..]);
        out.2.push(j);
    }
    Ok(out)
}

/// BeyondMimic's / mjlab's layout: `joint_pos` (T, 29) in the order of `joint_names` (the
/// G1's Unitree order when the file has none), the root the pelvis body of `body_pos_w`
/// (T, B, 3) and `body_quat_w` (T, B, 4, wxyz): the body named `pelvis` in `body_names`,
/// else body 0. The body arrays stay in the motion's extras.
fn body_root_layout(
    arrays: &mut BTreeMap<String, NpyArray>,
    path: &Path,
) -> Result<RootAndJoints, MotionError> {
    let field = field_error(path);
    // where each file column goes in Unitree order
    let order: Vec<usize> = match arrays.get("joint_names").and_then(|a| a.strings()) {
        None => (0..G1_DOF).collect(),
        Some(names) => {
            if names.len() != G1_DOF {
                return Err(field(
                    "joint_names",
                    format!(
                        "expected {G1_DOF} names for joint_pos's columns, got {}",
                        names.len()
                    ),
                ));
            }
            let mut order = Vec::with_capacity(G1_DOF);
            for (c, name) in names.iter().enumerate() {
                let d = G1_JOINT_NAMES
                    .iter()
                    .position(|g| g == name)
                    .ok_or_else(|| {
                        field(
                            "joint_names",
                            format!("column {c}: \"{name}\" is not a G1 joint"),
                        )
                    })?;
                if order.contains(&d) {
                    return Err(field(
                        "joint_names",
                        format!("column {c}: \"{name}\" named twice"),
                    ));
                }
                order.push(d);
            }
            order
        }
    };
    // consumed: the motion is in Unitree order from here on (and so is what `write` writes);
    // joint velocities in another order would no longer match it
    arrays.remove("joint_names");
    if order.iter().enumerate().any(|(c, &d)| c != d) {
        arrays.remove("joint_vel");
    }
    let (_, jp) = take_f64(arrays, path, "joint_pos", Some(G1_DOF as u64))?.expect("checked");
    let n = jp.len() / G1_DOF;
    if n == 0 {
        return Err(field("joint_pos", "has no frames".into()));
    }
    let root = match arrays.get("body_names").and_then(|a| a.strings()) {
        Some(names) => names.iter().position(|b| b == "pelvis").unwrap_or(0),
        None => 0,
    };
    let body = |key: &str, width: u64| -> Result<Vec<f64>, MotionError> {
        let arr = arrays.get(key).ok_or_else(|| {
            field(key, "missing: joint_pos has 29 columns, so the root is read from body_pos_w and body_quat_w".into())
        })?;
        if arr.shape.len() != 3
            || arr.shape[0] != n as u64
            || arr.shape[2] != width
            || arr.shape[1] <= root as u64
        {
            return Err(field(
                key,
                format!(
                    "expected shape ({n}, B, {width}) with body {root} the root, got {:?}",
                    arr.shape
                ),
            ));
        }
        let v = arr
            .to_f64()
            .ok_or_else(|| field(key, "expected a numeric array".into()))?;
        let b = arr.shape[1] as usize;
        let rows: Vec<f64> = (0..n)
            .flat_map(|k| {
                v[(k * b + root) * width as usize..(k * b + root + 1) * width as usize].to_vec()
            })
            .collect();
        if let Some(bad) = rows.iter().position(|x| !x.is_finite()) {
            return Err(field(
                key,
                format!(
                    "frame {}: the root's value is not finite",
                    bad / width as usize
                ),
            ));
        }
        Ok(rows)
    };
    let pos = body("body_pos_w", 3)?;
    let quat = body("body_quat_w", 4)?;
    let mut out: RootAndJoints = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..n {
        out.0
            .push(Vector3::new(pos[3 * k], pos[3 * k + 1], pos[3 * k + 2]));
        let q = Quaternion::new(
            quat[4 * k],
            quat[4 * k + 1],
            quat[4 * k + 2],
            quat[4 * k + 3],
        );
        out.1.push(
            unit_root_quaternion(q, k, "the root's quaternion (wxyz)")
                .map_err(|m| field("body_quat_w", m))?,
        );
        let mut j = [0.0; G1_DOF];
        for (c, &d) in order.iter().enumerate() {
            j[d] = jp[k * G1_DOF + c];
        }
        out.2.push(j);
    }
    Ok(out)
}

/// Reads a BeyondMimic / holosoma npz clip, in either layout (see the module).
pub fn read(path: &Path) -> Result<Motion, MotionError> {
    let mut arrays = read_arrays(path)?;
    let field = field_error(path);
    let fps_arr = arrays
        .get("fps")
        .ok_or_else(|| field("fps", "missing".into()))?;
    let fps = fps_arr
        .to_f64()
        .and_then(|v| v.first().copied())
        .ok_or_else(|| field("fps", "expected one number".into()))?;
    if !(fps > 0.0 && fps.is_finite()) {
        return Err(field("fps", format!("must be positive, got {fps}")));
    }
    let (root_pos, root_quat, joint_pos) = if arrays
        .get("joint_pos")
        .is_some_and(|a| a.shape.len() == 2 && a.shape[1] == G1_DOF as u64)
    {
        body_root_layout(&mut arrays, path)?
    } else {
        root_in_joints_layout(&mut arrays, path)?
    };
    let n = joint_pos.len();
    let mut m = Motion::empty_from_file(path, "npz", fps);
    m.root_pos = root_pos;
    m.root_quat = root_quat;
    m.joint_pos = joint_pos;
    if arrays.contains_key("object_pos_w") {
        let (_, pos) = take_f64(&mut arrays, path, "object_pos_w", Some(3))?.expect("present");
        let (_, quat) = take_f64(&mut arrays, path, "object_quat_w", Some(4))?
            .ok_or_else(|| field("object_quat_w", "missing beside object_pos_w".into()))?;
        if pos.len() / 3 != n || quat.len() / 4 != n {
            return Err(field(
                "object_pos_w",
                format!("expected {n} frames like joint_pos"),
            ));
        }
        m.objects.push(ObjectTrack {
            name: "object".into(),
            pos: pos
                .chunks(3)
                .map(|c| Vector3::new(c[0], c[1], c[2]))
                .collect(),
            quat: quat
                .chunks(4)
                .map(|c| Quaternion::new(c[0], c[1], c[2], c[3]))
                .collect(),
        });
    }
    // An action label written by wbumi's synthesizer, if present.
    m.category = arrays
        .get("category")
        .and_then(|a| a.strings())
        .and_then(|s| s.first().cloned());
    // Everything else (fps included, to keep its dtype) travels untouched.
    m.extras = arrays;
    m.validate()?;
    Ok(m)
}

/// Writes a clip as npz: `joint_pos` (and object tracks) from the motion, every extra array
/// as it was read. A motion without an `fps` extra gets one (`i8` if whole, else `f8`).
pub fn write(m: &Motion, path: &Path) -> Result<(), MotionError> {
    m.validate()?;
    let mut arrays = m.extras.clone();
    let fps_matches = arrays
        .get("fps")
        .and_then(|a| a.to_f64())
        .and_then(|v| v.first().copied())
        == Some(m.fps);
    if !fps_matches {
        let data = if m.fps.fract() == 0.0 {
            NpyData::I64(vec![m.fps as i64])
        } else {
            NpyData::F64(vec![m.fps])
        };
        arrays.insert(
            "fps".into(),
            NpyArray {
                shape: vec![1],
                data,
            },
        );
    }
    let n = m.len();
    let mut jp = Vec::with_capacity(n * 36);
    for k in 0..n {
        let p = m.root_pos[k];
        let q = m.root_quat[k];
        jp.extend_from_slice(&[p.x, p.y, p.z, q.w, q.i, q.j, q.k]);
        jp.extend_from_slice(&m.joint_pos[k]);
    }
    arrays.insert("joint_pos".into(), NpyArray::f64(vec![n as u64, 36], jp));
    if let Some(o) = m.objects.first() {
        let pos: Vec<f64> = o.pos.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        let quat: Vec<f64> = o.quat.iter().flat_map(|q| [q.w, q.i, q.j, q.k]).collect();
        arrays.insert("object_pos_w".into(), NpyArray::f64(vec![n as u64, 3], pos));
        arrays.insert(
            "object_quat_w".into(),
            NpyArray::f64(vec![n as u64, 4], quat),
        );
    }
    write_arrays(path, &arrays)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::synthetic_motion;

    #[test]
    fn npz_round_trip_is_bit_exact() {
        let dir = std::env::temp_dir().join(format!("wbumi-npz-{}", std::process::id()));
        let path = dir.join("clip.npz");
        let mut m = synthetic_motion(40, 50.0);
        m.name = "clip".into();
        m.source = format!("npz:{}", path.display());
        write(&m, &path).unwrap();
        let back = read(&path).unwrap();
        assert_eq!(back.root_pos, m.root_pos);
        assert_eq!(back.root_quat, m.root_quat);
        assert_eq!(back.joint_pos, m.joint_pos);
        assert_eq!(back.fps, 50.0);
        let path2 = dir.join("clip2.npz");
        write(&back, &path2).unwrap();
        let again = read(&path2).unwrap();
        assert_eq!(again.extras, back.extras);
        std::fs::remove_dir_all(&dir).ok();
    }

    fn str_array(v: &[&str]) -> NpyArray {
        NpyArray {
            shape: vec![v.len() as u64],
            data: NpyData::Str {
                width: v
                    .iter()
                    .map(|s| s.chars().count() as u64)
                    .max()
                    .unwrap_or(1),
                values: v.iter().map(|s| s.to_string()).collect(),
            },
        }
    }

    /// A clip in BeyondMimic's layout: joints (T, 29) in `names` order, the root as body
    /// `root` of `bodies` bodies.
    fn beyondmimic_arrays(
        m: &Motion,
        names: &[&str],
        body_names: Option<&[&str]>,
        root: usize,
    ) -> BTreeMap<String, NpyArray> {
        let n = m.len();
        let bodies = body_names.map_or(root + 1, |b| b.len());
        let mut jp = Vec::new();
        for q in &m.joint_pos {
            for name in names {
                jp.push(q[G1_JOINT_NAMES.iter().position(|g| g == name).unwrap()]);
            }
        }
        let (mut pos, mut quat) = (Vec::new(), Vec::new());
        for k in 0..n {
            for b in 0..bodies {
                let (p, q) = if b == root {
                    (m.root_pos[k], m.root_quat[k])
                } else {
                    (Vector3::new(9.0, 9.0, 9.0), Quaternion::identity())
                };
                pos.extend([p.x, p.y, p.z]);
                quat.extend([q.w, q.i, q.j, q.k]);
            }
        }
        let mut a = BTreeMap::new();
        a.insert("fps".into(), NpyArray::f64(vec![1], vec![m.fps]));
        a.insert("joint_pos".into(), NpyArray::f64(vec![n as u64, 29], jp));
        a.insert(
            "body_pos_w".into(),
            NpyArray::f64(vec![n as u64, bodies as u64, 3], pos),
        );
        a.insert(
            "body_quat_w".into(),
            NpyArray::f64(vec![n as u64, bodies as u64, 4], quat),
        );
        a.insert("joint_names".into(), str_array(names));
        if let Some(b) = body_names {
            a.insert("body_names".into(), str_array(b));
        }
        a
    }

    #[test]
    fn beyondmimic_layout_reads_with_its_joint_order_and_pelvis() {
        let dir = std::env::temp_dir().join(format!("wbumi-npzbm-{}", std::process::id()));
        let path = dir.join("bm.npz");
        let m = synthetic_motion(30, 50.0);
        let mut names: Vec<&str> = G1_JOINT_NAMES.to_vec();
        names.reverse();
        let arrays = beyondmimic_arrays(&m, &names, Some(&["torso_link", "pelvis"]), 1);
        write_arrays(&path, &arrays).unwrap();
        let back = read(&path).unwrap();
        assert_eq!(back.joint_pos, m.joint_pos);
        assert_eq!(back.root_pos, m.root_pos);
        assert_eq!(back.root_quat, m.root_quat);
        assert!(!back.extras.contains_key("joint_names"));
        // written back in holosoma's layout, it reads the same
        let path2 = dir.join("back.npz");
        write(&back, &path2).unwrap();
        let again = read(&path2).unwrap();
        assert_eq!(again.joint_pos, m.joint_pos);
        assert_eq!(again.root_pos, m.root_pos);
        // no names: Unitree order, body 0 the root
        let mut plain = beyondmimic_arrays(&m, &G1_JOINT_NAMES, None, 0);
        plain.remove("joint_names");
        write_arrays(&path, &plain).unwrap();
        let back = read(&path).unwrap();
        assert_eq!(
            (back.joint_pos, back.root_pos),
            (m.joint_pos.clone(), m.root_pos.clone())
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn beyondmimic_layout_errors_name_the_array() {
        let dir = std::env::temp_dir().join(format!("wbumi-npzbmbad-{}", std::process::id()));
        let path = dir.join("bm.npz");
        let m = synthetic_motion(10, 50.0);
        let err = |arrays: &BTreeMap<String, NpyArray>| {
            write_arrays(&path, arrays).unwrap();
            read(&path).unwrap_err().to_string()
        };
        let good = beyondmimic_arrays(&m, &G1_JOINT_NAMES, None, 0);
        let mut a = good.clone();
        a.remove("body_quat_w");
        let e = err(&a);
        assert!(e.contains("bm.npz: body_quat_w: missing"), "{e}");
        let mut names: Vec<&str> = G1_JOINT_NAMES.to_vec();
        names[3] = "left_tail_joint";
        let e = err(&beyondmimic_arrays(&m, &G1_JOINT_NAMES, None, 0)
            .into_iter()
            .map(|(k, v)| {
                if k == "joint_names" {
                    (k, str_array(&names))
                } else {
                    (k, v)
                }
            })
            .collect());
        assert!(
            e.contains("joint_names: column 3: \"left_tail_joint\""),
            "{e}"
        );
        let mut a = good.clone();
        a.insert(
            "body_pos_w".into(),
            NpyArray::f64(vec![10, 3], vec![0.0; 30]),
        );
        let e = err(&a);
        assert!(e.contains("body_pos_w: expected shape (10, B, 3)"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn missing_or_bad_arrays_name_the_key() {
        let dir = std::env::temp_dir().join(format!("wbumi-npzbad-{}", std::process::id()));
        let path = dir.join("bad.npz");
        let mut arrays = BTreeMap::new();
        arrays.insert(
            "fps".to_string(),
            NpyArray {
                shape: vec![1],
                data: NpyData::I64(vec![30]),
            },
        );
        arrays.insert(
            "joint_pos".to_string(),
            NpyArray::f64(vec![2, 5], vec![0.0; 10]),
        );
        write_arrays(&path, &arrays).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(
            e.contains("bad.npz: joint_pos: expected shape (T, 36)"),
            "{e}"
        );
        arrays.remove("joint_pos");
        write_arrays(&path, &arrays).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("joint_pos: missing"), "{e}");
        std::fs::write(&path, b"not a zip").unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("archive"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}

//! The G1 sole's contact rectangle: its extents about the sole frame and its corners, shared
//! by the balancing tracker, its CoM planner and its TSID realization.

use nalgebra::Isometry3;

/// Half length (m) of the G1 sole's contact rectangle about the sole frame (x, forward).
pub const SOLE_HALF_LENGTH_M: f64 = 0.085;
/// Half width (m) of the G1 sole's contact rectangle about the sole frame (y).
pub const SOLE_HALF_WIDTH_M: f64 = 0.025;

/// The corners of a sole's contact rectangle ([`SOLE_HALF_LENGTH_M`] x
/// [`SOLE_HALF_WIDTH_M`], each half shrunk by `margin`), in the frame of `sole`'s parent.
pub fn sole_corners(sole: &Isometry3<f64>, margin: f64) -> [nalgebra::Point3<f64>; 4] {
    let hx = (SOLE_HALF_LENGTH_M - margin).max(0.0);
    let hy = (SOLE_HALF_WIDTH_M - margin).max(0.0);
    [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]
        .map(|(x, y)| sole.transform_point(&nalgebra::Point3::new(x, y, 0.0)))
}

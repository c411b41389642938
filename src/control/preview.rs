//! Look-ahead CoM planning for the balancing tracker: a CoM motion whose linear-inverted-
//! pendulum ZMP stays inside the support polygon that the reference's soles give over the
//! next second and a half.
//!
//! A retargeted or synthesized reference carries a CoM path but not the forces that move the
//! CoM along it. Executed as is, a quasi-static weight transfer needs its ZMP at the edge of
//! the G1's 5 cm wide sole to stop the CoM over the new stance foot, and any tracking error
//! tips the robot over that edge. The planner instead treats the reference CoM's ground
//! projection, kept inside the support region of each look-ahead sample
//! ([`support_zmp`]), as the *desired ZMP* `p(t)`, and moves the CoM as the pendulum must
//! for that ZMP: the divergent component of motion (DCM) is the stable solution
//! `ξ(t) = ω ∫₀^∞ e^{-ωs} p(t + s) ds` ([`dcm_of_zmp`]) and the CoM follows
//! `ċ = ω (ξ − c)`. The planned CoM leads the reference's by about `1/ω` ≈ 0.26 s and sways
//! less; its ZMP is `p`, inside the support region by construction.

use nalgebra::{Isometry3, Vector2};

use super::sole::sole_corners;

/// The desired ZMP of one look-ahead sample: the CoM's ground projection `com` kept inside
/// the support region (the stance soles' contact rectangles, each shrunk by `margin`, and
/// their convex hull for two soles). Without a stance sole (a flight phase) it is `com`.
pub fn support_zmp(com: Vector2<f64>, stance: &[Isometry3<f64>], margin: f64) -> Vector2<f64> {
    if stance.is_empty() {
        return com;
    }
    let corners = stance
        .iter()
        .flat_map(|sole| sole_corners(sole, margin))
        .map(|w| Vector2::new(w.x, w.y))
        .collect();
    project_into_hull(&convex_hull(corners), com)
}

/// The convex hull of `points`, counter-clockwise (Andrew's monotone chain; collinear points
/// dropped). Fewer than three distinct points are returned as they are.
fn convex_hull(mut points: Vec<Vector2<f64>>) -> Vec<Vector2<f64>> {
    points.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    points.dedup_by(|a, b| (*a - *b).norm_squared() < 1e-18);
    if points.len() < 3 {
        return points;
    }
    let cross = |o: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Vector2<f64>> = Vec::with_capacity(points.len() + 1);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Vector2<f64>>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for p in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
    }
    hull
}

/// `p` if it lies inside the counter-clockwise convex polygon `hull`, else the nearest point
/// of its boundary (a point or segment for fewer than three vertices).
fn project_into_hull(hull: &[Vector2<f64>], p: Vector2<f64>) -> Vector2<f64> {
    let n = hull.len();
    if n == 0 {
        return p;
    }
    if n == 1 {
        return hull[0];
    }
    let inside = n >= 3
        && (0..n).all(|i| {
            let (a, b) = (hull[i], hull[(i + 1) % n]);
            (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x) >= 0.0
        });
    if inside {
        return p;
    }
    let mut best = hull[0];
    let mut best_d = f64::INFINITY;
    for i in 0..n {
        let (a, b) = (hull[i], hull[(i + 1) % n]);
        let ab = b - a;
        let s = if ab.norm_squared() > 0.0 {
            ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = a + ab * s;
        let d = (p - q).norm_squared();
        if d < best_d {
            best_d = d;
            best = q;
        }
    }
    best
}

/// The DCM `ξ = ω ∫₀^∞ e^{-ωs} p(s) ds` of a desired ZMP given as `(s, p)` samples at
/// increasing times from now (the first at `s = 0`), linear between samples and held after
/// the last. Exact for that piecewise-linear `p`: a constant ZMP gives `ξ = p`, a ZMP moving
/// at `v` for ever gives `ξ = p(0) + v/ω`.
pub fn dcm_of_zmp(samples: &[(f64, Vector2<f64>)], omega: f64) -> Vector2<f64> {
    let Some(&(_, last)) = samples.last() else {
        return Vector2::zeros();
    };
    let mut xi = Vector2::zeros();
    for w in samples.windows(2) {
        let ((a, pa), (b, pb)) = (w[0], w[1]);
        let h = b - a;
        let ea = (-omega * a).exp();
        let eb = (-omega * b).exp();
        xi += pa * (ea - eb);
        if h > 1e-12 {
            // ω ∫_a^b e^{-ωs} (s - a) ds / h, times the slope's rise
            let ramp = ea * (1.0 - (-omega * h).exp() * (1.0 + omega * h)) / (omega * h);
            xi += (pb - pa) * ramp;
        }
    }
    let t_end = samples.last().map_or(0.0, |s| s.0);
    xi + last * (-omega * t_end).exp()
}

/// The planned CoM at one tick, in the reference's world frame (horizontal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ComPlan {
    /// Planned CoM (m).
    pub com: Vector2<f64>,
    /// Planned CoM velocity (m/s).
    pub vel: Vector2<f64>,
    /// Planned DCM `c + ċ/ω` (m).
    pub dcm: Vector2<f64>,
    /// The desired ZMP now (m): where the planned motion puts the centre of pressure.
    pub zmp: Vector2<f64>,
}

/// Integrates the planned CoM from tick to tick: `ċ = ω (ξ − c)` with `ξ` from the
/// look-ahead ZMP ([`dcm_of_zmp`]).
#[derive(Debug, Clone, Default)]
pub struct ComPlanner {
    com: Option<Vector2<f64>>,
}

impl ComPlanner {
    /// Forgets the planned CoM (the next step starts it at the ZMP's DCM).
    pub fn reset(&mut self) {
        self.com = None;
    }

    /// Advances the plan by `dt` for the desired ZMP samples `zmp` (`(s, p)`, `s = 0` first)
    /// and returns it. The first call starts the CoM at the samples' DCM (at rest when the
    /// ZMP is constant).
    pub fn step(&mut self, zmp: &[(f64, Vector2<f64>)], omega: f64, dt: f64) -> ComPlan {
        let xi = dcm_of_zmp(zmp, omega);
        let com = match self.com {
            // exact for a DCM held over the tick
            Some(c) => xi + (c - xi) * (-omega * dt).exp(),
            None => xi,
        };
        self.com = Some(com);
        ComPlan {
            com,
            vel: (xi - com) * omega,
            dcm: xi,
            zmp: zmp.first().map_or(com, |s| s.1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::sole::{SOLE_HALF_LENGTH_M, SOLE_HALF_WIDTH_M};
    use nalgebra::UnitQuaternion;

    fn sole(x: f64, y: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, 0.0),
            UnitQuaternion::identity(),
        )
    }

    #[test]
    fn the_desired_zmp_stays_inside_the_support_region() {
        let (l, r) = (sole(0.0, 0.1), sole(0.0, -0.1));
        let m = 0.01;
        // between the feet: inside the hull of both soles, unchanged
        let p = Vector2::new(0.02, 0.03);
        assert!((support_zmp(p, &[l, r], m) - p).norm() < 1e-12);
        // in front of both soles: onto the hull's front edge (x = 0.085 - margin)
        let q = support_zmp(Vector2::new(0.3, 0.0), &[l, r], m);
        assert!((q - Vector2::new(SOLE_HALF_LENGTH_M - m, 0.0)).norm() < 1e-12);
        // one sole: into its shrunk rectangle, corner included
        let q = support_zmp(Vector2::new(0.0, 0.0), &[l], m);
        assert!((q - Vector2::new(0.0, 0.1 - (SOLE_HALF_WIDTH_M - m))).norm() < 1e-12);
        let q = support_zmp(Vector2::new(0.5, 0.5), &[l], m);
        assert!(
            (q - Vector2::new(SOLE_HALF_LENGTH_M - m, 0.1 + SOLE_HALF_WIDTH_M - m)).norm() < 1e-12
        );
        // a turned sole: the rectangle turns with it
        let turned = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let q = support_zmp(Vector2::new(0.2, 0.0), &[turned], 0.0);
        assert!((q - Vector2::new(SOLE_HALF_WIDTH_M, 0.0)).norm() < 1e-9);
        // flight: no constraint
        assert_eq!(support_zmp(p, &[], m), p);
    }

    #[test]
    fn the_dcm_of_a_zmp_path_matches_the_pendulum() {
        let omega = 3.5;
        // a constant ZMP: the DCM sits on it
        let c = Vector2::new(0.1, -0.2);
        let samples: Vec<_> = (0..10).map(|k| (k as f64 * 0.1, c)).collect();
        assert!((dcm_of_zmp(&samples, omega) - c).norm() < 1e-12);
        // a ZMP moving at v over the horizon T, held after: ξ = p0 + v (1 - e^{-ωT}) / ω
        let v = Vector2::new(0.2, 0.05);
        let t_end = 1.6;
        let ramp: Vec<_> = (0..=32)
            .map(|k| {
                let s = k as f64 * t_end / 32.0;
                (s, c + v * s)
            })
            .collect();
        let want = c + v * (1.0 - (-omega * t_end).exp()) / omega;
        assert!((dcm_of_zmp(&ramp, omega) - want).norm() < 1e-12);
        // unevenly spaced samples of the same ramp give the same DCM
        let mut uneven = ramp.clone();
        uneven.remove(5);
        uneven.remove(17);
        uneven[1].0 = 0.013;
        uneven[1].1 = c + v * 0.013;
        assert!((dcm_of_zmp(&uneven, omega) - want).norm() < 1e-12);
    }

    #[test]
    fn the_planned_com_obeys_the_pendulum_and_anticipates_a_step() {
        // the desired ZMP steps 10 cm sideways 0.5 s from now: the plan starts moving
        // before the step, towards it, and the pendulum's ZMP c - c''/ω² is the desired one
        let omega = 3.6;
        let dt = 0.02;
        let zmp_at = |t: f64| Vector2::new(0.0, if t < 0.5 { 0.0 } else { 0.1 });
        let mut planner = ComPlanner::default();
        let mut coms = Vec::new();
        let mut zmps = Vec::new();
        for tick in 0..100 {
            let now = tick as f64 * dt;
            let samples: Vec<_> = (0..=160)
                .map(|k| {
                    let s = k as f64 * 0.01;
                    (s, zmp_at(now + s))
                })
                .collect();
            let plan = planner.step(&samples, omega, dt);
            coms.push(plan.com);
            zmps.push(plan.zmp);
        }
        // before the step the CoM already moves towards it (monotonically)
        assert!(coms[1].y > 0.0 && coms[20].y > coms[10].y && coms[24].y < 0.1);
        // ... and ends on the new ZMP
        assert!((coms[99].y - 0.1).abs() < 1e-3, "{}", coms[99].y);
        // the pendulum's ZMP of the planned CoM (central differences) is the desired one,
        // away from the step where the desired ZMP jumps
        for k in (2..98).filter(|k| !(23..=27).contains(k)) {
            let acc = (coms[k + 1] - coms[k] * 2.0 + coms[k - 1]) / (dt * dt);
            let p = coms[k] - acc / (omega * omega);
            assert!((p - zmps[k]).norm() < 4e-3, "tick {k}: {p} vs {}", zmps[k]);
        }
    }
}

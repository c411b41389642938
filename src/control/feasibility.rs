//! What a reference asks of the ground: the contact wrench its motion needs (the inverse
//! dynamics' unactuated root rows, [`RobotModel::contact_wrench`]), checked against what
//! the soles it stands on can give. A reference that needs the ground to pull, to push
//! outside the soles, or to push at all while no sole is down cannot be tracked as it is by
//! any tracker; one that tracks it closely falls there, one that keeps balance departs from
//! it.
//!
//! Only the soles are support: a reference that leans on its hands or knees (the holosoma
//! crawl) reads as having no support there.
//!
//! The motion's velocity and acceleration are central differences of the reference
//! configuration over [`DemandOptions::step_s`] (a retargeted clip's frames, differenced at
//! their own rate, give accelerations dominated by noise).

use nalgebra::{Isometry3, Vector2, Vector3};

use super::preview::support_zmp;
use crate::robot::{g1_frames, Configuration, ContactWrench, RobotModel};

/// The thresholds of [`reference_demand`].
#[derive(Debug, Clone, PartialEq)]
pub struct DemandOptions {
    /// A reference sole whose origin is below this height (m) can carry weight (the
    /// tracker's contact height: retargeted clips stand on tilted feet).
    pub contact_height_m: f64,
    /// The sampling and differencing step (s).
    pub step_s: f64,
    /// The ground must push up with at least this share of the weight; less, and the motion
    /// needs the ground to pull (or a fall or a jump the reference does not show).
    pub min_normal_share: f64,
    /// A zero-moment point more than this far (m) outside the support region of the
    /// reference's down soles needs the ground to pull at their edges.
    pub zmp_tolerance_m: f64,
    /// Coulomb friction between soles and ground: a horizontal force beyond `friction`
    /// times the normal one slides the soles.
    pub friction: f64,
    /// A centroidal angular momentum rate that alone moves the zero-moment point this far
    /// (m) from the pendulum's (`|ṅ_G,xy| / f_z`) is a spin that no plan of the centre of
    /// mass absorbs: only a change of the whole-body motion (arms, torso, swing leg) does.
    pub spin_tolerance_m: f64,
    /// A demand the ground cannot meet for at least this long (s) makes the reference
    /// infeasible from where it began ([`ReferenceDemand::first_infeasible_s`]); shorter
    /// ones a tracker absorbs.
    pub min_duration_s: f64,
}

impl Default for DemandOptions {
    fn default() -> Self {
        Self {
            contact_height_m: 0.05,
            step_s: 1.0 / 30.0,
            min_normal_share: 0.1,
            zmp_tolerance_m: 0.02,
            friction: 1.0,
            spin_tolerance_m: 0.05,
            min_duration_s: 0.1,
        }
    }
}

/// Why the ground cannot give what a reference asks at a sample, the first reason that
/// holds in this order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Infeasible {
    /// The motion needs the ground to push up with less than the least share of the
    /// weight, or to pull ([`DemandOptions::min_normal_share`]).
    Pull,
    /// No reference sole is down, but the motion needs the ground's push.
    NoSupport,
    /// The zero-moment point lies outside the down soles' support region.
    ZmpOutside,
    /// The horizontal force exceeds the friction cone.
    Slide,
}

/// What a reference asks of the ground over its duration ([`reference_demand`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReferenceDemand {
    /// Seconds examined.
    pub seconds: f64,
    /// Seconds the reference has no sole down ("airborne", whatever its force).
    pub airborne_s: f64,
    /// Seconds each reason holds ([`Infeasible`] order: pull, no support, ZMP outside,
    /// slide).
    pub pull_s: f64,
    /// See `pull_s`.
    pub no_support_s: f64,
    /// See `pull_s`.
    pub zmp_outside_s: f64,
    /// See `pull_s`.
    pub slide_s: f64,
    /// The farthest the zero-moment point lies outside the support region (m).
    pub zmp_outside_max_m: f64,
    /// Seconds the motion's centroidal angular momentum rate alone moves the zero-moment
    /// point more than [`DemandOptions::spin_tolerance_m`] (while the ground pushes).
    pub spin_s: f64,
    /// The farthest the angular momentum rate alone moves the zero-moment point (m).
    pub spin_offset_max_m: f64,
    /// When the first such spin of at least [`DemandOptions::min_duration_s`] begins (s).
    pub first_spin_s: Option<f64>,
    /// When the first demand the ground cannot meet for [`DemandOptions::min_duration_s`]
    /// begins (s); none when the reference is feasible throughout.
    pub first_infeasible_s: Option<f64>,
    /// Its reason.
    pub first_reason: Option<Infeasible>,
}

/// A run of consecutive samples for which a condition holds.
#[derive(Debug, Default)]
struct Run {
    start: Option<f64>,
}

impl Run {
    /// Adds the sample at `t` (lasting `dt`); the run's start once it has lasted `min` s.
    fn update(&mut self, holds: bool, t: f64, dt: f64, min: f64) -> Option<f64> {
        if !holds {
            self.start = None;
            return None;
        }
        let start = *self.start.get_or_insert(t);
        (t + dt - start >= min - 1e-9).then_some(start)
    }
}

/// The generalized velocity that takes `from` to `to` in `dt` (root linear velocity, world
/// angular velocity, joint rates), the inverse of [`Configuration::integrate`] for a
/// constant velocity.
pub fn velocity_between(from: &Configuration, to: &Configuration, dt: f64) -> Vec<f64> {
    let lin = (to.base.translation.vector - from.base.translation.vector) / dt;
    let ang = (to.base.rotation * from.base.rotation.inverse()).scaled_axis() / dt;
    let mut v = Vec::with_capacity(6 + from.q.len());
    v.extend_from_slice(lin.as_slice());
    v.extend_from_slice(ang.as_slice());
    v.extend(from.q.iter().zip(&to.q).map(|(a, b)| (b - a) / dt));
    v
}

/// The contact wrench the motion through three configurations needs at the middle one
/// (`(time, configuration)` each, times increasing; the first or the last may be the middle
/// one itself, for a one-sided difference): velocity and acceleration by differences.
pub fn wrench_between(
    model: &RobotModel,
    prev: (f64, &Configuration),
    cur: (f64, &Configuration),
    next: (f64, &Configuration),
) -> ContactWrench {
    let (span_prev, span_next) = (cur.0 - prev.0, next.0 - cur.0);
    let v_in = if span_prev > 0.0 {
        velocity_between(prev.1, cur.1, span_prev)
    } else {
        velocity_between(cur.1, next.1, span_next.max(1e-9))
    };
    let v_out = if span_next > 0.0 {
        velocity_between(cur.1, next.1, span_next)
    } else {
        v_in.clone()
    };
    let mid = (0.5 * (span_prev + span_next)).max(1e-9);
    let v: Vec<f64> = v_in
        .iter()
        .zip(&v_out)
        .map(|(a, b)| 0.5 * (a + b))
        .collect();
    let a: Vec<f64> = v_in
        .iter()
        .zip(&v_out)
        .map(|(a, b)| (b - a) / mid)
        .collect();
    model.contact_wrench(cur.1, &v, &a, &Vector3::new(0.0, 0.0, -9.81))
}

/// How far (m, world x/y) the wrench's moment about the centre of mass `com` moves its
/// zero-moment point from the pendulum's, `(−n_G,y, n_G,x) / f_z`: the part of the ZMP the
/// centroidal angular momentum rate sets. None where the wrench does not push up by
/// `min_normal_n`.
pub fn spin_shift(
    wrench: &ContactWrench,
    com: &Vector3<f64>,
    min_normal_n: f64,
) -> Option<Vector2<f64>> {
    let f = wrench.force;
    if f.z < min_normal_n.max(1e-9) {
        return None;
    }
    let n = wrench.moment - com.cross(&f);
    Some(Vector2::new(-n.y, n.x) / f.z)
}

/// What the reference `reference_at(t)` (configurations, the ground at `z = 0`) asks of the
/// ground from `0` to `duration` seconds, sampled every [`DemandOptions::step_s`]. Soles are
/// the G1's sole frames; a model without them has no support anywhere.
pub fn reference_demand(
    model: &RobotModel,
    reference_at: &dyn Fn(f64) -> Configuration,
    duration: f64,
    opts: &DemandOptions,
) -> ReferenceDemand {
    let h = opts.step_s;
    let soles: Vec<usize> = [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE]
        .iter()
        .filter_map(|n| model.link_index(n))
        .collect();
    let weight = model.total_mass() * 9.81;
    let mut demand = ReferenceDemand {
        seconds: 0.0,
        airborne_s: 0.0,
        pull_s: 0.0,
        no_support_s: 0.0,
        zmp_outside_s: 0.0,
        slide_s: 0.0,
        zmp_outside_max_m: 0.0,
        spin_s: 0.0,
        spin_offset_max_m: 0.0,
        first_spin_s: None,
        first_infeasible_s: None,
        first_reason: None,
    };
    // the current runs of samples the ground cannot serve, and of spinning samples
    let (mut infeasible_run, mut spin_run) = (Run::default(), Run::default());
    let mut run_reason = None;
    let steps = (duration / h).floor() as usize;
    for k in 0..=steps {
        let t = k as f64 * h;
        let (t_prev, t_next) = ((t - h).max(0.0), (t + h).min(duration));
        if t_next <= t_prev {
            break;
        }
        let (c_prev, c, c_next) = (reference_at(t_prev), reference_at(t), reference_at(t_next));
        let wrench = wrench_between(model, (t_prev, &c_prev), (t, &c), (t_next, &c_next));
        let fk = model.forward_kinematics(&c);
        let down: Vec<Isometry3<f64>> = soles
            .iter()
            .map(|&l| fk.poses[l])
            .filter(|p| p.translation.vector.z < opts.contact_height_m)
            .collect();
        let dt = if k == steps { duration - t } else { h };
        demand.seconds += dt;
        if down.is_empty() {
            demand.airborne_s += dt;
        }
        // the zero-moment point, where the ground pushes (none where the motion needs it
        // to push with less than the least share, or to pull)
        let zmp = wrench.zmp(0.0, opts.min_normal_share * weight);
        // its shift by the angular momentum rate about the CoM
        let com = model.center_of_mass(&fk);
        let spinning = match spin_shift(&wrench, &com, opts.min_normal_share * weight) {
            Some(shift) => {
                demand.spin_offset_max_m = demand.spin_offset_max_m.max(shift.norm());
                shift.norm() > opts.spin_tolerance_m
            }
            None => false,
        };
        if spinning {
            demand.spin_s += dt;
        }
        if let Some(start) = spin_run.update(spinning, t, dt, opts.min_duration_s) {
            demand.first_spin_s.get_or_insert(start);
        }
        let reason = match zmp {
            None => Some(Infeasible::Pull),
            Some(_) if down.is_empty() => Some(Infeasible::NoSupport),
            Some(p) => {
                let p = p.coords.xy();
                let outside = (p - support_zmp(p, &down, 0.0)).norm();
                demand.zmp_outside_max_m = demand.zmp_outside_max_m.max(outside);
                if outside > opts.zmp_tolerance_m {
                    Some(Infeasible::ZmpOutside)
                } else if wrench.force.xy().norm() > opts.friction * wrench.force.z {
                    Some(Infeasible::Slide)
                } else {
                    None
                }
            }
        };
        match reason {
            Some(Infeasible::Pull) => demand.pull_s += dt,
            Some(Infeasible::NoSupport) => demand.no_support_s += dt,
            Some(Infeasible::ZmpOutside) => demand.zmp_outside_s += dt,
            Some(Infeasible::Slide) => demand.slide_s += dt,
            None => {}
        }
        // a run lasts while any reason holds; it is named by its first sample's
        if infeasible_run.start.is_none() {
            run_reason = reason;
        }
        if let Some(start) = infeasible_run.update(reason.is_some(), t, dt, opts.min_duration_s) {
            if demand.first_infeasible_s.is_none() {
                demand.first_infeasible_s = Some(start);
                demand.first_reason = run_reason;
            }
        }
    }
    demand
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{load_g1, standing::standing_configuration};

    fn stand() -> (RobotModel, Configuration) {
        let (model, table) = load_g1().unwrap();
        let cfg = standing_configuration(&model, &table);
        (model, cfg)
    }

    #[test]
    fn velocity_between_undoes_integrate() {
        let (model, cfg) = stand();
        let v: Vec<f64> = (0..model.nv()).map(|k| ((k as f64) * 0.7).sin()).collect();
        let moved = cfg.integrate(&v, 0.01);
        let back = velocity_between(&cfg, &moved, 0.01);
        for (a, b) in v.iter().zip(&back) {
            assert!((a - b).abs() < 1e-9, "{a} against {b}");
        }
    }

    #[test]
    fn standing_still_asks_nothing_the_ground_cannot_give() {
        let (model, cfg) = stand();
        let d = reference_demand(&model, &|_| cfg.clone(), 2.0, &DemandOptions::default());
        assert!((d.seconds - 2.0).abs() < 1e-9, "{}", d.seconds);
        assert_eq!(d.first_infeasible_s, None, "{d:?}");
        assert_eq!(
            d.airborne_s + d.pull_s + d.zmp_outside_s + d.no_support_s + d.slide_s,
            0.0
        );
        assert!(d.zmp_outside_max_m < 1e-9);
    }

    #[test]
    fn a_sway_beyond_the_toes_a_fall_and_a_hover_are_each_infeasible_for_their_reason() {
        let (model, cfg) = stand();
        let opts = DemandOptions::default();
        // the whole body swaying forward and back, 4 cm at 2 Hz: the CoM stays over the
        // soles but its acceleration (0.04 (4π)² ≈ 6.3 m/s²) puts the ZMP ~ 0.5 m beyond them
        let sway = |t: f64| {
            let mut c = cfg.clone();
            c.base.translation.vector.x += 0.04 * (4.0 * std::f64::consts::PI * t).sin();
            c
        };
        let d = reference_demand(&model, &sway, 2.0, &opts);
        assert_eq!(d.first_reason, Some(Infeasible::ZmpOutside), "{d:?}");
        assert!(d.zmp_outside_max_m > 0.2, "{d:?}");
        // the same sway, 2 mm at 0.5 Hz, asks nothing impossible
        let slow = |t: f64| {
            let mut c = cfg.clone();
            c.base.translation.vector.x += 0.002 * (std::f64::consts::PI * t).sin();
            c
        };
        assert_eq!(
            reference_demand(&model, &slow, 2.0, &opts).first_infeasible_s,
            None
        );
        // falling freely from t = 0.5 s: the ground would have to pull
        let fall = |t: f64| {
            let mut c = cfg.clone();
            let s = (t - 0.5).max(0.0);
            c.base.translation.vector.z -= 0.5 * 9.81 * s * s;
            c
        };
        let d = reference_demand(&model, &fall, 1.0, &opts);
        assert_eq!(d.first_reason, Some(Infeasible::Pull), "{d:?}");
        let start = d.first_infeasible_s.unwrap();
        assert!((start - 0.5).abs() < 0.05, "{start}");
        // hovering 20 cm up, still: no sole is down
        let hover = |_| {
            let mut c = cfg.clone();
            c.base.translation.vector.z += 0.2;
            c
        };
        let d = reference_demand(&model, &hover, 1.0, &opts);
        assert_eq!(d.first_reason, Some(Infeasible::NoSupport), "{d:?}");
        assert!((d.airborne_s - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_body_turned_about_its_centre_of_mass_spins_the_zmp_away_a_slow_turn_does_not() {
        // the whole standing body pitched about its CoM at a constant angular acceleration
        // α: the CoM stays, so only the angular momentum rate I_yy α moves the ZMP
        let (model, cfg) = stand();
        let opts = DemandOptions::default();
        let com0 = model.center_of_mass(&model.forward_kinematics(&cfg));
        let turned = |alpha: f64| {
            let cfg = cfg.clone();
            move |t: f64| {
                let rot =
                    nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.5 * alpha * t * t, 0.0);
                let mut c = cfg.clone();
                c.base = nalgebra::Translation3::from(com0)
                    * rot
                    * nalgebra::Translation3::from(-com0)
                    * cfg.base;
                c
            }
        };
        let fast = reference_demand(&model, &turned(10.0), 0.4, &opts);
        assert!(fast.first_spin_s.is_some_and(|t| t < 0.05), "{fast:?}");
        assert!(fast.spin_offset_max_m > 0.06, "{fast:?}");
        assert_eq!(fast.pull_s, 0.0, "the CoM does not move: {fast:?}");
        let slow = reference_demand(&model, &turned(0.5), 0.4, &opts);
        assert_eq!(slow.first_spin_s, None, "{slow:?}");
        assert!(slow.spin_offset_max_m < 0.01, "{slow:?}");
        let still = reference_demand(&model, &|_| cfg.clone(), 1.0, &opts);
        assert!(
            still.spin_offset_max_m < 1e-9 && still.spin_s == 0.0,
            "{still:?}"
        );
    }
}

//! Which reference soles are in stance, and the filtered reference CoM.

#[allow(unused_imports)]
use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};

#[allow(unused_imports)]
use super::soles::*;
use crate::control::gains::BalanceGains;

/// Which reference soles are in stance: a sole comes into stance when it is below
/// [`BalanceGains::contact_height_m`] and slower than [`BalanceGains::contact_speed_m_s`],
/// and leaves it when it rises above that height, once it has risen
/// [`BalanceGains::contact_lift_m`] above the height at which its stance began (its lowest
/// corner's), or once every corner has slid [`BalanceGains::contact_slide_m`] from where it
/// was then while it carries less than [`BalanceGains::contact_slide_share`] of the
/// reference's weight; a sole that left stance comes back only below that band. The last
/// stance sole stays in stance while it is low: a standing foot that wobbles or slides a
/// few millimetres in the clip (the synthesized walks' do) is not a flight phase, and a
/// tick without a stance sole plays the bare reference with plain PD (a kick to the swing
/// leg) and forgets where the soles were planted.
#[derive(Debug, Clone, Default)]
pub(super) struct StanceDetector {
    /// The height (m) of each sole's lowest corner in the reference when its stance began;
    /// none in swing.
    pub(super) began: [Option<f64>; 2],
    /// Where each stance sole's corners were (x, y) when its stance began.
    pub(super) began_corners: [[Vector2<f64>; 4]; 2],
    /// The same height of each swinging sole's last stance.
    pub(super) floor: [Option<f64>; 2],
}

impl StanceDetector {
    /// Takes the reference soles' poses and speeds of this tick; which are in stance.
    pub(super) fn update(
        &mut self,
        soles: &[Isometry3<f64>; 2],
        speed: [f64; 2],
        com: Vector2<f64>,
        g: &BalanceGains,
    ) -> [bool; 2] {
        let was = self.began;
        // the reference's weight share of each sole: by where its CoM projects between the
        // two stance soles; a sole standing alone carries all of it
        let share = |s: usize| -> f64 {
            if was[1 - s].is_none() {
                return 1.0;
            }
            1.0 - segment_fraction(
                soles[s].translation.vector.xy(),
                soles[1 - s].translation.vector.xy(),
                com,
            )
        };
        let z = soles.map(|p| p.translation.vector.z);
        // the lift is the lowest corner's: a foot that tips onto its toe or heel (the
        // retargeted box carry's squat raises a sole frame 2 cm so) still stands
        let corners = soles.map(|p| sole_corners(&p, 0.0));
        let low = corners.map(|c| lowest_corner_z(&c));
        for s in 0..2 {
            let low_enough = z[s] < g.contact_height_m;
            let below_band = |z0: f64| low[s] < z0 + g.contact_lift_m;
            let corners = corners[s].map(|c| c.coords.xy());
            // the least any corner has moved since the stance began: a sole that tips or
            // pivots about a corner has not slid
            let slid = || {
                share(s) < g.contact_slide_share
                    && (0..4)
                        .map(|k| (corners[k] - self.began_corners[s][k]).norm())
                        .fold(f64::INFINITY, f64::min)
                        >= g.contact_slide_m
            };
            self.began[s] = match was[s] {
                Some(z0) if low_enough && below_band(z0) && !slid() => Some(z0),
                Some(_) => None,
                None if low_enough
                    && speed[s] < g.contact_speed_m_s
                    && self.floor[s].map_or(true, below_band) =>
                {
                    self.began_corners[s] = corners;
                    Some(low[s])
                }
                None => None,
            };
        }
        if self.began == [None, None] {
            for s in 0..2 {
                if z[s] < g.contact_height_m {
                    self.began[s] = was[s];
                }
            }
        }
        for s in 0..2 {
            if let (Some(z0), None) = (was[s], self.began[s]) {
                self.floor[s] = Some(z0);
            }
        }
        self.began.map(|b| b.is_some())
    }
}

/// Filtered velocity and acceleration of the reference CoM. Differences of a reference
/// sampled at the control rate from 30 Hz frames are steps: both are low-passed.
#[derive(Debug, Clone, Default)]
pub(super) struct RefComFilter {
    pub(super) prev: Option<Vector3<f64>>,
    pub(super) vel: Vector3<f64>,
    pub(super) acc: Vector3<f64>,
}

impl RefComFilter {
    /// Takes the CoM of this tick (period `dt`, filter time constant `tau`).
    pub(super) fn update(&mut self, com: &Vector3<f64>, dt: f64, tau: f64) {
        let raw_vel = self.prev.map_or(Vector3::zeros(), |p| (com - p) / dt);
        self.prev = Some(*com);
        let alpha = dt / (tau + dt);
        let prev_vel = self.vel;
        self.vel += (raw_vel - self.vel) * alpha;
        let raw_acc = (self.vel - prev_vel) / dt;
        self.acc += (raw_acc - self.acc) * alpha;
    }
}

//! The balancing tracker's gains and thresholds, with their checks.

/// Gains and thresholds of the balancing tracker (a TOML table of them may leave any out:
/// the missing ones take their defaults; unknown names are refused).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BalanceGains {
    /// DCM feedback gain on the IK's CoM target (dimensionless): a trade-off between
    /// synthesized walks (fewer falls at 1.0) and the closed-loop suites (more upright at 0.5).
    pub k_dcm: f64,
    /// Largest CoM correction (m).
    pub max_com_shift_m: f64,
    /// Pelvis attitude feedback gain (dimensionless).
    pub k_tilt: f64,
    /// Largest attitude correction (rad).
    pub max_tilt_rad: f64,
    /// A reference sole below this height (m) and slower than `contact_speed_m_s` comes into
    /// stance (the paper's contact rule, on the sole; the height is generous because
    /// retargeted clips often stand on a tilted foot); above it, it leaves stance.
    pub contact_height_m: f64,
    /// See `contact_height_m` (m/s). Only for coming into stance: a stance sole leaves by
    /// `contact_lift_m` or `contact_slide_m`, not by its speed, because the generator's
    /// references jitter a standing foot by up to 1.7 cm (0.86 m/s) from one tick to the
    /// next.
    pub contact_speed_m_s: f64,
    /// A reference sole in stance leaves it once its lowest corner rises this far (m) above
    /// where it was when its stance began, however slowly: a shuffling step that lifts a few
    /// centimetres below `contact_speed_m_s` (the synthesized turns do) is a step; a foot
    /// that tips onto its toe or heel is not.
    pub contact_lift_m: f64,
    /// A reference sole in stance leaves it once every corner of its contact rectangle has
    /// moved this far (m, in the plane) from where it was when its stance began, while it
    /// carries little weight (`contact_slide_share`): the foot slides or spins in the
    /// reference with no point of it fixed on the ground. A foot that
    /// tips or pivots about a corner keeps that corner and stays; jitter that does not add up
    /// stays.
    pub contact_slide_m: f64,
    /// A sole that slides (`contact_slide_m`) leaves stance only while it carries less than
    /// this share of the reference's weight (by where the reference CoM projects on the segment
    /// between the soles; a sole standing alone carries all of it): a walk's shuffling step
    /// slides an unloaded foot, a dancer twists on a loaded one.
    pub contact_slide_share: f64,
    /// A measured stance sole below this height (m) and pressing on the ground with more
    /// than `touchdown_force_n` has touched down and carries weight.
    pub touchdown_height_m: f64,
    /// See `touchdown_height_m` (N; about 6 % of the G1's weight). A sole that skims the ground
    /// at the end of its swing is not yet a foothold: planted there, it would be held where it
    /// passed. A robot without foot force readings (zero on both feet) goes by the height
    /// alone.
    pub touchdown_force_n: f64,
    /// A planted sole that is still down and loaded (see `touchdown_height_m`) but has slipped
    /// more than this (m, in the plane) from where it was planted is planted again where it now
    /// is: holding the old pose cannot move a loaded sole back (friction holds it), so the IK,
    /// whose floating base must satisfy both soles' targets, would twist the whole body.
    pub replant_m: f64,
    /// See `replant_m` (rad, yaw).
    pub replant_yaw_rad: f64,
    /// IK iterations per control tick.
    pub ik_iterations: usize,
    /// Largest change (rad) of a leg joint in one IK iteration (the IK's own limit, 0.3, stays
    /// on the other joints: a throw needs the arm's speed). At 0.3, two iterations could
    /// straighten a stance knee by 0.63 rad in one tick to reach a swing target far ahead,
    /// launching the robot off its stance sole; the legs then lag a fast reference more.
    pub ik_max_leg_step_rad: f64,
    /// ZMP feedback gain: the desired ZMP is the planned one plus `k_zmp (ξ − ξ_ref)`; above 1
    /// the ZMP alone pushes the DCM back to the plan; below 1 the CoM command's DCM feedback
    /// (`k_dcm`) does the rest.
    pub k_zmp: f64,
    /// The desired ZMP and every sole's centre of pressure stay this far (m) inside the
    /// sole's contact rectangle ([`SOLE_HALF_LENGTH_M`] x [`SOLE_HALF_WIDTH_M`]).
    pub cop_margin_m: f64,
    /// Time constant (s) of the filter on the reference CoM velocity and acceleration.
    pub ref_filter_s: f64,
    /// Foot force difference control gain (m per N·s).
    pub k_force: f64,
    /// Time constant (s) with which the sole height offset decays.
    pub force_decay_s: f64,
    /// Largest sole height offset (m).
    pub max_force_dz_m: f64,
    /// Proportional gains of a swing leg, as a fraction of the actuator table's.
    pub swing_gain_scale: f64,
    /// Derivative gains of a swing leg, as a fraction of the actuator table's (full damping
    /// with half stiffness: a swing foot at half damping overshot its landing spot by up to
    /// 10 cm).
    pub swing_damping_scale: f64,
    /// How far ahead (s) the CoM planner looks along the reference when the caller shows
    /// it ([`Tracker::look_ahead`]); 0 turns the planner off.
    pub look_ahead_s: f64,
    /// Spacing (s) of the look-ahead samples.
    pub look_ahead_spacing_s: f64,
    /// The planned ZMP stays this far (m) inside the contact rectangle of a sole standing
    /// alone.
    pub plan_margin_m: f64,
    /// The planned ZMP stays this far (m) inside the support of two stance soles (the hull of
    /// their contact rectangles, each shrunk by this; from [`SOLE_HALF_WIDTH_M`] on, a sole's
    /// rectangle is its centre line). Retargeted poses lean the CoM to within a centimetre or
    /// two of the toes, and a plan that follows them there leaves the ZMP feedback no room.
    pub plan_margin_double_m: f64,
    /// A sole the reference lifts while it still carries more than this share of the
    /// weight (at its last planted tick) is let go over `lift_blend_s` instead of at once.
    /// A walk's step lifts an unloaded foot and is left alone.
    pub lift_load_share: f64,
    /// Time constant (s) of a loaded sole's lift-off (see `lift_load_share`; 0 lets every sole
    /// go at once): its last contribution to the anchor is kept with a weight that decays from
    /// its load share, and its swing target starts where it was held, the offset to where the
    /// anchored reference puts it decaying (without it, a lift tick could move the anchor by
    /// centimetres and the swing target further).
    pub lift_blend_s: f64,
    /// The gains of the torque-level realization, the `tsid` tracker's alone (a
    /// `[balance_gains.tsid]` table in a file).
    pub tsid: TsidGains,
}

impl Default for BalanceGains {
    fn default() -> Self {
        Self {
            k_dcm: 0.5,
            max_com_shift_m: 0.05,
            k_tilt: 0.5,
            max_tilt_rad: 0.2,
            contact_height_m: 0.05,
            contact_speed_m_s: 0.2,
            contact_lift_m: 0.015,
            contact_slide_m: 0.005,
            contact_slide_share: 0.25,
            touchdown_height_m: 0.01,
            touchdown_force_n: 20.0,
            replant_m: 0.005,
            replant_yaw_rad: 0.01,
            ik_iterations: 2,
            ik_max_leg_step_rad: 0.05,
            k_zmp: 0.5,
            cop_margin_m: 0.005,
            ref_filter_s: 0.05,
            k_force: 1e-3,
            force_decay_s: 0.5,
            max_force_dz_m: 0.03,
            swing_gain_scale: 0.5,
            swing_damping_scale: 1.0,
            look_ahead_s: 1.6,
            look_ahead_spacing_s: 0.05,
            plan_margin_m: 0.015,
            plan_margin_double_m: 0.045,
            lift_load_share: 0.1,
            lift_blend_s: 0.2,
            tsid: TsidGains::default(),
        }
    }
}

/// Gains of the torque-level realization of the stabilizer ([`super::tsid`], the `tsid`
/// tracker): its QP's task weights and stiffnesses, contact model and inner PD.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TsidGains {
    /// Friction coefficient of the contact forces' linearized
    /// cones (the simulated ground's is 1.0).
    pub friction: f64,
    /// Damping (1/s) of a planted sole corner's velocity in its contact task.
    pub contact_damping: f64,
    /// The contact forces act at the corners of the sole's contact rectangle scaled
    /// by this about its centre (below 1: the centre of pressure kept off the edges, which
    /// the soles' collision spheres cannot press on without tipping).
    pub sole_scale: f64,
    /// Weight of the root's rows of the equations of motion.
    pub dynamics_weight: f64,
    /// Weight of the planted soles' no-acceleration task.
    pub contact_weight: f64,
    /// Weight of the horizontal CoM acceleration task.
    pub com_weight: f64,
    /// Weight of the vertical CoM damping task.
    pub com_z_weight: f64,
    /// Damping (1/s) of the CoM's vertical velocity.
    pub com_z_damping: f64,
    /// The most (m/s²) a swing sole's PD law may ask (its rotation: this over the
    /// sole's half length, rad/s²).
    pub swing_max_acc: f64,
    /// DCM feedback gain of the desired ZMP, `p = p_ref + k (ξ − ξ_ref)` (above 1
    /// the DCM error decays).
    pub k_zmp: f64,
    /// Stiffness (1/s²) of the pelvis height and orientation tasks (critically
    /// damped, as every TSID PD law).
    pub pelvis_kp: f64,
    /// Weight of the pelvis orientation task.
    pub pelvis_weight: f64,
    /// Weight of the pelvis height task (low: a retargeted reference's pelvis often
    /// sits higher than the legs reach with both soles flat).
    pub height_weight: f64,
    /// Stiffness (1/s²) of the swing soles' pose tasks.
    pub swing_kp: f64,
    /// Weight of the swing soles' pose tasks.
    pub swing_weight: f64,
    /// Stiffness (1/s²) of the joint posture task.
    pub posture_kp: f64,
    /// Weight of the upper body's posture task.
    pub posture_weight: f64,
    /// Weight of the legs' posture task.
    pub leg_posture_weight: f64,
    /// Scale of the inner PD gains around the solved motion.
    pub pd_scale: f64,
    /// How far ahead (in control ticks) the inner PD's targets sit on the solved
    /// motion.
    pub lead: f64,
}

impl Default for TsidGains {
    fn default() -> Self {
        Self {
            friction: 0.6,
            contact_damping: 10.0,
            sole_scale: 0.75,
            dynamics_weight: 1e4,
            contact_weight: 1e4,
            com_weight: 10.0,
            com_z_weight: 10.0,
            com_z_damping: 10.0,
            swing_max_acc: 20.0,
            k_zmp: 2.0,
            pelvis_kp: 100.0,
            pelvis_weight: 10.0,
            height_weight: 1.0,
            swing_kp: 400.0,
            swing_weight: 10.0,
            posture_kp: 100.0,
            posture_weight: 1.0,
            leg_posture_weight: 1e-3,
            pd_scale: 1.0,
            lead: 0.5,
        }
    }
}

/// Every number in `fields` (and in its tables, named `table.field`) finite and
/// non-negative; the error is (field, what is wrong).
fn check_non_negative(
    prefix: &str,
    fields: &serde_json::Map<String, serde_json::Value>,
) -> Result<(), (String, String)> {
    for (name, value) in fields {
        let name = format!("{prefix}{name}");
        if let serde_json::Value::Object(table) = value {
            check_non_negative(&format!("{name}."), table)?;
            continue;
        }
        // a non-finite float serializes as null
        let v = value.as_f64().unwrap_or(f64::NAN);
        if !(v.is_finite() && v >= 0.0) {
            let got = if value.is_null() {
                "a non-finite number".to_string()
            } else {
                value.to_string()
            };
            return Err((name, format!("must be finite and non-negative, got {got}")));
        }
    }
    Ok(())
}

impl BalanceGains {
    /// Checks that every gain is a finite, non-negative number and that the offset decay
    /// time `force_decay_s` and the IK step `ik_max_leg_step_rad` are positive; the error
    /// is (field, what is wrong).
    pub fn check(&self) -> Result<(), (String, String)> {
        let fields = match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => return Err(("*".into(), "gains do not serialize".into())),
        };
        check_non_negative("", &fields)?;
        for (name, value) in [
            ("force_decay_s", self.force_decay_s),
            ("ik_max_leg_step_rad", self.ik_max_leg_step_rad),
        ] {
            if value <= 0.0 {
                return Err((name.into(), format!("must be positive, got {value}")));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tsid_gains_are_their_own_table() {
        let g: BalanceGains = toml::from_str("k_dcm = 0.7\n[tsid]\nfriction = 0.5\n").unwrap();
        assert_eq!(g.k_dcm, 0.7);
        assert_eq!(g.tsid.friction, 0.5);
        assert_eq!(g.tsid.k_zmp, TsidGains::default().k_zmp);
        // the old flat spelling is refused by name
        let e = toml::from_str::<BalanceGains>("tsid_friction = 0.5\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("tsid_friction"), "{e}");
        let e = toml::from_str::<BalanceGains>("[tsid]\nfrictoin = 0.5\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("frictoin"), "{e}");
    }

    #[test]
    fn a_bad_gain_is_named_inside_its_table() {
        assert!(BalanceGains::default().check().is_ok());
        let mut g = BalanceGains::default();
        g.tsid.swing_kp = -1.0;
        assert_eq!(g.check().unwrap_err().0, "tsid.swing_kp");
        g.tsid.swing_kp = f64::NAN;
        let (field, message) = g.check().unwrap_err();
        assert_eq!(field, "tsid.swing_kp");
        assert!(message.contains("non-finite"), "{message}");
        let mut g = BalanceGains::default();
        g.k_dcm = -0.5;
        assert_eq!(g.check().unwrap_err().0, "k_dcm");
    }
}

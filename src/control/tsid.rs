//! Task-space inverse dynamics (TSID): the balancing tracker's torque-level realization.
//!
//! Each control tick solves one convex QP over the generalized accelerations `a` (35) and
//! the contact forces of the planted soles, each sole's force given at its four corners as
//! non-negative weights `λ` of the edges of a linearized friction cone (4 per corner):
//!
//! `min Σ wᵢ ‖Aᵢ x − bᵢ‖² + ε‖x‖²  s.t.  0 ≤ λ ≤ λ_max`, `x = (a, λ)`,
//!
//! with the tasks, from stiff to soft:
//! - **dynamics**: the unactuated root's rows of `M a + h = Sᵀτ + Σ J_cᵀ f_c` (the
//!   contact forces must carry the motion);
//! - **contacts**: each planted sole's corners do not accelerate (`J_c a + J̇_c v =
//!   −k_v J_c v`, damping any slip);
//! - **CoM**: the horizontal CoM acceleration of the linear inverted pendulum about the
//!   desired ZMP, `c̈ = ω² (c − p)`, with `p = p_ref + k (ξ − ξ_ref)`; vertically, the CoM's
//!   velocity damped;
//! - **pelvis**: height and orientation (PD laws on the root's own accelerations);
//! - **swing soles**: PD laws toward the anchored reference pose and velocity;
//! - **posture**: each joint toward the reference (PD), the legs weighted far below the
//!   upper body (they serve the tasks above).
//!
//! The joint torques follow from the actuated rows, `τ = M_a a + h_a − Σ J_c,aᵀ f_c`
//! (armature included), and go to the inner PD as feed-forward, with the position and
//! velocity targets at the solved motion a fraction of a tick ahead: the inner PD then only
//! corrects what the 50 Hz model gets wrong between ticks. Because the contact forces are
//! unilateral and inside their friction cones (at the corners of the sole rectangle scaled
//! by [`BalanceGains::tsid.sole_scale`]), the QP follows a reference whose ZMP leaves the
//! support only as far as its model of the ground can carry it. Measured, that model is
//! where it falls short: the forces it plans are not the ones the feet carry under the
//! stiff inner PD (see the README's *Trackers*), and it falls more than the IK realization.
//!
//! What it reads: the measured configuration and velocity (joint encoders, IMU, state
//! estimator) and which soles the stabilizer has planted. The QP is dense (up to 67
//! variables) and solved by the IK's box-constrained active-set solver
//! ([`crate::ik::qp`]), warm-started from the previous tick's active set.

use nalgebra::{DMatrix, DVector, Isometry3, UnitQuaternion, Vector2, Vector3};

use super::gains::BalanceGains;
use super::sole::{SOLE_HALF_LENGTH_M, SOLE_HALF_WIDTH_M};
use crate::ik::qp::{solve_box_qp, Bound, QpError};
use crate::robot::{ActuatorTable, Configuration, LinkPoses, RobotModel};

/// Friction-cone edges per contact corner.
const EDGES: usize = 4;
/// Contact corners per sole.
const CORNERS: usize = 4;
/// Time step (s) of the finite differences that give the Jacobians' drift `J̇ v`.
const DRIFT_EPS_S: f64 = 1e-3;

/// Where a swinging sole should be: pose and velocity (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwingGoal {
    /// Target pose of the sole frame.
    pub pose: Isometry3<f64>,
    /// Target linear velocity of the sole origin (m/s).
    pub lin_vel: Vector3<f64>,
    /// Target angular velocity (rad/s).
    pub ang_vel: Vector3<f64>,
}

/// The goals of one TSID tick (world frame).
#[derive(Debug, Clone)]
pub struct TsidGoals<'a> {
    /// Which soles are planted (in contact, carrying force).
    pub contact: [bool; 2],
    /// The goal of each sole that is not planted (none: no task).
    pub swing: [Option<SwingGoal>; 2],
    /// Desired horizontal CoM acceleration (m/s²).
    pub com_acc_xy: Vector2<f64>,
    /// Pelvis orientation target.
    pub pelvis_rotation: UnitQuaternion<f64>,
    /// Pelvis height target (m).
    pub pelvis_height: f64,
    /// Joint position targets (rad).
    pub posture: &'a [f64],
    /// Joint velocity targets (rad/s).
    pub posture_qd: &'a [f64],
}

/// The solved tick.
#[derive(Debug, Clone)]
pub struct TsidSolution {
    /// Generalized accelerations (nv).
    pub acc: DVector<f64>,
    /// Joint torques (N·m), not yet clamped to the effort limits.
    pub tau: Vec<f64>,
    /// Total contact force on each sole (N, world).
    pub sole_force: [Vector3<f64>; 2],
    /// The CoM acceleration the solution gives (m/s², world).
    pub com_acc: Vector3<f64>,
    /// Centre of pressure of each sole's contact forces (world; the sole's origin when it
    /// carries none).
    pub sole_cop: [Vector3<f64>; 2],
}

/// Why a TSID tick has no solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TsidError {
    /// The QP solver failed.
    #[error("TSID QP: {0}")]
    Qp(#[from] QpError),
    /// The solution is not finite.
    #[error("TSID solution is not finite")]
    NonFinite,
}

/// The whole-body QP and its warm start.
#[derive(Debug, Clone)]
pub struct WholeBodyQp {
    armature: Vec<f64>,
    soles: [usize; 2],
    /// Whether each dof moves a leg.
    leg: Vec<bool>,

    /// The active set of the last solve and the contact set it was for.
    warm: Option<([bool; 2], Vec<Bound>)>,
    /// Scratch Jacobian (6 x nv).
    jac: DMatrix<f64>,
    /// Gravity (m/s², along −z).
    gravity: f64,
}

/// One block of least-squares rows `w ‖A x − b‖²`, added to the normal equations.
fn add_rows(
    h: &mut DMatrix<f64>,
    g: &mut DVector<f64>,
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    w: f64,
) {
    // H += 2 w AᵀA, g −= 2 w Aᵀb (the ½ of the QP's form absorbs the 2)
    h.gemm_tr(w, a, a, 1.0);
    g.gemv_tr(-w, a, b, 1.0);
}

/// The measured poses, the poses a little before and after along the velocity (for the
/// drift terms J̇ v), and the velocity.
struct Drift<'a> {
    fk: &'a LinkPoses,
    plus: LinkPoses,
    minus: LinkPoses,
    v: DVector<f64>,
}

/// The derivative gain of a critically damped task of stiffness `kp`.
fn kd_of(kp: f64) -> f64 {
    2.0 * kp.sqrt()
}

/// (4) The pelvis height and orientation, as the root's own accelerations.
fn add_pelvis_rows(
    cfg: &Configuration,
    v: &[f64],
    goals: &TsidGoals<'_>,
    gains: &BalanceGains,
    h: &mut DMatrix<f64>,
    g: &mut DVector<f64>,
) {
    let p = cfg.base.translation.vector;
    let kp = gains.tsid.pelvis_kp;
    let az = kp * (goals.pelvis_height - p.z).clamp(-0.02, 0.02) - kd_of(kp) * v[2];
    let e = (goals.pelvis_rotation * cfg.base.rotation.inverse()).scaled_axis();
    let w = Vector3::new(v[3], v[4], v[5]);
    let alpha = e * kp - w * kd_of(kp);
    let wz = gains.tsid.height_weight;
    h[(2, 2)] += wz;
    g[2] -= wz * az;
    let wz = gains.tsid.pelvis_weight;
    for i in 0..3 {
        h[(3 + i, 3 + i)] += wz;
        g[3 + i] -= wz * alpha[i];
    }
}

impl WholeBodyQp {
    /// A QP for `model` with the actuator table's armature under `gravity` (m/s², along
    /// −z); `soles` are the sole frames and `leg_dofs` each leg's dofs (pelvis to sole).
    pub fn new(
        model: &RobotModel,
        table: &ActuatorTable,
        soles: [usize; 2],
        leg_dofs: &[Vec<usize>; 2],
        gravity: f64,
    ) -> Self {
        let mut leg = vec![false; model.ndof()];
        for &d in leg_dofs.iter().flatten() {
            leg[d] = true;
        }
        Self {
            armature: table.joints.iter().map(|j| j.armature).collect(),
            soles,
            leg,
            warm: None,
            jac: DMatrix::zeros(6, model.nv()),
            gravity,
        }
    }

    /// Forgets the warm start.
    pub fn reset(&mut self) {
        self.warm = None;
    }

    /// The linear velocity (world) of the point `offset` of `link` at `fk` for `v`.
    fn point_velocity(
        &mut self,
        model: &RobotModel,
        fk: &LinkPoses,
        link: usize,
        offset: &Vector3<f64>,
        v: &DVector<f64>,
    ) -> nalgebra::Vector6<f64> {
        model.point_jacobian_into(fk, link, offset, &mut self.jac);
        let tw = &self.jac * v;
        nalgebra::Vector6::from_column_slice(tw.as_slice())
    }

    /// (2) The contact rows (each planted sole corner's acceleration: no drift, damped
    /// velocity) and the generalized force of each λ, J_cᵀ e (nv x nl).
    #[allow(clippy::too_many_arguments)]
    fn contact_rows(
        &mut self,
        model: &RobotModel,
        d: &Drift<'_>,
        planted: &[usize],
        corners_local: &[Vector3<f64>; CORNERS],
        edges: &[Vector3<f64>; EDGES],
        gains: &BalanceGains,
        n: usize,
    ) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
        let nv = model.nv();
        let nl = planted.len() * CORNERS * EDGES;
        let kv = gains.tsid.contact_damping;
        // generalized force of each λ: J_cᵀ e (nv x nl)
        let mut phi = DMatrix::zeros(nv, nl);
        let mut contact_a = DMatrix::zeros(planted.len() * CORNERS * 3, n);
        let mut contact_b = DVector::zeros(planted.len() * CORNERS * 3);
        for (k, &s) in planted.iter().enumerate() {
            let link = self.soles[s];
            for (c, off) in corners_local.iter().enumerate() {
                let vp = self.point_velocity(model, &d.plus, link, off, &d.v);
                let vm = self.point_velocity(model, &d.minus, link, off, &d.v);
                model.point_jacobian_into(d.fk, link, off, &mut self.jac);
                let jl = self.jac.rows(0, 3).into_owned();
                let vel = &jl * &d.v;
                let drift = (vp.fixed_rows::<3>(0) - vm.fixed_rows::<3>(0)) / (2.0 * DRIFT_EPS_S);
                let row = (k * CORNERS + c) * 3;
                contact_a.view_mut((row, 0), (3, nv)).copy_from(&jl);
                for i in 0..3 {
                    contact_b[row + i] = -drift[i] - kv * vel[i];
                }
                for (e, edge) in edges.iter().enumerate() {
                    let col = (k * CORNERS + c) * EDGES + e;
                    phi.column_mut(col).copy_from(&(jl.transpose() * edge));
                }
            }
        }
        (phi, contact_a, contact_b)
    }

    /// (5) The swing soles towards their goals (PD accelerations, capped).
    #[allow(clippy::too_many_arguments)]
    fn add_swing_rows(
        &mut self,
        model: &RobotModel,
        d: &Drift<'_>,
        goals: &TsidGoals<'_>,
        gains: &BalanceGains,
        n: usize,
        h: &mut DMatrix<f64>,
        g: &mut DVector<f64>,
    ) {
        let nv = model.nv();
        for s in 0..2 {
            let Some(goal) = goals.swing[s] else { continue };
            let link = self.soles[s];
            let zero = Vector3::zeros();
            let vp = self.point_velocity(model, &d.plus, link, &zero, &d.v);
            let vm = self.point_velocity(model, &d.minus, link, &zero, &d.v);
            model.point_jacobian_into(d.fk, link, &zero, &mut self.jac);
            let tw = &self.jac * &d.v;
            let drift = (vp - vm) / (2.0 * DRIFT_EPS_S);
            let pose = d.fk.poses[link];
            let kp = gains.tsid.swing_kp;
            let kd = kd_of(kp);
            let cap = |x: Vector3<f64>, max: f64| {
                if x.norm() > max {
                    x * (max / x.norm())
                } else {
                    x
                }
            };
            let lin = cap(
                (goal.pose.translation.vector - pose.translation.vector) * kp
                    + (goal.lin_vel - tw.fixed_rows::<3>(0)) * kd,
                gains.tsid.swing_max_acc,
            );
            let rot = cap(
                (goal.pose.rotation * pose.rotation.inverse()).scaled_axis() * kp
                    + (goal.ang_vel - tw.fixed_rows::<3>(3)) * kd,
                gains.tsid.swing_max_acc / SOLE_HALF_LENGTH_M,
            );
            let mut a = DMatrix::zeros(6, n);
            a.view_mut((0, 0), (6, nv)).copy_from(&self.jac);
            let mut b = DVector::zeros(6);
            for i in 0..3 {
                b[i] = lin[i] - drift[i];
                b[3 + i] = rot[i] - drift[3 + i];
            }
            add_rows(h, g, &a, &b, gains.tsid.swing_weight);
        }
    }

    /// (6) The posture: PD accelerations of the joints, the legs with their own weight.
    fn add_posture_rows(
        &self,
        cfg: &Configuration,
        v: &[f64],
        goals: &TsidGoals<'_>,
        gains: &BalanceGains,
        h: &mut DMatrix<f64>,
        g: &mut DVector<f64>,
    ) {
        let ndof = self.leg.len();
        let kp = gains.tsid.posture_kp;
        let kd = kd_of(kp);
        for d in 0..ndof {
            let w = if self.leg[d] {
                gains.tsid.leg_posture_weight
            } else {
                gains.tsid.posture_weight
            };
            let acc = kp * (goals.posture[d] - cfg.q[d]) + kd * (goals.posture_qd[d] - v[6 + d]);
            h[(6 + d, 6 + d)] += w;
            g[6 + d] -= w * acc;
        }
    }

    /// The planted soles' contact forces and centres of pressure from the λ of the solution.
    fn sole_wrenches(
        &self,
        fk: &LinkPoses,
        planted: &[usize],
        corners_local: &[Vector3<f64>; CORNERS],
        edges: &[Vector3<f64>; EDGES],
        lambda: &DVector<f64>,
    ) -> ([Vector3<f64>; 2], [Vector3<f64>; 2]) {
        let mut sole_force = [Vector3::zeros(); 2];
        let mut sole_cop = self.soles.map(|l| fk.poses[l].translation.vector);
        for (k, &s) in planted.iter().enumerate() {
            let mut moment = Vector3::zeros();
            for (c, off) in corners_local.iter().enumerate() {
                let at = (fk.poses[self.soles[s]] * nalgebra::Point3::from(*off)).coords;
                for (e, edge) in edges.iter().enumerate() {
                    let f = edge * lambda[(k * CORNERS + c) * EDGES + e];
                    sole_force[s] += f;
                    moment += at * f.z;
                }
            }
            if sole_force[s].z > 1e-9 {
                sole_cop[s] = moment / sole_force[s].z;
            }
        }
        (sole_force, sole_cop)
    }

    /// Solves one tick at the measured state (`cfg`, `fk` its poses, `v` its generalized
    /// velocity) for `goals` with `gains`' weights.
    pub fn solve(
        &mut self,
        model: &RobotModel,
        cfg: &Configuration,
        fk: &LinkPoses,
        v: &[f64],
        goals: &TsidGoals<'_>,
        gains: &BalanceGains,
    ) -> Result<TsidSolution, TsidError> {
        let gravity = self.gravity;
        let nv = model.nv();
        let ndof = nv - 6;
        let planted: Vec<usize> = (0..2).filter(|&s| goals.contact[s]).collect();
        let nl = planted.len() * CORNERS * EDGES;
        let n = nv + nl;
        let vv = DVector::from_column_slice(v);
        let grav = Vector3::new(0.0, 0.0, -gravity);
        // dynamics at the measured state
        let mut m = model.mass_matrix_at(fk);
        for d in 0..ndof {
            m[(6 + d, 6 + d)] += self.armature[d];
        }
        let bias = model.inverse_dynamics_at(fk, v, &vec![0.0; nv], &grav);
        // the configurations a little before and after, for the drift terms J̇ v
        let drift = Drift {
            fk,
            plus: model.forward_kinematics(&cfg.integrate(v, DRIFT_EPS_S)),
            minus: model.forward_kinematics(&cfg.integrate(v, -DRIFT_EPS_S)),
            v: vv.clone(),
        };
        let (fk_plus, fk_minus) = (&drift.plus, &drift.minus);
        let mut h = DMatrix::zeros(n, n);
        let mut g = DVector::zeros(n);

        // (1) dynamics, root rows (scaled to accelerations by the total mass)
        let mass = model.total_mass();
        let (hx, hy) = (
            SOLE_HALF_LENGTH_M * gains.tsid.sole_scale,
            SOLE_HALF_WIDTH_M * gains.tsid.sole_scale,
        );
        let corners_local: [Vector3<f64>; CORNERS] = [
            Vector3::new(hx, hy, 0.0),
            Vector3::new(hx, -hy, 0.0),
            Vector3::new(-hx, hy, 0.0),
            Vector3::new(-hx, -hy, 0.0),
        ];
        let mu = gains.tsid.friction;
        let edges: [Vector3<f64>; EDGES] = [
            Vector3::new(mu, 0.0, 1.0),
            Vector3::new(-mu, 0.0, 1.0),
            Vector3::new(0.0, mu, 1.0),
            Vector3::new(0.0, -mu, 1.0),
        ];
        let (phi, contact_a, contact_b) =
            self.contact_rows(model, &drift, &planted, &corners_local, &edges, gains, n);
        {
            let mut a = DMatrix::zeros(6, n);
            a.view_mut((0, 0), (6, nv)).copy_from(&m.rows(0, 6));
            a.view_mut((0, nv), (6, nl)).copy_from(&(-phi.rows(0, 6)));
            a /= mass;
            let b = -bias.rows(0, 6) / mass;
            add_rows(
                &mut h,
                &mut g,
                &a,
                &b.into_owned(),
                gains.tsid.dynamics_weight,
            );
        }
        // (2) contacts
        if !planted.is_empty() {
            add_rows(
                &mut h,
                &mut g,
                &contact_a,
                &contact_b,
                gains.tsid.contact_weight,
            );
        }
        // (3) CoM, horizontal
        let jc = model.com_jacobian(fk);
        let com_drift = {
            let vp = model.com_jacobian(fk_plus) * &vv;
            let vm = model.com_jacobian(fk_minus) * &vv;
            (vp - vm) / (2.0 * DRIFT_EPS_S)
        };
        {
            let drift = &com_drift;
            let mut a = DMatrix::zeros(2, n);
            a.view_mut((0, 0), (2, nv)).copy_from(&jc.rows(0, 2));
            let b = DVector::from_vec(vec![
                goals.com_acc_xy.x - drift[0],
                goals.com_acc_xy.y - drift[1],
            ]);
            add_rows(&mut h, &mut g, &a, &b, gains.tsid.com_weight);
            // vertically, the CoM's velocity is damped: nothing else may launch the body
            // (a swing sole on a straight leg can only be lifted by lifting the pelvis)
            let mut a = DMatrix::zeros(1, n);
            a.view_mut((0, 0), (1, nv)).copy_from(&jc.rows(2, 1));
            let vz = (jc.row(2) * &vv)[0];
            let b = DVector::from_vec(vec![-gains.tsid.com_z_damping * vz - drift[2]]);
            add_rows(&mut h, &mut g, &a, &b, gains.tsid.com_z_weight);
        }
        add_pelvis_rows(cfg, v, goals, gains, &mut h, &mut g);
        self.add_swing_rows(model, &drift, goals, gains, n, &mut h, &mut g);
        self.add_posture_rows(cfg, v, goals, gains, &mut h, &mut g);
        // regularization
        for i in 0..nv {
            h[(i, i)] += 1e-6;
        }
        for i in nv..n {
            h[(i, i)] += 1e-9;
        }
        let big = 1e6;
        let max_lambda = 2.0 * mass * gravity;
        let lower = DVector::from_fn(n, |i, _| if i < nv { -big } else { 0.0 });
        let upper = DVector::from_fn(n, |i, _| if i < nv { big } else { max_lambda });
        let warm = self
            .warm
            .as_ref()
            .filter(|(c, act)| *c == goals.contact && act.len() == n)
            .map(|(_, act)| act.as_slice());
        let sol = solve_box_qp(&h, &g, &lower, &upper, warm)?;
        if sol.x.iter().any(|x| !x.is_finite()) {
            return Err(TsidError::NonFinite);
        }
        self.warm = Some((goals.contact, sol.active.clone()));
        let acc = sol.x.rows(0, nv).into_owned();
        let lambda = sol.x.rows(nv, nl).into_owned();
        let gen_force = &phi * &lambda;
        let tau_full = &m * &acc + &bias - &gen_force;
        let tau = (0..ndof).map(|d| tau_full[6 + d]).collect();
        let (sole_force, sole_cop) =
            self.sole_wrenches(fk, &planted, &corners_local, &edges, &lambda);
        let com_acc = &jc * &acc + com_drift;
        Ok(TsidSolution {
            acc,
            tau,
            sole_force,
            com_acc,
            sole_cop,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{g1_frames, load_g1, standing::standing_configuration};

    /// The G1 standing at rest, its poses, a QP for it and the default gains.
    struct Fixture {
        model: RobotModel,
        qp: WholeBodyQp,
        cfg: Configuration,
        fk: LinkPoses,
        /// Generalized velocity (zero).
        v: Vec<f64>,
        /// Joint velocity targets (zero).
        qd: Vec<f64>,
        gains: BalanceGains,
    }

    fn setup() -> Fixture {
        let (model, table) = load_g1().unwrap();
        let soles =
            [g1_frames::LEFT_SOLE, g1_frames::RIGHT_SOLE].map(|f| model.link_index(f).unwrap());
        let legs = soles.map(|l| model.chain_dofs(l));
        let qp = WholeBodyQp::new(&model, &table, soles, &legs, 9.81);
        let cfg = standing_configuration(&model, &table);
        Fixture {
            fk: model.forward_kinematics(&cfg),
            v: vec![0.0; model.nv()],
            qd: vec![0.0; model.ndof()],
            gains: BalanceGains::default(),
            model,
            qp,
            cfg,
        }
    }

    fn goals_at<'a>(cfg: &'a Configuration, qd: &'a [f64], com_acc: Vector2<f64>) -> TsidGoals<'a> {
        TsidGoals {
            contact: [true, true],
            swing: [None, None],
            com_acc_xy: com_acc,
            pelvis_rotation: cfg.base.rotation,
            pelvis_height: cfg.base.translation.vector.z,
            posture: &cfg.q,
            posture_qd: qd,
        }
    }

    #[test]
    fn standing_still_the_soles_carry_the_weight_and_nothing_accelerates() {
        let mut f = setup();
        let (model, cfg, fk, v, qd, g) = (&f.model, &f.cfg, &f.fk, &f.v, &f.qd, &f.gains);
        let sol =
            f.qp.solve(model, cfg, fk, v, &goals_at(cfg, qd, Vector2::zeros()), g)
                .unwrap();
        let weight = model.total_mass() * 9.81;
        let total = sol.sole_force[0] + sol.sole_force[1];
        assert!(
            (total.z - weight).abs() < 0.01 * weight,
            "{total:?} vs {weight}"
        );
        assert!(total.xy().norm() < 0.01 * weight, "{total:?}");
        assert!(sol.acc.amax() < 0.05, "{}", sol.acc.amax());
        // the torques are the static ones: M·0 + h = Sᵀτ + Σ J_cᵀ f at every joint
        let bias = model.inverse_dynamics(cfg, v, v, &Vector3::new(0.0, 0.0, -9.81));
        let knee = model.dof_index("left_knee_joint").unwrap();
        assert!(
            sol.tau[knee].abs() > 1.0,
            "a loaded knee needs torque: {}",
            sol.tau[knee]
        );
        assert!(bias
            .iter()
            .skip(6)
            .zip(&sol.tau)
            .any(|(b, t)| (b - t).abs() > 1.0));
    }

    #[test]
    fn the_contact_forces_stay_in_their_friction_cones_whatever_the_com_asks() {
        // a sideways CoM acceleration of 20 m/s² needs more friction than μ = 0.6 gives:
        // the QP gives up part of it rather than pulling on or sliding along the ground
        let mut f = setup();
        let (model, cfg, fk, v, qd, g) = (&f.model, &f.cfg, &f.fk, &f.v, &f.qd, &f.gains);
        let goals = goals_at(cfg, qd, Vector2::new(0.0, 20.0));
        let sol = f.qp.solve(model, cfg, fk, v, &goals, g).unwrap();
        let mu = g.tsid.friction;
        for f in sol.sole_force {
            assert!(f.z >= -1e-9, "{f:?}");
            // the pyramid's edges bound each tangential component by μ f_z
            assert!(
                f.x.abs() <= mu * f.z + 1e-6 && f.y.abs() <= mu * f.z + 1e-6,
                "{f:?}"
            );
        }
        let total = sol.sole_force[0] + sol.sole_force[1];
        assert!(
            total.y > 0.3 * mu * total.z,
            "pushes towards the goal: {total:?}"
        );
        // a reachable one (1 m/s²) is met: the soles push the CoM with m c̈
        let goals = goals_at(cfg, qd, Vector2::new(0.0, 1.0));
        let sol = f.qp.solve(model, cfg, fk, v, &goals, g).unwrap();
        let total = sol.sole_force[0] + sol.sole_force[1];
        let want = model.total_mass() * 1.0;
        assert!((total.y - want).abs() < 0.1 * want, "{total:?} vs {want}");
    }

    #[test]
    fn a_swing_sole_is_accelerated_towards_its_target_and_carries_no_force() {
        let mut f = setup();
        let (model, cfg, fk, v, qd, g) = (&f.model, &f.cfg, &f.fk, &f.v, &f.qd, &f.gains);
        let right = f.qp.soles[1];
        let mut target = fk.poses[right];
        target.translation.vector.z += 0.05;
        let mut goals = goals_at(cfg, qd, Vector2::zeros());
        goals.contact = [true, false];
        goals.swing[1] = Some(SwingGoal {
            pose: target,
            lin_vel: Vector3::zeros(),
            ang_vel: Vector3::zeros(),
        });
        let sol = f.qp.solve(model, cfg, fk, v, &goals, g).unwrap();
        assert_eq!(sol.sole_force[1], Vector3::zeros());
        let jac = model.frame_jacobian(fk, right);
        let acc = &jac * &sol.acc;
        // at rest the drift is zero: the sole's acceleration is most of the PD law's,
        // 400 × 0.05 (the rest given up to the CoM and pelvis tasks it disturbs)
        let want = g.tsid.swing_kp * 0.05;
        assert!(
            acc[2] > 0.7 * want && acc[2] < 1.01 * want,
            "{} vs {want}",
            acc[2]
        );
        let left = (&model.frame_jacobian(fk, f.qp.soles[0]) * &sol.acc).norm();
        assert!(left < 0.05, "the planted sole stays: {left}");
    }
}

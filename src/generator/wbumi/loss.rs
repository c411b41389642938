//! Masked conditional flow matching (eqs. `eq:masked-flow-path` .. `eq:total-method-loss`):
//! the history is fixed, the future moves from noise (τ = 0) to the data (τ = 1); the model
//! predicts the velocity; losses on the velocity (L_FM) and on the clean estimate: L_state
//! (features, with ℓ_root: root placement and the consistency of the root and joint
//! increments with the poses), L_EE (FK hands against the frame-aligned targets), L_coord
//! (FK link positions, first and second feature differences) and L_skate (ankle speed under
//! the recorded contact, contact likelihood). FK is [`super::fk::TensorFk`].
//!
//! Weights (all terms are means over their elements; positions in metres): L_EE =
//! 100 ‖Δp‖² + 10 ‖ΔR‖²_F; the FK term of L_coord 100 ‖Δp‖²; ℓ_root 100 × (root position +
//! increment consistency); L_skate = ‖v_ankle (m/s)‖² under contact + 0.1 BCE(contact).
//! The factor 100 puts a 10 cm error at 1/3, about the size of L_FM late in training.

use candle_core::{DType, Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::data::Standardizer;
use super::data::{ALIGNED, CONTEXT};
use super::fk::{TensorFk, FK_ANKLES, FK_HANDS};
use super::model::Dit;
use super::repr::{BODY_DIM, CONTACT_AT, JOINTS_AT, JOINT_INC_AT, NJ};
use super::train::{Batch, TrainError};
use crate::generator::HISTORY;
use crate::robot::RobotModel;

/// What the FK-based losses need: the FK chains and the body standardization as tensors.
pub struct LossGeometry {
    fk: TensorFk,
    mean: Tensor,
    std: Tensor,
    weight: f64,
}

impl LossGeometry {
    /// For `robot` with the statistics of `st`; `weight` scales all FK-based terms.
    pub fn new(robot: &RobotModel, st: &Standardizer, weight: f64) -> Result<Self, TrainError> {
        let fk = TensorFk::g1_loss_links(robot).map_err(TrainError::NoData)?;
        let t = |v: &[f64]| -> Result<Tensor, TrainError> {
            let v: Vec<f32> = v.iter().map(|x| *x as f32).collect();
            Ok(Tensor::from_vec(v, (1, 1, BODY_DIM), &Device::Cpu)?)
        };
        Ok(Self {
            fk,
            mean: t(&st.body_mean)?,
            std: t(&st.body_std)?,
            weight,
        })
    }

    /// Raw features (B, T, 73) of standardized ones.
    fn raw(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.broadcast_mul(&self.std)?.broadcast_add(&self.mean)
    }
}

/// The terms of one batch's loss.
pub struct LossTerms {
    /// The weighted sum.
    pub total: Tensor,
    /// L_FM.
    pub fm: Tensor,
    /// L_state (features + ℓ_root).
    pub state: Tensor,
    /// L_coord.
    pub coord: Tensor,
    /// L_EE.
    pub ee: Tensor,
    /// L_skate.
    pub skate: Tensor,
}

/// The FK-based terms for clean estimates `x_hat` and data `x1` (B, F, 73, standardized),
/// `last` the last history frame (B, 1, 73): (ℓ_root, L_EE, FK part of L_coord, L_skate).
/// Each sample is weighted by its flow time τ (normalized by the batch mean): near τ = 0 the
/// clean estimate is about the data mean and its FK poses and foot speeds mean nothing.
fn fk_terms(
    g: &LossGeometry,
    x_hat: &Tensor,
    x1: &Tensor,
    last: &Tensor,
    tau: &Tensor,
) -> candle_core::Result<(Tensor, Tensor, Tensor, Tensor)> {
    let (b, nf, _) = x_hat.dims3()?;
    let seq_hat = g.raw(&Tensor::cat(&[last, x_hat], 1)?)?;
    let seq = g.raw(&Tensor::cat(&[last, x1], 1)?)?.detach();
    let n = b * (nf + 1);
    let fk_hat = g.fk.forward(&seq_hat.reshape((n, BODY_DIM))?)?;
    let fk_gt = g.fk.forward(&seq.reshape((n, BODY_DIM))?)?;
    // future frames only: drop the history frame of each sequence
    let fut = |t: &Tensor| -> candle_core::Result<Tensor> {
        let dims = t.dims().to_vec();
        let mut shape = vec![b, nf + 1];
        shape.extend_from_slice(&dims[1..]);
        t.reshape(shape)?.narrow(1, 1, nf)
    };
    let wsum = tau.mean_all()?.affine(1.0, 1e-6)?;
    // τ-weighted mean over a (B, ...) tensor
    let wmean = |t: &Tensor| -> candle_core::Result<Tensor> {
        let mut shape = vec![b];
        shape.extend(std::iter::repeat_n(1, t.rank() - 1));
        t.broadcast_mul(&tau.reshape(shape)?)?
            .mean_all()?
            .broadcast_div(&wsum)
    };
    let mse = |a: &Tensor, c: &Tensor| wmean(&(a - c)?.sqr()?);
    // L_EE: hand positions and rotations
    let mut l_ee = Tensor::zeros((), candle_core::DType::F32, x_hat.device())?;
    for h in FK_HANDS {
        let p = (mse(&fut(&fk_hat[h].1)?, &fut(&fk_gt[h].1)?)? * 100.0)?;
        let r = (mse(&fut(&fk_hat[h].0)?, &fut(&fk_gt[h].0)?)? * 10.0)?;
        l_ee = ((l_ee + p)? + r)?;
    }
    // FK part of L_coord: all loss links' positions
    let ph = super::fk::stack_positions(&fk_hat)?;
    let pg = super::fk::stack_positions(&fk_gt)?;
    let l_fk = (mse(&fut(&ph)?, &fut(&pg)?)? * 100.0)?;
    // ℓ_root: root placement, and increments consistent with the poses
    let d1 =
        |t: &Tensor| -> candle_core::Result<Tensor> { t.narrow(1, 1, nf)? - t.narrow(1, 0, nf)? };
    let pos = |t: &Tensor| -> candle_core::Result<Tensor> {
        Tensor::cat(&[t.narrow(2, 9, 2)?, t.narrow(2, 8, 1)?], 2)
    };
    let place = mse(
        &pos(&seq_hat)?.narrow(1, 1, nf)?,
        &pos(&seq)?.narrow(1, 1, nf)?,
    )?;
    let inc_t = mse(
        &seq_hat.narrow(2, 5, 3)?.narrow(1, 1, nf)?,
        &d1(&pos(&seq_hat)?)?,
    )?;
    let (s, c) = (seq_hat.narrow(2, 11, 1)?, seq_hat.narrow(2, 12, 1)?);
    let sin_dyaw = (s.narrow(1, 1, nf)? * c.narrow(1, 0, nf)?
        - (c.narrow(1, 1, nf)? * s.narrow(1, 0, nf)?)?)?;
    let inc_yaw = mse(&seq_hat.narrow(2, 4, 1)?.narrow(1, 1, nf)?, &sin_dyaw)?;
    let inc_q = mse(
        &seq_hat.narrow(2, JOINT_INC_AT, NJ)?.narrow(1, 1, nf)?,
        &d1(&seq_hat.narrow(2, JOINTS_AT, NJ)?)?,
    )?;
    let l_root = ((((place + inc_t)? + inc_yaw)? + inc_q)? * 100.0)?;
    // L_skate: ankle speed under the recorded contact; contact likelihood
    let mut l_skate = Tensor::zeros((), candle_core::DType::F32, x_hat.device())?;
    for (s, a) in FK_ANKLES.into_iter().enumerate() {
        let p = fk_hat[a].1.reshape((b, nf + 1, 3))?;
        let v = (d1(&p)? * crate::generator::FPS)?;
        let contact = seq.narrow(2, CONTACT_AT + s, 1)?.narrow(1, 1, nf)?;
        let slip = wmean(&v.sqr()?.broadcast_mul(&contact)?)?;
        let pc = seq_hat
            .narrow(2, CONTACT_AT + s, 1)?
            .narrow(1, 1, nf)?
            .clamp(0.01f32, 0.99f32)?;
        let bce =
            wmean(&((&contact * pc.log()?)? + ((1.0 - &contact)? * (1.0 - &pc)?.log()?)?)?.neg()?)?;
        l_skate = ((l_skate + slip)? + (bce * 0.1)?)?;
    }
    let w = g.weight;
    Ok(((l_root * w)?, (l_ee * w)?, (l_fk * w)?, (l_skate * w)?))
}

/// The history mask (B, H + F, 1): 1 on the H history frames.
pub fn history_mask(b: usize, dev: &Device) -> Result<Tensor, TrainError> {
    let m: Vec<f32> = (0..b)
        .flat_map(|_| (0..ALIGNED).map(|k| if k < HISTORY { 1.0 } else { 0.0 }))
        .collect();
    Ok(Tensor::from_vec(m, (b, ALIGNED, 1), dev)?)
}

/// The losses of one batch; `geometry` adds the FK-based terms.
pub fn losses(
    model: &Dit,
    bt: &Batch,
    rng: &mut ChaCha8Rng,
    look_ahead_dropout: f64,
    accel_weight: f64,
    geometry: Option<&LossGeometry>,
) -> Result<LossTerms, TrainError> {
    let dev = bt.body.device();
    let b = bt.body.dim(0)?;
    let nf = ALIGNED - HISTORY;
    let hist = bt.body.narrow(1, 0, HISTORY)?;
    let x1 = bt.body.narrow(1, HISTORY, nf)?;
    let eps: Vec<f32> = (0..b * nf * BODY_DIM)
        .map(|_| rand_distr::Distribution::<f64>::sample(&rand_distr::StandardNormal, rng) as f32)
        .collect();
    let eps = Tensor::from_vec(eps, (b, nf, BODY_DIM), dev)?;
    let taus: Vec<f32> = (0..b).map(|_| rng.random::<f32>()).collect();
    let tau = Tensor::from_vec(taus, (b,), dev)?;
    let tau3 = tau.reshape((b, 1, 1))?;
    let z_f = eps
        .broadcast_mul(&(1.0 - &tau3)?)?
        .broadcast_add(&x1.broadcast_mul(&tau3)?)?;
    let z = Tensor::cat(&[&hist, &z_f], 1)?;
    // look-ahead dropout: zero (the standardized mean) the look-ahead context tokens
    let keep: Vec<f32> = (0..b)
        .flat_map(|_| {
            let drop = rng.random::<f64>() < look_ahead_dropout;
            (0..CONTEXT).map(move |k| if drop && k >= ALIGNED { 0.0 } else { 1.0 })
        })
        .collect();
    let ctx = bt
        .ctx
        .broadcast_mul(&Tensor::from_vec(keep, (b, CONTEXT, 1), dev)?)?;
    let v = model.forward(&z, &bt.ee, &history_mask(b, dev)?, &ctx, &tau)?;
    let v_f = v.narrow(1, HISTORY, nf)?;
    let u = (&x1 - &eps)?;
    let l_fm = (&v_f - &u)?.sqr()?.mean_all()?;
    // clean estimate, eq. eq:clean-estimate
    let x_hat = (&z_f + v_f.broadcast_mul(&(1.0 - &tau3)?)?)?;
    let l_state = (&x_hat - &x1)?.sqr()?.mean_all()?;
    // first and second differences, continuing from the last history frame: the estimate
    // from the history it was given, the data from the clip's own (they differ where the
    // history was generated: the estimate is asked to continue smoothly from it)
    let last = hist.narrow(1, HISTORY - 1, 1)?;
    let seq_hat = Tensor::cat(&[&last, &x_hat], 1)?;
    let seq = Tensor::cat(&[&bt.last_gt, &x1], 1)?;
    let d1 = |t: &Tensor| -> candle_core::Result<Tensor> {
        let n = t.dim(1)?;
        t.narrow(1, 1, n - 1)? - t.narrow(1, 0, n - 1)?
    };
    let v_hat = d1(&seq_hat)?;
    let v_gt = d1(&seq)?;
    let l_vel = (&v_hat - &v_gt)?.sqr()?.mean_all()?;
    let l_acc = (d1(&v_hat)? - d1(&v_gt)?)?.sqr()?.mean_all()?;
    let mut l_coord = (&l_vel + (l_acc * accel_weight)?)?;
    let mut l_state = l_state;
    let zero = Tensor::zeros((), DType::F32, dev)?;
    let (mut l_ee, mut l_skate) = (zero.clone(), zero);
    if let Some(g) = geometry {
        let (root, ee, fk, skate) = fk_terms(g, &x_hat, &x1, &last, &tau)?;
        l_state = (l_state + root)?;
        l_coord = (l_coord + fk)?;
        l_ee = ee;
        l_skate = skate;
    }
    let total = ((((&l_fm + &l_state)? + &l_coord)? + &l_ee)? + &l_skate)?;
    Ok(LossTerms {
        total,
        fm: l_fm,
        state: l_state,
        coord: l_coord,
        ee: l_ee,
        skate: l_skate,
    })
}

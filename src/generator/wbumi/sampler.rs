//! The DiT rearranged for sampling (inference only, batch 1): the same function as
//! [`Dit::forward`] at the fixed flow times of the Euler grid, computed with less work.
//!
//! What it precomputes, and why it is exact:
//! - the flow-time path (sinusoidal embedding → MLP → every block's adaLN modulation) for
//!   each of the `steps` grid times τ_k = k / steps, once per model: it depends on τ only;
//! - per primitive ([`Sampler::prepare`]): the context tokens and every block's cross-
//!   attention keys and values (the EE context does not change over the Euler steps), and
//!   the condition-and-mask part of the body input projection (`body_in` is linear in the
//!   concatenation `[z ; s^ee ; m]`, so it splits into a `z` part and a constant part);
//! - per model: the self-attention's query, key and value projections fused into one
//!   matrix, the attention scale `1/√d_head` folded into the query weights, weights stored
//!   as (in, out) so each projection is one plain matrix product, and each adaLN
//!   modulation applied by a fused layer norm (`x̂ (1 + scale) + shift` is a layer norm with
//!   affine parameters `1 + scale`, `shift` when the batch is one sample).

use candle_core::{Module, Result, Tensor, D};
use candle_nn::Linear;

use super::model::{time_embedding, Dit};

/// `x W + b` with `W` stored (in, out).
struct Dense {
    wt: Tensor,
    b: Option<Tensor>,
}

impl Dense {
    /// From a candle linear layer (weight (out, in)), its output scaled by `scale`.
    fn of(l: &Linear, scale: f64) -> Result<Self> {
        Self::from_parts(l.weight(), l.bias(), scale)
    }

    fn from_parts(w: &Tensor, b: Option<&Tensor>, scale: f64) -> Result<Self> {
        Ok(Self {
            wt: (w.t()?.contiguous()? * scale)?,
            b: b.map(|b| b * scale).transpose()?,
        })
    }

    /// Several layers of the same input as one (outputs concatenated).
    fn stacked(parts: &[(&Linear, f64)]) -> Result<Self> {
        let ws: Vec<Tensor> = parts
            .iter()
            .map(|(l, s)| l.weight() * *s)
            .collect::<Result<_>>()?;
        let bs: Vec<Tensor> = parts
            .iter()
            .map(|(l, s)| match l.bias() {
                Some(b) => b * *s,
                None => Tensor::zeros(l.weight().dim(0)?, l.weight().dtype(), l.weight().device()),
            })
            .collect::<Result<_>>()?;
        Self::from_parts(&Tensor::cat(&ws, 0)?, Some(&Tensor::cat(&bs, 0)?), 1.0)
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&self.wt)?;
        match &self.b {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        }
    }
}

/// One block's adaLN modulation at one grid time: (norm weight `1 + scale`, norm bias
/// `shift`, gate) for the self-attention, cross-attention and MLP branches.
struct Modulation {
    alpha: [Tensor; 3],
    beta: [Tensor; 3],
    gate: [Tensor; 3],
}

struct SamplerBlock {
    qkv: Dense,
    attn_o: Dense,
    cross_q: Dense,
    cross_k: Dense,
    cross_v: Dense,
    cross_o: Dense,
    fc1: Dense,
    fc2: Dense,
    /// Per grid time.
    modulation: Vec<Modulation>,
}

/// The per-primitive constants of [`Sampler::velocity`].
pub struct PreparedCondition {
    /// `body_in`'s condition-and-mask part plus the position embedding (N, W).
    body_const: Tensor,
    /// Per block: cross-attention keys transposed (heads, d_head, M) and values (heads, M,
    /// d_head).
    cross_kv: Vec<(Tensor, Tensor)>,
}

/// The sampling form of a [`Dit`] for a fixed Euler grid.
pub struct Sampler {
    width: usize,
    heads: usize,
    steps: usize,
    body_in_z: Dense,
    body_in_cond: Dense,
    body_pos: Tensor,
    ctx_in: Dense,
    ctx_pos: Tensor,
    blocks: Vec<SamplerBlock>,
    /// Output layer norm (weight, bias) per grid time.
    out_norm: Vec<(Tensor, Tensor)>,
    out: Dense,
}

/// The layer norm of the model (no affine parameters, ε = 1e-6 inside the square root)
/// with the affine parameters `alpha`, `beta` (W,).
fn layer_norm(x: &Tensor, alpha: &Tensor, beta: &Tensor) -> Result<Tensor> {
    candle_nn::ops::layer_norm(x, alpha, beta, 1e-6)
}

impl Sampler {
    /// Rearranges `dit` for sampling at the flow times `k / steps`, `k = 0 .. steps`.
    pub fn new(dit: &Dit, steps: usize) -> Result<Self> {
        let w = dit.config.width;
        let heads = dit.config.heads;
        let scale = 1.0 / ((w / heads) as f64).sqrt();
        let dev = dit.body_pos.device();
        let steps = steps.max(1);
        let taus: Vec<f32> = (0..steps).map(|k| k as f32 / steps as f32).collect();
        let tau = Tensor::from_vec(taus, (steps,), dev)?;
        let temb = time_embedding(&tau, w)?;
        let temb = dit.t2.forward(&dit.t1.forward(&temb)?.silu()?)?.silu()?;
        let row = |t: &Tensor, k: usize| -> Result<Tensor> { t.get(k) };
        let mut blocks = Vec::with_capacity(dit.blocks.len());
        for b in &dit.blocks {
            let m = b.ada.forward(&temb)?.chunk(9, D::Minus1)?; // each (steps, W)
            let one_plus = |t: &Tensor| t + 1.0;
            let modulation = (0..steps)
                .map(|k| {
                    Ok(Modulation {
                        alpha: [
                            one_plus(&row(&m[1], k)?)?,
                            one_plus(&row(&m[4], k)?)?,
                            one_plus(&row(&m[7], k)?)?,
                        ],
                        beta: [row(&m[0], k)?, row(&m[3], k)?, row(&m[6], k)?],
                        gate: [row(&m[2], k)?, row(&m[5], k)?, row(&m[8], k)?],
                    })
                })
                .collect::<Result<_>>()?;
            blocks.push(SamplerBlock {
                qkv: Dense::stacked(&[(&b.attn.q, scale), (&b.attn.k, 1.0), (&b.attn.v, 1.0)])?,
                attn_o: Dense::of(&b.attn.o, 1.0)?,
                cross_q: Dense::of(&b.cross.q, scale)?,
                cross_k: Dense::of(&b.cross.k, 1.0)?,
                cross_v: Dense::of(&b.cross.v, 1.0)?,
                cross_o: Dense::of(&b.cross.o, 1.0)?,
                fc1: Dense::of(&b.fc1, 1.0)?,
                fc2: Dense::of(&b.fc2, 1.0)?,
                modulation,
            });
        }
        let om = dit.out_ada.forward(&temb)?.chunk(2, D::Minus1)?;
        let out_norm = (0..steps)
            .map(|k| Ok(((row(&om[1], k)? + 1.0)?, row(&om[0], k)?)))
            .collect::<Result<_>>()?;
        let win = dit.body_in.weight();
        let nz = super::repr::BODY_DIM;
        let ncond = win.dim(1)? - nz;
        Ok(Self {
            width: w,
            heads,
            steps,
            body_in_z: Dense::from_parts(&win.narrow(1, 0, nz)?, None, 1.0)?,
            body_in_cond: Dense::from_parts(&win.narrow(1, nz, ncond)?, dit.body_in.bias(), 1.0)?,
            body_pos: dit.body_pos.clone(),
            ctx_in: Dense::of(&dit.ctx_in, 1.0)?,
            ctx_pos: dit.ctx_pos.clone(),
            blocks,
            out_norm,
            out: Dense::of(&dit.out, 1.0)?,
        })
    }

    /// Euler steps of the grid.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Splits (N, W) into heads (heads, N, d_head).
    fn heads_of(&self, t: &Tensor) -> Result<Tensor> {
        let n = t.dim(0)?;
        t.reshape((n, self.heads, self.width / self.heads))?
            .transpose(0, 1)?
            .contiguous()
    }

    /// The per-primitive constants for the time-aligned condition `ee` (N, C), the history
    /// mask `mask` (N, 1) and the context `ctx` (M, C) (standardized, as [`Dit::forward`]
    /// takes them without the batch dimension).
    pub fn prepare(&self, ee: &Tensor, mask: &Tensor, ctx: &Tensor) -> Result<PreparedCondition> {
        let body_const = self
            .body_in_cond
            .forward(&Tensor::cat(&[ee, mask], D::Minus1)?)?
            .broadcast_add(&self.body_pos)?;
        let c = self.ctx_in.forward(ctx)?.broadcast_add(&self.ctx_pos)?;
        let cross_kv = self
            .blocks
            .iter()
            .map(|b| {
                let k = self.heads_of(&b.cross_k.forward(&c)?)?;
                let v = self.heads_of(&b.cross_v.forward(&c)?)?;
                Ok((k.transpose(1, 2)?.contiguous()?, v))
            })
            .collect::<Result<_>>()?;
        Ok(PreparedCondition {
            body_const,
            cross_kv,
        })
    }

    /// Attention output (N, W) of queries `q` (heads, N, d) to keys `kt` (heads, d, M) and
    /// values `v` (heads, M, d).
    fn attend(&self, q: &Tensor, kt: &Tensor, v: &Tensor) -> Result<Tensor> {
        let n = q.dim(1)?;
        let att = candle_nn::ops::softmax_last_dim(&q.matmul(kt)?)?;
        att.matmul(v)?.transpose(0, 1)?.reshape((n, self.width))
    }

    /// The velocity (N, 73) for the noisy states `z` (N, 73) at grid time `step / steps`.
    pub fn velocity(&self, prep: &PreparedCondition, z: &Tensor, step: usize) -> Result<Tensor> {
        let w = self.width;
        let mut x = (self.body_in_z.forward(z)? + &prep.body_const)?;
        for (b, (ck, cv)) in self.blocks.iter().zip(&prep.cross_kv) {
            let m = &b.modulation[step];
            let h = layer_norm(&x, &m.alpha[0], &m.beta[0])?;
            let qkv = b.qkv.forward(&h)?;
            let q = self.heads_of(&qkv.narrow(1, 0, w)?)?;
            let k = self.heads_of(&qkv.narrow(1, w, w)?)?;
            let v = self.heads_of(&qkv.narrow(1, 2 * w, w)?)?;
            let y = self.attend(&q, &k.transpose(1, 2)?, &v)?;
            x = (x + b.attn_o.forward(&y)?.broadcast_mul(&m.gate[0])?)?;
            let h = layer_norm(&x, &m.alpha[1], &m.beta[1])?;
            let q = self.heads_of(&b.cross_q.forward(&h)?)?;
            let y = self.attend(&q, ck, cv)?;
            x = (x + b.cross_o.forward(&y)?.broadcast_mul(&m.gate[1])?)?;
            let h = layer_norm(&x, &m.alpha[2], &m.beta[2])?;
            let y = b.fc2.forward(&b.fc1.forward(&h)?.gelu_erf()?)?;
            x = (x + y.broadcast_mul(&m.gate[2])?)?;
        }
        let (a, s) = &self.out_norm[step];
        self.out.forward(&layer_norm(&x, a, s)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::wbumi::model::{new_model, DitConfig};
    use crate::generator::wbumi::repr::BODY_DIM;
    use candle_core::Device;

    #[test]
    fn the_sampler_computes_the_models_velocity_at_every_grid_time() {
        let cfg = DitConfig {
            depth: 2,
            width: 64,
            heads: 4,
            ..DitConfig::small()
        };
        let (dit, vars) = new_model(&cfg, 3).unwrap();
        let dev = Device::Cpu;
        // adaLN-Zero starts every block as the identity: give the modulation and output
        // layers weights so every path of the block is exercised
        for (name, var) in vars.data().lock().unwrap().iter() {
            if name.contains("ada") || name.starts_with("out.") {
                var.set(&Tensor::randn(0f32, 0.2, var.dims(), &dev).unwrap())
                    .unwrap();
            }
        }
        let c = cfg.cond_dim();
        let z = Tensor::randn(0f32, 1.0, (1, 40, BODY_DIM), &dev).unwrap();
        let ee = Tensor::randn(0f32, 1.0, (1, 40, c), &dev).unwrap();
        let mask = crate::generator::wbumi::train::history_mask(1, &dev).unwrap();
        let ctx = Tensor::randn(0f32, 1.0, (1, 48, c), &dev).unwrap();
        let steps = 8;
        let sampler = Sampler::new(&dit, steps).unwrap();
        let prep = sampler
            .prepare(
                &ee.get(0).unwrap(),
                &mask.get(0).unwrap(),
                &ctx.get(0).unwrap(),
            )
            .unwrap();
        for k in 0..steps {
            let tau = Tensor::new(&[k as f32 / steps as f32], &dev).unwrap();
            let reference = dit
                .forward(&z, &ee, &mask, &ctx, &tau)
                .unwrap()
                .get(0)
                .unwrap();
            let fast = sampler.velocity(&prep, &z.get(0).unwrap(), k).unwrap();
            let max_abs = |t: &Tensor| -> f32 {
                t.abs()
                    .and_then(|a| a.max_all())
                    .and_then(|m| m.to_scalar::<f32>())
                    .unwrap()
            };
            let scale = max_abs(&reference);
            let err = max_abs(&(fast - &reference).unwrap());
            assert!(
                scale > 0.1,
                "step {k}: the velocity is {scale}, nothing is tested"
            );
            assert!(
                err < 1e-4 * scale.max(1.0),
                "step {k}: {err} (scale {scale})"
            );
        }
        assert_eq!(sampler.steps(), steps);
    }
}

//! The conditional DiT velocity field `v_θ(z̃_τ, τ, c)` (paper Fig. `fig:motion-prior-architecture`),
//! in candle.
//!
//! - Body tokens: one per frame of the H + F window, `Linear([z̃_τ,i ; s^ee_i ; m_i])`
//!   (noisy state, the time-aligned EE features, the history mask) plus a learned position
//!   embedding.
//! - Context tokens: the full EE context `c` (the H + F aligned frames and the 8 look-ahead
//!   samples), `Linear(s^ee) +` a learned position embedding.
//! - Blocks: adaptive layer norm (shift, scale, gate from the flow-time embedding) → self-
//!   attention over body tokens → cross-attention to the context tokens → adaLN → MLP.
//! - Output: adaLN → `Linear` to the 73 state features (the velocity).

use candle_core::{DType, Device, Module, Result, Tensor, D};
use candle_nn::{linear, Linear, VarBuilder};
use serde::{Deserialize, Serialize};

use super::repr::{BODY_DIM, EE_DIM};

/// Model sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DitConfig {
    /// Name (`small`, `paper`).
    pub name: String,
    /// Blocks.
    pub depth: usize,
    /// Token width.
    pub width: usize,
    /// Attention heads.
    pub heads: usize,
    /// MLP hidden width as a multiple of `width`.
    pub mlp_ratio: usize,
    /// Body tokens (H + F).
    pub body_tokens: usize,
    /// Context tokens (H + F + K / d).
    pub context_tokens: usize,
    /// Whether the condition carries the oracle root / feet features and their flags
    /// ([`super::data::COND_DIM_ORACLE`] features per token instead of 50).
    #[serde(default)]
    pub oracle: bool,
}

impl DitConfig {
    /// Checks the sizes a checkpoint's configuration may have (a model this build can run,
    /// of a size that fits in memory); the error is (field, what is wrong).
    pub fn check(&self) -> std::result::Result<(), (&'static str, String)> {
        let shipped = Self::small();
        for (field, v, lo, hi) in [
            ("depth", self.depth, 1, 64),
            ("width", self.width, 1, 4096),
            ("heads", self.heads, 1, 64),
            ("mlp_ratio", self.mlp_ratio, 1, 16),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err((field, format!("must be in {lo}..={hi}, got {v}")));
            }
        }
        if self.width % self.heads != 0 {
            return Err((
                "width",
                format!("{} is not a multiple of heads = {}", self.width, self.heads),
            ));
        }
        for (field, v, want) in [
            ("body_tokens", self.body_tokens, shipped.body_tokens),
            (
                "context_tokens",
                self.context_tokens,
                shipped.context_tokens,
            ),
        ] {
            if v != want {
                return Err((
                    field,
                    format!("must be {want} (this build's windows), got {v}"),
                ));
            }
        }
        Ok(())
    }

    /// The configuration that ships: 4 blocks, width 128, 4 heads.
    pub fn small() -> Self {
        Self {
            name: "small".into(),
            depth: 4,
            width: 128,
            heads: 4,
            mlp_ratio: 4,
            body_tokens: 40,
            context_tokens: 48,
            oracle: true,
        }
    }

    /// The paper's: 10 blocks, width 384, 6 heads.
    pub fn paper() -> Self {
        Self {
            name: "paper".into(),
            depth: 10,
            width: 384,
            heads: 6,
            ..Self::small()
        }
    }

    /// Condition features per token.
    pub fn cond_dim(&self) -> usize {
        if self.oracle {
            super::data::COND_DIM_ORACLE
        } else {
            EE_DIM
        }
    }

    /// By name.
    pub fn named(name: &str) -> Option<Self> {
        match name {
            "small" => Some(Self::small()),
            "paper" => Some(Self::paper()),
            _ => None,
        }
    }
}

/// Layer norm without affine parameters over the last dimension.
fn norm(x: &Tensor) -> Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let c = x.broadcast_sub(&mean)?;
    let var = c.sqr()?.mean_keepdim(D::Minus1)?;
    c.broadcast_div(&(var + 1e-6)?.sqrt()?)
}

/// `x (1 + scale) + shift` with per-sample `(B, W)` modulation.
fn modulate(x: &Tensor, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    x.broadcast_mul(&(scale.unsqueeze(1)? + 1.0)?)?
        .broadcast_add(&shift.unsqueeze(1)?)
}

pub(super) struct Attention {
    pub(super) q: Linear,
    pub(super) k: Linear,
    pub(super) v: Linear,
    pub(super) o: Linear,
    heads: usize,
}

impl Attention {
    fn new(width: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            q: linear(width, width, vb.pp("q"))?,
            k: linear(width, width, vb.pp("k"))?,
            v: linear(width, width, vb.pp("v"))?,
            o: linear(width, width, vb.pp("o"))?,
            heads,
        })
    }

    /// Attention of `x` (B, N, W) to `kv` (B, M, W).
    fn forward(&self, x: &Tensor, kv: &Tensor) -> Result<Tensor> {
        let (b, n, w) = x.dims3()?;
        let m = kv.dim(1)?;
        let hd = w / self.heads;
        let split = |t: Tensor, len: usize| -> Result<Tensor> {
            t.reshape((b, len, self.heads, hd))?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = split(self.q.forward(x)?, n)?;
        let k = split(self.k.forward(kv)?, m)?;
        let v = split(self.v.forward(kv)?, m)?;
        let att = (q.matmul(&k.t()?)? / (hd as f64).sqrt())?;
        // candle's fused softmax has no backward (its gradient is silently dropped): train
        // through the composed one, infer with the fused one (the same function)
        let att = if att.track_op() {
            candle_nn::ops::softmax(&att, D::Minus1)?
        } else {
            candle_nn::ops::softmax_last_dim(&att)?
        };
        let y = att.matmul(&v)?.transpose(1, 2)?.reshape((b, n, w))?;
        self.o.forward(&y)
    }
}

pub(super) struct Block {
    pub(super) ada: Linear,
    pub(super) attn: Attention,
    pub(super) cross: Attention,
    pub(super) fc1: Linear,
    pub(super) fc2: Linear,
}

impl Block {
    fn new(cfg: &DitConfig, vb: VarBuilder) -> Result<Self> {
        let w = cfg.width;
        Ok(Self {
            ada: linear(w, 9 * w, vb.pp("ada"))?,
            attn: Attention::new(w, cfg.heads, vb.pp("attn"))?,
            cross: Attention::new(w, cfg.heads, vb.pp("cross"))?,
            fc1: linear(w, cfg.mlp_ratio * w, vb.pp("fc1"))?,
            fc2: linear(cfg.mlp_ratio * w, w, vb.pp("fc2"))?,
        })
    }

    fn forward(&self, x: &Tensor, ctx: &Tensor, temb: &Tensor) -> Result<Tensor> {
        let m = self.ada.forward(&temb.silu()?)?.chunk(9, D::Minus1)?;
        let gate = |g: &Tensor, y: Tensor| y.broadcast_mul(&g.unsqueeze(1)?);
        let h = modulate(&norm(x)?, &m[0], &m[1])?;
        let x = (x + gate(&m[2], self.attn.forward(&h, &h)?)?)?;
        let h = modulate(&norm(&x)?, &m[3], &m[4])?;
        let x = (&x + gate(&m[5], self.cross.forward(&h, ctx)?)?)?;
        let h = modulate(&norm(&x)?, &m[6], &m[7])?;
        let y = self.fc2.forward(&self.fc1.forward(&h)?.gelu_erf()?)?;
        &x + gate(&m[8], y)?
    }
}

/// The velocity field.
pub struct Dit {
    /// Its configuration.
    pub config: DitConfig,
    pub(super) body_in: Linear,
    pub(super) ctx_in: Linear,
    pub(super) body_pos: Tensor,
    pub(super) ctx_pos: Tensor,
    pub(super) t1: Linear,
    pub(super) t2: Linear,
    pub(super) blocks: Vec<Block>,
    pub(super) out_ada: Linear,
    pub(super) out: Linear,
}

/// Sinusoidal embedding of the flow time τ ∈ [0, 1] (B,) → (B, dim).
pub(super) fn time_embedding(tau: &Tensor, dim: usize) -> Result<Tensor> {
    let half = dim / 2;
    let dev = tau.device();
    let freqs: Vec<f32> = (0..half)
        .map(|i| (-(10000f32).ln() * i as f32 / half as f32).exp() * 1000.0)
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, half), dev)?;
    let args = tau.unsqueeze(1)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[args.sin()?, args.cos()?], D::Minus1)
}

impl Dit {
    /// Builds the model's variables under `vb`.
    pub fn new(config: &DitConfig, vb: VarBuilder) -> Result<Self> {
        let w = config.width;
        let init = candle_nn::Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        Ok(Self {
            config: config.clone(),
            body_in: linear(BODY_DIM + config.cond_dim() + 1, w, vb.pp("body_in"))?,
            ctx_in: linear(config.cond_dim(), w, vb.pp("ctx_in"))?,
            body_pos: vb.get_with_hints((config.body_tokens, w), "body_pos", init)?,
            ctx_pos: vb.get_with_hints((config.context_tokens, w), "ctx_pos", init)?,
            t1: linear(w, w, vb.pp("t1"))?,
            t2: linear(w, w, vb.pp("t2"))?,
            blocks: (0..config.depth)
                .map(|i| Block::new(config, vb.pp(format!("blocks.{i}"))))
                .collect::<Result<_>>()?,
            out_ada: linear(w, 2 * w, vb.pp("out_ada"))?,
            out: linear(w, BODY_DIM, vb.pp("out"))?,
        })
    }

    /// The velocity `v_θ` for noisy states `z` (B, N, 73), the time-aligned condition
    /// features `ee` (B, N, C), the history mask `mask` (B, N, 1; 1 = history), the context
    /// `ctx` (B, M, C) and flow times `tau` (B,); C = [`DitConfig::cond_dim`]. All
    /// standardized, f32.
    pub fn forward(
        &self,
        z: &Tensor,
        ee: &Tensor,
        mask: &Tensor,
        ctx: &Tensor,
        tau: &Tensor,
    ) -> Result<Tensor> {
        let x = self
            .body_in
            .forward(&Tensor::cat(&[z, ee, mask], D::Minus1)?)?
            .broadcast_add(&self.body_pos)?;
        let c = self.ctx_in.forward(ctx)?.broadcast_add(&self.ctx_pos)?;
        let temb = time_embedding(tau, self.config.width)?;
        let temb = self.t2.forward(&self.t1.forward(&temb)?.silu()?)?;
        let mut x = x;
        for b in &self.blocks {
            x = b.forward(&x, &c, &temb)?;
        }
        let m = self.out_ada.forward(&temb.silu()?)?.chunk(2, D::Minus1)?;
        self.out.forward(&modulate(&norm(&x)?, &m[0], &m[1])?)
    }

    /// Number of parameters of a variable map.
    pub fn parameter_count(varmap: &candle_nn::VarMap) -> usize {
        varmap.all_vars().iter().map(|v| v.elem_count()).sum()
    }
}

/// A fresh model on the CPU with its variables, initialized from `seed` (candle's CPU
/// generator cannot be seeded, so every variable is overwritten in name order): linear
/// weights `N(0, 1/fan_in)`, biases 0, position embeddings `N(0, 0.02²)`, and, as DiT's
/// adaLN-Zero, the modulation and output layers 0 (every block starts as the identity).
pub fn new_model(config: &DitConfig, seed: u64) -> Result<(Dit, candle_nn::VarMap)> {
    let dev = Device::Cpu;
    let varmap = candle_nn::VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let model = Dit::new(config, vb)?;
    seeded_init(&varmap, seed, &|name| {
        name.contains("ada") || name.starts_with("out.")
    })?;
    Ok((model, varmap))
}

/// The model with the current values of `varmap`'s variables, detached from them (no
/// gradient tracking; later updates of the variables do not reach it): what training
/// samples with, e.g. the generated histories of primitive pairs.
pub fn frozen_copy(varmap: &candle_nn::VarMap, config: &DitConfig) -> Result<Dit> {
    let data = varmap.data().lock().expect("var map lock");
    let tensors: std::collections::HashMap<String, Tensor> = data
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect();
    drop(data);
    Dit::new(
        config,
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
    )
}

/// Overwrites every variable of `varmap` in name order from `seed` (candle's CPU generator
/// cannot be seeded): weights (rank ≥ 2) `N(0, 1/fan_in)` with fan_in the product of all
/// but the first dimension, biases and the variables `zero` names 0, position embeddings
/// (`*_pos`) `N(0, 0.02²)`.
pub fn seeded_init(
    varmap: &candle_nn::VarMap,
    seed: u64,
    zero: &dyn Fn(&str) -> bool,
) -> Result<()> {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let dev = Device::Cpu;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().expect("var map lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let is_zero = zero(name) || name.ends_with(".bias") || name == "bias";
        let std = if name.ends_with("_pos") {
            0.02
        } else if dims.len() >= 2 {
            1.0 / (dims[1..].iter().product::<usize>() as f64).sqrt()
        } else {
            0.0
        };
        let values: Vec<f32> = if is_zero || std == 0.0 {
            vec![0.0; n]
        } else {
            let normal = rand_distr::Normal::new(0.0, std).expect("std > 0");
            (0..n).map(|_| normal.sample(&mut rng) as f32).collect()
        };
        var.set(&Tensor::from_vec(values, dims.as_slice(), &dev)?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn abs_sum(t: &Tensor) -> f32 {
        t.abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    #[test]
    fn shapes_and_parameter_counts() {
        let cfg = DitConfig::small();
        let (m, vars) = new_model(&cfg, 0).unwrap();
        let dev = Device::Cpu;
        let b = 2;
        let z = Tensor::randn(0f32, 1.0, (b, 40, BODY_DIM), &dev).unwrap();
        let c = cfg.cond_dim();
        let ee = Tensor::randn(0f32, 1.0, (b, 40, c), &dev).unwrap();
        let mask = Tensor::zeros((b, 40, 1), DType::F32, &dev).unwrap();
        let ctx = Tensor::randn(0f32, 1.0, (b, 48, c), &dev).unwrap();
        let tau = Tensor::new(&[0.1f32, 0.9], &dev).unwrap();
        let v = m.forward(&z, &ee, &mask, &ctx, &tau).unwrap();
        assert_eq!(v.dims(), &[b, 40, BODY_DIM]);
        let n = Dit::parameter_count(&vars);
        // the same seed gives the same weights
        let (_, vars2) = new_model(&cfg, 0).unwrap();
        let w1 = vars.data().lock().unwrap()["body_in.weight"]
            .as_tensor()
            .clone();
        let w2 = vars2.data().lock().unwrap()["body_in.weight"]
            .as_tensor()
            .clone();
        assert_eq!(w1.to_vec2::<f32>().unwrap(), w2.to_vec2::<f32>().unwrap());
        assert!(n > 500_000 && n < 2_000_000, "small has {n} parameters");
        // adaLN-Zero: a fresh model outputs zero; perturb the output layer to see the wiring
        assert_eq!(abs_sum(&v), 0.0);
        for (name, var) in vars.data().lock().unwrap().iter() {
            if name.contains("ada") || name.starts_with("out.") {
                var.set(&Tensor::randn(0f32, 0.1, var.dims(), &dev).unwrap())
                    .unwrap();
            }
        }
        let v = m.forward(&z, &ee, &mask, &ctx, &tau).unwrap();
        // the output depends on the EE condition (the conditioning path is wired)
        let v2 = m
            .forward(&z, &(ee.clone() + 1.0).unwrap(), &mask, &ctx, &tau)
            .unwrap();
        let d = abs_sum(&(v - v2).unwrap());
        assert!(d > 1e-3, "{d}");
        // every parameter receives a gradient (a fused op without backward would silently
        // cut the attention's query and key weights off)
        let v = m.forward(&z, &ee, &mask, &ctx, &tau).unwrap();
        let grads = v.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in vars.data().lock().unwrap().iter() {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{name} has no gradient"));
            let s = abs_sum(g);
            assert!(s > 0.0, "{name}: zero gradient");
        }
    }
}

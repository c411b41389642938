//! The generator latency benchmark: wall time of one replan (two primitives of 8 Euler steps)
//! of the WB-UMI generator per model configuration, its arithmetic (FLOPs of the sampler)
//! and the rate it reaches, beside the rate this machine's matrix products reach at the
//! model's shapes and at a large shape (what bounds any f32 implementation on the CPU).

use std::path::Path;
use std::time::Instant;

use candle_core::{Device, Tensor};

use crate::generator::wbumi::data::{ALIGNED, CONTEXT};
use crate::generator::wbumi::model::DitConfig;
use crate::generator::wbumi::repr::BODY_DIM;
use crate::generator::wbumi::WbumiGenerator;
use crate::generator::{
    EeFrame, Generator, GeneratorError, GeneratorInput, HISTORY, LOOK_AHEAD, PRIMITIVE,
    PRIMITIVES_PER_REPLAN,
};
use crate::robot::{g1_frames, Configuration, RobotModel};

/// Latency figures of one configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LatencyRow {
    /// Configuration name.
    pub config: String,
    /// Blocks, width, heads.
    pub depth: usize,
    /// Token width.
    pub width: usize,
    /// Attention heads.
    pub heads: usize,
    /// Parameters.
    pub parameters: usize,
    /// Median replan wall time (ms).
    pub median_ms: f64,
    /// Fastest replan (ms).
    pub min_ms: f64,
    /// Floating-point operations of one replan (matrix products; elementwise work left out).
    pub flops: f64,
    /// `flops` / median time (GFLOP/s).
    pub gflops: f64,
}

/// Floating-point operations of one replan of the sampler ([`crate::generator::wbumi::sampler`]):
/// per primitive, the context projection, every block's cross-attention keys and values and
/// the condition's input projection once, then `steps` velocity evaluations; counted as 2
/// per multiply-add of the matrix products.
pub fn replan_flops(c: &DitConfig, steps: usize) -> f64 {
    let (n, m, w) = (ALIGNED as f64, CONTEXT as f64, c.width as f64);
    let cond = c.cond_dim() as f64;
    let r = c.mlp_ratio as f64;
    let block = 2.0 * n * w * w * (3.0 + 1.0 + 1.0 + 1.0 + 2.0 * r) // qkv, o, cross q and o, MLP
        + 2.0 * 2.0 * n * n * w // self-attention scores and values
        + 2.0 * 2.0 * n * m * w; // cross-attention scores and values
    let velocity = c.depth as f64 * block + 2.0 * 2.0 * n * BODY_DIM as f64 * w;
    let prepare =
        2.0 * m * cond * w + c.depth as f64 * 2.0 * 2.0 * m * w * w + 2.0 * n * (cond + 1.0) * w;
    PRIMITIVES_PER_REPLAN as f64 * (prepare + steps as f64 * velocity)
}

/// The rate (GFLOP/s) of candle's f32 matrix product `(m, k) x (k, n)` on this machine, the
/// median of `reps` products.
pub fn matmul_gflops(m: usize, k: usize, n: usize, reps: usize) -> Result<f64, candle_core::Error> {
    let dev = Device::Cpu;
    let a = Tensor::randn(0f32, 1.0, (m, k), &dev)?;
    let b = Tensor::randn(0f32, 1.0, (k, n), &dev)?;
    a.matmul(&b)?; // warm-up
    let mut s: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let t = Instant::now();
            a.matmul(&b).map(|_| t.elapsed().as_secs_f64())
        })
        .collect::<Result<_, _>>()?;
    s.sort_by(f64::total_cmp);
    Ok(2.0 * (m * k * n) as f64 / s[s.len() / 2] / 1e9)
}

/// Times `calls` replans (after one warm-up) of the checkpoint in `dir` from a standing
/// history with still hand targets (latency does not depend on the weights or the input).
pub fn generator_latency(
    robot: &RobotModel,
    stand: &Configuration,
    dir: &Path,
    calls: usize,
) -> Result<LatencyRow, GeneratorError> {
    let fk = robot.forward_kinematics(stand);
    let link = |n: &str| {
        robot
            .link_index(n)
            .ok_or_else(|| GeneratorError::Input(format!("model has no frame {n}")))
    };
    let (lh, rh) = (link(g1_frames::LEFT_HAND)?, link(g1_frames::RIGHT_HAND)?);
    let history = vec![stand.clone(); HISTORY];
    let ee = vec![
        EeFrame {
            left: fk.poses[lh],
            right: fk.poses[rh]
        };
        HISTORY + PRIMITIVES_PER_REPLAN * PRIMITIVE + LOOK_AHEAD
    ];
    let mut g = WbumiGenerator::load(dir, robot, true)?;
    let input = GeneratorInput {
        history: &history,
        ee_targets: &ee,
        support: None,
        time_s: 0.0,
        seed: 0,
    };
    g.generate(&input)?; // warm-up
    let mut ms: Vec<f64> = (0..calls.max(1))
        .map(|_| g.generate(&input).map(|o| o.wall_s * 1e3))
        .collect::<Result<_, _>>()?;
    ms.sort_by(f64::total_cmp);
    let checkpoint = g.checkpoint().ok_or_else(|| {
        GeneratorError::Input(format!("{}: not a native checkpoint folder", dir.display()))
    })?;
    let c = &checkpoint.options.config;
    let flops = replan_flops(c, g.sampling().euler_steps);
    let median_ms = ms[ms.len() / 2];
    Ok(LatencyRow {
        config: c.name.clone(),
        depth: c.depth,
        width: c.width,
        heads: c.heads,
        parameters: checkpoint.parameters,
        median_ms,
        min_ms: ms[0],
        flops,
        gflops: flops / (median_ms * 1e-3) / 1e9,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_configs_replan_is_about_28_gflop() {
        // hand count for width 384, 10 blocks, 40 body and 48 context tokens: per block
        // 2·40·384²·14 + 4·40·40·384 + 4·40·48·384 = 170.5 M; x10 blocks x8 steps x2
        // primitives = 27.3 G, plus the per-primitive keys and values 2·(10·4·48·384²) =
        // 0.57 G and the input / output projections
        let f = replan_flops(&DitConfig::paper(), 8);
        assert!((f / 1e9 - 28.0).abs() < 0.6, "{}", f / 1e9);
        // the count grows with the Euler steps and the width
        assert!(replan_flops(&DitConfig::paper(), 4) < 0.6 * f);
        assert!(replan_flops(&DitConfig::small(), 8) < 0.15 * f);
    }
}

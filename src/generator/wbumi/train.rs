//! Masked conditional flow matching (eqs. `eq:masked-flow-path` .. `eq:total-method-loss`):
//! the history is fixed, the future moves from noise (τ = 0) to the data (τ = 1); the model
//! predicts the velocity; losses on the velocity (L_FM), the clean estimate (L_state) and its
//! first and second frame differences (the feature part of L_coord).

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::data::{Standardizer, Window, ALIGNED, CONTEXT};
use super::model::{new_model, Dit, DitConfig};
use super::repr::{BODY_DIM, EE_DIM};
use crate::generator::HISTORY;

/// Errors of training and loading.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The tensor library failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// A file could not be read or written.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// Nothing to train on.
    #[error("no training windows ({0})")]
    NoData(String),
}

/// Training settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Model sizes.
    pub config: DitConfig,
    /// Optimizer steps.
    pub steps: usize,
    /// Windows per batch.
    pub batch: usize,
    /// Peak learning rate (paper: 5.66e-4), linear warm-up over 5 % of the steps, cosine
    /// decay to 10 %.
    pub lr: f64,
    /// Seed (initialization, batches, noise, flow times).
    pub seed: u64,
    /// Probability of training a window without its look-ahead context (one model serves
    /// both the full and the no-look-ahead variants).
    pub look_ahead_dropout: f64,
    /// Weight of the second-difference term.
    pub accel_weight: f64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            config: DitConfig::small(),
            steps: 2000,
            batch: 64,
            lr: 5.66e-4,
            seed: 0,
            look_ahead_dropout: 0.2,
            accel_weight: 1.0,
        }
    }
}

/// What is saved beside the weights (`config.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Training settings.
    pub options: TrainOptions,
    /// Standardization statistics.
    pub standardizer: Standardizer,
    /// Steps trained.
    pub steps_done: usize,
    /// Final training and validation losses (L_FM).
    pub final_train_fm: f64,
    /// Final validation L_FM.
    pub final_val_fm: Option<f64>,
    /// Parameters.
    pub parameters: usize,
}

/// Tensors of a batch of windows.
pub struct Batch {
    /// Body states (B, H + F, 73), standardized.
    pub body: Tensor,
    /// Aligned EE features (B, H + F, 50).
    pub ee: Tensor,
    /// EE context (B, H + F + K / d, 50).
    pub ctx: Tensor,
}

/// Builds the tensors of `windows[idx]`.
pub fn batch(
    windows: &[Window],
    idx: &[usize],
    st: &Standardizer,
    dev: &Device,
) -> Result<Batch, TrainError> {
    let b = idx.len();
    let mut body = Vec::with_capacity(b * ALIGNED * BODY_DIM);
    let mut ee = Vec::with_capacity(b * ALIGNED * EE_DIM);
    let mut ctx = Vec::with_capacity(b * CONTEXT * EE_DIM);
    for &i in idx {
        let w = &windows[i];
        body.extend(st.body(&w.body));
        let e = st.ee(&w.ee);
        ee.extend_from_slice(&e[..ALIGNED * EE_DIM]);
        ctx.extend(e);
    }
    Ok(Batch {
        body: Tensor::from_vec(body, (b, ALIGNED, BODY_DIM), dev)?,
        ee: Tensor::from_vec(ee, (b, ALIGNED, EE_DIM), dev)?,
        ctx: Tensor::from_vec(ctx, (b, CONTEXT, EE_DIM), dev)?,
    })
}

/// The history mask (B, H + F, 1): 1 on the H history frames.
pub fn history_mask(b: usize, dev: &Device) -> Result<Tensor, TrainError> {
    let m: Vec<f32> = (0..b)
        .flat_map(|_| (0..ALIGNED).map(|k| if k < HISTORY { 1.0 } else { 0.0 }))
        .collect();
    Ok(Tensor::from_vec(m, (b, ALIGNED, 1), dev)?)
}

/// The losses of one batch: (total, L_FM, L_state, L_coord).
pub fn losses(
    model: &Dit,
    bt: &Batch,
    rng: &mut ChaCha8Rng,
    look_ahead_dropout: f64,
    accel_weight: f64,
) -> Result<(Tensor, Tensor, Tensor, Tensor), TrainError> {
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
    // first and second differences, continuing from the last history frame
    let last = hist.narrow(1, HISTORY - 1, 1)?;
    let seq_hat = Tensor::cat(&[&last, &x_hat], 1)?;
    let seq = Tensor::cat(&[&last, &x1], 1)?;
    let d1 = |t: &Tensor| -> candle_core::Result<Tensor> {
        let n = t.dim(1)?;
        t.narrow(1, 1, n - 1)? - t.narrow(1, 0, n - 1)?
    };
    let v_hat = d1(&seq_hat)?;
    let v_gt = d1(&seq)?;
    let l_vel = (&v_hat - &v_gt)?.sqr()?.mean_all()?;
    let l_acc = (d1(&v_hat)? - d1(&v_gt)?)?.sqr()?.mean_all()?;
    let l_coord = (&l_vel + (l_acc * accel_weight)?)?;
    let total = ((&l_fm + &l_state)? + &l_coord)?;
    Ok((total, l_fm, l_state, l_coord))
}

/// One line of the loss log.
#[derive(Debug, Clone, Serialize)]
pub struct LossRow {
    /// Step.
    pub step: usize,
    /// Total training loss.
    pub total: f64,
    /// L_FM.
    pub fm: f64,
    /// L_state.
    pub state: f64,
    /// L_coord.
    pub coord: f64,
    /// Validation L_FM (at validation steps).
    pub val_fm: Option<f64>,
    /// Learning rate.
    pub lr: f64,
}

fn file_err(file: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::File {
        file: file.to_path_buf(),
        message: e.to_string(),
    }
}

/// Trains a model on `train` (validated on `val`) and writes `out/{model.safetensors,
/// config.json, loss.csv}` (every `save_every` steps and at the end, atomically).
/// `resume` continues from the checkpoint in `out` (weights and step; the optimizer state
/// starts afresh).
pub fn train(
    train: &[Window],
    val: &[Window],
    opts: &TrainOptions,
    out: &Path,
    resume: bool,
    progress: &mut dyn FnMut(&LossRow),
) -> Result<Checkpoint, TrainError> {
    if train.is_empty() {
        return Err(TrainError::NoData("the training split is empty".into()));
    }
    std::fs::create_dir_all(out).map_err(|e| file_err(out, e))?;
    let dev = Device::Cpu;
    let (model, mut varmap) = new_model(&opts.config, opts.seed)?;
    let st = Standardizer::fit(train);
    let mut start = 0;
    let weights = out.join("model.safetensors");
    if resume && weights.exists() {
        varmap.load(&weights)?;
        let c: Checkpoint = read_json(&out.join("config.json"))?;
        start = c.steps_done;
    }
    let params = ParamsAdamW {
        lr: opts.lr,
        weight_decay: 0.01,
        ..Default::default()
    };
    let mut opt = AdamW::new(varmap.all_vars(), params)?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x7f4a_7c15 ^ start as u64);
    let mut rows: Vec<LossRow> = if resume {
        read_loss_csv(&out.join("loss.csv"))
    } else {
        Vec::new()
    };
    let warm = (opts.steps / 20).max(1);
    let mut last = (0.0, None);
    let clock = Instant::now();
    for step in start..opts.steps {
        let lr = if step < warm {
            opts.lr * (step + 1) as f64 / warm as f64
        } else {
            let p = (step - warm) as f64 / (opts.steps - warm).max(1) as f64;
            opts.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
        };
        opt.set_learning_rate(lr);
        let idx: Vec<usize> = (0..opts.batch)
            .map(|_| rng.random_range(0..train.len()))
            .collect();
        let bt = batch(train, &idx, &st, &dev)?;
        let (total, fm, state, coord) = losses(
            &model,
            &bt,
            &mut rng,
            opts.look_ahead_dropout,
            opts.accel_weight,
        )?;
        opt.backward_step(&total)?;
        let scalar = |t: &Tensor| -> Result<f64, TrainError> { Ok(t.to_scalar::<f32>()? as f64) };
        let tv = scalar(&total)?;
        if !tv.is_finite() {
            return Err(TrainError::NoData(format!(
                "the loss became {tv} at step {step}"
            )));
        }
        let log = step % 50 == 0 || step + 1 == opts.steps;
        let val_fm = if log && !val.is_empty() {
            let mut vr = ChaCha8Rng::seed_from_u64(12345);
            let n = val.len().min(256);
            let idx: Vec<usize> = (0..n).map(|i| i * val.len() / n).collect();
            let vb = batch(val, &idx, &st, &dev)?;
            Some(scalar(
                &losses(&model, &vb, &mut vr, 0.0, opts.accel_weight)?.1,
            )?)
        } else {
            None
        };
        let row = LossRow {
            step,
            total: tv,
            fm: scalar(&fm)?,
            state: scalar(&state)?,
            coord: scalar(&coord)?,
            val_fm,
            lr,
        };
        last = (row.fm, val_fm.or(last.1));
        if log {
            progress(&row);
        }
        rows.push(row);
        if (step + 1) % 500 == 0 || step + 1 == opts.steps {
            save(&varmap, &model, opts, &st, step + 1, last, &rows, out)?;
        }
    }
    let _ = clock;
    crate::motion::write_atomic(&out.join("loss.svg"), loss_plot_svg(&rows).as_bytes())
        .map_err(|e| file_err(out, e))?;
    read_json(&out.join("config.json"))
}

/// The loss curves as an SVG plot: training total and L_FM (50-step means), validation L_FM.
pub fn loss_plot_svg(rows: &[LossRow]) -> String {
    use plotters::prelude::*;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (800, 400)).into_drawing_area();
        let _ = root.fill(&WHITE);
        let smooth = |f: &dyn Fn(&LossRow) -> f64| -> Vec<(f64, f64)> {
            rows.chunks(50)
                .map(|c| {
                    (
                        c[0].step as f64,
                        c.iter().map(f).sum::<f64>() / c.len() as f64,
                    )
                })
                .collect()
        };
        let total = smooth(&|r| r.total);
        let fm = smooth(&|r| r.fm);
        let val: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|r| r.val_fm.map(|v| (r.step as f64, v)))
            .collect();
        let xmax = rows.last().map_or(1.0, |r| r.step as f64 + 1.0);
        let ymax = total.iter().chain(&val).map(|p| p.1).fold(0.1, f64::max) * 1.05;
        let Ok(mut chart) = ChartBuilder::on(&root)
            .caption("WB-UMI training loss", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..xmax, 0.0..ymax)
        else {
            drop(root);
            return svg;
        };
        let _ = chart.configure_mesh().x_desc("step").y_desc("loss").draw();
        for (data, color, label) in [
            (total, RED, "total (train)"),
            (fm, BLUE, "L_FM (train)"),
            (val, GREEN, "L_FM (val)"),
        ] {
            if let Ok(a) = chart.draw_series(LineSeries::new(data, color.stroke_width(2))) {
                a.label(label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], color));
            }
        }
        let _ = chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw();
        let _ = root.present();
    }
    svg
}

#[allow(clippy::too_many_arguments)]
fn save(
    varmap: &VarMap,
    model: &Dit,
    opts: &TrainOptions,
    st: &Standardizer,
    steps_done: usize,
    last: (f64, Option<f64>),
    rows: &[LossRow],
    out: &Path,
) -> Result<(), TrainError> {
    let weights = out.join("model.safetensors");
    let tmp = out.join("model.safetensors.tmp");
    varmap.save(&tmp)?;
    std::fs::rename(&tmp, &weights).map_err(|e| file_err(&weights, e))?;
    let _ = model;
    let c = Checkpoint {
        options: opts.clone(),
        standardizer: st.clone(),
        steps_done,
        final_train_fm: last.0,
        final_val_fm: last.1,
        parameters: Dit::parameter_count(varmap),
    };
    let json = serde_json::to_vec_pretty(&c).expect("checkpoint serializes");
    crate::motion::write_atomic(&out.join("config.json"), &json).map_err(|e| file_err(out, e))?;
    let mut csv = String::from("step,total,fm,state,coord,val_fm,lr\n");
    for r in rows {
        csv.push_str(&format!(
            "{},{:.6},{:.6},{:.6},{:.6},{},{:.3e}\n",
            r.step,
            r.total,
            r.fm,
            r.state,
            r.coord,
            r.val_fm.map_or(String::new(), |v| format!("{v:.6}")),
            r.lr
        ));
    }
    crate::motion::write_atomic(&out.join("loss.csv"), csv.as_bytes())
        .map_err(|e| file_err(out, e))?;
    Ok(())
}

fn read_loss_csv(path: &Path) -> Vec<LossRow> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            Some(LossRow {
                step: c.first()?.parse().ok()?,
                total: c.get(1)?.parse().ok()?,
                fm: c.get(2)?.parse().ok()?,
                state: c.get(3)?.parse().ok()?,
                coord: c.get(4)?.parse().ok()?,
                val_fm: c.get(5).and_then(|v| v.parse().ok()),
                lr: c.get(6)?.parse().ok()?,
            })
        })
        .collect()
}

/// Reads a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, TrainError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| file_err(path, e))
}

/// Writes a freshly initialized (untrained) checkpoint of `config` to `dir`, with identity
/// standardization (for latency benchmarks and tests).
pub fn write_untrained(config: &DitConfig, dir: &Path) -> Result<(), TrainError> {
    use super::repr::{BODY_DIM, EE_DIM};
    let (model, varmap) = new_model(config, 0)?;
    std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
    let st = Standardizer {
        body_mean: vec![0.0; BODY_DIM],
        body_std: vec![1.0; BODY_DIM],
        ee_mean: vec![0.0; EE_DIM],
        ee_std: vec![1.0; EE_DIM],
    };
    let opts = TrainOptions {
        config: config.clone(),
        steps: 0,
        ..Default::default()
    };
    save(&varmap, &model, &opts, &st, 0, (0.0, None), &[], dir)
}

/// Loads a trained model: `dir/{model.safetensors, config.json}`.
pub fn load(dir: &Path) -> Result<(Dit, Checkpoint), TrainError> {
    let c: Checkpoint = read_json(&dir.join("config.json"))?;
    let (model, mut varmap) = new_model(&c.options.config, 0)?;
    varmap
        .load(dir.join("model.safetensors"))
        .map_err(|e| file_err(&dir.join("model.safetensors"), e))?;
    let _ = DType::F32;
    let _ = D::Minus1;
    Ok((model, c))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generator::synth::Synthesizer;
    use crate::generator::wbumi::data::clip_windows;
    use crate::robot::load_g1;

    #[test]
    fn a_few_steps_reduce_the_loss_and_the_checkpoint_reloads() {
        let (model, table) = load_g1().unwrap();
        let mut synth = Synthesizer::new(&model, &table).unwrap();
        let mut w = Vec::new();
        for i in 0..2 {
            w.extend(clip_windows(&model, &synth.clip(4, i).unwrap(), "c", 4));
        }
        let opts = TrainOptions {
            config: DitConfig {
                depth: 1,
                width: 32,
                heads: 2,
                ..DitConfig::small()
            },
            steps: 60,
            batch: 16,
            lr: 2e-3,
            ..Default::default()
        };
        let dir = std::env::temp_dir().join(format!("wbumi-train-{}", std::process::id()));
        let mut first = None;
        let mut last = 0.0;
        let c = train(&w, &w[..4], &opts, &dir, false, &mut |r| {
            first.get_or_insert(r.total);
            last = r.total;
        })
        .unwrap();
        assert_eq!(c.steps_done, 60);
        assert!(
            last < 0.8 * first.unwrap(),
            "loss {} -> {last}",
            first.unwrap()
        );
        let (_m, c2) = load(&dir).unwrap();
        assert_eq!(c2.steps_done, 60);
        std::fs::remove_dir_all(&dir).ok();
    }
}

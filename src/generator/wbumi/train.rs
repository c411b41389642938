//! Training the WB-UMI DiT by masked conditional flow matching: batches of windows, the
//! loss of [`super::loss`], AdamW with a warm-up and cosine learning rate, the loss log, and
//! the checkpoint files (weights, config, standardizer, manifest).

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::data::{OracleMode, PairData, Standardizer, Window, ALIGNED, CONTEXT};
pub use super::loss::{history_mask, losses, LossGeometry, LossTerms};
use super::model::{frozen_copy, new_model, Dit, DitConfig};
use super::repr::{decode_body, BODY_DIM};
use crate::generator::HISTORY;
use crate::robot::{Configuration, RobotModel};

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
    /// Weight of the FK-based losses (L_EE, FK part of L_coord, ℓ_root, L_skate); 0 turns
    /// them off (what the first shipped checkpoint was trained with).
    #[serde(default)]
    pub fk_weight: f64,
    /// Probabilities of training a window with the oracle root, and with the oracle root
    /// and feet (models with `config.oracle`); the rest is EE only.
    #[serde(default)]
    pub oracle_probs: [f64; 2],
    /// Primitive pairs (paper: the second primitive's ground-truth history gradually
    /// replaced by the first's generation): the share of each batch trained as the second
    /// window of a pair whose history the current model generated (8 Euler steps from the
    /// first window, EE only), ramped linearly from 0 at the first step to this at the last.
    /// 0 (the default) trains on ground-truth histories only.
    #[serde(default)]
    pub pair_share: f64,
    /// The checkpoint the weights (and standardization) started from, if not from scratch.
    #[serde(default)]
    pub init_from: Option<String>,
    /// Steps the starting checkpoint had been trained for (the loss log continues from
    /// there).
    #[serde(default)]
    pub init_steps: usize,
    /// Decay of the exponential moving average of the weights (e.g. 0.999) that
    /// `model.safetensors` holds and validation uses (the raw weights go to
    /// `raw.safetensors` for `--resume`); 0: no average.
    #[serde(default)]
    pub ema: f64,
    /// The sampling settings the checkpoint is written with.
    #[serde(default)]
    pub sampling: super::sampling::SamplingSettings,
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
            fk_weight: 1.0,
            oracle_probs: [0.2, 0.2],
            pair_share: 0.0,
            init_from: None,
            init_steps: 0,
            ema: 0.0,
            sampling: Default::default(),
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
    /// How primitives are integrated (Euler steps, smoothing of the clean estimate).
    #[serde(default)]
    pub sampling: super::sampling::SamplingSettings,
}

/// Tensors of a batch of windows.
pub struct Batch {
    /// Body states (B, H + F, 73), standardized.
    pub body: Tensor,
    /// Aligned condition features (B, H + F, C).
    pub ee: Tensor,
    /// Condition context (B, H + F + K / d, C).
    pub ctx: Tensor,
    /// The clip's own last history frame (B, 1, 73), standardized: the last history row,
    /// or [`Window::prev_gt`] where the history was generated.
    pub last_gt: Tensor,
}

/// Builds the tensors of `windows[idx]`, window `k` with the oracle conditions `modes[k]`
/// (ignored unless the model has oracle inputs, `config.oracle`).
pub fn batch(
    windows: &[Window],
    idx: &[usize],
    modes: &[OracleMode],
    st: &Standardizer,
    config: &DitConfig,
    dev: &Device,
) -> Result<Batch, TrainError> {
    let refs: Vec<&Window> = idx.iter().map(|&i| &windows[i]).collect();
    batch_of(&refs, modes, st, config, dev)
}

/// [`batch`] of the given windows.
pub fn batch_of(
    windows: &[&Window],
    modes: &[OracleMode],
    st: &Standardizer,
    config: &DitConfig,
    dev: &Device,
) -> Result<Batch, TrainError> {
    let b = windows.len();
    let c = config.cond_dim();
    let mut body = Vec::with_capacity(b * ALIGNED * BODY_DIM);
    let mut ee = Vec::with_capacity(b * ALIGNED * c);
    let mut ctx = Vec::with_capacity(b * CONTEXT * c);
    let mut last_gt = Vec::with_capacity(b * BODY_DIM);
    for (k, w) in windows.iter().enumerate() {
        body.extend(st.body(&w.body));
        last_gt.extend(st.body(&[w.prev_gt.unwrap_or(w.body[HISTORY - 1])]));
        let mode = modes.get(k).copied().unwrap_or(OracleMode::None);
        let e = st.condition(&w.ee, &w.oracle, mode, config.oracle);
        ee.extend_from_slice(&e[..ALIGNED * c]);
        ctx.extend(e);
    }
    Ok(Batch {
        body: Tensor::from_vec(body, (b, ALIGNED, BODY_DIM), dev)?,
        ee: Tensor::from_vec(ee, (b, ALIGNED, c), dev)?,
        ctx: Tensor::from_vec(ctx, (b, CONTEXT, c), dev)?,
        last_gt: Tensor::from_vec(last_gt, (b, 1, BODY_DIM), dev)?,
    })
}

/// The histories of the second windows of `pairs[ids]` as deployment makes them: the last H
/// frames (world) of the first primitive that `model` generates from each first window (EE
/// condition only, full look-ahead, [`super::infer::ODE_STEPS`] Euler steps from noise drawn
/// from `rng`). `None` for a pair whose generation is not finite.
pub fn generated_histories(
    model: &Dit,
    pairs: &PairData,
    ids: &[usize],
    st: &Standardizer,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Option<Vec<Configuration>>>, TrainError> {
    let steps = super::infer::ODE_STEPS;
    let dev = Device::Cpu;
    let b = ids.len();
    if b == 0 {
        return Ok(Vec::new());
    }
    let firsts: Vec<Window> = ids.iter().map(|&i| pairs.first(i)).collect();
    let refs: Vec<&Window> = firsts.iter().collect();
    let bt = batch_of(&refs, &[], st, &model.config, &dev)?;
    let nf = ALIGNED - HISTORY;
    let hist = bt.body.narrow(1, 0, HISTORY)?;
    let noise: Vec<f32> = (0..b * nf * BODY_DIM)
        .map(|_| rand_distr::Distribution::<f64>::sample(&rand_distr::StandardNormal, rng) as f32)
        .collect();
    let mut z_f = Tensor::from_vec(noise, (b, nf, BODY_DIM), &dev)?;
    let mask = history_mask(b, &dev)?;
    for k in 0..steps {
        let tau = Tensor::from_vec(vec![k as f32 / steps as f32; b], (b,), &dev)?;
        let z = Tensor::cat(&[&hist, &z_f], 1)?;
        let v = model.forward(&z, &bt.ee, &mask, &bt.ctx, &tau)?;
        z_f = (z_f + (v.narrow(1, HISTORY, nf)? / steps as f64)?)?;
    }
    let flat: Vec<f32> = z_f.flatten_all()?.to_vec1()?;
    Ok(ids
        .iter()
        .zip(flat.chunks(nf * BODY_DIM))
        .map(|(&i, rows)| {
            if !rows.iter().all(|v| v.is_finite()) {
                return None;
            }
            let frames = decode_body(&st.unbody(rows), &pairs.anchor(i));
            Some(
                frames[nf - HISTORY..]
                    .iter()
                    .map(|(c, _)| c.clone())
                    .collect(),
            )
        })
        .collect())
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
    /// L_EE.
    #[serde(default)]
    pub ee: f64,
    /// L_skate.
    #[serde(default)]
    pub skate: f64,
    /// Validation L_FM (at validation steps).
    pub val_fm: Option<f64>,
    /// Learning rate.
    pub lr: f64,
    /// Windows of the batch that were primitive pairs with a generated history.
    #[serde(default)]
    pub pairs: usize,
}

fn file_err(file: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::File {
        file: file.to_path_buf(),
        message: e.to_string(),
    }
}

/// What [`train`] trains on.
pub struct TrainSet<'a> {
    /// Training windows (ground-truth histories).
    pub train: &'a [Window],
    /// Validation windows (the validation L_FM).
    pub val: &'a [Window],
    /// Primitive pairs of the training clips (used when `pair_share > 0`).
    pub pairs: Option<&'a PairData>,
}

/// Trains a model on `data` and writes `out/{model.safetensors, config.json, loss.csv}`
/// (every 500 steps and at the end, atomically). `resume` continues from the checkpoint in
/// `out` (weights and step; the optimizer state starts afresh). With `opts.init_from` the
/// weights and standardization start from that checkpoint (fine-tuning; a fresh schedule of
/// `opts.steps` steps, its loss log continued).
pub fn train(
    robot: &RobotModel,
    data: &TrainSet<'_>,
    opts: &TrainOptions,
    out: &Path,
    resume: bool,
    progress: &mut dyn FnMut(&LossRow),
) -> Result<Checkpoint, TrainError> {
    let (train, val) = (data.train, data.val);
    if train.is_empty() {
        return Err(TrainError::NoData("the training split is empty".into()));
    }
    let pairs = data
        .pairs
        .filter(|p| !p.is_empty() && opts.pair_share > 0.0);
    if opts.pair_share > 0.0 && pairs.is_none() {
        return Err(TrainError::NoData(format!(
            "pair_share {} needs primitive pairs (clips of at least {} frames)",
            opts.pair_share,
            super::data::WINDOW + crate::generator::PRIMITIVE
        )));
    }
    std::fs::create_dir_all(out).map_err(|e| file_err(out, e))?;
    let mut opts = opts.clone();
    let (model, mut varmap) = new_model(&opts.config, opts.seed)?;
    let mut st = Standardizer::fit(train);
    let mut rows: Vec<LossRow> = Vec::new();
    if let Some(init) = opts.init_from.clone() {
        let dir = Path::new(&init);
        let c: Checkpoint = read_json(&dir.join("config.json"))?;
        if c.options.config != opts.config {
            return Err(file_err(
                &dir.join("config.json"),
                format!(
                    "config: the starting checkpoint is {:?}, the run asks for {:?}",
                    c.options.config, opts.config
                ),
            ));
        }
        let w = dir.join("model.safetensors");
        varmap.load(&w).map_err(|e| file_err(&w, e))?;
        st = c.standardizer;
        opts.init_steps = c.options.init_steps + c.steps_done;
        rows = read_loss_csv(&dir.join("loss.csv"));
    }
    let geometry = if opts.fk_weight > 0.0 {
        Some(LossGeometry::new(robot, &st, opts.fk_weight)?)
    } else {
        None
    };
    let mut start = 0;
    let weights = out.join("model.safetensors");
    let raw_weights = out.join(RAW_WEIGHTS);
    let mut ema = None;
    if resume && weights.exists() {
        let c: Checkpoint = read_json(&out.join("config.json"))?;
        if c.options.ema > 0.0 && raw_weights.exists() {
            // the average in model.safetensors, the optimized weights beside it
            varmap.load(&weights)?;
            ema = Some(WeightAverage::of(&varmap, opts.ema, c.steps_done)?);
            varmap.load(&raw_weights)?;
        } else {
            varmap.load(&weights)?;
        }
        start = c.steps_done;
        rows = read_loss_csv(&out.join("loss.csv"));
    }
    let params = ParamsAdamW {
        lr: opts.lr,
        weight_decay: 0.01,
        ..Default::default()
    };
    let mut opt = AdamW::new(varmap.all_vars(), params)?;
    if opts.ema > 0.0 && ema.is_none() {
        ema = Some(WeightAverage::of(&varmap, opts.ema, 0)?);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x7f4a_7c15 ^ start as u64);
    let mut last = (0.0, None);
    for step in start..opts.steps {
        let lr = learning_rate(opts.lr, step, opts.steps);
        opt.set_learning_rate(lr);
        let (bt, n_pair) = draw_batch(robot, train, pairs, &varmap, &opts, &st, step, &mut rng)?;
        let terms = losses(
            &model,
            &bt,
            &mut rng,
            opts.look_ahead_dropout,
            opts.accel_weight,
            geometry.as_ref(),
        )?;
        let total = &terms.total;
        opt.backward_step(total)?;
        if let Some(a) = &mut ema {
            a.update(&varmap)?;
        }
        let scalar = |t: &Tensor| -> Result<f64, TrainError> { Ok(t.to_scalar::<f32>()? as f64) };
        let tv = scalar(total)?;
        if !tv.is_finite() {
            return Err(TrainError::NoData(format!(
                "the loss became {tv} at step {step}"
            )));
        }
        let log = step % 50 == 0 || step + 1 == opts.steps;
        let val_fm = if log {
            match &ema {
                Some(a) => validation_fm(&a.model(&opts.config)?, val, &st, &opts)?,
                None => validation_fm(&model, val, &st, &opts)?,
            }
        } else {
            None
        };
        let row = LossRow {
            step: opts.init_steps + step,
            total: tv,
            fm: scalar(&terms.fm)?,
            state: scalar(&terms.state)?,
            coord: scalar(&terms.coord)?,
            ee: scalar(&terms.ee)?,
            skate: scalar(&terms.skate)?,
            val_fm,
            lr,
            pairs: n_pair,
        };
        last = (row.fm, val_fm.or(last.1));
        if log {
            progress(&row);
        }
        rows.push(row);
        if (step + 1) % 500 == 0 || step + 1 == opts.steps {
            save(
                &varmap,
                ema.as_ref(),
                &opts,
                &st,
                step + 1,
                last,
                &rows,
                out,
            )?;
        }
    }
    crate::motion::write_atomic(&out.join("loss.svg"), loss_plot_svg(&rows).as_bytes())
        .map_err(|e| file_err(out, e))?;
    read_json(&out.join("config.json"))
}

/// Draws one training batch at `step`: windows of the training set, primitive pairs (their
/// share ramped up over the run; the second primitive's history generated by a frozen copy
/// of the model), and each sample's oracle mode. Also returns the number of pairs.
#[allow(clippy::too_many_arguments)]
fn draw_batch(
    robot: &RobotModel,
    train: &[Window],
    pairs: Option<&PairData>,
    varmap: &VarMap,
    opts: &TrainOptions,
    st: &Standardizer,
    step: usize,
    rng: &mut ChaCha8Rng,
) -> Result<(Batch, usize), TrainError> {
    // primitive pairs, their share ramped up over the run (no draws when off, so the
    // batches of a run without pairs are unchanged)
    let n_pair = match pairs {
        Some(_) => {
            let share = opts.pair_share * step as f64 / opts.steps.max(1) as f64;
            (0..opts.batch)
                .filter(|_| rng.random::<f64>() < share)
                .count()
        }
        None => 0,
    };
    let idx: Vec<usize> = (0..opts.batch - n_pair)
        .map(|_| rng.random_range(0..train.len()))
        .collect();
    let pair_ids: Vec<usize> = match pairs {
        Some(p) => (0..n_pair).map(|_| rng.random_range(0..p.len())).collect(),
        None => Vec::new(),
    };
    let modes: Vec<OracleMode> = (0..opts.batch)
        .map(|_| {
            let u = rng.random::<f64>();
            if u < opts.oracle_probs[0] {
                OracleMode::Root
            } else if u < opts.oracle_probs[0] + opts.oracle_probs[1] {
                OracleMode::RootFeet
            } else {
                OracleMode::None
            }
        })
        .collect();
    let seconds: Vec<Window> = match pairs {
        Some(p) if n_pair > 0 => {
            let frozen = frozen_copy(varmap, &opts.config)?;
            generated_histories(&frozen, p, &pair_ids, st, rng)?
                .into_iter()
                .zip(&pair_ids)
                .map(|(h, &i)| match h {
                    Some(h) => p.second_with_history(robot, i, &h),
                    // a generation that is not finite: its ground-truth history instead
                    None => p.second_with_history(robot, i, &p.ground_truth_history(i)),
                })
                .collect()
        }
        _ => Vec::new(),
    };
    let refs: Vec<&Window> = idx.iter().map(|&i| &train[i]).chain(&seconds).collect();
    Ok((
        batch_of(&refs, &modes, st, &opts.config, &Device::Cpu)?,
        n_pair,
    ))
}

/// L_FM on (up to 256, evenly spread) validation windows with a fixed noise seed; none
/// without a validation split.
fn validation_fm(
    model: &Dit,
    val: &[Window],
    st: &Standardizer,
    opts: &TrainOptions,
) -> Result<Option<f64>, TrainError> {
    if val.is_empty() {
        return Ok(None);
    }
    let mut vr = ChaCha8Rng::seed_from_u64(12345);
    let n = val.len().min(256);
    let idx: Vec<usize> = (0..n).map(|i| i * val.len() / n).collect();
    let vb = batch(val, &idx, &[], st, &opts.config, &Device::Cpu)?;
    let fm = losses(model, &vb, &mut vr, 0.0, opts.accel_weight, None)?.fm;
    Ok(Some(fm.to_scalar::<f32>()? as f64))
}

/// The learning rate at `step` of `steps`: linear warm-up over the first 5 % to `peak`, then
/// cosine decay to 10 % of it.
pub fn learning_rate(peak: f64, step: usize, steps: usize) -> f64 {
    let warm = (steps / 20).max(1);
    if step < warm {
        peak * (step + 1) as f64 / warm as f64
    } else {
        let p = (step - warm) as f64 / (steps - warm).max(1) as f64;
        peak * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
    }
}

/// Means of `f` over consecutive chunks of 50 rows, at each chunk's first step.
pub fn chunk_means<R>(
    rows: &[R],
    step: &dyn Fn(&R) -> usize,
    f: &dyn Fn(&R) -> f64,
) -> Vec<(f64, f64)> {
    rows.chunks(50)
        .map(|c| {
            (
                step(&c[0]) as f64,
                c.iter().map(f).sum::<f64>() / c.len() as f64,
            )
        })
        .collect()
}

/// Loss curves as an SVG line plot (x: step), one labelled series per entry.
pub fn loss_curves_svg(
    title: &str,
    series: Vec<(Vec<(f64, f64)>, plotters::style::RGBColor, &str)>,
) -> String {
    use plotters::prelude::*;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (800, 400)).into_drawing_area();
        let _ = root.fill(&WHITE);
        let points = || series.iter().flat_map(|s| s.0.iter());
        let xmax = points().map(|p| p.0).fold(1.0, f64::max) + 1.0;
        let ymax = points().map(|p| p.1).fold(0.1, f64::max) * 1.05;
        let Ok(mut chart) = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..xmax, 0.0..ymax)
        else {
            drop(root);
            return svg;
        };
        let _ = chart.configure_mesh().x_desc("step").y_desc("loss").draw();
        for (data, color, label) in series {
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

/// The loss curves as an SVG plot: training total, L_FM and L_EE (50-step means),
/// validation L_FM.
pub fn loss_plot_svg(rows: &[LossRow]) -> String {
    use plotters::style::{BLUE, GREEN, MAGENTA, RED};
    let step = |r: &LossRow| r.step;
    let val: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| r.val_fm.map(|v| (r.step as f64, v)))
        .collect();
    loss_curves_svg(
        "WB-UMI training loss",
        vec![
            (chunk_means(rows, &step, &|r| r.total), RED, "total (train)"),
            (chunk_means(rows, &step, &|r| r.fm), BLUE, "L_FM (train)"),
            (chunk_means(rows, &step, &|r| r.ee), MAGENTA, "L_EE (train)"),
            (val, GREEN, "L_FM (val)"),
        ],
    )
}

/// The optimized weights of a run with a weight average (`model.safetensors` holds the
/// average).
pub const RAW_WEIGHTS: &str = "raw.safetensors";

/// The exponential moving average of a model's weights, its decay warmed up as
/// `min(decay, (1 + t) / (10 + t))` over the `t` updates so far.
pub struct WeightAverage {
    decay: f64,
    updates: usize,
    tensors: std::collections::HashMap<String, Tensor>,
}

impl WeightAverage {
    /// Starts at the current weights of `varmap`, as after `updates` updates.
    pub fn of(varmap: &VarMap, decay: f64, updates: usize) -> candle_core::Result<Self> {
        let data = varmap.data().lock().expect("var map lock");
        let tensors = data
            .iter()
            .map(|(k, v)| Ok((k.clone(), v.as_tensor().detach().copy()?)))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self {
            decay,
            updates,
            tensors,
        })
    }

    /// Moves the average toward the current weights.
    pub fn update(&mut self, varmap: &VarMap) -> candle_core::Result<()> {
        let t = self.updates as f64;
        let d = self.decay.min((1.0 + t) / (10.0 + t));
        self.updates += 1;
        let data = varmap.data().lock().expect("var map lock");
        for (k, v) in data.iter() {
            if let Some(a) = self.tensors.get_mut(k) {
                *a = ((&*a * d)? + (v.as_tensor().detach() * (1.0 - d))?)?;
            }
        }
        Ok(())
    }

    /// A model with the averaged weights.
    pub fn model(&self, config: &DitConfig) -> candle_core::Result<Dit> {
        Dit::new(
            config,
            candle_nn::VarBuilder::from_tensors(self.tensors.clone(), DType::F32, &Device::Cpu),
        )
    }
}

#[allow(clippy::too_many_arguments)]
fn save(
    varmap: &VarMap,
    ema: Option<&WeightAverage>,
    opts: &TrainOptions,
    st: &Standardizer,
    steps_done: usize,
    last: (f64, Option<f64>),
    rows: &[LossRow],
    out: &Path,
) -> Result<(), TrainError> {
    let weights = out.join("model.safetensors");
    let tmp = out.join("model.safetensors.tmp");
    match ema {
        Some(a) => {
            let raw = out.join(RAW_WEIGHTS);
            let raw_tmp = out.join("raw.safetensors.tmp");
            varmap.save(&raw_tmp)?;
            std::fs::rename(&raw_tmp, &raw).map_err(|e| file_err(&raw, e))?;
            candle_core::safetensors::save(&a.tensors, &tmp)?;
        }
        None => varmap.save(&tmp)?,
    }
    std::fs::rename(&tmp, &weights).map_err(|e| file_err(&weights, e))?;
    let c = Checkpoint {
        options: opts.clone(),
        standardizer: st.clone(),
        steps_done,
        final_train_fm: last.0,
        final_val_fm: last.1,
        parameters: Dit::parameter_count(varmap),
        sampling: opts.sampling,
    };
    let json = serde_json::to_vec_pretty(&c).expect("checkpoint serializes");
    crate::motion::write_atomic(&out.join("config.json"), &json).map_err(|e| file_err(out, e))?;
    let mut csv = String::from("step,total,fm,state,coord,ee,skate,val_fm,lr,pairs\n");
    for r in rows {
        csv.push_str(&format!(
            "{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.3e},{}\n",
            r.step,
            r.total,
            r.fm,
            r.state,
            r.coord,
            r.ee,
            r.skate,
            r.val_fm.map_or(String::new(), |v| format!("{v:.6}")),
            r.lr,
            r.pairs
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
                ee: c.get(5)?.parse().ok()?,
                skate: c.get(6)?.parse().ok()?,
                val_fm: c.get(7).and_then(|v| v.parse().ok()),
                lr: c.get(8)?.parse().ok()?,
                pairs: c.get(9).and_then(|v| v.parse().ok()).unwrap_or(0),
            })
        })
        .collect()
}

/// Reads a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, TrainError> {
    let text = crate::files::read_text(path).map_err(|e| file_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| file_err(path, e))
}

/// Writes a freshly initialized (untrained) checkpoint of `config` to `dir`, with identity
/// standardization (for latency benchmarks and tests).
pub fn write_untrained(config: &DitConfig, dir: &Path) -> Result<(), TrainError> {
    use super::data::ORACLE_DIM;
    use super::repr::EE_DIM;
    let (model, varmap) = new_model(config, 0)?;
    std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
    let st = Standardizer {
        body_mean: vec![0.0; BODY_DIM],
        body_std: vec![1.0; BODY_DIM],
        ee_mean: vec![0.0; EE_DIM],
        ee_std: vec![1.0; EE_DIM],
        oracle_mean: vec![0.0; ORACLE_DIM],
        oracle_std: vec![1.0; ORACLE_DIM],
    };
    let opts = TrainOptions {
        config: config.clone(),
        steps: 0,
        ..Default::default()
    };
    let _ = model;
    save(&varmap, None, &opts, &st, 0, (0.0, None), &[], dir)
}

/// The name of the first variable (sorted) of `varmap` that holds a NaN or infinite value.
pub fn first_non_finite(varmap: &VarMap) -> candle_core::Result<Option<String>> {
    let data = varmap.data().lock().expect("varmap lock not poisoned");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let v = data[name].as_tensor().flatten_all()?.to_dtype(DType::F32)?;
        if v.to_vec1::<f32>()?.iter().any(|x| !x.is_finite()) {
            return Ok(Some(name.clone()));
        }
    }
    Ok(None)
}

/// Loads a trained model: `dir/{model.safetensors, config.json}`.
pub fn load(dir: &Path) -> Result<(Dit, Checkpoint), TrainError> {
    let config = dir.join("config.json");
    let c: Checkpoint = read_json(&config)?;
    c.options.config.check().map_err(|(field, message)| {
        file_err(&config, format!("options.config.{field}: {message}"))
    })?;
    c.sampling
        .check()
        .map_err(|(field, message)| file_err(&config, format!("sampling.{field}: {message}")))?;
    let (model, mut varmap) = new_model(&c.options.config, 0).map_err(|e| {
        file_err(
            &config,
            format!("options.config: the model cannot be built: {e}"),
        )
    })?;
    let weights = dir.join("model.safetensors");
    varmap.load(&weights).map_err(|e| {
        file_err(
            &weights,
            format!(
                "does not hold the model {} describes: {e}",
                dir.join("config.json").display()
            ),
        )
    })?;
    if let Some(name) = first_non_finite(&varmap).map_err(|e| file_err(&weights, e))? {
        return Err(file_err(
            &weights,
            format!("tensor {name}: holds a non-finite weight (NaN or infinite)"),
        ));
    }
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
        let set = TrainSet {
            train: &w,
            val: &w[..4],
            pairs: None,
        };
        let c = train(&model, &set, &opts, &dir, false, &mut |r| {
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

    #[test]
    fn pair_training_generates_histories_deterministically_and_fine_tunes_from_a_checkpoint() {
        let (model, table) = load_g1().unwrap();
        let mut synth = Synthesizer::new(&model, &table).unwrap();
        let clips: Vec<_> = (0..2).map(|i| synth.clip(5, i).unwrap()).collect();
        let mut w = Vec::new();
        for c in &clips {
            w.extend(clip_windows(&model, c, "c", 8));
        }
        let refs: Vec<&crate::motion::Motion> = clips.iter().collect();
        let pairs = PairData::new(&model, &refs, 8);
        assert!(!pairs.is_empty());
        let cfg = DitConfig {
            depth: 1,
            width: 32,
            heads: 2,
            ..DitConfig::small()
        };
        let base = TrainOptions {
            config: cfg,
            steps: 12,
            batch: 8,
            lr: 2e-3,
            ..Default::default()
        };
        let root = std::env::temp_dir().join(format!("wbumi-pairs-{}", std::process::id()));
        let set = TrainSet {
            train: &w,
            val: &w[..2],
            pairs: Some(&pairs),
        };
        let scratch = root.join("scratch");
        train(&model, &set, &base, &scratch, false, &mut |_| {}).unwrap();
        let run = |dir: &Path| {
            let opts = TrainOptions {
                pair_share: 1.0,
                init_from: Some(scratch.display().to_string()),
                ..base.clone()
            };
            train(&model, &set, &opts, dir, false, &mut |_| {}).unwrap();
            read_loss_csv(&dir.join("loss.csv"))
        };
        let a = run(&root.join("a"));
        let b = run(&root.join("b"));
        // the fine-tune continues the starting checkpoint's log: 12 + 12 rows, steps 0..24
        assert_eq!(a.len(), 24);
        assert_eq!(a.last().unwrap().step, 23);
        // the share ramps up: none at the first step, most of the batch near the end
        assert_eq!(a[12].pairs, 0);
        assert!(
            a[20..].iter().map(|r| r.pairs).sum::<usize>() > 10,
            "{:?}",
            a
        );
        // same seed, same generated histories, same losses
        let losses = |r: &[LossRow]| r.iter().map(|r| r.total).collect::<Vec<_>>();
        assert_eq!(losses(&a), losses(&b));
        // the generated histories are the model's own: finite, and not the clip's
        let (dit, c) = load(&root.join("a")).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let h = generated_histories(&dit, &pairs, &[0, 1], &c.standardizer, &mut rng).unwrap();
        let h0 = h[0].as_ref().unwrap();
        assert_eq!(h0.len(), HISTORY);
        let gt = pairs.ground_truth_history(0);
        let d: f64 = h0
            .iter()
            .zip(&gt)
            .flat_map(|(x, y)| x.q.iter().zip(&y.q).map(|(a, b)| (a - b).abs()))
            .sum();
        assert!(d.is_finite() && d > 1e-3, "{d}");
        // a starting checkpoint of another size is refused, naming the file
        let other = TrainOptions {
            init_from: Some(scratch.display().to_string()),
            config: DitConfig::small(),
            ..base.clone()
        };
        let e = train(&model, &set, &other, &root.join("c"), false, &mut |_| {})
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("config.json"), "{e}");
        std::fs::remove_dir_all(&root).ok();
    }
}

//! `wbumi offline`, `fid`, `bench-generator`, `train` and `data`: the generator, its data and the FID.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Subcommand;

#[derive(Subcommand)]
// `wbumi train` subcommands.
pub enum TrainCmd {
    /// Train the FID motion encoder (a temporal convolutional autoencoder) on real clips,
    /// leaving out the categories of the generator's validation and test splits.
    Encoder(TrainEncoderArgs),
    /// Train the generator on clips (npz / csv) under the given folders; the split is by action
    /// category (npz `category`, else the first folder under the --data root).
    Generator(TrainGeneratorArgs),
}

/// `wbumi train encoder`.
#[derive(clap::Args)]
pub struct TrainEncoderArgs {
    /// Real clip folders or files (csv / npz).
    #[arg(long, required = true, num_args = 1..)]
    data: Vec<PathBuf>,
    /// Frame rate of CSV clips (g1_moves: 60).
    #[arg(long, default_value_t = 60.0)]
    csv_fps: f64,
    /// The generator manifest whose val / test categories are left out (default: the
    /// shipped generator's).
    #[arg(long)]
    splits_from: Option<PathBuf>,
    /// Use every category (no held-out split).
    #[arg(long)]
    all_categories: bool,
    /// Optimizer steps.
    #[arg(long, default_value_t = 3000)]
    steps: usize,
    /// Windows per batch.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

/// `wbumi train generator`.
#[derive(clap::Args)]
pub struct TrainGeneratorArgs {
    /// Clip folders or files.
    #[arg(long, required = true, num_args = 1..)]
    data: Vec<PathBuf>,
    /// Frame rate of CSV clips (g1_moves: 60).
    #[arg(long, default_value_t = 60.0)]
    csv_fps: f64,
    /// Model size: small or paper.
    #[arg(long, default_value = "small")]
    config: String,
    /// Optimizer steps.
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    /// Windows per batch.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = 5.66e-4)]
    lr: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Window stride (frames).
    #[arg(long, default_value_t = 8)]
    stride: usize,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    resume: bool,
    /// Weight of the FK-based losses (L_EE, FK L_coord, l_root, L_skate); 0: off.
    #[arg(long, default_value_t = 1.0)]
    fk_weight: f64,
    /// Train without the oracle root / feet inputs (EE condition only).
    #[arg(long)]
    no_oracle: bool,
    /// Weight of the second-difference (acceleration) term of L_coord.
    #[arg(long, default_value_t = 1.0)]
    accel_weight: f64,
    /// Largest share of a batch trained as primitive pairs whose second history the
    /// model generated (ramped up from 0 over the run); 0: ground-truth histories only.
    #[arg(long, default_value_t = 0.0)]
    pair_share: f64,
    /// Start from this checkpoint's weights and standardization (fine-tuning: a fresh
    /// schedule of --steps steps; its loss log is continued).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Decay of the exponential moving average of the weights that the checkpoint holds
    /// (e.g. 0.999); 0: none.
    #[arg(long, default_value_t = 0.0)]
    ema: f64,
    /// Gaussian σ (frames) of the local-linear fit of the clean estimate at every Euler step
    /// that the checkpoint samples with; 0: none.
    #[arg(long, default_value_t = 0.0)]
    smoothing_frames: f64,
}

#[derive(Subcommand)]
// `wbumi data` subcommands.
pub enum DataCmd {
    /// Synthesize labelled G1 motion (npz clips) by running the IK on randomized programs.
    Synth {
        /// Hours of motion.
        #[arg(long)]
        hours: f64,
        /// Seed (same seed, same clips).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// The IK's pelvis orientation weight against the CoM's 10 (default 0.1: walks roll
        /// the pelvis 0.28-0.34 rad; 10 keeps it upright, at most 0.12 rad, like a real walk).
        #[arg(long)]
        pelvis_orientation_weight: Option<f64>,
    },
}

/// `wbumi bench-generator`.
#[derive(clap::Args)]
pub struct BenchGeneratorArgs {
    /// Calls per configuration.
    #[arg(long, default_value_t = 10)]
    calls: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `wbumi fid`.
#[derive(clap::Args)]
pub struct FidArgs {
    /// First set.
    a: PathBuf,
    /// Second set.
    b: PathBuf,
    /// Frame rate of CSV clips (g1_moves: 60).
    #[arg(long, default_value_t = 60.0)]
    csv_fps: f64,
    /// Encoder folder (default: models/fid).
    #[arg(long)]
    encoder: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `wbumi offline`.
#[derive(clap::Args)]
pub struct OfflineArgs {
    /// Clip folders (the split is recomputed by category as in training).
    #[arg(long, required = true, num_args = 1..)]
    data: Vec<PathBuf>,
    /// Split: test, val or train.
    #[arg(long, default_value = "test")]
    split: String,
    /// Frame rate of CSV clips.
    #[arg(long, default_value_t = 60.0)]
    csv_fps: f64,
    /// Checkpoint folder, or a velocity-field ONNX file (default: models/generator/small).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// The training manifest whose category split is evaluated (default: the checkpoint
    /// folder's `manifest.json`; for an ONNX file, the shipped checkpoint's).
    #[arg(long)]
    manifest: Option<PathBuf>,
    /// At most this many clips (spread over the split).
    #[arg(long, default_value_t = 40)]
    max_clips: usize,
    /// At most this many seconds of each clip.
    #[arg(long, default_value_t = 12.0)]
    max_seconds: f64,
    /// Also write REPORT.md and offline.json to this folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// FID encoder folder (default: models/fid).
    #[arg(long)]
    fid_encoder: Option<PathBuf>,
    /// Protocols, each a set of rows: `paper` (2 primitives from the clip's history at every
    /// window, the paper's table) and `long` (one autoregressive rollout per clip).
    #[arg(long, num_args = 1.., value_enum, default_values_t = [wbumi::bench::offline::Protocol::Paper, wbumi::bench::offline::Protocol::Long])]
    protocol: Vec<wbumi::bench::offline::Protocol>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `wbumi fid`.
pub fn fid(args: FidArgs) -> Result<()> {
    let FidArgs {
        a,
        b,
        csv_fps,
        encoder,
        json,
    } = args;
    use wbumi::generator::wbumi::data as wd;
    let dir = encoder.unwrap_or_else(wbumi::fid::default_encoder_dir);
    let enc = wbumi::fid::MotionEncoder::load(&dir)?;
    let load = |p: &PathBuf| -> anyhow::Result<Vec<Vec<wbumi::robot::Configuration>>> {
        let mut bad = Vec::new();
        let clips: Vec<_> =
            wd::load_labelled_clips(std::slice::from_ref(p), csv_fps, &mut |f, e| {
                bad.push(format!("{}: {e}", f.display()))
            })
            .into_iter()
            .map(|c| (0..c.motion.len()).map(|k| c.motion.frame(k)).collect())
            .collect();
        for b in &bad {
            eprintln!("skipping {b}");
        }
        if clips.is_empty() {
            bail!("{}: no readable clips", p.display());
        }
        Ok(clips)
    };
    let (ca, cb) = (load(&a)?, load(&b)?);
    let (ea, sa) = enc.set_embeddings(&ca)?;
    let (eb, sb) = enc.set_embeddings(&cb)?;
    let f = wbumi::fid::fid(&ea, &eb)?;
    if json {
        println!(
            "{}",
            serde_json::json!({"a": a.display().to_string(), "b": b.display().to_string(), "clips_a": ea.len(), "clips_b": eb.len(), "too_short_a": sa, "too_short_b": sb, "fid": f, "encoder": dir.display().to_string()})
        );
    } else {
        println!("FID {f:.4} ({} clips of {} vs {} clips of {}; {} + {} clips shorter than the 64-frame window left out)", ea.len(), a.display(), eb.len(), b.display(), sa, sb);
    }
    Ok(())
}

/// `wbumi offline`.
pub fn offline(args: OfflineArgs) -> Result<()> {
    let OfflineArgs {
        data,
        split,
        csv_fps,
        checkpoint,
        manifest,
        max_clips,
        max_seconds,
        out,
        fid_encoder,
        protocol,
        json,
    } = args;
    use wbumi::bench::offline;
    use wbumi::generator::wbumi::WbumiGenerator;
    let (model, _) = crate::cli::load_default()?;
    let dir = checkpoint.unwrap_or_else(wbumi::generator::wbumi::default_checkpoint_dir);
    let clips: Vec<(String, wbumi::motion::Motion)> = load_clips_or_fail(&data, csv_fps)?
        .into_iter()
        .map(|c| (c.category, c.motion))
        .collect();
    let is_onnx = dir.extension().is_some_and(|e| e == "onnx");
    let manifest = manifest.unwrap_or_else(|| {
        if is_onnx {
            wbumi::generator::wbumi::default_checkpoint_dir().join("manifest.json")
        } else {
            dir.join("manifest.json")
        }
    });
    let manifest: serde_json::Value = wbumi::generator::wbumi::train::read_json(&manifest)?;
    let splits = offline::checkpoint_splits(&manifest).context("manifest.json has no splits")?;
    let chosen = offline::split_clips(&model, &clips, &splits, &split, max_clips, max_seconds);
    if !chosen.unknown.is_empty() {
        eprintln!(
            "offline: categories the checkpoint was not trained with are left out: {:?}",
            chosen.unknown
        );
    }
    let (kin, held) = (chosen.clips, chosen.categories);
    if kin.is_empty() {
        bail!(
            "offline: no clip of the {split} split (categories {held:?}) among the {} clips read",
            clips.len()
        );
    }
    eprintln!(
        "offline: {} clips of the {split} split (categories {:?}), up to {max_seconds} s each",
        kin.len(),
        held
    );
    let mut rows = Vec::new();
    use wbumi::generator::wbumi::data::OracleMode;
    let encoder = match wbumi::fid::MotionEncoder::load(
        &fid_encoder
            .clone()
            .unwrap_or_else(wbumi::fid::default_encoder_dir),
    ) {
        Ok(e) => Some(e),
        Err(e) => {
            eprintln!("offline: no FID ({e})");
            None
        }
    };
    // the checkpoint's sampling settings, from the first generator loaded
    let mut sampling = None;
    for &p in &protocol {
        for (cond, la, mode) in offline::CONDITIONS {
            let g = WbumiGenerator::load(&dir, &model, la)?;
            sampling.get_or_insert(g.sampling());
            if mode != OracleMode::None && !g.has_oracle_inputs() {
                eprintln!("  {cond}: the checkpoint has no oracle inputs; left out");
                continue;
            }
            let clock = std::time::Instant::now();
            let r = offline::evaluate(
                &model,
                &g,
                &kin,
                cond,
                mode,
                p,
                encoder.as_ref(),
                wbumi::generator::FPS,
            )?;
            eprintln!(
                "  {cond}, {p:?}: {} clips, {} segments ({} clips left out) in {:.1} s",
                r.clips,
                r.segments,
                r.failed,
                clock.elapsed().as_secs_f64()
            );
            rows.push(r);
        }
    }
    let reference = offline::reference_foot_velocity(&model, &kin, wbumi::generator::FPS);
    let reference_jitter = offline::reference_hand_jitter(&model, &kin);
    let g_sampling = match sampling {
        Some(s) => s,
        None => WbumiGenerator::load(&dir, &model, true)?.sampling(),
    };
    let checkpoint = wbumi::bench::provenance::relative_path(&dir);
    let doc = serde_json::json!({"split": split, "categories": held, "clips": kin.len(), "max_seconds": max_seconds, "checkpoint": checkpoint, "checkpoint_sha256": wbumi::bench::provenance::file_sha256(&if is_onnx { dir.clone() } else { dir.join("model.safetensors") }), "rows": rows, "reference_foot_vel_m_s": reference, "reference_hand_jitter_mm": reference_jitter, "sampling": g_sampling});
    let table = offline::report_markdown(&rows, reference, reference_jitter);
    if let Some(o) = &out {
        let md = format!(
            "# wbumi offline: split `{split}` (categories {held:?})\n\nConditioned on each clip's own hands; {} clips, up to {max_seconds} s each; checkpoint `{checkpoint}` ({} sha256 `{}`), sampled with {} Euler steps, the clean estimate smoothed over σ = {} frames and EE guidance of gain {} on the {} ({} per Euler step, toward targets smoothed over σ = {} frames; `sampling` in its `config.json`; guidance 0 is the network alone). Two protocols, labelled per row: the paper's (at every primitive boundary, two primitives from the clip's own H = 8 frames of history; each window a segment) and a long rollout (one autoregressive rollout per clip from its first H frames, each primitive's history the previous generation). EE, joint and foot figures as the paper's Table `tab:offline` (foot velocity: horizontal ankle speed in the generated motion's inferred contact, the paper's rule: ankle below 8 cm and slower than 0.1 m/s in 3-D), averaged over segments; FID of the generated segments against the clip's own frames there under the frozen encoder `models/fid` (trained on real motion of the training split only).\n\n{table}",
            kin.len(),
            if is_onnx { "file" } else { "model.safetensors" },
            doc["checkpoint_sha256"].as_str().unwrap_or(""),
            g_sampling.euler_steps,
            g_sampling.smoothing_frames,
            g_sampling.ee_guidance,
            match g_sampling.guidance_body {
                wbumi::generator::wbumi::sampling::GuidanceBody::Arms => "arms",
                wbumi::generator::wbumi::sampling::GuidanceBody::WholeBody => "whole body",
            },
            g_sampling.guidance_iterations,
            g_sampling.guidance_smoothing_frames,
        );
        wbumi::motion::write_atomic(&o.join("REPORT.md"), md.as_bytes())?;
        wbumi::motion::write_atomic(
            &o.join("offline.json"),
            serde_json::to_string_pretty(&doc)?.as_bytes(),
        )?;
    }
    if json {
        println!("{doc}");
    } else {
        print!("{table}");
    }
    Ok(())
}

/// `wbumi bench-generator`.
pub fn bench_generator(args: BenchGeneratorArgs) -> Result<()> {
    let BenchGeneratorArgs { calls, json } = args;
    use wbumi::bench::generator::{generator_latency, matmul_gflops};
    use wbumi::generator::wbumi::model::DitConfig;
    let (model, table) = crate::cli::load_default()?;
    let stand = wbumi::robot::standing::standing_configuration(&model, &table);
    let shipped = wbumi::generator::wbumi::default_checkpoint_dir();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut rows = Vec::new();
    for cfg in [DitConfig::small(), DitConfig::paper()] {
        // the paper config is timed with fresh weights (latency does not depend on them)
        let tmp = std::env::temp_dir().join(format!(
            "wbumi-bench-gen-{}-{}",
            cfg.name,
            std::process::id()
        ));
        let dir = if cfg.name == "small" && shipped.join("config.json").exists() {
            shipped.clone()
        } else {
            wbumi::generator::wbumi::train::write_untrained(&cfg, &tmp)?;
            tmp.clone()
        };
        let row = generator_latency(&model, &stand, &dir, calls);
        std::fs::remove_dir_all(&tmp).ok();
        let row = row?;
        if !json {
            println!(
                "{:5}: {} blocks, width {}, {} heads, {:.2} M parameters: replan (2 primitives x 8 Euler steps) median {:.1} ms, min {:.1} ms over {calls} calls; {:.2} GFLOP per replan, {:.1} GFLOP/s ({threads} threads; paper: 104 ms on an RTX 4090)",
                row.config, row.depth, row.width, row.heads, row.parameters as f64 / 1e6,
                row.median_ms, row.min_ms, row.flops / 1e9, row.gflops
            );
        }
        rows.push(row);
    }
    // what the machine's f32 matrix products reach: at the paper model's MLP shape
    // (40 tokens) and at a large shape
    let at_model = matmul_gflops(40, 384, 1536, 50)?;
    let large = matmul_gflops(1024, 1024, 1024, 5)?;
    let need = rows
        .iter()
        .find(|r| r.config == "paper")
        .map_or(0.0, |r| r.flops / 0.104 / 1e9);
    if json {
        println!(
            "{}",
            serde_json::json!({"configs": rows, "threads": threads,
                "matmul_gflops_40x384x1536": at_model, "matmul_gflops_1024": large,
                "paper_config_gflops_needed_for_104_ms": need})
        );
    } else {
        println!(
            "f32 matrix products on this machine: {at_model:.1} GFLOP/s at 40x384 x 384x1536, {large:.1} GFLOP/s at 1024^3; the paper config needs {need:.0} GFLOP/s to replan in 104 ms"
        );
    }
    Ok(())
}

/// `wbumi train`.
pub fn train(command: TrainCmd) -> Result<()> {
    match command {
        TrainCmd::Encoder(args) => train_encoder(args),
        TrainCmd::Generator(args) => train_generator(args),
    }
}

/// `wbumi train encoder`.
fn train_encoder(args: TrainEncoderArgs) -> Result<()> {
    let TrainEncoderArgs {
        data,
        csv_fps,
        splits_from,
        all_categories,
        steps,
        batch,
        lr,
        seed,
        out,
    } = args;
    let held: std::collections::BTreeSet<String> = if all_categories {
        Default::default()
    } else {
        let m = splits_from.unwrap_or_else(|| {
            wbumi::generator::wbumi::default_checkpoint_dir().join("manifest.json")
        });
        let v: serde_json::Value = wbumi::generator::wbumi::train::read_json(&m)?;
        v["splits"]
            .as_object()
            .with_context(|| format!("{}: no splits", m.display()))?
            .iter()
            .filter(|(_, s)| s.as_str() != Some("train"))
            .map(|(c, _)| c.clone())
            .collect()
    };
    let mut clips = Vec::new();
    let mut used = std::collections::BTreeMap::<String, usize>::new();
    for c in load_clips_or_fail(&data, csv_fps)? {
        if held.contains(&c.category) {
            continue;
        }
        *used.entry(c.category.clone()).or_default() += 1;
        clips.push(
            (0..c.motion.len())
                .map(|k| c.motion.frame(k))
                .collect::<Vec<_>>(),
        );
    }
    eprintln!(
        "encoder: {} clips, categories {used:?}; held out {held:?}",
        clips.len()
    );
    let opts = wbumi::fid::EncoderTrainOptions {
        steps,
        batch,
        lr,
        seed,
        ..Default::default()
    };
    let bar = indicatif::ProgressBar::new(steps as u64);
    let clock = std::time::Instant::now();
    let enc = wbumi::fid::train_encoder(&clips, &opts, &out, &mut |r| {
        bar.set_position(r.step as u64 + 1);
        if !std::io::IsTerminal::is_terminal(&std::io::stderr()) && r.step % 500 == 0 {
            eprintln!("step {} loss {:.4} val {:?}", r.step, r.loss, r.val_loss);
        }
    })?;
    bar.finish_and_clear();
    let man = serde_json::json!({"categories": used, "held_out": held, "clips": clips.len(), "data": data.iter().map(|d| d.display().to_string()).collect::<Vec<_>>()});
    wbumi::motion::write_atomic(
        &out.join("manifest.json"),
        &serde_json::to_vec_pretty(&man)?,
    )?;
    println!(
            "trained the FID encoder on {} windows of {} clips for {} steps in {:.0} s: loss {:.4}, held-out {:?}; wrote {}",
            enc.checkpoint.train_windows, enc.checkpoint.train_clips, steps, clock.elapsed().as_secs_f64(), enc.checkpoint.final_loss, enc.checkpoint.final_val_loss, out.display()
        );

    Ok(())
}

/// `wbumi train generator`.
fn train_generator(args: TrainGeneratorArgs) -> Result<()> {
    let TrainGeneratorArgs {
        data,
        csv_fps,
        config,
        steps,
        batch,
        lr,
        seed,
        stride,
        out,
        resume,
        fk_weight,
        no_oracle,
        accel_weight,
        pair_share,
        init,
        ema,
        smoothing_frames,
    } = args;
    use wbumi::generator::wbumi::{data as wd, model::DitConfig, train as wt};
    let (model, _) = crate::cli::load_default()?;
    let mut config = DitConfig::named(&config)
        .with_context(|| format!("--config: unknown \"{config}\" (small, paper)"))?;
    config.oracle = !no_oracle;
    let clips = load_clips_or_fail(&data, csv_fps)?;
    let set = wd::SplitWindows::of(&model, &clips, stride);
    let (train, val, test) = (&set.train, &set.val, &set.test);
    eprintln!(
        "{} windows: train {}, val {}, test {}; splits {:?}",
        train.len() + val.len() + test.len(),
        train.len(),
        val.len(),
        test.len(),
        set.splits
    );
    std::fs::create_dir_all(&out)?;
    wbumi::motion::write_atomic(
        &out.join("manifest.json"),
        &serde_json::to_vec_pretty(&set.manifest)?,
    )?;
    // primitive pairs from the training categories' clips only
    let pairs =
        (pair_share > 0.0).then(|| wd::PairData::new(&model, &set.train_clips(&clips), stride));
    if let Some(p) = &pairs {
        eprintln!(
            "{} primitive pairs for the generated-history windows",
            p.len()
        );
    }
    let init_steps = match &init {
        Some(dir) => {
            let c: wt::Checkpoint = wt::read_json(&dir.join("config.json"))?;
            c.options.init_steps + c.steps_done
        }
        None => 0,
    };
    let opts = wt::TrainOptions {
        config,
        steps,
        batch,
        lr,
        seed,
        fk_weight,
        oracle_probs: if no_oracle { [0.0, 0.0] } else { [0.2, 0.2] },
        accel_weight,
        pair_share,
        init_from: init.as_ref().map(|d| d.display().to_string()),
        ema,
        sampling: wbumi::generator::wbumi::sampling::SamplingSettings {
            smoothing_frames,
            ..Default::default()
        },
        ..Default::default()
    };
    if let Err((field, message)) = opts.sampling.check() {
        bail!("--smoothing-frames: sampling.{field} {message}");
    }
    if !(0.0..1.0).contains(&opts.ema) {
        bail!("--ema: must be in [0, 1), got {}", opts.ema);
    }
    let train_set = wt::TrainSet {
        train,
        val,
        pairs: pairs.as_ref(),
    };
    let bar = indicatif::ProgressBar::new(steps as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} step {pos}/{len}, {elapsed} elapsed, ETA {eta} {msg}",
        )
        .expect("template"),
    );
    let clock = std::time::Instant::now();
    let c = wt::train(&model, &train_set, &opts, &out, resume, &mut |r| {
        bar.set_position((r.step + 1).saturating_sub(init_steps) as u64);
        bar.set_message(format!(
            "loss {:.4} fm {:.4} val {}",
            r.total,
            r.fm,
            r.val_fm.map_or("-".into(), |v| format!("{v:.4}"))
        ));
        if !std::io::IsTerminal::is_terminal(&std::io::stderr()) && r.step % 250 == 0 {
            eprintln!(
                    "step {} loss {:.4} fm {:.4} state {:.4} coord {:.4} ee {:.4} skate {:.4} val_fm {:?} pairs {} ({:.0} s)",
                    r.step,
                    r.total,
                    r.fm,
                    r.state,
                    r.coord,
                    r.ee,
                    r.skate,
                    r.val_fm,
                    r.pairs,
                    clock.elapsed().as_secs_f64()
                );
        }
    })?;
    bar.finish_and_clear();
    println!(
            "trained {} ({} parameters) for {} steps in {:.0} s: train L_FM {:.4}, val L_FM {:?}; wrote {}",
            c.options.config.name, c.parameters, c.steps_done, clock.elapsed().as_secs_f64(), c.final_train_fm, c.final_val_fm, out.display()
        );

    Ok(())
}

/// `wbumi data`.
pub fn data(command: DataCmd) -> Result<()> {
    match command {
        DataCmd::Synth {
            hours,
            seed,
            out,
            pelvis_orientation_weight,
        } => {
            let (model, table) = crate::cli::load_default()?;
            let mut synth = wbumi::generator::synth::Synthesizer::new(&model, &table)?;
            if let Some(w) = pelvis_orientation_weight {
                synth.set_pelvis_orientation_weight(w)?;
            }
            let opts = wbumi::generator::synth::SynthOptions { hours, seed };
            let mut last_print = 0.0;
            let report = synth.run(&opts, &out, |r| {
                if r.wall_s - last_print > 2.0 {
                    last_print = r.wall_s;
                    eprintln!(
                        "  {} clips, {:.1} min of motion, {:.1} s",
                        r.clips,
                        r.motion_s / 60.0,
                        r.wall_s
                    );
                }
            })?;
            // read every clip back through the motion module
            for f in &report.files {
                wbumi::motion::npz::read(f)
                    .with_context(|| format!("reading back {}", f.display()))?;
            }
            println!(
            "wrote {} clips ({} frames, {:.2} h of motion at 30 Hz) to {} in {:.1} s: {:.0} frames/s, {:.1} h of motion per CPU minute; all read back",
            report.clips, report.frames, report.motion_s / 3600.0, out.display(), report.wall_s,
            report.frames as f64 / report.wall_s, report.motion_s / 3600.0 / (report.wall_s / 60.0)
        );
            println!("category histogram:");
            let most = report.histogram.values().copied().max().unwrap_or(1);
            for (c, n) in &report.histogram {
                println!("  {c:<16} {n:>5} {}", "#".repeat((40 * n).div_ceil(most)));
            }
        }
    }
    Ok(())
}

/// Every labelled clip under `data` (skipped files reported); fails, with each reason, when
/// no clip could be read.
fn load_clips_or_fail(
    data: &[PathBuf],
    csv_fps: f64,
) -> Result<Vec<wbumi::generator::wbumi::data::LabelledClip>> {
    let mut refused = Vec::new();
    let clips = wbumi::generator::wbumi::data::load_labelled_clips(data, csv_fps, &mut |f, e| {
        let e = crate::cli::naming_file(f, &e);
        eprintln!("skipping {e}");
        refused.push(format!("  {e}"));
    });
    if clips.is_empty() {
        if refused.is_empty() {
            bail!("no motion clips (.csv or .npz) under {data:?}");
        }
        bail!(
            "every one of the {} clips under {data:?} was refused:\n{}",
            refused.len(),
            refused.join("\n")
        );
    }
    Ok(clips)
}

//! The `wbumi` command line: parses arguments and calls the library.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(
    name = "wbumi",
    version,
    about = "Whole-Body UMI simulation and evaluation harness for the Unitree G1"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print a robot model's mass, degrees of freedom and joint table.
    Info(cli::simulate::InfoArgs),
    /// Stand the G1 in its default pose under PD control and report stability.
    Stand(cli::simulate::StandArgs),
    /// PD-track a motion clip in physics from its first frame.
    Replay(cli::simulate::ReplayArgs),
    /// Run one closed-loop rollout of a scenario with a variant (bit-identical to the bench's
    /// rollout of the same seed) and print its result; optionally record it.
    Rollout(cli::simulate::RolloutArgs),
    /// Run a benchmark suite (trackers x scenarios x variants x rollouts) and write results/<suite>/.
    Bench(cli::bench::BenchArgs),
    /// Join the result folders of a suite's shards (`bench --shard K/N`) into the suite's result.
    Merge(cli::bench::MergeArgs),
    /// Compare two bench summaries (summary.json, or their folders): per-cell deltas, regressions flagged.
    Compare(cli::bench::CompareArgs),
    /// The paper's offline table: autoregressive generation on held-out categories.
    Offline(cli::generator::OfflineArgs),
    /// FID between two motion sets (clip files or folders, csv / npz) under the frozen encoder.
    Fid(cli::generator::FidArgs),
    /// Replan latency of the WB-UMI generator (2 primitives x 8 Euler steps) per config.
    BenchGenerator(cli::generator::BenchGeneratorArgs),
    /// Training: `wbumi train generator` trains the WB-UMI flow-matching DiT.
    Train {
        #[command(subcommand)]
        command: cli::generator::TrainCmd,
    },
    /// Datasets: `wbumi data synth` writes labelled whole-body motion from the IK.
    Data {
        #[command(subcommand)]
        command: cli::generator::DataCmd,
    },
    /// Track real clips' hand, sole and pelvis poses with the IK; time per iteration, accuracy.
    BenchIk(cli::clips::BenchIkArgs),
    /// Replay every clip of the given files or folders with each tracker; fall-rate table.
    BenchTrackers(cli::clips::BenchTrackersArgs),
    /// What each clip's reference asks of the ground (inverse dynamics on the reference, no
    /// physics): when it first needs a pull, a push outside its down soles, a push with no
    /// sole down, or more friction than there is. A tracker that follows it there falls.
    CheckReferences(cli::clips::CheckReferencesArgs),
    /// Run a pretrained G1 policy (holosoma ONNX) in rapier: walk at a velocity command, or
    /// track the clip a tracking file embeds.
    Policy {
        #[command(subcommand)]
        cmd: cli::policy::PolicyCmd,
    },
    /// The sim-to-sim bench of the vendored policies: walks at six commands and the dance,
    /// in rapier and (with --mujoco SCENE) MuJoCo, side by side.
    BenchPolicies(cli::policy::BenchPoliciesArgs),
    /// Time the physics of the standing G1 for every preset (and MuJoCo, if available).
    BenchPhysics(cli::simulate::BenchPhysicsArgs),
}

fn main() -> Result<()> {
    // Die quietly on a closed pipe (`wbumi info | head`) like other command-line tools,
    // instead of Rust's default of panicking in println!.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    match cli.command {
        Cmd::Policy { cmd } => cli::policy::policy(cmd)?,
        Cmd::BenchPolicies(args) => cli::policy::bench_policies(args)?,
        Cmd::Info(args) => cli::simulate::info(args)?,
        Cmd::Stand(args) => cli::simulate::stand(args)?,
        Cmd::Replay(args) => cli::simulate::replay(args)?,
        Cmd::Rollout(args) => cli::simulate::rollout(args)?,
        Cmd::Bench(args) => cli::bench::bench(args)?,
        Cmd::Compare(args) => cli::bench::compare(args)?,
        Cmd::Merge(args) => cli::bench::merge(args)?,
        Cmd::Fid(args) => cli::generator::fid(args)?,
        Cmd::Offline(args) => cli::generator::offline(args)?,
        Cmd::BenchGenerator(args) => cli::generator::bench_generator(args)?,
        Cmd::CheckReferences(args) => cli::clips::check_references(args)?,
        Cmd::BenchTrackers(args) => cli::clips::bench_trackers(args)?,
        Cmd::BenchIk(args) => cli::clips::bench_ik(args)?,
        Cmd::BenchPhysics(args) => cli::simulate::bench_physics(args)?,
        Cmd::Train { command } => cli::generator::train(command)?,
        Cmd::Data { command } => cli::generator::data(command)?,
    }
    Ok(())
}

//! `densepcr`: the one user-facing binary.
#![forbid(unsafe_code)]

use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, parser::ValueSource};

mod data_cmd;
mod demo_cmd;
mod eval_cmd;
mod infer_cmd;
mod info;
mod node_cmd;
mod sample_cmd;
mod train_cmd;

/// Dense 3D point clouds from one camera image (DensePCR), as a ROS 2 node.
///
/// Publishes the cloud at every pyramid level (1024 → 4096 → 16384 points) as
/// sensor_msgs/PointCloud2 over DDS, over iceoryx2 shared memory, into MCAP bags and to Rerun.
#[derive(Debug, Parser)]
#[command(name = "densepcr", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the whole product once on the shipped model and sample bag (loopback only).
    Demo(demo_cmd::DemoArgs),
    /// Run the ROS 2 node: `densepcr node --ros-args -r image:=/camera/image_raw -p ...`.
    Node(NodeArgs),
    /// Reconstruct clouds from image files.
    Infer(infer_cmd::InferArgs),
    /// Replay the images of an MCAP bag through the pipeline into a new bag (no DDS).
    Replay(densepcr_node::replay_cmd::ReplayArgs),
    /// rosbag2-compatible MCAP tools.
    #[command(subcommand)]
    Bag(densepcr_node::bag_cmd::BagCommand),
    /// Build training data from meshes.
    #[command(subcommand)]
    Data(DataCommand),
    /// Train DensePCR or the PSGN-FC baseline (one stage of the paper's schedule, resumable).
    Train(train_cmd::TrainArgs),
    /// Plot the loss curves of `train --log` CSV files as one PNG (a panel per stage).
    Curves(CurvesArgs),
    /// Evaluate a checkpoint (CD×100, EMD×100 per level and category).
    Eval(eval_cmd::EvalArgs),
    /// Print a model configuration's parameter counts, or a checkpoint's provenance.
    Info(info::InfoArgs),
    /// Print rate, latency and point counts of the node's iceoryx2 clouds.
    ShmEcho(densepcr_node::shm_echo::ShmEchoArgs),
}

#[derive(Debug, Args)]
struct NodeArgs {
    /// ROS arguments as rcl parses them: `--ros-args -r from:=to -p name:=value --params-file F`.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    ros_args: Vec<String>,
}

#[derive(Debug, Args)]
struct CurvesArgs {
    /// CSV logs written by `densepcr train --log`.
    #[arg(required = true)]
    logs: Vec<std::path::PathBuf>,
    /// The PNG to write.
    #[arg(short, long, default_value = "curves.png")]
    out: std::path::PathBuf,
}

#[derive(Debug, Subcommand)]
enum DataCommand {
    /// Build the point and image cache from meshes (Sweet Home 3D, a mesh folder, procedural).
    Build(data_cmd::DataBuildArgs),
    /// Write a small camera bag of rendered test-split objects (raw, JPEG, camera_info).
    SampleBag(sample_cmd::SampleBagArgs),
}

fn curves(args: &CurvesArgs) -> anyhow::Result<()> {
    let curves = densepcr_node::curves::read_logs(&args.logs)?;
    densepcr_node::curves::plot(&curves, &args.out)?;
    for c in &curves {
        let last = c.rows.last();
        println!(
            "{} {}: {} steps, {:.2} h, last loss {:.5}{}",
            c.label,
            c.stage,
            c.rows.len(),
            c.hours(),
            last.map_or(f64::NAN, |r| r.loss),
            c.rows.iter().rev().find_map(|r| r.val_loss).map(|v| format!(", last validation loss {v:.5}")).unwrap_or_default()
        );
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

fn main() -> ExitCode {
    let matches = <Cli as clap::CommandFactory>::command().get_matches();
    let cli = match <Cli as clap::FromArgMatches>::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    match cli.command {
        Command::Info(args) => {
            let given = matches
                .subcommand_matches("info")
                .and_then(|m| m.value_source("config"))
                .is_some_and(|s| s == ValueSource::CommandLine);
            report(info::run(&args, given))
        }
        Command::Demo(args) => report_code(demo_cmd::run(&args)),
        Command::Node(args) => report(node_cmd::run(&args.ros_args)),
        Command::Infer(args) => report(infer_cmd::run(&args)),
        Command::Replay(args) => report_code(densepcr_node::replay_cmd::run(args)),
        Command::Bag(b) => report_code(densepcr_node::bag_cmd::run(b)),
        Command::Data(DataCommand::Build(args)) => report(data_cmd::run(&args)),
        Command::Data(DataCommand::SampleBag(args)) => report(sample_cmd::run(&args)),
        Command::Train(args) => report(train_cmd::run(&args)),
        Command::Eval(args) => report(eval_cmd::run(&args)),
        Command::Curves(args) => report(curves(&args)),
        Command::ShmEcho(args) => report_code(densepcr_node::shm_echo::run(args)),
    }
}

/// As [`report`], for commands that choose their own exit status.
fn report_code(result: anyhow::Result<ExitCode>) -> ExitCode {
    result.unwrap_or_else(|e| {
        eprintln!("densepcr: error: {e:#}");
        ExitCode::FAILURE
    })
}

/// Prints an error with its causes and maps it to the exit code.
fn report(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("densepcr: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

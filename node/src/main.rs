//! `densepcr`: the one user-facing binary.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, parser::ValueSource};

mod data_cmd;
mod eval_cmd;
mod infer_cmd;
mod info;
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
    Demo(DemoArgs),
    /// Run the ROS 2 node: `densepcr node --ros-args -r image:=/camera/image_raw -p ...`.
    Node(NodeArgs),
    /// Reconstruct clouds from image files.
    Infer(infer_cmd::InferArgs),
    /// Replay the images of an MCAP bag through the pipeline into a new bag (no DDS).
    Replay(ReplayArgs),
    /// rosbag2-compatible MCAP tools.
    #[command(subcommand)]
    Bag(BagCommand),
    /// Build training data from meshes.
    #[command(subcommand)]
    Data(DataCommand),
    /// Train DensePCR or the PSGN-FC baseline (one stage of the paper's schedule, resumable).
    Train(train_cmd::TrainArgs),
    /// Evaluate a checkpoint (CD×100, EMD×100 per level and category).
    Eval(eval_cmd::EvalArgs),
    /// Print a model configuration's parameter counts, or a checkpoint's provenance.
    Info(info::InfoArgs),
    /// Print rate, latency and point counts of the node's iceoryx2 clouds.
    ShmEcho(PassArgs),
}

#[derive(Debug, Args)]
struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "densepcr-demo")]
    out: PathBuf,
    /// Input bag (default: the shipped sample bag).
    #[arg(long)]
    bag: Option<PathBuf>,
    /// Model checkpoint (default: the shipped model).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Also spawn the Rerun viewer, if one is installed.
    #[arg(long)]
    spawn: bool,
}

#[derive(Debug, Args)]
struct NodeArgs {
    /// ROS arguments as rcl parses them: `--ros-args -r from:=to -p name:=value --params-file F`.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    ros_args: Vec<String>,
}

#[derive(Debug, Args)]
struct ReplayArgs {
    /// Input bag (`.mcap` or rosbag2 directory).
    input: PathBuf,
    /// Output bag.
    #[arg(long)]
    out: PathBuf,
    /// Image topic (default: the first image topic in the bag).
    #[arg(long)]
    topic: Option<String>,
    /// Model checkpoint (default: the shipped model).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
enum BagCommand {
    /// Summarise a bag like `ros2 bag info`.
    Info(PassArgs),
    /// Publish a bag over DDS with its recorded QoS and timing.
    Play(PassArgs),
    /// Record live DDS topics into a bag.
    Record(PassArgs),
    /// Rewrite a damaged bag into a valid one.
    Recover(PassArgs),
    /// Validate a bag against the rosbag2 MCAP profile.
    Check(PassArgs),
}

#[derive(Debug, Subcommand)]
enum DataCommand {
    /// Build the point and image cache from meshes (Sweet Home 3D, a mesh folder, procedural).
    Build(data_cmd::DataBuildArgs),
}

/// Arguments of a command that is not built yet.
#[derive(Debug, Args)]
struct PassArgs {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    rest: Vec<String>,
}

fn main() -> ExitCode {
    let matches = <Cli as clap::CommandFactory>::command().get_matches();
    let cli = match <Cli as clap::FromArgMatches>::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    let name = match &cli.command {
        Command::Info(args) => {
            let given = matches
                .subcommand_matches("info")
                .and_then(|m| m.value_source("config"))
                .is_some_and(|s| s == ValueSource::CommandLine);
            return report(info::run(args, given));
        }
        Command::Demo(_) => "demo",
        Command::Node(_) => "node",
        Command::Infer(args) => return report(infer_cmd::run(args)),
        Command::Replay(_) => "replay",
        Command::Bag(b) => match b {
            BagCommand::Info(_) => "bag info",
            BagCommand::Play(_) => "bag play",
            BagCommand::Record(_) => "bag record",
            BagCommand::Recover(_) => "bag recover",
            BagCommand::Check(_) => "bag check",
        },
        Command::Data(DataCommand::Build(args)) => return report(data_cmd::run(args)),
        Command::Train(args) => return report(train_cmd::run(args)),
        Command::Eval(args) => return report(eval_cmd::run(args)),
        Command::ShmEcho(_) => "shm-echo",
    };
    eprintln!("densepcr {name}: not yet built in this version ({})", env!("CARGO_PKG_VERSION"));
    ExitCode::from(2)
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

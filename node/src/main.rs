//! `densepcr`: the one user-facing binary.
#![forbid(unsafe_code)]

use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, parser::ValueSource};

mod average_cmd;
mod data_cmd;
mod demo_cmd;
mod eval_cmd;
mod infer_cmd;
mod info;
mod node_cmd;
mod progress;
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
    /// Average the weights of a run's snapshots (training states or checkpoints) into one
    /// checkpoint: `densepcr average snapshots/*.safetensors -o averaged.safetensors`.
    Average(average_cmd::AverageArgs),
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
            c.rows
                .iter()
                .rev()
                .find_map(|r| r.val_loss)
                .map(|v| format!(", last validation loss {v:.5}"))
                .unwrap_or_default()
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
        Command::Average(args) => report(average_cmd::run(&args)),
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

#[cfg(test)]
mod readme_commands {
    //! Every `densepcr …` command line in the README's shell blocks is a valid command line:
    //! clap accepts its subcommand and flags, and a node line's `--ros-args` parse (remaps,
    //! parameters, params file) into valid node parameters. Running each for real needs hours
    //! (training) or peers (a camera); those runs are covered by the integration tests.
    #![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test
    use super::*;

    /// The command lines of the README's `sh` blocks that run `densepcr`, with continuation
    /// lines joined, comments dropped, and `cargo run … --` replaced by the binary's name.
    fn readme_lines() -> Vec<String> {
        let readme = include_str!("../../README.md");
        let mut out = Vec::new();
        let mut in_sh = false;
        let mut pending = String::new();
        for line in readme.lines() {
            if line.trim_start().starts_with("```") {
                in_sh = line.trim() == "```sh";
                continue;
            }
            if !in_sh {
                continue;
            }
            let code = strip_comment(line);
            if let Some(head) = code.trim_end().strip_suffix('\\') {
                pending.push_str(head);
                pending.push(' ');
                continue;
            }
            let full = format!("{pending}{code}");
            pending.clear();
            let full = full.trim();
            let full = match full.split_once("cargo run --release -p densepcr-node -- ") {
                Some((_, rest)) => format!("densepcr {rest}"),
                None => full.to_owned(),
            };
            if full.starts_with("densepcr ") {
                out.push(full);
            }
        }
        out
    }

    /// Drops a `#` comment that starts after whitespace outside quotes.
    fn strip_comment(line: &str) -> &str {
        let (mut quote, mut prev_space) = (None, true);
        for (i, c) in line.char_indices() {
            match (quote, c) {
                (None, '"' | '\'') => quote = Some(c),
                (Some(q), c) if c == q => quote = None,
                (None, '#') if prev_space => return &line[..i],
                _ => {}
            }
            prev_space = c.is_whitespace();
        }
        line
    }

    /// Shell words with '…' and "…" quoting (all the README uses).
    fn words(line: &str) -> Vec<String> {
        let (mut out, mut cur, mut quote, mut any) = (Vec::new(), String::new(), None, false);
        for c in line.chars() {
            match (quote, c) {
                (None, '"' | '\'') => {
                    quote = Some(c);
                    any = true;
                }
                (Some(q), c) if c == q => quote = None,
                (None, c) if c.is_whitespace() => {
                    if any {
                        out.push(std::mem::take(&mut cur));
                        any = false;
                    }
                }
                (_, c) => {
                    cur.push(c);
                    any = true;
                }
            }
        }
        if any {
            out.push(cur);
        }
        out
    }

    #[test]
    fn shell_words_and_comments() {
        assert_eq!(
            words(r#"a -p levels:="[1024, 4096]" 'x y'"#),
            ["a", "-p", "levels:=[1024, 4096]", "x y"]
        );
        assert_eq!(strip_comment("densepcr info   # like this"), "densepcr info   ");
        assert_eq!(strip_comment("echo '#not' \"a#b\""), "echo '#not' \"a#b\"");
    }

    #[test]
    fn every_readme_command_line_parses() {
        let lines = readme_lines();
        // The README's blocks: the first lines, sample bag, node, shm-echo, bags, training.
        assert!(lines.len() >= 20, "found only {} densepcr lines: {lines:#?}", lines.len());
        let dir = std::env::temp_dir().join(format!("densepcr-readme-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let params = dir.join("densepcr.yaml");
        std::fs::write(
            &params,
            "/**:\n  ros__parameters:\n    frame_id: object\n    levels: [1024, 4096]\n",
        )
        .expect("yaml");
        let mut seen = std::collections::BTreeSet::new();
        for line in &lines {
            let argv: Vec<String> = words(line)
                .into_iter()
                .map(|w| if w == "densepcr.yaml" { params.display().to_string() } else { w })
                .collect();
            let cli = Cli::try_parse_from(&argv)
                .unwrap_or_else(|e| panic!("README line does not parse: {line}\n{e}"));
            seen.insert(argv[1].clone());
            let offline_ros_args = match &cli.command {
                Command::Replay(r) => r.ros_args.clone(),
                Command::Infer(i) => i.ros_args.clone(),
                _ => None,
            };
            if let Some(args) = offline_ros_args {
                densepcr_node::launch::Launch::from_ros_args(&args)
                    .unwrap_or_else(|e| panic!("{line}: ROS arguments: {e:#}"));
            }
            if let Command::Node(node) = cli.command {
                let argv =
                    std::iter::once("densepcr".to_owned()).chain(node.ros_args.iter().cloned());
                let (rest, ros) = densepcr_node::ros_args::split(argv)
                    .unwrap_or_else(|e| panic!("{line}: ROS arguments: {e}"));
                assert_eq!(rest.len(), 1, "{line}: arguments outside --ros-args: {rest:?}");
                let (ns, name) = ros.resolve_node("/", "densepcr").expect("node name");
                let fqn = densepcr_node::ros_args::node_fqn(&ns, &name);
                densepcr_node::params::NodeParams::from_values(&ros.parameters_for(&fqn))
                    .unwrap_or_else(|e| panic!("{line}: parameters of {fqn}: {e}"));
            }
        }
        for cmd in [
            "demo", "node", "bag", "replay", "data", "train", "curves", "eval", "infer", "info",
            "shm-echo",
        ] {
            assert!(seen.contains(cmd), "the README shows no `densepcr {cmd}` command: {seen:?}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}

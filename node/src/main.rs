//! `densepcr`: the one user-facing binary.
#![forbid(unsafe_code)]

use std::process::ExitCode;

use clap::{Parser, Subcommand, parser::ValueSource};

mod cmd;

use densepcr_ml::{average, curves, data, eval, info, sample_bag, scene_bag, train};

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
    Demo(cmd::demo::DemoArgs),
    /// Run the ROS 2 node: `densepcr node --ros-args -r image:=/camera/image_raw -p ...`.
    Node(cmd::node::NodeArgs),
    /// Reconstruct clouds from image files.
    Infer(cmd::infer::InferArgs),
    /// Replay the images of an MCAP bag through the pipeline into a new bag (no DDS).
    Replay(cmd::replay::ReplayArgs),
    /// rosbag2-compatible MCAP tools.
    #[command(subcommand)]
    Bag(cmd::bag::BagCommand),
    /// Build training data from meshes.
    #[command(subcommand)]
    Data(DataCommand),
    /// Train DensePCR or the PSGN-FC baseline (one stage of the paper's schedule, resumable).
    Train(train::TrainArgs),
    /// Average the weights of a run's snapshots (training states or checkpoints) into one
    /// checkpoint: `densepcr average snapshots/*.safetensors -o averaged.safetensors`.
    Average(average::AverageArgs),
    /// Plot the loss curves of `train --log` CSV files as one PNG (a panel per stage).
    Curves(curves::CurvesArgs),
    /// Evaluate a checkpoint (CD×100, EMD×100 per level and category).
    Eval(eval::EvalArgs),
    /// Print a model configuration's parameter counts, or a checkpoint's provenance.
    Info(info::InfoArgs),
    /// Print rate, latency and point counts of the node's iceoryx2 clouds.
    ShmEcho(cmd::shm_echo::ShmEchoArgs),
}

#[derive(Debug, Subcommand)]
enum DataCommand {
    /// Build the point and image cache from meshes (Sweet Home 3D, a mesh folder, procedural).
    Build(data::DataBuildArgs),
    /// Write a small camera bag of rendered test-split objects (raw, JPEG, camera_info).
    SampleBag(sample_bag::SampleBagArgs),
    /// Write a bag of rendered scenes for `cloud_frame:=camera`: several objects on a floor,
    /// true camera_info, aligned depth, detections and ground-truth clouds in the camera frame.
    SceneBag(scene_bag::SceneBagArgs),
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
        Command::Demo(args) => report_code(cmd::demo::run(&args)),
        Command::Node(args) if args.check => report(cmd::node::check(&args.ros_args)),
        Command::Node(args) => report(cmd::node::run(&args.ros_args)),
        Command::Infer(args) => report(cmd::infer::run(&args)),
        Command::Replay(args) => report_code(cmd::replay::run(args)),
        Command::Bag(b) => report_code(cmd::bag::run(b)),
        Command::Data(DataCommand::Build(args)) => report(data::run(&args)),
        Command::Data(DataCommand::SampleBag(args)) => report(sample_bag::run(&args)),
        Command::Data(DataCommand::SceneBag(args)) => report(scene_bag::run(&args)),
        Command::Train(args) => {
            cmd::reexec::with_env(train::MALLOC_ENV[0].0, &train::MALLOC_ENV);
            report(train::run(&args))
        }
        Command::Eval(args) => report(eval::run(&args)),
        Command::Curves(args) => report(curves::run(&args)),
        Command::Average(args) => report(average::run(&args)),
        Command::ShmEcho(args) => report_code(cmd::shm_echo::run(args)),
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
    //! Every `densepcr …` command line in the shell blocks of the README and the reference docs
    //! (`docs/*.md`) is a valid command line:
    //! clap accepts its subcommand and flags, and a node line's `--ros-args` parse (remaps,
    //! parameters, params file) into valid node parameters. Running each for real needs hours
    //! (training) or peers (a camera); those runs are covered by the integration tests.
    #![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test
    use super::*;

    /// The documents whose `sh` blocks are checked, by name.
    const DOCS: [(&str, &str); 5] = [
        ("README.md", include_str!("../../README.md")),
        ("docs/node.md", include_str!("../../docs/node.md")),
        ("docs/bags.md", include_str!("../../docs/bags.md")),
        ("docs/training.md", include_str!("../../docs/training.md")),
        ("docs/wire.md", include_str!("../../docs/wire.md")),
    ];

    /// The command lines of a document's `sh` blocks that run `densepcr`, with continuation
    /// lines joined, comments dropped, and `cargo run … --` replaced by the binary's name.
    fn readme_lines(readme: &str) -> Vec<String> {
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
            let full = match full.split_once("cargo run --release -p densepcr -- ") {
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
        let lines = readme_lines(DOCS[0].1);
        // The README's blocks: the first lines, sample bag, node, shm-echo, bags, training.
        assert!(lines.len() >= 20, "found only {} densepcr lines: {lines:#?}", lines.len());
        let docs: Vec<String> = DOCS[1..].iter().flat_map(|(_, text)| readme_lines(text)).collect();
        assert!(docs.len() >= 10, "found only {} densepcr lines in docs/: {docs:#?}", docs.len());
        let readme_lines = lines.len();
        let lines: Vec<String> = lines.into_iter().chain(docs).collect();
        let dir = std::env::temp_dir().join(format!("densepcr-readme-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let params = dir.join("densepcr.yaml");
        std::fs::write(
            &params,
            "/**:\n  ros__parameters:\n    frame_id: object\n    levels: [1024, 4096]\n",
        )
        .expect("yaml");
        let mut seen = std::collections::BTreeSet::new();
        // Files of the repository the docs name (`node/config/densepcr.yaml`) are read as
        // they are, from the repository root the docs' commands run in.
        let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        for line in &lines {
            let argv: Vec<String> = words(line)
                .into_iter()
                .map(|w| match w.as_str() {
                    "densepcr.yaml" => params.display().to_string(),
                    _ if w.ends_with(".yaml") && repo.join(&w).is_file() => {
                        repo.join(&w).display().to_string()
                    }
                    _ => w,
                })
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
        let readme_seen: std::collections::BTreeSet<String> =
            lines[..readme_lines].iter().filter_map(|l| words(l).get(1).cloned()).collect();
        for cmd in [
            "demo", "node", "bag", "replay", "data", "train", "curves", "eval", "infer", "info",
            "shm-echo",
        ] {
            assert!(
                readme_seen.contains(cmd),
                "the README shows no `densepcr {cmd}` command: {readme_seen:?}"
            );
        }
        assert!(seen.contains("average"), "no doc shows `densepcr average`: {seen:?}");
        std::fs::remove_dir_all(&dir).ok();
    }
}

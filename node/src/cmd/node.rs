//! `densepcr node [--ros-args …]`: the live ROS 2 node until SIGINT/SIGTERM.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;
use densepcr_node::dds::DdsOptions;
use densepcr_node::launch::Launch;
use densepcr_node::ros_args::{self, RosArgs, Severity};
use densepcr_node::ros_node::{NodeConfig, run_until};

#[derive(Debug, Args)]
pub struct NodeArgs {
    /// Parse the ROS arguments and parameters (params files included), print the node's name
    /// and every parameter it would start with, and exit without starting it: a check of a
    /// launch line or params file.
    #[arg(long)]
    pub check: bool,
    /// ROS arguments as rcl parses them: `--ros-args -r from:=to -p name:=value --params-file F`.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub ros_args: Vec<String>,
}

/// The console filter: `RUST_LOG` wins, else `--log-level`, else info; the DDS stack's own
/// chatter is kept at warn.
fn init_logging(ros: &RosArgs) {
    use tracing_subscriber::prelude::*;
    let level = match ros.log_level() {
        Some(Severity::Debug) => "debug",
        Some(Severity::Warn) => "warn",
        Some(Severity::Error | Severity::Fatal) => "error",
        _ => "info",
    };
    // RustDDS logs every unreachable locator in loopback-only mode; `RUST_LOG=rustdds=warn` shows it.
    let default = format!(
        "{level},rustdds=off,ros2_client=warn,ros2_client::rosout=off,ros2_client::distributions=error"
    );
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let console = ros.stdout_logs() != Some(false);
    let fmt = console.then(|| {
        tracing_subscriber::fmt::layer()
            .with_writer(std::io::stderr)
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .with_target(false)
    });
    let rosout =
        (ros.rosout_logs() != Some(false)).then_some(densepcr_node::rosout_log::RosoutLayer);
    // ros2-client 0.12.1 (pinned) logs at ERROR what is normal here: from `Node::drop` when the
    // spinner was already stopped (every clean shutdown; node.rs 1462/1473), and from
    // `get_{publisher,subscription}_count` for an endpoint nothing has matched yet (the count is
    // then 0, which is right; node.rs 944/957). Drop just those lines.
    let not_shutdown_noise = tracing_subscriber::filter::filter_fn(|m| {
        !(m.target() == "ros2_client::node"
            && m.file().is_some_and(|f| f.ends_with("node.rs"))
            && matches!(m.line(), Some(944 | 957 | 1462 | 1473)))
    });
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(not_shutdown_noise)
        .with(fmt)
        .with(rosout)
        .try_init();
}

/// Parses `args` (what follows `densepcr node`) as rcl would for a node named `densepcr`.
pub fn config(args: &[String]) -> Result<NodeConfig> {
    let argv = std::iter::once("densepcr".to_owned()).chain(args.iter().cloned());
    let (rest, ros) = ros_args::split(argv).context("in the ROS arguments")?;
    if let Some(extra) = rest.get(1) {
        bail!(
            "unexpected argument {extra:?}: node options go after --ros-args (e.g. `densepcr node --ros-args -p frame_id:=object`)"
        );
    }
    init_logging(&ros);
    for w in ros.warnings() {
        tracing::warn!("{w}");
    }
    let launch = Launch::new(ros)?;
    let dds = DdsOptions::from_env()?.namespace(&launch.namespace).node_name(&launch.name);
    let mut cfg = NodeConfig::new(dds, launch.params.clone());
    cfg.remap = launch.remap();
    Ok(cfg)
}

/// glibc gives each thread that allocates its own malloc arena and keeps what inference frees
/// in each; with two arenas the node's peak RSS under load is ≈ 35 MB lower at the same latency
/// (BENCHMARKS.md). glibc reads `MALLOC_ARENA_MAX` only when a process starts, so the node
/// re-executes itself once with it set, unless the user set it (then it is left alone).
fn exec_with_two_malloc_arenas() {
    super::reexec::with_env("MALLOC_ARENA_MAX", &[("MALLOC_ARENA_MAX", "2")]);
}

/// `densepcr node --check …`: what the node would start with.
pub fn check(args: &[String]) -> Result<()> {
    let argv = std::iter::once("densepcr".to_owned()).chain(args.iter().cloned());
    let (rest, ros) = ros_args::split(argv).context("in the ROS arguments")?;
    if let Some(extra) = rest.get(1) {
        bail!("unexpected argument {extra:?}: node options go after --ros-args");
    }
    let launch = Launch::new(ros)?;
    use ros2_client::ParameterValue as V;
    let show = |v: &V| match v {
        V::String(s) => format!("{s:?}"),
        V::Boolean(b) => b.to_string(),
        V::Integer(i) => i.to_string(),
        V::Double(d) => format!("{d:?}"),
        V::IntegerArray(a) => format!("{a:?}"),
        V::DoubleArray(a) => format!("{a:?}"),
        V::StringArray(a) => format!("{a:?}"),
        other => format!("{other:?}"),
    };
    let mut out = format!(
        "node {}/{}\nimage topic {}\nparameters:\n",
        launch.namespace.trim_end_matches('/'),
        launch.name,
        launch.topic("image")
    );
    for (name, value) in launch.params.declarations() {
        out += &format!("  {name}: {}\n", show(&value));
    }
    // A closed pipe (`| head`) is not an error worth a panic.
    let _ = std::io::Write::write_all(&mut std::io::stdout().lock(), out.as_bytes());
    Ok(())
}

pub fn run(args: &[String]) -> Result<()> {
    exec_with_two_malloc_arenas();
    let cfg = config(args)?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the SIGINT/SIGTERM handler")?;
    let stats = run_until(cfg, &stop)?;
    tracing::info!(
        "stopped: {} frames in, {} processed, {} dropped, {} skipped with no consumer, {} rejected",
        stats.frames_in,
        stats.processed,
        stats.dropped,
        stats.skipped_lazy,
        stats.rejected.values().sum::<u64>()
    );
    Ok(())
}

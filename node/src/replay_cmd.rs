//! `densepcr replay IN.mcap --out OUT.mcap`: the node's pipeline offline, no DDS. Reads every
//! `Image`/`CompressedImage` of one topic, reconstructs each, and writes a bag with the input
//! images and the three `PointCloud2` levels (`/densepcr/points_<n>`, stamps from the images).
//!
//! Deterministic: log times come from the input bag, the model runs on the CPU, so the same
//! input and checkpoint give the same bytes (tested across runs and thread counts).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use clap::Args;
use densepcr_bags::qos::Qos;
use densepcr_bags::write::Compression;
use densepcr_bags::{Payload, WriterOptions};
use densepcr_model::net::checkpoint::Checkpoint;
use densepcr_msgs::pixels::{DEFAULT_MAX_PIXELS, compressed_to_rgb, image_to_rgb};
use densepcr_msgs::preprocess::{Crop, to_network_input};

use crate::mcap_sink::McapRecorder;
use crate::pipeline::{Frame, Pipeline};

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Input bag (`.mcap` or rosbag2 directory).
    pub input: PathBuf,
    /// Output bag (`.mcap`).
    #[arg(long)]
    pub out: PathBuf,
    /// Image topic (default: the first Image/CompressedImage topic in the bag).
    #[arg(long)]
    pub topic: Option<String>,
    /// Model checkpoint (default: the shipped model, models/densepcr-sh3d.safetensors).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Chunk compression of the output: zstd, lz4 or none.
    #[arg(long, default_value = "zstd")]
    pub compression: Compression,
    #[command(flatten)]
    pub limits: crate::bag_cmd::ReadLimits,
}

/// The node's private namespace as `densepcr node` names it by default.
pub const LEVEL_TOPIC_PREFIX: &str = "/densepcr/points_";

/// What a replay did.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    pub frames: u64,
    pub skipped: u64,
    pub total: Duration,
    pub model: Duration,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let report = replay(&args)?;
    let secs = report.total.as_secs_f64();
    println!(
        "replayed {} frames ({} skipped) into {} in {secs:.2} s: {:.2} frames/s, {:.0}% outside the model",
        report.frames,
        report.skipped,
        args.out.display(),
        report.frames as f64 / secs.max(1e-9),
        100.0 * (1.0 - report.model.as_secs_f64() / secs.max(1e-9))
    );
    Ok(ExitCode::SUCCESS)
}

pub fn replay(args: &ReplayArgs) -> anyhow::Result<ReplayReport> {
    let start = Instant::now();
    let bag = crate::bag_cmd::open_bag(&args.input, args.limits)?;
    for f in &bag.files {
        if let Some(stop) = &f.stop {
            tracing::warn!("{}: damaged at byte {} ({}); replaying what is before it", f.name, stop.offset, stop.reason);
        }
    }
    let topic = match &args.topic {
        Some(t) => {
            let i = bag.topic(t).with_context(|| format!("no topic {t} in {}", args.input.display()))?;
            if !bag.topics[i].kind.is_some_and(|k| k.is_image()) {
                bail!("topic {t} is {}, not sensor_msgs/msg/Image or CompressedImage", bag.topics[i].type_name);
            }
            i
        }
        None => bag
            .topics
            .iter()
            .position(|t| t.kind.is_some_and(|k| k.is_image()))
            .with_context(|| format!("no Image or CompressedImage topic in {}", args.input.display()))?,
    };
    let topic_name = bag.topics[topic].name.clone();
    let input_qos = bag.topics[topic].qos.clone().unwrap_or_default();
    let path = crate::ros_node::resolve_checkpoint(args.checkpoint.clone())?;
    let ck = Checkpoint::load(&path, None).with_context(|| format!("loading {}", path.display()))?;
    let mut pipeline = Pipeline::new(ck.model()?);
    let level_topics: Vec<String> = pipeline.level_sizes().iter().map(|n| format!("{LEVEL_TOPIC_PREFIX}{n}")).collect();
    let options = WriterOptions { compression: args.compression, ..WriterOptions::default() };
    let recorder = McapRecorder::create(&args.out, options, &level_topics, Qos::reliable(5))?;
    pipeline.add_sink(recorder.sink());
    let mut report = ReplayReport::default();
    for item in bag.payloads(Some(&[topic])) {
        let (m, payload) = match item {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!("skipping a frame: {e}");
                report.skipped += 1;
                continue;
            }
        };
        recorder.set_log_time(Some(m.log_time));
        let (header, rgb) = match &payload {
            Payload::Image(img) => {
                recorder.record_input(&topic_name, img, &input_qos)?;
                (img.header.clone(), image_to_rgb(img, DEFAULT_MAX_PIXELS))
            }
            Payload::CompressedImage(img) => {
                recorder.record_input(&topic_name, img, &input_qos)?;
                (img.header.clone(), compressed_to_rgb(img, DEFAULT_MAX_PIXELS))
            }
            _ => continue,
        };
        let input = match rgb.map_err(anyhow::Error::from).and_then(|rgb| Ok(to_network_input(&rgb, Crop::CentreSquare)?)) {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!("skipping frame at log time {}: {e:#}", m.log_time);
                report.skipped += 1;
                continue;
            }
        };
        let frame = Frame { header, sequence: report.frames, input };
        let t = Instant::now();
        pipeline.process(&frame)?;
        report.model += t.elapsed();
        report.frames += 1;
    }
    if let Some((name, n)) = pipeline.sink_errors.iter().find(|(_, n)| *n > 0) {
        bail!("{n} levels could not be written to the {name} sink");
    }
    recorder.finish()?;
    report.total = start.elapsed();
    if report.skipped > 0 {
        eprintln!("densepcr replay: {} bad frames skipped (see warnings)", report.skipped);
    }
    Ok(report)
}

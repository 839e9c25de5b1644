//! `densepcr average`: one checkpoint from the mean weights of a run's snapshots.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use densepcr_model::net::checkpoint::StoredDtype;
use densepcr_model::train::average::{self, AVERAGE_STEPS_KEY};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Debug, Args)]
pub struct AverageArgs {
    /// Snapshots of one run and one config: training states (`train --state`, e.g. the copies
    /// `train --snapshot-dir` keeps) or released checkpoints (`train --export`), in any order.
    #[arg(required = true, value_name = "SNAPSHOT")]
    pub snapshots: Vec<PathBuf>,
    /// The checkpoint to write.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Store f32 instead of the release format's f16.
    #[arg(long)]
    pub f32: bool,
}

pub fn run(args: &AverageArgs) -> Result<()> {
    let bar = ProgressBar::new(args.snapshots.len() as u64).with_style(
        ProgressStyle::with_template("{msg:>9} [{bar:30}] {pos}/{len} snapshots, {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message("reading");
    let mut snapshots = Vec::with_capacity(args.snapshots.len());
    for path in &args.snapshots {
        snapshots.push(
            average::load_snapshot(path)
                .with_context(|| format!("reading snapshot {}", path.display()))?,
        );
        bar.inc(1);
    }
    bar.finish_and_clear();
    let mean = average::average(&snapshots)?;
    let dtype = if args.f32 { StoredDtype::F32 } else { StoredDtype::F16 };
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    average::save(&mean, dtype, &args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "averaged {} snapshot{} of config {} (steps {}) into {}",
        snapshots.len(),
        if snapshots.len() == 1 { "" } else { "s" },
        mean.config.name,
        mean.provenance.get(AVERAGE_STEPS_KEY).map_or("?", String::as_str),
        args.out.display()
    );
    Ok(())
}

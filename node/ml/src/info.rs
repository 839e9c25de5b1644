//! `densepcr info`: parameter counts of a configuration, or what a checkpoint holds.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use densepcr_model::net::checkpoint::Checkpoint;
use densepcr_model::net::{Arch, Config, ParamCounts};

#[derive(Debug, Args)]
pub struct InfoArgs {
    /// Configuration preset: paper, paper-literal, psgn-fc, paper-divN, psgn-fc-divN.
    #[arg(long, default_value = "paper")]
    pub config: String,
    /// A checkpoint to describe (its own config is used unless --config is also given).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

fn group(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

pub fn run(args: &InfoArgs, config_given: bool) -> Result<()> {
    let (cfg, ckpt) = match &args.checkpoint {
        Some(path) => {
            let preset = if config_given { Some(preset(&args.config)?) } else { None };
            let ck = Checkpoint::load(path, preset.as_ref())
                .with_context(|| format!("loading {}", path.display()))?;
            (ck.config.clone(), Some(ck))
        }
        None => (preset(&args.config)?, None),
    };
    let counts = ParamCounts::of(&cfg);
    if args.json {
        let mut v = serde_json::json!({
            "config": cfg.name,
            "arch": cfg.arch,
            "levels": cfg.levels(),
            "params": counts,
            "params_without_convs": counts.without_convs(),
        });
        if let Some(ck) = &ckpt {
            v["checkpoint"] =
                serde_json::json!({ "stored_dtype": ck.stored, "metadata": ck.metadata });
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let levels: Vec<String> = cfg.levels().iter().map(|n| n.to_string()).collect();
    let arch = match cfg.arch {
        Arch::DensePcr => "DensePCR",
        Arch::PsgnFc => "PSGN-FC",
    };
    println!("config {} ({arch}, levels {})", cfg.name, levels.join(" → "));
    let row = |name: &str, n: usize| println!("  {name:<24} {:>12}", group(n));
    row(&format!("{} convs", cfg.convs.len()), counts.convs);
    row(&format!("FC-{} (latent)", cfg.bottleneck), counts.latent_fc);
    row("FC decoder", counts.decoder);
    for (i, n) in counts.dense.iter().enumerate() {
        row(&format!("dense stage {}", i + 1), *n);
    }
    row("total", counts.total);
    row("total without the convs", counts.without_convs());
    if cfg.name == "paper" || cfg.name == "paper-literal" {
        println!("  (the paper's \"5.2M\" counts everything after the 16 convs)");
    }
    if let Some(ck) = &ckpt {
        println!("checkpoint: tensors stored as {}", ck.stored);
        for (k, v) in &ck.metadata {
            if k != densepcr_model::net::checkpoint::CONFIG_KEY {
                println!("  {k}: {v}");
            }
        }
    }
    Ok(())
}

fn preset(name: &str) -> Result<Config> {
    match Config::preset(name) {
        Some(c) => Ok(c),
        None => bail!("unknown config {name:?}; presets: {}", Config::PRESETS.join(", ")),
    }
}

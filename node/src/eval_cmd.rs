//! `densepcr eval`: CD×100 and EMD×100 at every level, per category, with MODEL.md §6's protocol.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use clap::Args;
use densepcr_model::data::Dataset;
use densepcr_model::metrics::{self, CloudMetrics, EvalOptions, IcpMode, IcpOptions, MeanMetrics};
use densepcr_model::net::checkpoint::Checkpoint;
use rayon::prelude::*;

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Model checkpoint.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// A cache made by `densepcr data build` (default: the Sweet Home 3D cache).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Which part: test, or validation (the held-out part of the train split).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Share of the train split that is validation (must match training).
    #[arg(long, default_value_t = 0.05)]
    pub val_fraction: f64,
    /// Views evaluated per model (from view 0).
    #[arg(long, default_value_t = 1)]
    pub views: usize,
    /// Evaluate at most this many models.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Align each prediction to its ground truth with ICP first (3D-LMNet does; off by default).
    #[arg(long)]
    pub icp: bool,
    /// Skip the EMD (Chamfer only; much faster at 16384 points).
    #[arg(long)]
    pub no_emd: bool,
    /// Also write the results as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let ck = Checkpoint::load(&args.checkpoint, None).with_context(|| format!("loading {}", args.checkpoint.display()))?;
    let model = ck.model()?;
    let levels = model.config().levels();
    let data_dir = args.data.clone().unwrap_or_else(|| {
        std::env::var_os("HOME").map(PathBuf::from).unwrap_or_default().join(".cache/densepcr/data/sh3d")
    });
    let dataset = Dataset::open(&data_dir).with_context(|| format!("opening {}", data_dir.display()))?;
    let set = match args.split.as_str() {
        "test" => dataset.test(),
        "validation" => dataset.validation(args.val_fraction)?,
        other => bail!("unknown split {other:?} (test or validation)"),
    };
    let count = args.limit.unwrap_or(usize::MAX).min(set.len());
    if count == 0 {
        bail!("no {} items in {}", args.split, data_dir.display());
    }
    let opts = EvalOptions {
        icp: args.icp.then(|| IcpMode::Align(IcpOptions::default())),
        emd: if args.no_emd { None } else { EvalOptions::default().emd },
        ..EvalOptions::default()
    };
    // Per level: (category, metrics) of every evaluated view.
    let mut records: Vec<Vec<(String, CloudMetrics)>> = vec![Vec::new(); levels.len()];
    let views: Vec<(usize, usize)> = (0..count).flat_map(|i| (0..args.views.min(set.items()[i].views())).map(move |v| (i, v))).collect();
    let bar = indicatif::ProgressBar::new((views.len() * levels.len()) as u64);
    // The metrics (the EMD solver is serial per cloud) take far longer than the network: the
    // views of a chunk are reconstructed one by one (the network uses every thread), then their
    // clouds are scored in parallel, finest level first, and recorded in view order.
    for chunk in views.chunks(4 * rayon::current_num_threads().max(1)) {
        let mut jobs = Vec::new();
        for &(i, v) in chunk {
            let input = set.view(i, v)?;
            let img = Tensor::from_vec(input, (1, 128, 128, 3), &Device::Cpu)?;
            for (l, pred) in model.forward_levels(&img)?.iter().enumerate() {
                let flat: Vec<f32> = pred.flatten_all()?.to_vec1()?;
                let pred: Vec<[f32; 3]> = flat.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
                jobs.push((i, v, l, set.points(i, levels[l])?, pred));
            }
        }
        let mut order: Vec<usize> = (0..jobs.len()).collect();
        order.sort_by_key(|&j| std::cmp::Reverse(jobs[j].3.len()));
        let mut scored: Vec<(usize, Result<CloudMetrics>)> = order
            .into_par_iter()
            .map(|j| {
                let (i, v, _, gt, pred) = &jobs[j];
                let m = metrics::evaluate(gt, pred, &opts).with_context(|| format!("{} view {v}", set.items()[*i].id()));
                bar.inc(1);
                (j, m)
            })
            .collect();
        scored.sort_by_key(|(j, _)| *j);
        for ((i, _, l, _, _), (_, m)) in jobs.iter().zip(scored) {
            records[*l].push((set.items()[*i].category().to_owned(), m?));
        }
    }
    bar.finish_and_clear();
    let per_level: Vec<BTreeMap<String, MeanMetrics>> =
        records.iter().map(|r| metrics::per_category_means(r.iter().map(|(c, m)| (c.as_str(), *m)))).collect();
    let means: Vec<MeanMetrics> = per_level.iter().map(metrics::mean_over_categories).collect();

    println!("{} on {} {} models × {} view(s){}", ck.config.name, count, args.split, args.views, if args.icp { ", ICP" } else { "" });
    // With --no-emd the table has no EMD columns rather than a column of NaN (the JSON has null).
    let with_emd = !args.no_emd;
    let cell = |m: &MeanMetrics| {
        if with_emd { format!(" {:.3} | {:.3} |", m.chamfer_x100, m.emd_x100) } else { format!(" {:.3} |", m.chamfer_x100) }
    };
    let mut header = "| category | clouds |".to_owned();
    let mut rule = "|---|---:|".to_owned();
    for n in &levels {
        if with_emd {
            header += &format!(" CD×100 @{n} | EMD×100 @{n} |");
            rule += "---:|---:|";
        } else {
            header += &format!(" CD×100 @{n} |");
            rule += "---:|";
        }
    }
    println!("{header}\n{rule}");
    let cats: Vec<&String> = per_level.first().map(|m| m.keys().collect()).unwrap_or_default();
    for cat in cats {
        let mut row = format!("| {cat} | {} |", per_level[0][cat].count);
        for lvl in &per_level {
            row += &cell(&lvl[cat]);
        }
        println!("{row}");
    }
    let mut row = format!("| **mean over categories** | {} |", means.first().map_or(0, |m| m.count));
    for m in &means {
        row += &cell(m);
    }
    println!("{row}");
    if let Some(path) = &args.json {
        let v = serde_json::json!({
            "config": ck.config.name, "split": args.split, "models": count, "views": args.views, "icp": args.icp,
            "levels": levels, "per_level": per_level, "mean": means,
        });
        std::fs::write(path, serde_json::to_string_pretty(&v)?).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

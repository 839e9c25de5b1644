//! Loss curves of `densepcr train --log` CSV files, drawn as one PNG (plotters).
//!
//! A log line is `stage,step,images_seen,step_secs,key=value,…`, with `val_key=value` columns on
//! the steps after which a validation pass ran. Each (file, stage) gets a panel: the raw training
//! loss, its moving median, and the validation loss, on a log axis (stage losses span from EMD
//! sums in the hundreds to squared Chamfer distances of 10⁻²).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use plotters::prelude::*;

use densepcr_model::metrics::percentile;

/// One logged step.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub step: u64,
    pub step_secs: f64,
    pub loss: f64,
    pub val_loss: Option<f64>,
}

/// The steps of one stage in one log, in step order.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub label: String,
    pub stage: String,
    pub rows: Vec<Row>,
}

impl Curve {
    /// Hours of training the logged steps took.
    pub fn hours(&self) -> f64 {
        self.rows.iter().map(|r| r.step_secs).sum::<f64>() / 3600.0
    }
}

/// Parses a `train --log` file into one curve per stage, in order of first appearance.
///
/// A run resumed from a checkpoint repeats the steps logged after that checkpoint; the later
/// rows win (they are the ones the saved state continued from).
pub fn parse_log(label: &str, text: &str) -> Result<Vec<Curve>> {
    let mut curves: Vec<Curve> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let bad = |what: &str| anyhow!("line {}: {what}: {line:?}", n + 1);
        let mut cols = line.split(',');
        let stage = cols.next().ok_or_else(|| bad("no stage"))?.to_owned();
        let step: u64 =
            cols.next().and_then(|s| s.parse().ok()).ok_or_else(|| bad("no step number"))?;
        let _images = cols.next();
        let step_secs: f64 =
            cols.next().and_then(|s| s.parse().ok()).ok_or_else(|| bad("no step time"))?;
        let (mut loss, mut val_loss) = (None, None);
        for kv in cols {
            match kv.split_once('=') {
                Some(("loss", v)) => loss = v.parse().ok(),
                Some(("val_loss", v)) => val_loss = v.parse().ok(),
                _ => {}
            }
        }
        let loss = loss.ok_or_else(|| bad("no loss= column"))?;
        let idx = match curves.iter().position(|c| c.stage == stage) {
            Some(i) => i,
            None => {
                curves.push(Curve {
                    label: label.to_owned(),
                    stage: stage.clone(),
                    rows: Vec::new(),
                });
                curves.len() - 1
            }
        };
        let rows = &mut curves[idx].rows;
        rows.retain(|r| r.step < step);
        rows.push(Row { step, step_secs, loss, val_loss });
    }
    Ok(curves)
}

/// Reads and parses log files; each is labelled by its file stem.
pub fn read_logs(paths: &[PathBuf]) -> Result<Vec<Curve>> {
    let mut out = Vec::new();
    for p in paths {
        let text = std::fs::read_to_string(p)
            .with_context(|| format!("reading training log {}", p.display()))?;
        let label = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        out.extend(
            parse_log(&label, &text).with_context(|| format!("training log {}", p.display()))?,
        );
    }
    Ok(out)
}

/// Fonts tried in order when `DENSEPCR_FONT` is not set (Debian's fonts-dejavu-core first).
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/noto/NotoSans-Regular.ttf",
    "/Library/Fonts/Arial.ttf",
];

/// `densepcr curves`: the options.
#[derive(Debug, Args)]
pub struct CurvesArgs {
    /// CSV logs written by `densepcr train --log`.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(short, long, default_value = "curves.png")]
    pub out: PathBuf,
}

/// `densepcr curves`: plots the logs and prints one summary line per (log, stage).
pub fn run(args: &CurvesArgs) -> Result<()> {
    let curves = read_logs(&args.logs)?;
    plot(&curves, &args.out)?;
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

/// plotters' text needs a font; the first usable one is registered once per process.
fn ensure_font() -> Result<()> {
    static FONT: OnceLock<std::result::Result<PathBuf, String>> = OnceLock::new();
    let found = FONT.get_or_init(|| {
        let candidates: Vec<PathBuf> = match std::env::var_os("DENSEPCR_FONT") {
            Some(p) => vec![PathBuf::from(p)],
            None => FONT_PATHS.iter().map(PathBuf::from).collect(),
        };
        for p in &candidates {
            let Ok(bytes) = std::fs::read(p) else { continue };
            // plotters keeps fonts for the life of the process.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                return Ok(p.clone());
            }
        }
        Err(format!(
            "no TrueType font for the plot labels (tried {}); install fonts-dejavu-core or set DENSEPCR_FONT=/path/to/font.ttf",
            candidates.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        ))
    });
    found.as_ref().map(|_| ()).map_err(|e| anyhow!("{e}"))
}

/// Trailing moving median over a window of about a fiftieth of the curve (at least 5 steps).
/// A median, not a mean or an exponential average: a run from scratch starts with a loss
/// hundreds of times its later level, and an average would carry that first step for
/// hundreds of steps (on a log axis, a slow fall the training never had).
fn smoothed(rows: &[Row]) -> Vec<(f64, f64)> {
    let window = (rows.len() / 50).max(5);
    let losses: Vec<f64> = rows.iter().map(|r| r.loss).collect();
    rows.iter()
        .enumerate()
        .map(|(i, r)| {
            let median = percentile(&losses[(i + 1).saturating_sub(window)..=i], 50.0);
            (r.step as f64, median.unwrap_or(r.loss))
        })
        .collect()
}

/// Three significant digits, without float noise (`0.30000000000000004` → `0.3`).
fn significant(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let decimals = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_owned() } else { s }
}

/// Tick values for a log axis over `[lo, hi]`: plotters' own log key points are the powers of
/// ten only, so a stage whose loss spans less than a decade (EMD 150–250) got no labelled tick.
/// Takes the coarsest of 1-2-5, 1-1.5-2-3-5-7 and 1…9 per decade that gives at least four ticks
/// inside the range, else evenly spaced round values (a range narrower than a factor of ~2).
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo > 0.0 && hi > lo && hi.is_finite()) {
        return Vec::new();
    }
    let sets: [&[f64]; 3] = [
        &[1.0, 2.0, 5.0],
        &[1.0, 1.5, 2.0, 3.0, 5.0, 7.0],
        &[1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
    ];
    let (e0, e1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    for set in sets {
        let ticks: Vec<f64> = (e0..=e1)
            .flat_map(|e| set.iter().map(move |m| m * 10f64.powi(e)))
            .filter(|&t| t >= lo && t <= hi)
            .collect();
        if ticks.len() >= 4 {
            return ticks;
        }
    }
    // Round linear steps: 1, 2 or 5 × 10^k, about five of them.
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

const PANEL: (u32, u32) = (640, 400);

/// Draws every curve in its own panel (two per row) and writes the PNG.
pub fn plot(curves: &[Curve], out: &Path) -> Result<()> {
    let curves: Vec<&Curve> = curves.iter().filter(|c| !c.rows.is_empty()).collect();
    if curves.is_empty() {
        bail!("no logged steps to plot");
    }
    ensure_font()?;
    let cols = curves.len().min(2);
    let rows = curves.len().div_ceil(cols);
    let (w, h) = (PANEL.0 * cols as u32, PANEL.1 * rows as u32);
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("plot: {e}"))?;
        for (area, c) in root.split_evenly((rows, cols)).iter().zip(&curves) {
            draw_panel(area, c).map_err(|e| anyhow!("plot {} {}: {e}", c.label, c.stage))?;
        }
        root.present().map_err(|e| anyhow!("plot: {e}"))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| anyhow!("plot buffer has the wrong size"))?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    img.save(out).with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    c: &Curve,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let first = c.rows.first().map_or(0, |r| r.step) as f64;
    let last = c.rows.last().map_or(1, |r| r.step) as f64;
    let values = c
        .rows
        .iter()
        .flat_map(|r| std::iter::once(r.loss).chain(r.val_loss))
        .filter(|v| v.is_finite() && *v > 0.0);
    let (lo, hi) = values.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo <= hi { (lo * 0.9, hi * 1.1) } else { (1e-3, 1.0) };
    let name =
        if c.label == c.stage { c.label.clone() } else { format!("{} ({})", c.label, c.stage) };
    let title = format!("{name}: {} steps, {:.2} h", c.rows.len(), c.hours());
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(
            first..last.max(first + 1.0),
            (lo..hi).log_scale().with_key_points(log_ticks(lo, hi)),
        )?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("loss (log scale)")
        .label_style(("sans-serif", 13))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| significant(*y))
        .y_labels(12)
        .light_line_style(WHITE)
        .draw()?;
    let raw = RGBColor(170, 195, 235);
    chart
        .draw_series(LineSeries::new(c.rows.iter().map(|r| (r.step as f64, r.loss.max(lo))), raw))?
        .label("train loss")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], raw));
    chart
        .draw_series(LineSeries::new(smoothed(&c.rows), BLUE.stroke_width(2)))?
        .label("train loss, moving median")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    let val: Vec<(f64, f64)> =
        c.rows.iter().filter_map(|r| r.val_loss.map(|v| (r.step as f64, v.max(lo)))).collect();
    if !val.is_empty() {
        chart.draw_series(LineSeries::new(val.clone(), RED.stroke_width(2)))?;
        chart
            .draw_series(val.iter().map(|&p| Circle::new(p, 4, RED.filled())))?
            .label("validation loss")
            .legend(|(x, y)| Circle::new((x + 10, y), 4, RED.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOG: &str = "\
base,1,16,3.0,emd_1024=200,reg=0.03,loss=200.03
base,2,32,3.0,emd_1024=190,reg=0.03,loss=190.03
base,3,48,3.0,emd_1024=185,reg=0.03,loss=185.03
base,2,32,3.5,emd_1024=191,reg=0.03,loss=191.03
base,3,48,3.5,emd_1024=186,reg=0.03,loss=186.03,val_emd_1024=180,val_reg=0.03,val_loss=180.03
dense0,1,64,1.0,cd_4096=0.2,loss=0.2
";

    #[test]
    fn log_axis_ticks_label_narrow_and_wide_ranges() {
        // EMD 150–250: less than a decade, plotters' own points (powers of ten) label nothing.
        let t = log_ticks(150.0, 250.0);
        assert!(t.len() >= 4, "{t:?}");
        assert!(t.iter().all(|&v| (150.0..=250.0).contains(&v)));
        assert!(t.windows(2).all(|w| w[0] < w[1]));
        // Several decades: the coarse 1-2-5 set.
        assert_eq!(log_ticks(0.009, 1.1), vec![0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]);
        // Very narrow: round linear steps.
        let t = log_ticks(176.0, 184.0);
        assert!(t.len() >= 4 && t.iter().all(|&v| (176.0..=184.0).contains(&v)), "{t:?}");
        assert!(log_ticks(0.0, 1.0).is_empty());
    }

    #[test]
    fn parses_stages_and_keeps_the_resumed_steps() {
        let c = parse_log("run", LOG).expect("parse");
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].stage, "base");
        let steps: Vec<u64> = c[0].rows.iter().map(|r| r.step).collect();
        assert_eq!(steps, [1, 2, 3]);
        assert_eq!(c[0].rows[1].loss, 191.03);
        assert_eq!(c[0].rows[2].val_loss, Some(180.03));
        assert!((c[0].hours() - 10.0 / 3600.0).abs() < 1e-12);
        assert_eq!(c[1].rows, [Row { step: 1, step_secs: 1.0, loss: 0.2, val_loss: None }]);
    }

    #[test]
    fn the_smoothed_curve_does_not_carry_a_first_outlier() {
        // A run from scratch: one huge first loss, then a flat 0.01 with noise.
        let rows: Vec<Row> = (1..=1000u64)
            .map(|step| Row {
                step,
                step_secs: 1.0,
                loss: if step == 1 { 3.6 } else { 0.01 + 0.002 * ((step % 3) as f64 - 1.0) },
                val_loss: None,
            })
            .collect();
        let s = smoothed(&rows);
        assert_eq!(s.len(), rows.len());
        assert_eq!(s[0], (1.0, 3.6));
        // From the third step on the median ignores the outlier; an exponential average
        // with this window (20 steps) would still read 3.6·e^(−i/10.5) above it.
        assert!(s[2..].iter().all(|&(_, v)| (0.008..=0.012).contains(&v)), "{:?}", &s[..30]);
        assert!(s[100..].iter().all(|&(_, v)| v == 0.01), "window of 20 holds each residue");
    }

    #[test]
    fn axis_labels_have_three_significant_digits() {
        assert_eq!(significant(0.30000000000000004), "0.3");
        assert_eq!(significant(0.0123456), "0.0123");
        assert_eq!(significant(187.5), "188");
        assert_eq!(significant(1000.0), "1000");
        assert_eq!(significant(2.5), "2.5");
    }

    #[test]
    fn a_line_without_a_loss_is_an_error_naming_the_line() {
        let e = parse_log("run", "base,1,16,3.0,emd_1024=200\n").expect_err("no loss");
        assert!(e.to_string().contains("line 1"), "{e}");
        assert!(parse_log("run", "base,x,16,3.0,loss=1\n").is_err());
    }

    #[test]
    fn plots_one_panel_per_stage() {
        let dir = std::env::temp_dir().join(format!("densepcr-curves-{}", std::process::id()));
        let out = dir.join("curves.png");
        let mut text = String::new();
        for s in 1..=300u32 {
            let loss = 200.0 * (-f64::from(s) / 200.0).exp() + f64::from(s % 7);
            text.push_str(&format!("base,{s},{},3.0,loss={loss}", s * 16));
            if s % 100 == 0 {
                text.push_str(&format!(",val_loss={}", loss * 0.95));
            }
            text.push('\n');
        }
        text.push_str("dense0,1,16,1.0,loss=0.3\ndense0,2,32,1.0,loss=0.1\n");
        plot(&parse_log("run", &text).expect("parse"), &out).expect("plot");
        let img = image::open(&out).expect("png").into_rgb8();
        assert_eq!(img.dimensions(), (2 * PANEL.0, PANEL.1));
        // Both panels hold drawn pixels in the moving-median blue and the validation red.
        for x0 in [0, PANEL.0] {
            let count = |want: [u8; 3]| {
                (x0..x0 + PANEL.0)
                    .flat_map(|x| (0..PANEL.1).map(move |y| (x, y)))
                    .filter(|&(x, y)| img.get_pixel(x, y).0 == want)
                    .count()
            };
            assert!(count([0, 0, 255]) > 50, "panel at {x0}: no curve");
            if x0 == 0 {
                assert!(count([255, 0, 0]) > 20, "no validation points");
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}

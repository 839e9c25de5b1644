//! The training loop: it learns, and a run split by `--resume` retraces an unbroken run.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use densepcr_model::net::{Config, DensePcr};
use densepcr_model::train::{AdamConfig, Batch, BatchSource, Stage, TrainOptions, train};

/// Item i: an image whose brightness encodes an ellipsoid's x-radius, and that ellipsoid.
struct Synthetic {
    pos: u64,
}

impl Synthetic {
    fn item(i: u64) -> (Vec<f32>, Vec<Vec<f32>>) {
        let a = 0.2 + 0.3 * ((i * 7919) % 5) as f32 / 4.0;
        let img = vec![50.0 + 400.0 * (a - 0.2); 128 * 128 * 3];
        let levels = [1024usize, 4096, 16384]
            .iter()
            .map(|&n| {
                (0..n)
                    .flat_map(|k| {
                        let (u, v) = ((k as f32 * 0.618_034).fract(), (k as f32 + 0.5) / n as f32);
                        let (t, p) = (u * std::f32::consts::TAU, (1.0 - 2.0 * v).acos());
                        [a * p.sin() * t.cos(), 0.3 * p.cos(), 0.2 * p.sin() * t.sin()]
                    })
                    .collect()
            })
            .collect();
        (img, levels)
    }
}

impl BatchSource for Synthetic {
    fn next_batch(&mut self, batch: usize) -> candle_core::Result<Batch> {
        let items: Vec<_> = (0..batch as u64).map(|k| Self::item(self.pos + k)).collect();
        self.pos += batch as u64;
        let images: Vec<f32> = items.iter().flat_map(|(im, _)| im.iter().copied()).collect();
        let images = Tensor::from_vec(images, (batch, 128, 128, 3), &Device::Cpu)?;
        let gt = (0..3)
            .map(|l| {
                let v: Vec<f32> = items.iter().flat_map(|(_, g)| g[l].iter().copied()).collect();
                let n = v.len() / batch / 3;
                Tensor::from_vec(v, (batch, n, 3), &Device::Cpu)
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Batch { images, gt })
    }
    fn position(&self) -> u64 {
        self.pos
    }
    fn seek(&mut self, position: u64) -> candle_core::Result<()> {
        self.pos = position;
        Ok(())
    }
}

fn fresh(seed: u64) -> (DensePcr, VarMap) {
    // Identical initial weights for both runs: set every variable from a formula.
    let vm = VarMap::new();
    let model = DensePcr::new(
        &Config::paper_div(8),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .expect("model");
    let data = vm.data().lock().expect("lock");
    let mut names: Vec<_> = data.keys().cloned().collect();
    names.sort();
    for (j, name) in names.iter().enumerate() {
        let var = &data[name];
        let n = var.elem_count();
        let fan_in = var.dims().iter().rev().skip(1).product::<usize>().max(1) as f32;
        let v: Vec<f32> = (0..n)
            .map(|i| {
                (((i as u64 * 2654435761 + j as u64 * 97 + seed) % 1000) as f32 / 1000.0 - 0.5)
                    / fan_in.sqrt()
            })
            .collect();
        var.set(&Tensor::from_vec(v, var.dims(), &Device::Cpu).expect("t")).expect("set");
    }
    drop(data);
    (model, vm)
}

fn opts(stage: Stage, steps: u64, path: &std::path::Path) -> TrainOptions {
    TrainOptions {
        stage,
        batch: 2,
        max_steps: steps,
        max_time: None,
        checkpoint_every: Duration::from_secs(3600),
        state_path: path.to_owned(),
        adam: AdamConfig { lr: 1e-3, ..AdamConfig::default() },
        validate_every: None,
        validation_batches: 1,
        stop: None,
        snapshot_dir: None,
    }
}

fn weights(vm: &VarMap) -> Vec<f32> {
    let data = vm.data().lock().expect("lock");
    let mut names: Vec<_> = data.keys().cloned().collect();
    names.sort();
    names
        .iter()
        .flat_map(|n| {
            data[n].as_tensor().flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("v")
        })
        .collect()
}

#[test]
fn resumed_run_retraces_an_unbroken_run() {
    let dir = std::env::temp_dir().join(format!("densepcr-train-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    for stage in [Stage::Base, Stage::Dense(0)] {
        let (a, vm_a) = fresh(1);
        let path_a = dir.join(format!("a-{stage}.safetensors"));
        train(&a, &vm_a, &mut Synthetic { pos: 0 }, &opts(stage, 4, &path_a), |_| {})
            .expect("unbroken");

        let path_b = dir.join(format!("b-{stage}.safetensors"));
        let (b, vm_b) = fresh(1);
        let meta = train(&b, &vm_b, &mut Synthetic { pos: 0 }, &opts(stage, 2, &path_b), |_| {})
            .expect("first half");
        assert_eq!((meta.step, meta.data_position), (2, 4));
        // A new process: fresh weights (different!), state from disk.
        let (c, vm_c) = fresh(99);
        let meta = train(&c, &vm_c, &mut Synthetic { pos: 0 }, &opts(stage, 4, &path_b), |_| {})
            .expect("resumed");
        assert_eq!((meta.step, meta.images_seen), (4, 8));
        let (wa, wc) = (weights(&vm_a), weights(&vm_c));
        let max = wa.iter().zip(&wc).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(max <= 1e-6, "{stage}: resumed weights differ by {max}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_stop_request_ends_after_the_step_and_resumes_exactly() {
    // The stop flag (what `densepcr train` sets on SIGINT) ends the run after the step in
    // progress with the state saved: resuming retraces the unbroken run.
    let dir = std::env::temp_dir().join(format!("densepcr-train-stop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let (a, vm_a) = fresh(1);
    train(
        &a,
        &vm_a,
        &mut Synthetic { pos: 0 },
        &opts(Stage::Base, 4, &dir.join("a.safetensors")),
        |_| {},
    )
    .expect("unbroken");
    let path = dir.join("b.safetensors");
    let flag = Arc::new(AtomicBool::new(false));
    let (b, vm_b) = fresh(1);
    let stopping = TrainOptions { stop: Some(flag.clone()), ..opts(Stage::Base, 4, &path) };
    let meta = train(&b, &vm_b, &mut Synthetic { pos: 0 }, &stopping, |r| {
        if r.step == 1 {
            flag.store(true, Ordering::SeqCst);
        }
    })
    .expect("stopped run");
    assert_eq!(meta.step, 1, "ran past the stop request");
    assert!(path.exists(), "no state saved on stop");
    let (c, vm_c) = fresh(99);
    let meta = train(&c, &vm_c, &mut Synthetic { pos: 0 }, &opts(Stage::Base, 4, &path), |_| {})
        .expect("resumed");
    assert_eq!(meta.step, 4);
    let max =
        weights(&vm_a).iter().zip(&weights(&vm_c)).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    assert!(max <= 1e-6, "resumed after a stop, weights differ by {max}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn stages_lower_their_loss() {
    let dir = std::env::temp_dir().join(format!("densepcr-train-test2-{}", std::process::id()));
    for stage in [Stage::Base, Stage::Dense(0)] {
        let (m, vm) = fresh(3);
        let mut losses = Vec::new();
        let path = dir.join(format!("{stage}.safetensors"));
        train(&m, &vm, &mut Synthetic { pos: 0 }, &opts(stage, 12, &path), |r| {
            losses.push(r.parts.iter().find(|p| p.0 == "loss").map_or(f32::NAN, |p| p.1));
        })
        .expect("train");
        let (first, last) = (losses[0], losses[losses.len() - 1]);
        assert!(last < 0.7 * first, "{stage}: {first} → {last} ({losses:?})");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn validation_passes_see_the_same_items_and_report_every_k_steps() {
    let dir = std::env::temp_dir().join(format!("densepcr-train-test3-{}", std::process::id()));
    let (m, vm) = fresh(5);
    let mut o = opts(Stage::Base, 4, &dir.join("v.safetensors"));
    o.validate_every = Some(2);
    let mut val = Synthetic { pos: 1000 };
    let mut seen = Vec::new();
    densepcr_model::train::train_with_validation(
        &m,
        &vm,
        &mut Synthetic { pos: 0 },
        Some(&mut val),
        &o,
        |r| {
            seen.push((r.step, r.validation.clone()));
        },
    )
    .expect("train");
    let steps: Vec<u64> = seen.iter().filter(|(_, v)| v.is_some()).map(|(s, _)| *s).collect();
    assert_eq!(steps, vec![2, 4]);
    let v2 = seen[1].1.clone().expect("val at 2");
    assert!(v2.iter().any(|(k, v)| k == "loss" && v.is_finite()));
    // The validation source is rewound each pass: evaluating twice gives the same value.
    let a = densepcr_model::train::validate(&m, Stage::Base, &mut val, 2, 1).expect("val");
    let b = densepcr_model::train::validate(&m, Stage::Base, &mut val, 2, 1).expect("val");
    assert_eq!(a, b);
    std::fs::remove_dir_all(&dir).ok();
}

/// Regression: moments built from gradients that carry an op graph chained every past step's
/// graph (RSS grew ~1 GB a step at batch 32 until the OOM killer stopped the first real run).
#[test]
fn adam_moments_hold_no_graph() {
    let (m, vm) = fresh(7);
    let vars = densepcr_model::train::trained_vars(&vm, Stage::Base);
    let mut adam =
        densepcr_model::train::Adam::new(vars.clone(), AdamConfig::default()).expect("adam");
    for _ in 0..2 {
        let batch = Synthetic { pos: 0 }.next_batch(2).expect("batch");
        let (loss, _) =
            densepcr_model::train::stage_loss(&m, Stage::Base, &batch, &vars).expect("loss");
        adam.step(&loss.backward().expect("grads")).expect("step");
    }
    for (name, t) in adam.state() {
        assert!(!t.track_op(), "{name} keeps an op graph alive");
    }
}

/// The in-place Adam against the textbook update (Kingma & Ba, with TF's ε placement and the
/// bias correction folded into the step size), computed in f64 on its own.
#[test]
fn adam_matches_the_textbook_update() {
    use candle_core::{Device, Tensor, Var};
    let n = 300_000; // several parallel chunks
    let w0: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32 - 50.0) / 40.0).collect();
    let w = Var::from_vec(w0.clone(), n, &Device::Cpu).expect("var");
    let cfg = AdamConfig { lr: 1e-2, ..AdamConfig::default() };
    let mut adam =
        densepcr_model::train::Adam::new(vec![("w".into(), w.clone())], cfg).expect("adam");
    let (mut rw, mut rm, mut rv) =
        (w0.iter().map(|&x| f64::from(x)).collect::<Vec<_>>(), vec![0f64; n], vec![0f64; n]);
    for t in 1..=5u32 {
        // loss = Σ w·c + Σ w²/2 → g = c + w
        let c: Vec<f32> =
            (0..n).map(|i| (((i as u32 * 13 + t * 7) % 17) as f32 - 8.0) / 5.0).collect();
        let ct = Tensor::from_vec(c.clone(), n, &Device::Cpu).expect("c");
        let loss = (w.as_tensor() * &ct)
            .and_then(|a| a.sum_all())
            .and_then(|a| a.add(&w.as_tensor().sqr()?.sum_all()?.affine(0.5, 0.0)?))
            .expect("loss");
        adam.step(&loss.backward().expect("grads")).expect("step");
        let (b1, b2) = (cfg.beta1, cfg.beta2);
        let lr_t = cfg.lr * (1.0 - b2.powi(t as i32)).sqrt() / (1.0 - b1.powi(t as i32));
        for i in 0..n {
            let g = f64::from(c[i]) + rw[i];
            rm[i] = b1 * rm[i] + (1.0 - b1) * g;
            rv[i] = b2 * rv[i] + (1.0 - b2) * g * g;
            rw[i] -= lr_t * rm[i] / (rv[i].sqrt() + cfg.eps);
        }
    }
    let got: Vec<f32> = w.as_tensor().to_vec1().expect("w");
    let worst = got.iter().zip(&rw).map(|(a, b)| (f64::from(*a) - b).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-5, "max deviation from the textbook update: {worst}");
    // The moments handed out for a checkpoint are copies: a later step leaves them as they were.
    let state = adam.state();
    let (name, m) = &state[0];
    assert_eq!(name, "adam.m.w");
    let saved: Vec<f32> = m.to_vec1().expect("m");
    let loss = w.as_tensor().sqr().and_then(|a| a.sum_all()).expect("loss");
    adam.step(&loss.backward().expect("grads")).expect("step");
    assert_eq!(saved, m.to_vec1::<f32>().expect("m after"), "a step changed a saved moment");
    assert_ne!(
        saved,
        adam.state()[0].1.to_vec1::<f32>().expect("m now"),
        "the step did not move the moment"
    );
}

#[test]
fn snapshots_are_kept_and_their_average_is_the_mean_of_their_weights() {
    // A run with `snapshot_dir` and a checkpoint at every step keeps one snapshot per step; the
    // last equals the weights the run ends with, and `average` of a state and two snapshots is
    // their element-wise mean, computed here independently from the varmaps' own numbers.
    use densepcr_model::train::average::{self, AVERAGE_COUNT_KEY, AVERAGE_STEPS_KEY};
    use densepcr_model::train::state::snapshot_path;
    let dir = std::env::temp_dir().join(format!("densepcr-train-snap-{}", std::process::id()));
    let snaps = dir.join("snaps");
    let (m, vm) = fresh(11);
    let mut o = opts(Stage::Base, 3, &dir.join("s.safetensors"));
    o.checkpoint_every = Duration::ZERO;
    o.snapshot_dir = Some(snaps.clone());
    let mut after_step = Vec::new();
    train(&m, &vm, &mut Synthetic { pos: 0 }, &o, |_| {}).expect("train");
    for step in 1..=3 {
        let path = snapshot_path(&snaps, Stage::Base, step);
        assert!(path.exists(), "no snapshot {}", path.display());
        after_step.push(average::load_snapshot(&path).expect("snapshot"));
    }
    assert_eq!(after_step[2].step(), Some(3));
    let flat = |s: &average::Snapshot| -> Vec<f32> {
        let mut names: Vec<_> = s.tensors.keys().cloned().collect();
        names.sort();
        names
            .iter()
            .flat_map(|n| s.tensors[n].flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("v"))
            .collect()
    };
    assert_eq!(flat(&after_step[2]), weights(&vm), "the last snapshot is not the final weights");
    // The state file reads as a snapshot too (its Adam moments are left out).
    let state = average::load_snapshot(&dir.join("s.safetensors")).expect("state");
    assert_eq!(flat(&state), weights(&vm));
    assert_eq!(state.step(), Some(3));
    assert_ne!(flat(&after_step[0]), flat(&after_step[1]), "the steps did not move the weights");

    let mean =
        average::average(&[after_step[0].clone(), after_step[1].clone(), state]).expect("average");
    let (a, b, c) = (flat(&after_step[0]), flat(&after_step[1]), weights(&vm));
    let got = flat(&mean);
    let worst =
        (0..a.len()).map(|i| (got[i] - (a[i] + b[i] + c[i]) / 3.0).abs()).fold(0f32, f32::max);
    assert!(worst <= 1e-6, "mean off by {worst}");
    assert_eq!(mean.provenance[AVERAGE_COUNT_KEY], "3");
    assert_eq!(mean.provenance[AVERAGE_STEPS_KEY], "1,2,3");
    assert_eq!(mean.step(), Some(3), "the average takes the latest snapshot's provenance");

    // Written as a release checkpoint, it loads as one, with its provenance.
    let out = dir.join("mean.safetensors");
    average::save(&mean, densepcr_model::net::checkpoint::StoredDtype::F32, &out).expect("save");
    let ck = densepcr_model::net::checkpoint::Checkpoint::load(&out, None).expect("load");
    assert_eq!(ck.metadata[AVERAGE_STEPS_KEY], "1,2,3");
    assert_eq!(flat(&average::load_snapshot(&out).expect("reload")), got);

    // One of another config is refused, and so is nothing at all.
    let (_, other) = {
        let vm = VarMap::new();
        let m = DensePcr::new(
            &Config::paper_div(16),
            VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
        )
        .expect("model");
        (m, vm)
    };
    let other_path = dir.join("other.safetensors");
    densepcr_model::net::checkpoint::save(
        &other,
        &Config::paper_div(16),
        &Default::default(),
        densepcr_model::net::checkpoint::StoredDtype::F16,
        &other_path,
    )
    .expect("save other");
    let other = average::load_snapshot(&other_path).expect("other");
    let err = average::average(&[mean, other]).expect_err("mixed configs averaged");
    assert!(err.to_string().contains("only snapshots of one configuration"), "{err}");
    assert!(matches!(average::average(&[]), Err(average::AverageError::Empty)));
    // A file that is neither is an error naming it, not a panic.
    let junk = dir.join("junk.safetensors");
    std::fs::write(&junk, b"not a safetensors file").expect("junk");
    let err = average::load_snapshot(&junk).expect_err("junk read");
    assert!(err.to_string().contains("junk.safetensors"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

//! The networks: parameter counts, shapes per level, the 65536 level, checkpoints and their
//! errors, and a finite-difference check of a dense stage.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use std::collections::BTreeMap;

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use densepcr_model::net::checkpoint::{self, Checkpoint, CheckpointError, StoredDtype};
use densepcr_model::net::{Config, DensePcr, ParamCounts};

#[test]
fn parameter_counts_are_exact() {
    let p = ParamCounts::of(&Config::paper());
    assert_eq!(p.convs, 16_760_544);
    assert_eq!(p.latent_fc, 4_194_816);
    assert_eq!(p.decoder, 986_624);
    assert_eq!(p.dense, vec![43_491, 43_491]);
    assert_eq!(p.total, 22_028_966);
    assert_eq!(p.without_convs(), 5_268_422);
    assert_eq!(ParamCounts::of(&Config::psgn_fc()).total, 33_784_544);
    assert_eq!(ParamCounts::of(&Config::psgn_fc()).decoder, 12_829_184);
    assert_eq!(ParamCounts::of(&Config::paper_literal()).total, 22_028_966);
}

#[test]
fn counts_agree_with_the_variables_built() {
    for cfg in [Config::paper(), Config::psgn_fc(), Config::paper_div(8)] {
        let shapes = checkpoint::expected_tensors(&cfg).expect("shapes");
        let n: usize = shapes.values().map(|s| s.iter().product::<usize>()).sum();
        assert_eq!(n, ParamCounts::of(&cfg).total, "{}", cfg.name);
    }
}

#[test]
fn presets_by_name() {
    for name in Config::PRESETS {
        let cfg = Config::preset(name).unwrap_or_else(|| panic!("preset {name}"));
        assert_eq!(cfg.name, name);
    }
    assert!(Config::preset("paper-div0").is_none());
    assert!(Config::preset("nope").is_none());
    assert_eq!(Config::paper().levels(), vec![1024, 4096, 16384]);
    assert_eq!(Config::psgn_fc().levels(), vec![16384]);
    assert_eq!(Config::paper().feature_side(), 4);
    assert_eq!(Config::paper().flat_features(), 8192);
}

fn tiny_model(cfg: &Config) -> (DensePcr, VarMap) {
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    (DensePcr::new(cfg, vb).expect("model"), vm)
}

fn image(b: usize) -> Tensor {
    Tensor::arange(0f32, (b * 128 * 128 * 3) as f32, &Device::Cpu)
        .and_then(|t| t.affine(1.0 / 97.0, 0.0))
        .and_then(|t| t.sin())
        .and_then(|t| t.affine(127.0, 128.0))
        .and_then(|t| t.reshape((b, 128, 128, 3)))
        .expect("image")
}

#[test]
fn levels_have_their_shapes_and_a_65536_level_is_one_config_change() {
    let cfg = Config::paper_div(8).with_extra_stage(0.025);
    assert_eq!(cfg.levels(), vec![1024, 4096, 16384, 65536]);
    let (model, _vm) = tiny_model(&cfg);
    let levels = model.forward_levels(&image(1)).expect("forward");
    let dims: Vec<Vec<usize>> = levels.iter().map(|t| t.dims().to_vec()).collect();
    assert_eq!(
        dims,
        vec![vec![1, 1024, 3], vec![1, 4096, 3], vec![1, 16384, 3], vec![1, 65536, 3]]
    );
    // Level-by-level API gives the same clouds as forward.
    let z = model.encode(&image(1)).expect("z");
    let c = model.coarse(&z).expect("coarse");
    let d1 = model.densify(0, &c).expect("densify");
    let diff: f32 = d1
        .sub(&levels[1])
        .and_then(|d| d.abs())
        .and_then(|d| d.max_all())
        .and_then(|d| d.to_scalar())
        .expect("diff");
    assert_eq!(diff, 0.0);
    assert!(model.densify(5, &c).is_err());
}

fn rel_diff(a: &Tensor, b: &Tensor) -> f32 {
    let diff: f32 = a
        .sub(b)
        .and_then(|d| d.abs())
        .and_then(|d| d.max_all())
        .and_then(|d| d.to_scalar())
        .expect("d");
    let scale: f32 = b.abs().and_then(|d| d.max_all()).and_then(|d| d.to_scalar()).expect("s");
    diff / scale.max(1e-6)
}

#[test]
fn batch_items_are_independent() {
    // GEMM blocking differs with the row count, so this allows float reassociation (≤ 1e-4
    // relative), not leakage between items. Each level is compared on identical inputs: a
    // point at distance ≈ r could otherwise flip ball membership on a 1-ulp change.
    let (model, _vm) = tiny_model(&Config::paper_div(8));
    let imgs = image(2);
    let c2 = model.coarse(&model.encode(&imgs).expect("z2")).expect("c2");
    let c1 =
        model.coarse(&model.encode(&imgs.narrow(0, 1, 1).expect("n")).expect("z1")).expect("c1");
    let r = rel_diff(&c2.narrow(0, 1, 1).expect("n"), &c1);
    assert!(r <= 1e-4, "coarse level leaks: {r}");
    let d2 = model.densify(0, &c2).expect("d2");
    let d1 = model.densify(0, &c2.narrow(0, 1, 1).expect("n")).expect("d1");
    let r = rel_diff(&d2.narrow(0, 1, 1).expect("n"), &d1);
    assert!(r <= 1e-4, "dense level leaks: {r}");
}

/// A dense stage with `vm`'s values as constants, as a checkpoint loads them for inference.
fn constant_stage(cfg: &Config, vm: &VarMap) -> densepcr_model::net::dense::DenseStage {
    let tensors = vm
        .data()
        .lock()
        .expect("lock")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect();
    let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
    densepcr_model::net::dense::DenseStage::new(cfg, &cfg.dense[0], vb.pp("dense.0"))
        .expect("stage")
}

/// Clouds that exercise the fused path's edges: a ragged last block of centres (1000 is 15
/// blocks of 64 and 40), three batch items, a dense cluster with duplicated points (full
/// balls), isolated points (groups of one, padded) and a uniform part.
fn awkward_clouds(b: usize, n: usize) -> Tensor {
    let mut v = Vec::with_capacity(b * n * 3);
    for bi in 0..b {
        for i in 0..n {
            let h = |s: u32| {
                ((((bi * n + i) as u32).wrapping_mul(2654435761).wrapping_add(s)) >> 8) as f32
                    / (1u32 << 24) as f32
                    - 0.5
            };
            let p = match i % 5 {
                0 => [0.01 * h(1), 0.01 * h(2), 0.01 * h(3)],
                1 if i % 2 == 0 => [0.1, 0.2, 0.3],
                2 => [3.0 * h(4), 3.0 * h(5), 3.0 * h(6)],
                _ => [h(7), h(8), h(9)],
            };
            v.extend_from_slice(&p);
        }
    }
    Tensor::from_vec(v, (b, n, 3), &Device::Cpu).expect("clouds")
}

#[test]
fn fused_dense_inference_matches_the_tensor_path() {
    use densepcr_model::net::CentreOrder::{Aligned, Fps};
    for (order, residual) in [(Aligned, false), (Fps, false), (Aligned, true)] {
        let cfg = Config { centre_order: order, residual, ..Config::paper_div(8) };
        let (_model, vm) = tiny_model(&cfg);
        let stage = constant_stage(&cfg, &vm);
        for (b, n) in [(3, 1000), (1, 64), (2, 7)] {
            let pts = awkward_clouds(b, n);
            let groups = stage.groups(&pts).expect("groups");
            let fused = stage.forward_with(&pts, &groups).expect("fused");
            let reference = stage.forward_autograd(&pts, &groups).expect("tensor path");
            assert_eq!(fused.dims(), &[b, 4 * n, 3]);
            let r = rel_diff(&fused, &reference);
            assert!(
                r <= 1e-5,
                "{order:?} residual {residual} B={b} N={n}: fused vs tensor path {r}"
            );
        }
    }
}

/// The residual stage is the plain stage's output plus each copy's input point: the same
/// weights give outputs that differ by exactly the repeated input.
#[test]
fn residual_stage_adds_the_input_point_to_every_copy() {
    let plain_cfg = Config::paper_div(8);
    let (_model, vm) = tiny_model(&plain_cfg);
    let plain = constant_stage(&plain_cfg, &vm);
    let residual = constant_stage(&Config { residual: true, ..plain_cfg.clone() }, &vm);
    let pts = awkward_clouds(2, 50);
    let groups = plain.groups(&pts).expect("groups");
    let a: Vec<f32> = plain
        .forward_with(&pts, &groups)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1())
        .expect("plain");
    let b: Vec<f32> = residual
        .forward_with(&pts, &groups)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1())
        .expect("res");
    let p: Vec<f32> = pts.flatten_all().and_then(|t| t.to_vec1()).expect("pts");
    for (j, (a, b)) in a.chunks_exact(3).zip(b.chunks_exact(3)).enumerate() {
        let i = j / 4; // copy j of point i = j / 4 (within the batch-major flat cloud)
        for t in 0..3 {
            assert!((b[t] - a[t] - p[i * 3 + t]).abs() <= 1e-5, "copy {j} axis {t}");
        }
    }
}

/// The paper encoder with f16-exact constant weights (as the shipped checkpoint loads) runs
/// Winograd for the 3×3 stride-1 layers and f16 kernels for the batch-1 tail (8×8, 4×4, FC);
/// both must give the plain f32 im2col forward. With weights that are not exact f16 the tail
/// keeps f32, and batch 2 exercises the other side of the row limit.
#[test]
fn encoder_inference_paths_match_the_f32_reference() {
    let cfg = Config::paper();
    let (_model, vm) = tiny_model(&cfg);
    for round_to_f16 in [true, false] {
        let tensors = vm
            .data()
            .lock()
            .expect("lock")
            .iter()
            .map(|(k, v)| {
                let t = v.as_tensor().detach();
                (
                    k.clone(),
                    if round_to_f16 {
                        t.to_dtype(DType::F16).and_then(|t| t.to_dtype(DType::F32)).expect("f16")
                    } else {
                        t
                    },
                )
            })
            .collect();
        let enc = densepcr_model::net::encoder::ImageEncoder::new(
            &cfg,
            VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu).pp("encoder"),
        )
        .expect("encoder");
        for b in [1, 2] {
            let img = image(b);
            let reference = enc.forward_reference(&img).expect("reference");
            let fast = enc.forward(&img).expect("inference");
            let r = rel_diff(&fast, &reference);
            assert!(
                r <= 1e-5,
                "f16 weights {round_to_f16}, B={b}: inference paths vs f32 im2col {r}"
            );
        }
    }
}

#[test]
fn psgn_fc_outputs_16384_points() {
    let (model, _vm) = tiny_model(&Config::psgn_fc_div(8));
    assert_eq!(model.forward(&image(1)).expect("forward").dims(), &[1, 16384, 3]);
}

fn saved(cfg: &Config, dtype: StoredDtype) -> (VarMap, std::path::PathBuf, tempdir::Dir) {
    let (_m, vm) = tiny_model(cfg);
    let dir = tempdir::Dir::new();
    let path = dir.0.join("m.safetensors");
    let mut meta = BTreeMap::new();
    meta.insert("densepcr.trained_by".to_owned(), "test".to_owned());
    checkpoint::save(&vm, cfg, &meta, dtype, &path).expect("save");
    (vm, path, dir)
}

mod tempdir {
    pub struct Dir(pub std::path::PathBuf);
    impl Dir {
        pub fn new() -> Self {
            static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
            let n = N.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            let p = std::env::temp_dir()
                .join(format!("densepcr-model-test-{}-{n}", std::process::id()));
            std::fs::create_dir_all(&p).expect("tmp dir");
            Self(p)
        }
    }
    impl Drop for Dir {
        fn drop(&mut self) {
            std::fs::remove_dir_all(&self.0).ok();
        }
    }
}

#[test]
fn checkpoint_round_trip_f32_and_f16() {
    let cfg = Config::paper_div(8);
    for (dtype, tol) in [(StoredDtype::F32, 0.0f32), (StoredDtype::F16, 1e-3)] {
        let (vm, path, _dir) = saved(&cfg, dtype);
        let ck = Checkpoint::load(&path, None).expect("load");
        assert_eq!(ck.config, cfg);
        assert_eq!(ck.metadata.get("densepcr.trained_by").map(String::as_str), Some("test"));
        for (name, var) in vm.data().lock().expect("lock").iter() {
            let t = &ck.tensors[name];
            let d: f32 = t
                .sub(var.as_tensor())
                .and_then(|d| d.abs())
                .and_then(|d| d.max_all())
                .and_then(|d| d.to_scalar())
                .expect("d");
            let scale: f32 = var
                .as_tensor()
                .abs()
                .and_then(|d| d.max_all())
                .and_then(|d| d.to_scalar())
                .expect("s");
            assert!(d <= tol * scale.max(1.0), "{name}: {d}");
        }
        ck.model().expect("model from checkpoint");
    }
}

#[test]
fn checkpoint_errors_name_the_problem() {
    let cfg = Config::paper_div(8);
    let (_vm, path, dir) = saved(&cfg, StoredDtype::F32);
    let bytes = std::fs::read(&path).expect("read");

    // Truncated.
    let err =
        Checkpoint::from_bytes(&bytes[..bytes.len() / 2], &path, None).expect_err("truncated");
    assert!(matches!(err, CheckpointError::NotSafetensors { .. }), "{err}");
    // Not safetensors at all.
    let err = Checkpoint::from_bytes(b"PK\x03\x04 this is a zip", &path, None).expect_err("junk");
    assert!(matches!(err, CheckpointError::NotSafetensors { .. }), "{err}");
    let err = Checkpoint::from_bytes(&[], &path, None).expect_err("empty");
    assert!(matches!(err, CheckpointError::NotSafetensors { .. }), "{err}");
    // Wrong architecture: the div8 weights for the full paper config.
    let err =
        Checkpoint::from_bytes(&bytes, &path, Some(&Config::paper())).expect_err("wrong config");
    assert!(matches!(&err, CheckpointError::Shape { .. }), "{err}");
    // Missing tensors: a PSGN-FC file read as DensePCR.
    let (_v2, psgn, _d2) = saved(&Config::psgn_fc_div(8), StoredDtype::F16);
    let err = Checkpoint::load(&psgn, Some(&Config::paper_div(8))).expect_err("missing");
    assert!(
        matches!(&err, CheckpointError::Shape { .. } | CheckpointError::Missing { .. }),
        "{err}"
    );
    // Extra tensors: a DensePCR file read as PSGN-FC (dense.* is not part of it).
    let err = Checkpoint::from_bytes(&bytes, &path, Some(&Config { dense: vec![], ..cfg.clone() }))
        .expect_err("extra");
    assert!(
        matches!(&err, CheckpointError::Extra { name, .. } if name.starts_with("dense.")),
        "{err}"
    );
    // A missing file.
    let err = Checkpoint::load(&dir.0.join("nope.safetensors"), None).expect_err("missing file");
    assert!(matches!(err, CheckpointError::Io { .. }), "{err}");
    assert!(err.to_string().contains("nope.safetensors"));
}

#[test]
fn checkpoint_without_config_metadata() {
    let vm = VarMap::new();
    let cfg = Config::paper_div(8);
    DensePcr::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
    let dir = tempdir::Dir::new();
    let path = dir.0.join("raw.safetensors");
    vm.save(&path).expect("plain candle save");
    assert!(matches!(Checkpoint::load(&path, None), Err(CheckpointError::NoConfig { .. })));
    Checkpoint::load(&path, Some(&cfg)).expect("loads with an explicit config");
}

/// d(Σ out·probe)/d(input points) of a dense stage by finite differences, in f64.
#[test]
fn dense_stage_finite_difference_gradient() {
    let cfg = Config::paper();
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F64, &Device::Cpu);
    let stage =
        densepcr_model::net::dense::DenseStage::new(&cfg, &cfg.dense[0], vb).expect("stage");
    // Fixed weights of the init's magnitude: candle's CPU RNG cannot be seeded, and a rare random
    // draw put a ReLU kink or a ball boundary within ε of a probed point (a flaky failure). The
    // scale is fixed too (candle's linear bound 1/√fan_in; 0.1 for biases): taking it from the
    // random init still failed about one run in ten.
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut vars: Vec<(String, Var)> =
        vm.data().lock().expect("lock").iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    for (_, var) in vars {
        let bound = match var.dims() {
            [_, fan_in] => 1.0 / (*fan_in as f64).sqrt(),
            _ => 0.1,
        };
        let v: Vec<f64> = (0..var.elem_count())
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * bound
            })
            .collect();
        var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu).expect("t")).expect("set");
    }
    let n = 24;
    let pts: Vec<f64> = (0..n * 3).map(|i| (i as f64 * 0.7).sin() * 0.3).collect();
    let x = Var::from_tensor(&Tensor::from_vec(pts.clone(), (1, n, 3), &Device::Cpu).expect("t"))
        .expect("var");
    let groups = stage.groups(x.as_tensor()).expect("groups");
    let probe = Tensor::arange(0f64, (4 * n * 3) as f64, &Device::Cpu)
        .and_then(|t| t.cos())
        .and_then(|t| t.reshape((1, 4 * n, 3)))
        .expect("p");
    let loss = |t: &Tensor| {
        stage.forward_with(t, &groups).and_then(|y| y.mul(&probe)).and_then(|y| y.sum_all())
    };
    let g = loss(x.as_tensor()).and_then(|l| l.backward()).expect("backward");
    let analytic: Vec<f64> =
        g.get(x.as_tensor()).expect("dx").flatten_all().and_then(|t| t.to_vec1()).expect("v");
    let eps = 1e-6;
    for i in [0usize, 5, 17, 40, 71] {
        let eval = |delta: f64| {
            let mut p = pts.clone();
            p[i] += delta;
            let t = Tensor::from_vec(p, (1, n, 3), &Device::Cpu).expect("t");
            loss(&t).and_then(|l| l.to_scalar::<f64>()).expect("loss")
        };
        let fd = (eval(eps) - eval(-eps)) / (2.0 * eps);
        assert!(
            (fd - analytic[i]).abs() < 1e-5 * fd.abs().max(1.0),
            "x[{i}]: fd {fd} vs analytic {}",
            analytic[i]
        );
    }
}

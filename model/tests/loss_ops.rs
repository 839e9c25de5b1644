//! The batched candle loss ops: values and gradients against the slice implementations and
//! finite differences, and a few optimiser steps that must lower the loss.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use densepcr_model::net::{Config, DensePcr, losses};

fn cloud(b: usize, n: usize, seed: f32) -> Tensor {
    let v: Vec<f32> = (0..b * n * 3).map(|i| (i as f32 * 0.37 + seed).sin() * 0.5).collect();
    Tensor::from_vec(v, (b, n, 3), &Device::Cpu).expect("cloud")
}

fn as_points(t: &Tensor, b: usize) -> Vec<[f32; 3]> {
    let v: Vec<f32> =
        t.narrow(0, b, 1).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1()).expect("v");
    v.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
}

#[test]
fn batched_losses_equal_per_cloud_values() {
    let (a, g) = (cloud(3, 64, 0.1), cloud(3, 80, 1.7));
    let ch: Vec<f32> = losses::chamfer_squared(&a, &g).and_then(|t| t.to_vec1()).expect("chamfer");
    let em: Vec<f32> =
        losses::approx_emd(&a, &cloud(3, 64, 1.7)).and_then(|t| t.to_vec1()).expect("emd");
    for b in 0..3 {
        let want = densepcr_model::loss::chamfer_squared(&as_points(&a, b), &as_points(&g, b))
            .expect("ref");
        assert!(
            (ch[b] - want).abs() <= 1e-6 * want.abs().max(1.0),
            "chamfer[{b}] {} vs {want}",
            ch[b]
        );
        let want = densepcr_model::loss::approxmatch_emd(
            &as_points(&a, b),
            &as_points(&cloud(3, 64, 1.7), b),
        )
        .expect("ref");
        assert!((em[b] - want).abs() <= 1e-5 * want.abs().max(1.0), "emd[{b}] {} vs {want}", em[b]);
    }
}

#[test]
fn gradient_through_the_op_matches_finite_differences() {
    for emd in [false, true] {
        let base = cloud(2, 32, 0.3);
        let g = cloud(2, 32, 2.1);
        let weights = Tensor::new(&[0.7f32, 1.3], &Device::Cpu).expect("w");
        let loss_of = |t: &Tensor| {
            let l = if emd { losses::approx_emd(t, &g) } else { losses::chamfer_squared(t, &g) };
            l.and_then(|l| l.mul(&weights)).and_then(|l| l.sum_all())
        };
        let x = Var::from_tensor(&base).expect("var");
        let grads = loss_of(x.as_tensor()).and_then(|l| l.backward()).expect("backward");
        let analytic: Vec<f32> = grads
            .get(x.as_tensor())
            .expect("dx")
            .flatten_all()
            .and_then(|t| t.to_vec1())
            .expect("v");
        let flat: Vec<f32> = base.flatten_all().and_then(|t| t.to_vec1()).expect("flat");
        let eps = 1e-3f32;
        for i in [0usize, 11, 50, 97, 150, 191] {
            let eval = |d: f32| {
                let mut p = flat.clone();
                p[i] += d;
                let t = Tensor::from_vec(p, (2, 32, 3), &Device::Cpu).expect("t");
                f64::from(loss_of(&t).and_then(|l| l.to_scalar::<f32>()).expect("l"))
            };
            let fd = (eval(eps) - eval(-eps)) / (2.0 * f64::from(eps));
            let tol = if emd { 2e-2 } else { 2e-3 };
            assert!(
                (fd - f64::from(analytic[i])).abs() < tol * fd.abs().max(0.1),
                "emd={emd} x[{i}]: fd {fd} vs {}",
                analytic[i]
            );
        }
    }
}

#[test]
fn a_few_adam_steps_lower_the_stage1_loss() {
    let cfg = Config { dense: vec![], ..Config::paper_div(8) };
    let vm = VarMap::new();
    let model =
        DensePcr::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
    let img = Tensor::rand(0f32, 255.0, (2, 128, 128, 3), &Device::Cpu).expect("img");
    let gt = cloud(2, 1024, 0.9);
    let mut opt = AdamW::new(
        vm.all_vars(),
        ParamsAdamW { lr: 1e-3, weight_decay: 0.0, ..Default::default() },
    )
    .expect("adam");
    let mut first = None;
    let mut last = 0f32;
    for _ in 0..20 {
        let pts = model.coarse(&model.encode(&img).expect("z")).expect("pts");
        let loss = losses::chamfer_squared(&pts, &gt).and_then(|l| l.mean(0)).expect("loss");
        last = loss.to_scalar().expect("scalar");
        first.get_or_insert(last);
        opt.backward_step(&loss).expect("step");
    }
    let first = first.unwrap_or(f32::NAN);
    assert!(last < 0.7 * first, "loss did not drop: {first} → {last}");
}

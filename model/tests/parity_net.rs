//! Parity of the candle network with the PyTorch peer (`shared/torch_ref`) on its fixtures.
//! The fixture weights are torch `state_dict` names in OIHW / (out, in) layouts; they are
//! renamed to our `pp` paths and the conv kernels permuted to HWIO here.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use densepcr_model::net::{CentreOrder, Config, DensePcr, dense::DenseStage};

fn fixture(name: &str) -> HashMap<String, Tensor> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/torch_ref/fixtures")
        .join(name);
    assert!(
        path.exists(),
        "torch_ref fixture {} not found: the repo must be cloned beside shared/",
        path.display()
    );
    candle_core::safetensors::load(&path, &Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Torch name → our name, with conv kernels OIHW → HWIO.
fn rename(fx: &HashMap<String, Tensor>) -> HashMap<String, Tensor> {
    let mut out = HashMap::new();
    for (name, t) in fx {
        let parts: Vec<&str> = name.split('.').collect();
        let (ours, t) = match parts.as_slice() {
            ["encoder", "convs", "layers", i, "conv", p] => {
                let t = if *p == "weight" {
                    t.permute((2, 3, 1, 0)).and_then(|t| t.contiguous()).expect("permute")
                } else {
                    t.clone()
                };
                (format!("encoder.conv.{i}.{p}"), t)
            }
            ["encoder", "fc", p] => (format!("encoder.fc.{p}"), t.clone()),
            ["decoder", "hidden", i, p] => (format!("decoder.fc.{i}.{p}"), t.clone()),
            ["decoder", "out", p] => (format!("decoder.fc.2.{p}"), t.clone()),
            ["dense1", "glob", "lins", i, p] => (format!("dense.0.global.{i}.{p}"), t.clone()),
            ["dense1", "loc", "lins", i, p] => (format!("dense.0.local.{i}.{p}"), t.clone()),
            ["dense1", "dec", "lins", i, p] => (format!("dense.0.decoder.{i}.{p}"), t.clone()),
            _ => continue,
        };
        out.insert(ours, t);
    }
    out
}

/// max |a − b| / max |b|.
fn rel_err(a: &Tensor, b: &Tensor) -> f32 {
    let a: Vec<f32> = a.flatten_all().and_then(|t| t.to_vec1()).expect("a");
    let b: Vec<f32> =
        b.to_dtype(DType::F32).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1()).expect("b");
    assert_eq!(a.len(), b.len(), "sizes differ");
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

fn nchw_to_nhwc(t: &Tensor) -> Tensor {
    t.permute((0, 2, 3, 1)).and_then(|t| t.contiguous()).expect("permute")
}

#[test]
fn parity_encoder_div8() {
    let fx = fixture("encoder_div8.safetensors");
    // Stage 1 only: the fixture has no dense-stage weights.
    let cfg = Config { dense: vec![], ..Config::paper_div(8) };
    let vb = VarBuilder::from_tensors(rename(&fx), DType::F32, &Device::Cpu);
    let model = DensePcr::new(&cfg, vb).expect("model from fixture weights");
    let img = nchw_to_nhwc(&fx["input.image_u8"].to_dtype(DType::F32).expect("f32"));

    // Intermediate activations, layer by layer (fixture names are 1-based).
    let mut xs = img.clone();
    let enc_convs: Vec<_> = {
        let vb = VarBuilder::from_tensors(rename(&fx), DType::F32, &Device::Cpu);
        densepcr_model::net::encoder::ImageEncoder::new(&cfg, vb.pp("encoder"))
            .expect("encoder")
            .convs()
            .to_vec()
    };
    for (i, conv) in enc_convs.iter().enumerate() {
        xs = conv.forward(&xs).expect("conv");
        if let Some(want) = fx.get(&format!("act.conv{:02}", i + 1)) {
            let err = rel_err(&xs, &nchw_to_nhwc(want));
            assert!(err < 2e-5, "conv{:02}: relative error {err}", i + 1);
        }
    }
    let flat = xs.flatten_from(1).expect("flat");
    assert!(rel_err(&flat, &fx["act.flat"]) < 2e-5, "NHWC flatten order");

    let z = model.encode(&img).expect("encode");
    let err = rel_err(&z, &fx["latent"]);
    assert!(err < 2e-5, "latent: relative error {err}");
    let pts = model.coarse(&z).expect("coarse");
    assert_eq!(pts.dims(), &[2, 1024, 3]);
    let err = rel_err(&pts, &fx["points"]);
    assert!(err < 2e-5, "points: relative error {err}");
}

fn dense_stage(order: CentreOrder) -> (DenseStage, HashMap<String, Tensor>) {
    let fx = fixture("dense_stage.safetensors");
    let cfg = Config { centre_order: order, ..Config::paper() };
    let vb = VarBuilder::from_tensors(rename(&fx), DType::F32, &Device::Cpu);
    let stage =
        DenseStage::new(&cfg, &cfg.dense[0], vb.pp("dense.0")).expect("stage from fixture weights");
    (stage, fx)
}

#[test]
fn parity_dense_stage_aligned() {
    let (stage, fx) = dense_stage(CentreOrder::Aligned);
    let pts = &fx["input.points"];
    let groups = stage.groups(pts).expect("groups");
    let idx: Vec<i32> = fx["ball.idx"].flatten_all().and_then(|t| t.to_vec1()).expect("idx");
    let n = 1024;
    let ours: Vec<i32> = groups
        .members
        .iter()
        .enumerate()
        .map(|(j, &m)| m as i32 - ((j / (n * 8)) * n) as i32)
        .collect();
    assert_eq!(ours, idx, "ball query indices");
    let out = stage.forward_with(pts, &groups).expect("forward");
    assert_eq!(out.dims(), &[2, 4096, 3]);
    let err = rel_err(&out, &fx["output"]);
    assert!(err < 2e-5, "dense output: relative error {err}");
}

#[test]
fn parity_dense_stage_literal_fps_order() {
    let (stage, fx) = dense_stage(CentreOrder::Fps);
    let pts = &fx["input.points"];
    let groups = stage.groups(pts).expect("groups");
    let fps: Vec<i32> = fx["fps.idx"].flatten_all().and_then(|t| t.to_vec1()).expect("fps");
    let ours: Vec<i32> = groups
        .centres
        .iter()
        .enumerate()
        .map(|(j, &c)| c as i32 - ((j / 1024) * 1024) as i32)
        .collect();
    assert_eq!(ours, fps, "FPS order");
    let out = stage.forward_with(pts, &groups).expect("forward");
    let err = rel_err(&out, &fx["fps.output"]);
    assert!(err < 2e-5, "literal dense output: relative error {err}");
}

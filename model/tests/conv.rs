//! The im2col NHWC conv against candle's own conv2d (forward and gradients) and against
//! finite differences.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a panic is a failed test

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use densepcr_model::net::conv::{Conv2dSame, ConvGeom, col2im, im2col, same_padding};

fn rand(shape: &[usize], seed: u64) -> Tensor {
    // A small deterministic generator: the test must not depend on candle's RNG.
    let n: usize = shape.iter().product();
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).expect("tensor")
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    a.sub(b)
        .and_then(|d| d.abs())
        .and_then(|d| d.flatten_all())
        .and_then(|d| d.max(0))
        .and_then(|d| d.to_scalar())
        .expect("diff")
}

#[test]
fn tf_same_padding_table() {
    assert_eq!(same_padding(128, 3, 1), (1, 1));
    assert_eq!(same_padding(128, 3, 2), (0, 1));
    assert_eq!(same_padding(8, 5, 2), (1, 2));
    assert_eq!(same_padding(7, 3, 2), (1, 1));
    assert_eq!(same_padding(1, 1, 1), (0, 0));
}

/// Reference: candle's NCHW conv2d on an input padded asymmetrically by hand.
fn reference(
    x_nhwc: &Tensor,
    w_hwio: &Tensor,
    b: &Tensor,
    k: usize,
    s: usize,
    relu: bool,
) -> Tensor {
    let (_, h, w, _) = x_nhwc.dims4().expect("dims");
    let (pt, pb) = same_padding(h, k, s);
    let (pl, pr) = same_padding(w, k, s);
    let x = x_nhwc.permute((0, 3, 1, 2)).expect("nchw");
    let x = x.pad_with_zeros(2, pt, pb).and_then(|x| x.pad_with_zeros(3, pl, pr)).expect("pad");
    let w = w_hwio.permute((3, 2, 0, 1)).and_then(|w| w.contiguous()).expect("oihw");
    let y = x.contiguous().and_then(|x| x.conv2d(&w, 0, s, 1, 1)).expect("conv2d");
    let y = y.broadcast_add(&b.reshape((1, (), 1, 1)).expect("b")).expect("bias");
    let y = if relu { y.relu().expect("relu") } else { y };
    y.permute((0, 2, 3, 1)).and_then(|y| y.contiguous()).expect("nhwc")
}

fn layer(
    c_in: usize,
    c_out: usize,
    k: usize,
    s: usize,
    relu: bool,
    seed: u64,
) -> (Conv2dSame, VarMap) {
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let conv = Conv2dSame::new(c_in, c_out, k, s, relu, vb.clone()).expect("conv");
    // Non-zero bias so the bias path is exercised.
    for (name, var) in vm.data().lock().expect("lock").iter() {
        let t = rand(var.dims(), seed + name.len() as u64);
        var.set(&t).expect("set");
    }
    (conv, vm)
}

#[test]
fn forward_matches_candle_conv2d() {
    for &(h, w, c_in, c_out, k, s) in &[
        (9, 7, 3, 5, 3, 1),
        (8, 8, 4, 6, 3, 2),
        (8, 8, 3, 4, 5, 2),
        (7, 5, 2, 3, 3, 2),
        (4, 4, 6, 2, 1, 1),
    ] {
        let (conv, _vm) = layer(c_in, c_out, k, s, false, 11);
        let x = rand(&[2, h, w, c_in], 3);
        let ours = conv.forward(&x).expect("ours");
        let theirs = reference(&x, conv.weight(), &conv_bias(&_vm), k, s, false);
        assert_eq!(ours.dims(), theirs.dims());
        let d = max_abs_diff(&ours, &theirs);
        assert!(d < 1e-5, "h{h} w{w} k{k} s{s}: max diff {d}");
    }
}

fn conv_bias(vm: &VarMap) -> Tensor {
    vm.data().lock().expect("lock").get("bias").expect("bias var").as_tensor().clone()
}

#[test]
fn gradients_match_candle_autograd() {
    for &(h, w, c_in, c_out, k, s) in &[(9, 7, 3, 4, 3, 1), (8, 6, 4, 5, 3, 2), (8, 8, 3, 2, 5, 2)]
    {
        let (conv, vm) = layer(c_in, c_out, k, s, true, 5);
        let x = Var::from_tensor(&rand(&[2, h, w, c_in], 9)).expect("var");
        let probe = rand(&[2, h.div_ceil(s), w.div_ceil(s), c_out], 13);

        let ours = conv
            .forward(x.as_tensor())
            .and_then(|y| y.mul(&probe))
            .and_then(|y| y.sum_all())
            .expect("ours");
        let g1 = ours.backward().expect("backward");

        let theirs = reference(x.as_tensor(), conv.weight(), &conv_bias(&vm), k, s, true);
        let g2 = theirs
            .mul(&probe)
            .and_then(|y| y.sum_all())
            .and_then(|y| y.backward())
            .expect("backward");

        let data = vm.data().lock().expect("lock");
        for (name, var) in data.iter() {
            let (a, b) = (
                g1.get(var.as_tensor()).expect("ours grad"),
                g2.get(var.as_tensor()).expect("ref grad"),
            );
            let d = max_abs_diff(a, b);
            assert!(d < 1e-4, "d{name} k{k} s{s}: max diff {d}");
        }
        let d = max_abs_diff(
            g1.get(x.as_tensor()).expect("dx"),
            g2.get(x.as_tensor()).expect("dx ref"),
        );
        assert!(d < 1e-4, "dX k{k} s{s}: max diff {d}");
    }
}

/// The fused trained op (hand-written backward) against the same conv left to candle's autograd,
/// with and without ReLU, with a tracked input (inner layer) and an untracked one (the image),
/// through both input-gradient paths (flipped-kernel conv for stride 1 and ≥ 16 input channels,
/// col2im otherwise).
#[test]
fn fused_backward_matches_the_autograd_path() {
    for &(h, w, c_in, c_out, k, s, relu) in &[
        (9usize, 7usize, 3usize, 4usize, 3usize, 1usize, true),
        (7, 6, 16, 4, 5, 1, true),
        (6, 5, 17, 3, 3, 1, false),
        (8, 6, 4, 5, 3, 2, false),
        (8, 8, 3, 2, 5, 2, true),
        (4, 4, 6, 3, 1, 1, false),
    ] {
        let (conv, vm) = layer(c_in, c_out, k, s, relu, 17);
        let probe = rand(&[2, h.div_ceil(s), w.div_ceil(s), c_out], 19);
        for tracked in [true, false] {
            let x0 = rand(&[2, h, w, c_in], 23);
            let x = Var::from_tensor(&x0).expect("var");
            let input = if tracked { x.as_tensor().clone() } else { x0.clone() };
            let y_fused = conv.forward(&input).expect("fused");
            let y_ref = conv.forward_reference(&input).expect("reference");
            assert!(max_abs_diff(&y_fused, &y_ref) < 1e-5, "forward k{k} s{s}");
            let g1 = y_fused
                .mul(&probe)
                .and_then(|y| y.sum_all())
                .and_then(|y| y.backward())
                .expect("fused backward");
            let g2 = y_ref
                .mul(&probe)
                .and_then(|y| y.sum_all())
                .and_then(|y| y.backward())
                .expect("autograd backward");
            for (name, var) in vm.data().lock().expect("lock").iter() {
                let d = max_abs_diff(
                    g1.get(var.as_tensor()).expect("fused grad"),
                    g2.get(var.as_tensor()).expect("ref grad"),
                );
                assert!(d < 1e-4, "d{name} k{k} s{s} relu {relu} tracked {tracked}: max diff {d}");
            }
            if tracked {
                let d = max_abs_diff(
                    g1.get(x.as_tensor()).expect("dx"),
                    g2.get(x.as_tensor()).expect("dx ref"),
                );
                assert!(d < 1e-4, "dX k{k} s{s} relu {relu}: max diff {d}");
            } else {
                assert!(g1.get(x.as_tensor()).is_none(), "an untracked input got a gradient");
            }
        }
    }
}

#[test]
fn col2im_is_the_adjoint_of_im2col() {
    // <im2col(x), c> == <x, col2im(c)> for random x, c: the defining property of the backward.
    let g = ConvGeom::same(2, 7, 6, 3, 3, 2);
    let x: Vec<f32> = rand(&[2 * 7 * 6 * 3], 1).to_vec1().expect("x");
    let c: Vec<f32> = rand(&[g.rows() * g.cols()], 2).to_vec1().expect("c");
    let lhs: f64 = im2col(&g, &x).iter().zip(&c).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum();
    let rhs: f64 = x.iter().zip(col2im(&g, &c)).map(|(a, b)| f64::from(*a) * f64::from(b)).sum();
    assert!((lhs - rhs).abs() < 1e-4 * lhs.abs().max(1.0), "{lhs} vs {rhs}");
}

#[test]
fn finite_difference_weight_gradient() {
    let (conv, vm) = layer(2, 3, 3, 2, false, 21);
    let x = rand(&[1, 6, 6, 2], 4);
    let probe = rand(&[1, 3, 3, 3], 8);
    let loss = |conv: &Conv2dSame| -> f64 {
        f64::from(
            conv.forward(&x)
                .and_then(|y| y.mul(&probe))
                .and_then(|y| y.sum_all())
                .and_then(|y| y.to_scalar::<f32>())
                .expect("loss"),
        )
    };
    let grads = conv
        .forward(&x)
        .and_then(|y| y.mul(&probe))
        .and_then(|y| y.sum_all())
        .and_then(|y| y.backward())
        .expect("grad");
    let data = vm.data().lock().expect("lock");
    let wvar = data.get("weight").expect("weight");
    let analytic: Vec<f32> = grads
        .get(wvar.as_tensor())
        .expect("dw")
        .flatten_all()
        .and_then(|t| t.to_vec1())
        .expect("v");
    let base: Vec<f32> = wvar.as_tensor().flatten_all().and_then(|t| t.to_vec1()).expect("w");
    let eps = 1e-2f32;
    for i in [0usize, 7, 20, 35, 53] {
        let mut plus = base.clone();
        plus[i] += eps;
        wvar.set(&Tensor::from_vec(plus, wvar.dims(), &Device::Cpu).expect("t")).expect("set");
        let lp = loss(&conv);
        let mut minus = base.clone();
        minus[i] -= eps;
        wvar.set(&Tensor::from_vec(minus, wvar.dims(), &Device::Cpu).expect("t")).expect("set");
        let lm = loss(&conv);
        wvar.set(&Tensor::from_vec(base.clone(), wvar.dims(), &Device::Cpu).expect("t"))
            .expect("set");
        let fd = (lp - lm) / (2.0 * f64::from(eps));
        assert!(
            (fd - f64::from(analytic[i])).abs() < 2e-3,
            "w[{i}]: fd {fd} vs analytic {}",
            analytic[i]
        );
    }
}

/// A loaded (constant-weight) 3×3 stride-1 layer at least `WINOGRAD_MIN_CHANNELS` wide runs
/// Winograd at inference; it must give candle's conv2d, on the paper's even maps and an odd one.
#[test]
fn inference_winograd_layers_match_candle_conv2d() {
    use densepcr_model::net::conv::WINOGRAD_MIN_CHANNELS;
    let c = WINOGRAD_MIN_CHANNELS;
    for &(b, h, w, c_in, c_out) in &[(4, 8, 8, c, 2 * c), (2, 16, 16, c, c), (1, 17, 15, c + 3, 5)]
    {
        let (trained, vm) = layer(c_in, c_out, 3, 1, true, 5);
        let tensors = vm
            .data()
            .lock()
            .expect("lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
            .collect();
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        let loaded = Conv2dSame::new(c_in, c_out, 3, 1, true, vb).expect("conv");
        assert!(
            loaded.winograd_suits(&ConvGeom::same(b, h, w, c_in, 3, 1)),
            "{b}×{h}×{w}×{c_in} should run Winograd"
        );
        let x = rand(&[b, h, w, c_in], 9);
        let theirs = reference(&x, trained.weight(), &conv_bias(&vm), 3, 1, true);
        let scale: f32 =
            theirs.abs().and_then(|t| t.max_all()).and_then(|t| t.to_scalar()).expect("scale");
        for run in 0..2 {
            // The second call reuses the cached transformed kernel.
            let d = max_abs_diff(&loaded.forward(&x).expect("winograd"), &theirs);
            assert!(
                d <= 2e-5 * scale.max(1.0),
                "{b}×{h}×{w}×{c_in}→{c_out} (call {run}): max diff {d}, scale {scale}"
            );
        }
        let d = max_abs_diff(&loaded.forward_im2col(&x).expect("im2col"), &theirs);
        assert!(d <= 2e-5 * scale.max(1.0), "im2col reference: {d}");
    }
    // Too few tiles (the 8×8 maps at batch 1), too narrow, strided: im2col.
    let (conv, _vm) = layer(c, c, 3, 1, true, 5);
    assert!(!conv.winograd_suits(&ConvGeom::same(1, 8, 8, c, 3, 1)));
    assert!(!conv.winograd_suits(&ConvGeom::same(1, 64, 64, c - 1, 3, 1)));
    assert!(!conv.winograd_suits(&ConvGeom::same(1, 64, 64, c, 3, 2)));
}

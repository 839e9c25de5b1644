//! Network speed on the CPU, in the layout of `torch_ref/densepcr_ref.py --bench` and
//! `train_step_bench.py`, so the two can be put side by side (BENCHMARKS.md).
//!
//! `cargo bench -p densepcr-model --bench net -- [encoder|pyramid|batch|train|layers|backward|gemm|all] [--reps N] [--batch B]`
//! Each figure is the median of N runs after 2 warm-ups; peak RSS is the process high-water
//! mark over that part (reset through /proc/self/clear_refs).
#![allow(clippy::expect_used, clippy::unwrap_used)] // benchmark and test code: a panic is a failed run

use std::time::Instant;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use densepcr_model::net::{Config, DensePcr, losses};

fn median_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..2 {
        f();
    }
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

fn reset_peak() {
    std::fs::write("/proc/self/clear_refs", "5").ok();
}

fn peak_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn image(b: usize) -> Tensor {
    Tensor::rand(0f32, 255.0, (b, 128, 128, 3), &Device::Cpu).expect("image")
}

/// A sphere shell of radius 0.45, as torch_ref times its dense stages (≈13 neighbours per ball
/// at 4096 points), so ball queries see a trained model's density, not a collapsed cluster.
fn shell(b: usize, n: usize) -> Tensor {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    let mut v = Vec::with_capacity(b * n * 3);
    for _ in 0..b {
        for i in 0..n {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - y * y).sqrt();
            let t = golden * i as f32;
            v.extend_from_slice(&[0.45 * r * t.cos(), 0.45 * y, 0.45 * r * t.sin()]);
        }
    }
    Tensor::from_vec(v, (b, n, 3), &Device::Cpu).expect("shell")
}

fn model(cfg: &Config) -> (DensePcr, VarMap) {
    let vm = VarMap::new();
    let m =
        DensePcr::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
    (m, vm)
}

/// A model with constant weights, as inference loads the shipped f16 checkpoint: values
/// rounded to f16, held as f32.
fn inference_model(cfg: &Config) -> DensePcr {
    let (_, vm) = model(cfg);
    let f16 = |t: &Tensor| {
        t.detach().to_dtype(DType::F16).and_then(|t| t.to_dtype(DType::F32)).expect("f16")
    };
    let tensors = vm
        .data()
        .lock()
        .expect("lock")
        .iter()
        .map(|(k, v)| (k.clone(), f16(v.as_tensor())))
        .collect();
    DensePcr::new(cfg, VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu)).expect("model")
}

fn inference(reps: usize) {
    let m = inference_model(&Config::paper());
    let psgn = inference_model(&Config::psgn_fc());
    println!("threads: {}", candle_core::utils::get_num_threads());
    println!("| part | B=1 ms | B=8 ms/image |");
    println!("|---|---:|---:|");
    for (name, f) in [
        (
            "encoder (16 conv + FC512)",
            &(|b: usize| {
                m.encode(&image(b)).expect("encode");
            }) as &dyn Fn(usize),
        ),
        ("decoder FC → 1024", &|b: usize| {
            let z = Tensor::rand(0f32, 1.0, (b, 512), &Device::Cpu).expect("z");
            m.coarse(&z).expect("coarse");
        }),
        ("dense 1024→4096 (shell)", &|b: usize| {
            m.densify(0, &shell(b, 1024)).expect("d0");
        }),
        ("dense 4096→16384 (shell)", &|b: usize| {
            m.densify(1, &shell(b, 4096)).expect("d1");
        }),
        ("PSGN-FC 16384, full", &|b: usize| {
            psgn.forward(&image(b)).expect("psgn");
        }),
    ] {
        let one = median_ms(reps, || f(1));
        let eight = median_ms(reps.div_ceil(3).max(3), || f(8)) / 8.0;
        println!("| {name} | {one:.2} | {eight:.2} |");
    }
    // Whole pyramid on a real image path (random weights: clouds are degenerate clusters).
    let img = image(1);
    let full = median_ms(reps, || {
        m.forward_levels(&img).expect("forward");
    });
    println!("| DensePCR full forward, random weights | {full:.1} | |");
    reset_peak();
    m.forward_levels(&img).expect("forward");
    println!("peak RSS over a batch-1 inference: {:.0} MiB", peak_mib());
}

/// The detections mode runs every object of a frame through the network in one batch: the
/// whole pyramid (`residual`, f16-rounded weights, the inference paths), image to 16384 points,
/// at B = 1, 2, 4, 8, per frame and per object against batch 1.
fn batch(reps: usize) {
    let m = inference_model(&Config::residual());
    println!(
        "threads: {}, `residual`, whole pyramid, median of {reps}",
        candle_core::utils::get_num_threads()
    );
    println!("| objects in the batch | ms per frame | ms per object | per object ÷ batch 1 |");
    println!("|---:|---:|---:|---:|");
    let mut one = f64::NAN;
    for b in [1usize, 2, 4, 8] {
        let img = image(b);
        let t = median_ms(reps, || {
            std::hint::black_box(m.forward_levels(&img).expect("forward"));
        });
        let per = t / b as f64;
        if b == 1 {
            one = per;
        }
        println!("| {b} | {t:.1} | {per:.1} | {:.2} |", per / one);
    }
}

/// Batch-1 latency of the pyramid's parts only: the quick partner of
/// `scripts/torch_latency.py`, so the two can alternate many times in one window.
fn latency(reps: usize) {
    let m = inference_model(&Config::paper());
    let img = image(1);
    let z = Tensor::rand(0f32, 1.0, (1, 512), &Device::Cpu).expect("z");
    let (p1, p2) = (shell(1, 1024), shell(1, 4096));
    let parts: [(&str, &dyn Fn()); 4] = [
        ("encoder", &|| {
            std::hint::black_box(m.encode(&img).expect("encode"));
        }),
        ("decoder", &|| {
            std::hint::black_box(m.coarse(&z).expect("coarse"));
        }),
        ("dense 1024->4096", &|| {
            std::hint::black_box(m.densify(0, &p1).expect("d0"));
        }),
        ("dense 4096->16384", &|| {
            std::hint::black_box(m.densify(1, &p2).expect("d1"));
        }),
    ];
    println!("ours, threads {}, B=1, median of {reps}", candle_core::utils::get_num_threads());
    let mut sum = 0.0;
    for (name, f) in parts {
        let t = median_ms(reps, f);
        sum += t;
        println!("| {name} | {t:.2} |");
    }
    println!("| sum of parts | {sum:.2} |");
}

/// The encoder at batch 1 with its inference paths (Winograd, f16 kernels where they apply)
/// and with im2col + f32 everywhere, alternating rep by rep in one process so that drift in
/// a shared machine's speed hits both alike; then the 4096 → 16384 stage fused against its
/// tensor path.
fn ab(reps: usize) {
    let m = inference_model(&Config::paper());
    let img = image(1);
    let run = |fast: bool| {
        let s = Instant::now();
        std::hint::black_box(
            if fast { m.encode(&img) } else { m.encoder().forward_reference(&img) }
                .expect("encode"),
        );
        s.elapsed().as_secs_f64() * 1e3
    };
    let pts = shell(1, 4096);
    let stage = &m.stages()[1];
    let groups = stage.groups(&pts).expect("groups");
    let dense = |fused: bool| {
        let s = Instant::now();
        std::hint::black_box(
            if fused {
                stage.forward_with(&pts, &groups)
            } else {
                stage.forward_autograd(&pts, &groups)
            }
            .expect("dense"),
        );
        s.elapsed().as_secs_f64() * 1e3
    };
    for _ in 0..3 {
        run(true);
        run(false);
        dense(true);
        dense(false);
    }
    let (mut w, mut c, mut f, mut t) = (vec![], vec![], vec![], vec![]);
    for _ in 0..reps {
        w.push(run(true));
        c.push(run(false));
        f.push(dense(true));
        t.push(dense(false));
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        (v[v.len() / 2], v[v.len() / 10])
    };
    let ((wm, wp), (cm, cp), (fm, fp), (tm, tp)) =
        (med(&mut w), med(&mut c), med(&mut f), med(&mut t));
    println!("A/B, alternating, {reps} reps each: median (10th percentile) ms");
    println!("| encoder, inference paths (Winograd, f16 kernels) | {wm:.2} ({wp:.2}) |");
    println!("| encoder, im2col + f32 everywhere | {cm:.2} ({cp:.2}) |");
    println!("| dense 4096→16384 after ball query, fused | {fm:.2} ({fp:.2}) |");
    println!("| dense 4096→16384 after ball query, tensor path | {tm:.2} ({tp:.2}) |");
    // The same stage with its random f32 weights not rounded to f16.
    let (_, vm32) = model(&Config::paper());
    let tensors = vm32
        .data()
        .lock()
        .expect("lock")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect();
    let m32 = DensePcr::new(
        &Config::paper(),
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
    )
    .expect("model");
    let _ = m32.densify(1, &pts);
    let s32 = &m32.stages()[1];
    let f32_fused = median_ms(reps, || {
        std::hint::black_box(s32.forward_with(&pts, &groups).expect("d"));
    });
    let f32_tensor = median_ms(reps, || {
        std::hint::black_box(s32.forward_autograd(&pts, &groups).expect("d"));
    });
    println!("| same, f32 weights: fused / tensor path | {f32_fused:.2} / {f32_tensor:.2} |");
}

fn train(reps: usize) {
    let cfg = Config::paper();
    let (m, vm) = model(&cfg);
    // The optimiser `densepcr train` uses (in-place Adam over the stage's variables).
    let vars = densepcr_model::train::trained_vars(&vm, densepcr_model::train::Stage::Base);
    let mut opt =
        densepcr_model::train::Adam::new(vars, densepcr_model::train::AdamConfig::default())
            .expect("adam");
    let img = image(32);
    let gt = shell(32, 1024);
    let mut parts = Vec::new();
    reset_peak();
    let step = median_ms(reps, || {
        let t0 = Instant::now();
        let pts = m.coarse(&m.encode(&img).expect("enc")).expect("coarse");
        let t1 = Instant::now();
        let loss = losses::chamfer_squared(&pts, &gt).and_then(|l| l.mean(0)).expect("loss");
        let t2 = Instant::now();
        let grads = loss.backward().expect("backward");
        let t3 = Instant::now();
        opt.step(&grads).expect("step");
        let t4 = Instant::now();
        parts.push([t1 - t0, t2 - t1, t3 - t2, t4 - t3].map(|d| d.as_secs_f64()));
    });
    let n = parts.len();
    let mean = |i: usize| parts.iter().map(|p| p[i]).sum::<f64>() / n as f64;
    println!(
        "| train step, stage 1, batch 32 (Chamfer 1024) | {:.2} s | fwd {:.2} s | loss {:.3} s | bwd {:.2} s | adam {:.3} s | {:.1} img/s | peak RSS {:.0} MiB |",
        step / 1e3,
        mean(0),
        mean(1),
        mean(2),
        mean(3),
        32.0 / (step / 1e3),
        peak_mib()
    );
}

/// Per conv layer at batch 1: im2col alone, the GEMM alone, and the whole layer.
fn layers(reps: usize) {
    use densepcr_model::net::conv::{ConvGeom, im2col};
    let cfg = Config::paper();
    let m = inference_model(&cfg);
    let convs = m.encoder().convs().to_vec();
    let mut xs = image(1);
    println!(
        "| layer | out | im2col ms | gemm ms | im2col layer ms | layer ms | GFLOP/s (layer, im2col-equivalent) |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|");
    for (i, conv) in convs.iter().enumerate() {
        let (b, h, w, c) = xs.dims4().expect("dims");
        let spec = cfg.convs[i];
        let g = ConvGeom::same(b, h, w, c, spec.kernel, spec.stride);
        let data: Vec<f32> = xs.flatten_all().and_then(|t| t.to_vec1()).expect("data");
        let t_col = median_ms(reps, || {
            std::hint::black_box(im2col(&g, &data));
        });
        let col =
            Tensor::from_vec(im2col(&g, &data), (g.rows(), g.cols()), &Device::Cpu).expect("col");
        let w2 = conv.weight().reshape((g.cols(), spec.out_channels)).expect("w");
        let t_mm = median_ms(reps, || {
            std::hint::black_box(col.matmul(&w2).expect("mm"));
        });
        let t_im2col = median_ms(reps, || {
            std::hint::black_box(conv.forward_im2col(&xs).expect("conv"));
        });
        let t_layer = median_ms(reps, || {
            std::hint::black_box(conv.forward(&xs).expect("conv"));
        });
        let flops = 2.0 * g.rows() as f64 * g.cols() as f64 * spec.out_channels as f64;
        println!(
            "| conv{:02} | {}×{}×{} | {t_col:.2} | {t_mm:.2} | {t_im2col:.2} | {t_layer:.2} | {:.0} |",
            i + 1,
            g.out_h,
            g.out_w,
            spec.out_channels,
            flops / t_layer / 1e6
        );
        xs = conv.forward(&xs).expect("conv");
    }
    // The FC latent at batch 1 is a matrix-vector product over a 16 MiB weight.
    let flat = xs.flatten_from(1).expect("flat");
    let fc = candle_nn::Linear::new(
        Tensor::rand(0f32, 1.0, (cfg.bottleneck, flat.dim(1).expect("dim")), &Device::Cpu)
            .expect("w"),
        None,
    );
    let t_fc = median_ms(reps, || {
        std::hint::black_box(fc.forward(&flat).expect("fc"));
    });
    let t_sum = median_ms(reps, || {
        let mut xs = image(1);
        for conv in &convs {
            xs = conv.forward(&xs).expect("conv");
        }
        std::hint::black_box(xs);
    });
    let t_enc = median_ms(reps, || {
        std::hint::black_box(m.encode(&image(1)).expect("encode"));
    });
    println!(
        "FC {} → {} (candle Linear): {t_fc:.2} ms; 16 convs in a row: {t_sum:.2} ms; encoder: {t_enc:.2} ms",
        flat.dim(1).expect("dim"),
        cfg.bottleneck
    );
}

/// Per conv layer at batch `b` with trained (variable) weights: the forward, the whole backward,
/// and the backward's parts as candle's autograd computes them (dW = colᵀ·dY, dcol = dY·Wᵀ,
/// col2im), to see where the training step's backward goes.
fn layers_backward(reps: usize, b: usize) {
    use densepcr_model::net::conv::{ConvGeom, col2im, im2col};
    let cfg = Config::paper();
    let (m, _vm) = model(&cfg);
    let convs = m.encoder().convs().to_vec();
    let mut xs = image(b);
    println!("batch {b}, threads {}", candle_core::utils::get_num_threads());
    println!(
        "| layer | out | fwd ms (autograd path) | bwd ms (autograd path) | dW ms | dcol ms | col2im ms | rest ms |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|");
    let (mut tf, mut tb, mut tfr, mut tbr) = (0.0, 0.0, 0.0, 0.0);
    for (i, conv) in convs.iter().enumerate() {
        let (bb, h, w, c) = xs.dims4().expect("dims");
        let spec = cfg.convs[i];
        let g = ConvGeom::same(bb, h, w, c, spec.kernel, spec.stride);
        let x = candle_core::Var::from_tensor(&xs).expect("var");
        let y = conv.forward(x.as_tensor()).expect("conv");
        let r = Tensor::rand(-1f32, 1.0, y.shape(), &Device::Cpu).expect("r");
        let t_fwd = median_ms(reps, || {
            std::hint::black_box(conv.forward(x.as_tensor()).expect("conv"));
        });
        let backward_ms = |fused: bool| {
            let mut bwd = Vec::new();
            median_ms(reps, || {
                let y = if fused {
                    conv.forward(x.as_tensor())
                } else {
                    conv.forward_reference(x.as_tensor())
                }
                .expect("conv");
                let l = (y * &r).and_then(|t| t.sum_all()).expect("loss");
                let s = Instant::now();
                std::hint::black_box(l.backward().expect("bwd"));
                bwd.push(s.elapsed().as_secs_f64() * 1e3);
            });
            let mut bwd = bwd.split_off(2); // the warm-ups
            bwd.sort_by(f64::total_cmp);
            bwd[bwd.len() / 2]
        };
        let t_bwd = backward_ms(true);
        let t_ref = backward_ms(false);
        let t_fwd_ref = median_ms(reps, || {
            std::hint::black_box(conv.forward_reference(x.as_tensor()).expect("conv"));
        });
        let data: Vec<f32> = xs.flatten_all().and_then(|t| t.to_vec1()).expect("data");
        let col =
            Tensor::from_vec(im2col(&g, &data), (g.rows(), g.cols()), &Device::Cpu).expect("col");
        let w2 = conv.weight().reshape((g.cols(), spec.out_channels)).expect("w");
        let dy = r.reshape((g.rows(), spec.out_channels)).expect("dy");
        let t_dw = median_ms(reps, || {
            std::hint::black_box(col.t().and_then(|ct| ct.matmul(&dy)).expect("dw"));
        });
        let t_dcol = median_ms(reps, || {
            std::hint::black_box(dy.matmul(&w2.t().expect("t")).expect("dcol"));
        });
        let dcol: Vec<f32> = col.flatten_all().and_then(|t| t.to_vec1()).expect("dcol");
        let t_c2i = median_ms(reps, || {
            std::hint::black_box(col2im(&g, &dcol));
        });
        let rest = t_bwd - t_dw - t_dcol - t_c2i;
        println!(
            "| conv{:02} | {}×{}×{} | {t_fwd:.1} ({t_fwd_ref:.1}) | {t_bwd:.1} ({t_ref:.1}) | {t_dw:.1} | {t_dcol:.1} | {t_c2i:.1} | {rest:.1} |",
            i + 1,
            g.out_h,
            g.out_w,
            spec.out_channels
        );
        tf += t_fwd;
        tb += t_bwd;
        tfr += t_fwd_ref;
        tbr += t_ref;
        xs = y.detach();
    }
    println!("| **sum** | | {tf:.0} ({tfr:.0}) | {tb:.0} ({tbr:.0}) | | | | |");
}

/// candle's GEMM alone: a 2048³ product and the encoder's own shapes.
fn gemm(reps: usize) {
    for (m, k, n) in [
        (2048, 2048, 2048),
        (16384, 288, 32),
        (4096, 576, 64),
        (1024, 1152, 128),
        (256, 2304, 256),
        (64, 4608, 512),
        (16, 12800, 512),
    ] {
        let a = Tensor::rand(0f32, 1.0, (m, k), &Device::Cpu).expect("a");
        let b = Tensor::rand(0f32, 1.0, (k, n), &Device::Cpu).expect("b");
        let t = median_ms(reps, || {
            std::hint::black_box(a.matmul(&b).expect("mm"));
        });
        println!("gemm {m}×{k}×{n}: {t:.3} ms, {:.0} GFLOP/s", 2.0 * (m * k * n) as f64 / t / 1e6);
        // The same product computed transposed, (Bᵀ·Aᵀ)ᵀ, with strided operands.
        let (at, bt) = (a.t().expect("t"), b.t().expect("t"));
        let t2 = median_ms(reps, || {
            std::hint::black_box(
                bt.matmul(&at).and_then(|c| c.t()).and_then(|c| c.contiguous()).expect("mm"),
            );
        });
        println!("  transposed: {t2:.3} ms, {:.0} GFLOP/s", 2.0 * (m * k * n) as f64 / t2 / 1e6);
        // Split the output columns in two halves computed side by side.
        let (b0, b1) =
            (b.narrow(1, 0, n / 2).expect("n"), b.narrow(1, n / 2, n - n / 2).expect("n"));
        let t3 = median_ms(reps, || {
            let (y0, y1) =
                rayon::join(|| a.matmul(&b0).expect("mm"), || a.matmul(&b1).expect("mm"));
            std::hint::black_box(Tensor::cat(&[&y0, &y1], 1).expect("cat"));
        });
        println!("  split N: {t3:.3} ms, {:.0} GFLOP/s", 2.0 * (m * k * n) as f64 / t3 / 1e6);
        // Wᵀ kept contiguous (as a cached copy would be), times colᵀ (a strided view).
        let wt = b.t().and_then(|t| t.contiguous()).expect("wt");
        let t4 = median_ms(reps, || {
            std::hint::black_box(
                wt.matmul(&at).and_then(|c| c.t()).and_then(|c| c.contiguous()).expect("mm"),
            );
        });
        println!(
            "  Wᵀ contiguous · colᵀ: {t4:.3} ms, {:.0} GFLOP/s",
            2.0 * (m * k * n) as f64 / t4 / 1e6
        );
        // Row-wise dot products: for tiny M, y[i, j] = col[i, :] · Wᵀ[j, :], parallel over j.
        if m <= 64 {
            let av: Vec<f32> = a.flatten_all().and_then(|t| t.to_vec1()).expect("a");
            let wv: Vec<f32> = wt.flatten_all().and_then(|t| t.to_vec1()).expect("w");
            let t5 = median_ms(reps, || {
                use rayon::prelude::*;
                let mut y = vec![0f32; m * n];
                y.par_chunks_mut(n).enumerate().for_each(|(i, row)| {
                    let ai = &av[i * k..(i + 1) * k];
                    for (j, out) in row.iter_mut().enumerate() {
                        let wj = &wv[j * k..(j + 1) * k];
                        let mut acc = [0f32; 16];
                        for (ca, cw) in ai.chunks_exact(16).zip(wj.chunks_exact(16)) {
                            for l in 0..16 {
                                acc[l] += ca[l] * cw[l];
                            }
                        }
                        *out = acc.iter().sum();
                    }
                });
                std::hint::black_box(y);
            });
            println!("  dot rows: {t5:.3} ms, {:.0} GFLOP/s", 2.0 * (m * k * n) as f64 / t5 / 1e6);
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let reps = args
        .iter()
        .position(|a| a == "--reps")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    if args.iter().any(|a| a == "dense-train") {
        // The dense1 training stage's step at batch 16: 4096 → 16384, Chamfer², backward, Adam.
        let cfg = Config::paper();
        let (m, vm) = model(&cfg);
        let vars = densepcr_model::train::trained_vars(&vm, densepcr_model::train::Stage::Dense(1));
        let mut opt =
            densepcr_model::train::Adam::new(vars, densepcr_model::train::AdamConfig::default())
                .expect("adam");
        let input = shell(16, 4096);
        let gt = shell(16, 16384);
        let t = median_ms(reps.min(5), || {
            let out = m.densify(1, &input).expect("d1");
            let loss = losses::chamfer_squared(&out, &gt).and_then(|l| l.mean(0)).expect("loss");
            let grads = loss.backward().expect("backward");
            opt.step(&grads).expect("step");
        });
        println!("| dense1 train step, batch 16 (Chamfer² 16384) | {:.2} s |", t / 1e3);
        return;
    }
    if args.iter().any(|a| a == "dense-loop") {
        // For a profiler: the 4096 → 16384 stage at batch 1, over and over.
        let m = inference_model(&Config::paper());
        let pts = shell(1, 4096);
        for _ in 0..reps.max(200) {
            std::hint::black_box(m.densify(1, &pts).expect("d1"));
        }
        return;
    }
    let what = args
        .iter()
        .find(|a| {
            [
                "encoder", "pyramid", "batch", "latency", "ab", "train", "layers", "backward",
                "gemm", "all",
            ]
            .contains(&a.as_str())
        })
        .map_or("all", String::as_str);
    if what == "latency" {
        latency(reps);
    }
    if matches!(what, "batch" | "all") {
        batch(reps);
    }
    if what == "ab" {
        ab(reps);
    }
    if matches!(what, "encoder" | "pyramid" | "all") {
        inference(reps);
    }
    if what == "gemm" {
        gemm(reps);
    }
    if what == "layers" {
        layers(reps);
    }
    if what == "backward" {
        let batch = args
            .iter()
            .position(|a| a == "--batch")
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(32);
        layers_backward(reps, batch);
    }
    if matches!(what, "train" | "all") {
        train(reps.min(5));
    }
}

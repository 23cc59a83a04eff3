//! Throughput of one TRMRL gradient step (Algorithm 1's training stage: `planning_updates` SAC
//! updates on model predictions plus one encoder/model step) in the `paper` and `cpu` presets,
//! on walker-shaped data (24 observations, 6 actions), next to `scripts/bench_trmrl.py`, the
//! same step in PyTorch.
//!
//! ```text
//! cargo bench -p trmrl-agents --bench trmrl_step --profile dev      # deps at opt-level 3
//! cargo bench -p trmrl-agents --bench trmrl_step --profile dev -- walker bf16   # and flex-bf16
//! /tmp/torch-venv/bin/python scripts/bench_trmrl.py --threads 1
//! ```
//!
//! With the argument `bf16`, every selected case runs twice in a row, on the `flex` device and
//! on `flex-bf16` (bf16 matrix products, processors with AVX-512 BF16 only).
//!
//! Besides one thread, each preset runs with the critic and the value/policy steps of each
//! planning update on two threads (`sac.parallel`, the same numbers) and with the model step
//! beside the planning updates as well (`overlap_model_step`; the walker preset also with that
//! option alone). Prints milliseconds per step and the GFLOP/s of the matrix products (counted as in the
//! Python script: forward 2mnk; x3 where the layer is trained and its input needs a gradient,
//! x2 for a trained first layer or a frozen layer a gradient passes through, x1 without
//! gradients).

// The allocator of `trmrl-full`, so the numbers are the ones training sees.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use trmrl_agents::trmrl::{TrmrlAgent, TrmrlConfig};
use trmrl_nn::device::{default_device, device_named};
use trmrl_nn::replay::TaskBuffers;
use trmrl_nn::rng::Rng;
use trmrl_nn::tensor::{matrix, to_vec};

const OBS: usize = 24;
const ACT: usize = 6;

/// Multiply-accumulates of an MLP's forward pass `[input, hidden..., output]`.
fn macs(widths: &[usize]) -> f64 {
    widths.windows(2).map(|w| (w[0] * w[1]) as f64).sum()
}

/// Matrix-product FLOP of one gradient step (see the module docs).
fn flops(cfg: &TrmrlConfig) -> f64 {
    let d = cfg.latent;
    let chain = |input: usize, hidden: &[usize], out: usize| {
        let mut w = vec![input];
        w.extend_from_slice(hidden);
        w.push(out);
        w
    };
    let first = |w: &[usize]| (w[0] * w[1]) as f64;
    let (h, mh) = (&cfg.sac.hidden, &cfg.model.hidden);
    let policy = chain(OBS + d, h, 2 * ACT);
    let q = chain(OBS + d + ACT, h, 1);
    let v = chain(OBS + d, h, 1);
    let model_t = chain(OBS + ACT + d, mh, OBS);
    let model_r = chain(OBS + ACT + d, mh, 1);
    let enc = chain(2 * OBS + ACT + 1, &cfg.encoder_hidden, 2 * d);
    let trained_first = |w: &[usize]| 3.0 * macs(w) - first(w);
    let rows = (cfg.meta_batch * cfg.batch_size) as f64;
    // Planning update: model forward (1), V' at s^ (1); Q twin trained (first layer x2); policy
    // trained; Q twin frozen with the gradient passing to the action (x2); V trained.
    let plan = rows
        * (macs(&model_t)
            + macs(&model_r)
            + macs(&v)
            + 2.0 * trained_first(&q)
            + trained_first(&policy)
            + 2.0 * 2.0 * macs(&q)
            + trained_first(&v));
    // Model step: encoder trained on the context, model trained (first layer x3: z needs a
    // gradient), V' at s' (1) and at s^ with the gradient passing through (2).
    let ctx_rows = (cfg.meta_batch * cfg.context_batch) as f64;
    let model = ctx_rows * trained_first(&enc)
        + rows * (3.0 * macs(&model_t) + 3.0 * macs(&model_r) + macs(&v) + 2.0 * macs(&v));
    2.0 * (cfg.planning_updates as f64 * plan + model)
}

fn buffers(tasks: usize) -> TaskBuffers {
    let mut rng = Rng::new(0, 0);
    let mut b = TaskBuffers::new(tasks, OBS, ACT, 2_000, 1 << 30).unwrap();
    for t in 0..tasks {
        for _ in 0..2_000 {
            let (s, s2) = (rng.normals(OBS), rng.normals(OBS));
            let a: Vec<f32> = (0..ACT).map(|_| rng.uniform(-1.0, 1.0)).collect();
            b.task_mut(t)
                .push(&s, &a, rng.uniform(0.0, 1.0), &s2, false);
        }
    }
    b
}

/// GFLOP/s of one `[rows, k] x [k, k]` product (median of 20), the ceiling a step made of
/// such products could reach.
fn matmul_rate(rows: usize, k: usize, device: &trmrl_nn::Device) -> f64 {
    let mut rng = Rng::new(5, 0);
    let a = matrix(rng.normals(rows * k), rows, k, device);
    let b = matrix(rng.normals(k * k), k, k, device);
    let mut times: Vec<f64> = (0..23)
        .map(|_| {
            let t0 = Instant::now();
            let c = a.clone().matmul(b.clone());
            let v = to_vec(c.narrow(0, 0, 1));
            assert!(v[0].is_finite());
            t0.elapsed().as_secs_f64()
        })
        .skip(3)
        .collect();
    times.sort_by(f64::total_cmp);
    2.0 * (rows * k * k) as f64 / times[times.len() / 2] / 1e9
}

fn main() {
    // `cargo bench` passes `--bench`; any other argument selects presets by name.
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let bf16 = only.iter().any(|o| o == "bf16");
    let only: Vec<String> = only.into_iter().filter(|o| o != "bf16").collect();
    let devices: &[&str] = if bf16 {
        &["flex", "flex-bf16"]
    } else {
        &["flex"]
    };
    if bf16 {
        // Fail here, with the reason, rather than after the first case.
        device_named("flex-bf16").unwrap_or_else(|e| panic!("{e}"));
        device_named("flex").unwrap();
    }
    let device = default_device();
    let buf = buffers(32);
    // (preset, sac.parallel, overlap_model_step): one thread, the critic beside the
    // value/policy steps, the model step beside the planning updates, and both.
    for (preset, parallel, overlap) in [
        ("walker", false, false),
        ("walker", true, false),
        ("walker", false, true),
        ("walker", true, true),
        ("cpu", false, false),
        ("cpu", true, false),
        ("cpu", true, true),
        ("paper", false, false),
        ("paper", true, false),
        ("paper", true, true),
    ] {
        if !only.is_empty() && !only.iter().any(|o| o == preset) {
            continue;
        }
        for &dev in devices {
            device_named(dev).unwrap();
            let mut cfg = TrmrlConfig::preset(preset, "walker").unwrap();
            cfg.sac.parallel = parallel;
            cfg.overlap_model_step = overlap;
            let threads = match (parallel, overlap) {
                (false, false) => "1 thread".to_string(),
                (true, false) => "2 threads: sac.parallel".to_string(),
                (false, true) => "2 threads: overlap_model_step".to_string(),
                (true, true) => "3 threads: sac.parallel + overlap_model_step".to_string(),
            };
            let mut agent = TrmrlAgent::new(OBS, ACT, &cfg, 0, &device);
            let (mut sample, mut noise) = (Rng::new(1, 0), Rng::new(2, 0));
            let reps = if preset == "paper" { 6 } else { 30 };
            let warm = if preset == "paper" { 2 } else { 5 };
            let mut times = Vec::new();
            for i in 0..warm + reps {
                let t0 = Instant::now();
                let out = agent.train_step(&buf, &cfg, &mut sample, &mut noise);
                assert!(out.iter().all(|v| v.is_finite()));
                if i >= warm {
                    times.push(t0.elapsed().as_secs_f64());
                }
            }
            times.sort_by(f64::total_cmp);
            let median = times[times.len() / 2];
            let gflop = flops(&cfg) / 1e9;
            let (rows, k) = (cfg.meta_batch * cfg.batch_size, cfg.sac.hidden[0]);
            let ceiling = matmul_rate(rows, k, &device);
            println!(
                "trmrl step [{preset}, {dev}]: median {:.1} ms, min {:.1} ms over {reps} steps; {gflop:.2} GFLOP -> {:.1} GFLOP/s ({threads}); a [{rows},{k}]x[{k},{k}] product runs at {ceiling:.1} GFLOP/s, so the step reaches {:.0}% of that ceiling",
                median * 1e3,
                times[0] * 1e3,
                gflop / median,
                100.0 * gflop / median / ceiling
            );
        }
    }
}

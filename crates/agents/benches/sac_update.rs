//! Throughput of one SAC update with the networks of issue 4: batch 256, policy 31-256-256-12
//! (mean and log-std heads of 6 each), two Q nets 37-256-256-1 with Polyak targets, learned
//! temperature.
//!
//! ```text
//! cargo bench -p trmrl-agents --bench sac_update            # release profile
//! cargo bench -p trmrl-agents --bench sac_update --profile dev   # deps at opt-level 3
//! ```
//!
//! `update/1` runs the critic and actor steps one after the other; `update/2` runs them on two
//! threads ([`SacConfig::parallel`]). `matmul_256` times one `[256,256] x [256,256]` product,
//! from which the bench prints the ceiling the matrix products alone put on updates per second
//! (about 0.62 GFLOP per update, see `flops_per_update`).

// The allocator of `trmrl-full`, so the numbers are the ones training sees.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use trmrl_agents::sac::{Sac, SacConfig};
use trmrl_nn::device::default_device;
use trmrl_nn::replay::ReplayBuffer;
use trmrl_nn::rng::Rng;
use trmrl_nn::tensor::{matrix, to_vec};

const OBS: usize = 31;
const ACT: usize = 6;
const BATCH: usize = 256;
const HIDDEN: usize = 256;

/// Floating-point operations of the matrix products of one update, counting a backward pass
/// through a trained layer as twice its forward pass and through a frozen one (input gradient
/// only) as once.
fn flops_per_update() -> f64 {
    let policy = (OBS * HIDDEN + HIDDEN * HIDDEN + HIDDEN * 2 * ACT) as f64;
    let q = ((OBS + ACT) * HIDDEN + HIDDEN * HIDDEN + HIDDEN) as f64;
    // Critic step: target policy forward on s' (1), two target Q forwards (2), two Q forward +
    // backward (2 x 3). Actor step: policy forward + backward (3), two frozen Q forward +
    // input-gradient backward (2 x 2).
    let macs = policy * (1.0 + 3.0) + q * (2.0 + 6.0 + 4.0);
    2.0 * macs * BATCH as f64
}

fn buffer() -> ReplayBuffer {
    let mut rng = Rng::new(0, 0);
    let mut b = ReplayBuffer::new(OBS, ACT, 10_000).unwrap();
    for _ in 0..10_000 {
        let (s, a, s2) = (rng.normals(OBS), rng.normals(ACT), rng.normals(OBS));
        b.push(&s, &a, rng.normal(), &s2, false);
    }
    b
}

fn bench(c: &mut Criterion) {
    let device = default_device();
    let buf = buffer();
    let mut group = c.benchmark_group("sac");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(10));
    for threads in [1, 2] {
        let cfg = SacConfig {
            parallel: threads == 2,
            ..SacConfig::default()
        };
        let mut sac = Sac::new(OBS, ACT, cfg, 0, &device);
        let mut rng = Rng::new(1, 0);
        // Warm up: the first updates allocate optimizer state.
        for _ in 0..20 {
            sac.update(&buf.sample(BATCH, &mut rng).to_tensors(&device))
                .unwrap();
        }
        group.bench_function(format!("update/{threads}"), |b| {
            b.iter(|| {
                let batch = buf.sample(BATCH, &mut rng).to_tensors(&device);
                black_box(sac.update(&batch).unwrap())
            })
        });
    }
    let mut rng = Rng::new(2, 0);
    let x = matrix(rng.normals(HIDDEN * HIDDEN), HIDDEN, HIDDEN, &device);
    let w = matrix(rng.normals(HIDDEN * HIDDEN), HIDDEN, HIDDEN, &device);
    group.bench_function("matmul_256", |b| {
        b.iter(|| black_box(to_vec(x.clone().matmul(w.clone()))))
    });
    group.finish();

    // A direct measurement for the summary line (criterion's own report has the details).
    let t = Instant::now();
    let n = 50;
    for _ in 0..n {
        black_box(to_vec(x.clone().matmul(w.clone())));
    }
    let gflops =
        n as f64 * 2.0 * (HIDDEN * HIDDEN * HIDDEN) as f64 / t.elapsed().as_secs_f64() / 1e9;
    println!(
        "matmul 256^3: {gflops:.1} GFLOP/s -> ceiling {:.0} updates/s at {:.3} GFLOP per update",
        gflops * 1e9 / flops_per_update(),
        flops_per_update() / 1e9
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);

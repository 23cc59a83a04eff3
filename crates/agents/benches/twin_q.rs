//! Issue 16's first lever, "fewer, larger kernels", on the critic: one forward and backward
//! pass of the twin-Q loss `mean (Q_1 - y)^2 + mean (Q_2 - y)^2` (walker shapes: 32 inputs, 6
//! actions, 2 x 256 hidden) in three forms, on burn flex, one thread:
//!
//! - two MLPs, as `trmrl_nn::critic::TwinQ` computes it;
//! - stacked: the two first layers as one `[in, 2h]` product, the later layers as batched
//!   `[2, rows, h] x [2, h, h]` products;
//! - first layer fused: the `[in, 2h]` product, then each half through its own layers.
//!
//! ```text
//! cargo bench -p trmrl-agents --bench twin_q --profile dev
//! ```
//!
//! Prints the median milliseconds of 50 passes (after 10 warm-up passes) for 256 rows (the
//! `walker` preset's 8 x 32) and 1024 rows (`cpu`'s 8 x 128). The result (docs/neural.md,
//! "Fewer, larger kernels") is why `TwinQ` stays two MLPs.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use trmrl_nn::Tensor;
use trmrl_nn::burn::tensor::activation::relu;
use trmrl_nn::critic::CriticConfig;
use trmrl_nn::device::default_device;
use trmrl_nn::rng::Rng;
use trmrl_nn::tensor::{matrix, scalar};

fn t3(rng: &mut Rng, b: usize, r: usize, c: usize, d: &trmrl_nn::Device, s: f32) -> Tensor<3> {
    matrix(
        rng.normals(b * r * c).iter().map(|x| x * s).collect(),
        b * r,
        c,
        d,
    )
    .reshape([b, r, c])
    .require_grad()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2] * 1e3
}

fn main() {
    let d = default_device();
    let mut rng = Rng::new(0, 0);
    for rows in [256usize, 1024] {
        let (xin, act, h) = (32usize, 6usize, 256usize);
        let twin = CriticConfig::new(&[h, h]).twin_q(xin, act, &mut rng, &d);
        let x = matrix(rng.normals(rows * xin), rows, xin, &d);
        let a = matrix(rng.normals(rows * act), rows, act, &d);
        let y = matrix(rng.normals(rows), rows, 1, &d);
        let mut ta = Vec::new();
        for _ in 0..60 {
            let t0 = Instant::now();
            let (q1, q2) = twin.forward(x.clone(), a.clone());
            let l = (q1 - y.clone()).square().mean() + (q2 - y.clone()).square().mean();
            let _g = l.clone().backward();
            assert!(scalar(l).is_finite());
            ta.push(t0.elapsed().as_secs_f64());
        }
        let w1 = matrix(
            rng.normals((xin + act) * 2 * h)
                .iter()
                .map(|v| v * 0.1)
                .collect(),
            xin + act,
            2 * h,
            &d,
        )
        .require_grad();
        let b1 = matrix(vec![0.1; 2 * h], 1, 2 * h, &d).require_grad();
        let w2 = t3(&mut rng, 2, h, h, &d, 0.06);
        let b2 = t3(&mut rng, 2, 1, h, &d, 0.0);
        let w3 = t3(&mut rng, 2, h, 1, &d, 0.003);
        let b3 = t3(&mut rng, 2, 1, 1, &d, 0.0);
        let mut tb = Vec::new();
        for _ in 0..60 {
            let t0 = Instant::now();
            let xa = Tensor::cat(vec![x.clone(), a.clone()], 1);
            let h1 = relu(xa.matmul(w1.clone()) + b1.clone());
            let h1 = h1.reshape([rows, 2, h]).swap_dims(0, 1);
            let h2 = relu(h1.matmul(w2.clone()) + b2.clone());
            let q = h2.matmul(w3.clone()) + b3.clone();
            let yy: Tensor<3> = y.clone().unsqueeze_dim::<3>(0);
            let l = (q - yy).square().mean().mul_scalar(2.0);
            let _g = l.clone().backward();
            assert!(scalar(l).is_finite());
            tb.push(t0.elapsed().as_secs_f64());
        }
        let (w21, w22) = (
            matrix(rng.normals(h * h), h, h, &d).require_grad(),
            matrix(rng.normals(h * h), h, h, &d).require_grad(),
        );
        let (w31, w32) = (
            matrix(rng.normals(h), h, 1, &d).require_grad(),
            matrix(rng.normals(h), h, 1, &d).require_grad(),
        );
        let mut tc = Vec::new();
        for _ in 0..60 {
            let t0 = Instant::now();
            let xa = Tensor::cat(vec![x.clone(), a.clone()], 1);
            let h1 = relu(xa.matmul(w1.clone()) + b1.clone());
            let (g1, g2) = (h1.clone().narrow(1, 0, h), h1.narrow(1, h, h));
            let q1 = relu(g1.matmul(w21.clone())).matmul(w31.clone());
            let q2 = relu(g2.matmul(w22.clone())).matmul(w32.clone());
            let l = (q1 - y.clone()).square().mean() + (q2 - y.clone()).square().mean();
            let _g = l.clone().backward();
            assert!(scalar(l).is_finite());
            tc.push(t0.elapsed().as_secs_f64());
        }
        println!(
            "rows {rows}: two MLPs {:.3} ms, stacked {:.3} ms, first layer fused {:.3} ms",
            median(ta[10..].to_vec()),
            median(tb[10..].to_vec()),
            median(tc[10..].to_vec())
        );
    }
}

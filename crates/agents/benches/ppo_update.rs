//! Throughput of the on-policy baselines' two hot loops, in the walker shapes of their presets
//! (issue 13), for the side-by-side with `scripts/bench_ppo.py` (PyTorch, the same shapes):
//!
//! * `rl2`: RL^2's policy before session 11: a GRU of 128 units on `[s, a_prev, r_prev,
//!   d_prev]` (24 + 6 + 2 inputs), policy and value heads of one tanh layer of 128 on the GRU's
//!   state, 16 environments x one 3-episode trial of 600 steps per update, 2 epochs of 1
//!   minibatch (16 whole sequences, back-propagated through 600 steps).
//! * `rl2-ref`: RL^2's preset policy since session 11 (`args_walker_rl2.py`), the same with
//!   the reference code's ReLU embeddings of state, action and reward (32, 16, 16; the done
//!   flag as it is) in front of the GRU and a 128-unit ReLU layer between it and the heads.
//! * `ppo`: VariBAD's policy (`args_walker_varibad.py`): feed-forward, two tanh layers of 128 on
//!   `[s, belief mean, belief log-variance]` (24 + 10 + 10), 16 x 200 steps, 2 epochs of 2
//!   minibatches (the `varibad` preset).
//!
//! For each: `act`, one acting call for the 16 environments (the rollout's cost per control
//! step besides the simulator), and `update`, one PPO update on a rollout the policy itself
//! filled. The update has no multi-threaded path (burn's flex backend runs on the caller's
//! thread); the rollouts' second thread steps environments (`ppo.env_threads`), which
//! `cargo bench -p trmrl-walker --bench steps` measures.
//!
//! ```text
//! cargo bench -p trmrl-agents --bench ppo_update --profile dev
//! ```

// The allocator of `trmrl-full`, so the numbers are the ones training sees.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use trmrl_agents::ppo::{ActorCritic, Ppo, PpoConfig, Rollout};
use trmrl_nn::device::default_device;
use trmrl_nn::rng::Rng;

const OBS: usize = 24;
const ACT: usize = 6;
const ENVS: usize = 16;

/// One of the shapes (module docs).
struct Shape {
    name: &'static str,
    input: usize,
    gru: usize,
    /// RL^2's embeddings and latent layer (`rl2-ref`).
    embedded: bool,
    steps: usize,
    cfg: PpoConfig,
}

/// RL^2's shape (`args_walker_rl2.py`: heads of one layer, one minibatch, a 600-step trial).
fn rl2(name: &'static str, embedded: bool) -> Shape {
    Shape {
        name,
        input: OBS,
        gru: 128,
        embedded,
        steps: 600,
        cfg: PpoConfig {
            hidden: vec![128],
            minibatches: 1,
            ..PpoConfig::default()
        },
    }
}

fn shapes() -> [Shape; 3] {
    [
        rl2("rl2", false),
        rl2("rl2-ref", true),
        Shape {
            name: "ppo",
            input: OBS + 20,
            gru: 0,
            embedded: false,
            steps: 200,
            cfg: PpoConfig {
                minibatches: 2,
                ..PpoConfig::default()
            },
        },
    ]
}

/// Median and minimum seconds of `reps` calls after `warm` untimed ones.
fn time(warm: usize, reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut t: Vec<f64> = (0..warm + reps)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .skip(warm)
        .collect();
    t.sort_by(f64::total_cmp);
    (t[t.len() / 2], t[0])
}

/// A rollout of random inputs with the policy's own actions, log-probabilities, values and
/// recurrent states, trial starts at step 0, so the update's ratios start at 1.
fn rollout(ppo: &Ppo, s: &Shape, rng: &mut Rng) -> Rollout {
    let rec_dim = OBS + ACT + 2;
    let mut ro = Rollout::new(ENVS, s.steps, s.input, rec_dim, ACT, s.gru);
    let mut h = vec![0.0f32; ENVS * s.gru];
    for t in 0..s.steps {
        let x = rng.normals(ENVS * s.input);
        let r = rng.normals(ENVS * rec_dim);
        let (a, lp, v, hn) = ppo.act(
            &x,
            (s.gru > 0).then_some((r.as_slice(), h.as_slice())),
            false,
            rng,
        );
        for e in 0..ENVS {
            let i = e * s.steps + t;
            ro.inputs[i * s.input..(i + 1) * s.input]
                .copy_from_slice(&x[e * s.input..(e + 1) * s.input]);
            if s.gru > 0 {
                ro.rec[i * rec_dim..(i + 1) * rec_dim]
                    .copy_from_slice(&r[e * rec_dim..(e + 1) * rec_dim]);
            }
            ro.actions[i * ACT..(i + 1) * ACT].copy_from_slice(&a[e * ACT..(e + 1) * ACT]);
            ro.log_probs[i] = lp[e];
            ro.values[i] = v[e];
            ro.rewards[i] = rng.uniform(0.0, 1.0);
            ro.keep[i] = if t == 0 { 0.0 } else { 1.0 };
            ro.ends[i] = t + 1 == s.steps || (s.gru == 0 && (t + 1) % 200 == 0);
        }
        if let Some(hn) = hn {
            h = hn;
        }
    }
    ro
}

fn main() {
    let device = default_device();
    for s in shapes() {
        let mut rng = Rng::new(0, 0);
        let net = if s.embedded {
            ActorCritic::embedded(
                OBS,
                ACT,
                [32, 16, 16],
                s.gru,
                128,
                &s.cfg,
                &mut rng,
                &device,
            )
        } else {
            ActorCritic::new(
                s.input,
                OBS + ACT + 2,
                s.gru,
                false,
                ACT,
                &s.cfg,
                &mut rng,
                &device,
            )
        };
        let mut ppo = Ppo::new(net, &s.cfg, &device);
        let x = rng.normals(ENVS * s.input);
        let r = rng.normals(ENVS * (OBS + ACT + 2));
        let h = vec![0.0f32; ENVS * s.gru];
        let mut act_rng = Rng::new(1, 0);
        let (act, act_min) = time(20, 200, || {
            let out = ppo.act(
                &x,
                (s.gru > 0).then_some((r.as_slice(), h.as_slice())),
                false,
                &mut act_rng,
            );
            assert!(out.0[0].is_finite());
        });
        let ro = rollout(&ppo, &s, &mut rng);
        let mut upd_rng = Rng::new(2, 0);
        let (update, update_min) = time(1, 5, || {
            ppo.update(&ro, &mut upd_rng).expect("finite update");
        });
        let samples = (ENVS * s.steps) as f64;
        println!(
            "{} act [{ENVS} envs]: median {:.3} ms (min {:.3}) -> {:.0} control steps/s of acting",
            s.name,
            act * 1e3,
            act_min * 1e3,
            ENVS as f64 / act
        );
        println!(
            "{} update [{ENVS} x {} steps, {} epochs x {} minibatches]: median {:.1} ms (min {:.1}) -> {:.0} samples/s of updating",
            s.name,
            s.steps,
            s.cfg.epochs,
            s.cfg.minibatches,
            update * 1e3,
            update_min * 1e3,
            samples / update
        );
    }
}

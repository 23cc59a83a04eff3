//! Control steps per second of the task families, and the cost of switching walker tasks.
//!
//! `cargo bench -p trmrl-walker --bench steps`. Each "element" is one control step (for the
//! walker: 10 MuJoCo steps of 0.0025 s), so criterion's throughput line reads directly as
//! control steps per second. Compare with `scripts/bench_walker_python.py`, which steps the
//! same MJCF with the Python `mujoco` bindings.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;
use trmrl_envs::{Env, RandomPolicy, StepOutcome, TaskFamily, VecEnv};
use trmrl_walker::{WalkerEnv, WalkerFamily, WalkerParams};

/// One environment, one episode of random actions per iteration.
fn single_env(c: &mut Criterion) {
    let mut g = c.benchmark_group("single_env");
    let families: Vec<Box<dyn TaskFamily>> = vec![
        Box::new(WalkerFamily::default()),
        trmrl_envs::pure_family("pendulum").unwrap(),
        trmrl_envs::pure_family("point").unwrap(),
    ];
    for fam in families {
        let tasks = fam.sample_tasks(1, 0, 0);
        let mut env = fam.make_env(&tasks.train[0]).unwrap();
        let spec = env.spec().clone();
        let mut pol = RandomPolicy::new(&spec, 1);
        // Pre-drawn actions: the benchmark measures the simulator, not the generator.
        let mut actions = vec![0.0f32; spec.act_dim * spec.episode_len];
        let mut obs = vec![0.0f32; spec.obs_dim];
        for a in actions.chunks_mut(spec.act_dim) {
            pol.act(&obs, a);
        }
        g.throughput(Throughput::Elements(spec.episode_len as u64));
        let mut seed = 0;
        g.bench_function(BenchmarkId::new("episode", fam.name()), |b| {
            b.iter(|| {
                seed += 1;
                env.reset(seed, &mut obs);
                let mut ret = 0.0;
                for a in actions.chunks(spec.act_dim) {
                    ret += env.step(a, &mut obs).reward;
                }
                black_box(ret)
            })
        });
    }
    g.finish();
}

/// `k` walkers stepped together by [`VecEnv`] on 1 and on 2 threads.
fn vec_env(c: &mut Criterion) {
    let mut g = c.benchmark_group("walker_vec_env");
    let fam = WalkerFamily::default();
    let k = 8;
    let tasks = fam.sample_tasks(k, 0, 0);
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut venv = VecEnv::new(fam.make_envs(&tasks.train).unwrap()).unwrap();
        let mut obs = vec![0.0f32; 24 * k];
        let seeds: Vec<u64> = (0..k as u64).collect();
        let actions: Vec<f32> = (0..6 * k)
            .map(|i| ((i * 37 % 19) as f32 / 9.5) - 1.0)
            .collect();
        let mut outs = vec![
            StepOutcome {
                reward: 0.0,
                terminated: false,
                truncated: false
            };
            k
        ];
        // 20 steps per iteration, then a reset, so the walkers stay in typical states.
        g.throughput(Throughput::Elements(20 * k as u64));
        g.bench_function(BenchmarkId::new(format!("k{k}_steps"), threads), |b| {
            b.iter(|| {
                pool.install(|| {
                    venv.reset(&seeds, &mut obs);
                    for _ in 0..20 {
                        venv.step(&actions, &mut obs, &mut outs);
                    }
                });
                black_box(outs[0].reward)
            })
        });
    }
    g.finish();
}

/// Switching task and resetting, in place (with the same or a new foot length), against
/// compiling the MJCF.
fn task_switch(c: &mut Criterion) {
    let mut g = c.benchmark_group("walker_task_switch");
    let fam = WalkerFamily::default();
    let tasks = fam.sample_tasks(2, 0, 0);
    let mut env = WalkerEnv::new(&tasks.train[0]).unwrap();
    let mut obs = vec![0.0f32; 24];
    // Two tasks with the first one's foot: numbers only.
    let same_foot: Vec<_> = tasks
        .train
        .iter()
        .map(|t| {
            let mut p = WalkerParams::from_task(t).unwrap();
            p.foot_half_length = env.params().foot_half_length;
            trmrl_envs::Task {
                params: p.to_vec(),
                ..t.clone()
            }
        })
        .collect();
    let mut i = 0;
    g.bench_function("in_place_set_task_and_reset", |b| {
        b.iter(|| {
            i += 1;
            env.set_task(&same_foot[i % 2]).unwrap();
            env.reset(i as u64, &mut obs);
            black_box(obs[0])
        })
    });
    g.bench_function("new_foot_set_task_and_reset", |b| {
        b.iter(|| {
            i += 1;
            env.set_task(&tasks.train[i % 2]).unwrap();
            env.reset(i as u64, &mut obs);
            black_box(obs[0])
        })
    });
    // For comparison: building an environment from our MJCF (what a task switch would
    // cost with an XML re-parse).
    g.bench_function("compile_from_xml", |b| {
        b.iter(|| black_box(WalkerEnv::new(&tasks.train[i % 2]).unwrap().compiles()))
    });
    g.finish();
}

criterion_group!(benches, single_env, vec_env, task_switch);
criterion_main!(benches);

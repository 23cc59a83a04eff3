//! The pure-Rust families against their closed-form dynamics, plus task sampling and
//! determinism through the shared traits.

use std::f64::consts::PI;
use trmrl_envs::pendulum::{PendulumEnv, PendulumFamily, angle_normalize};
use trmrl_envs::point::{PointEnv, PointFamily};
use trmrl_envs::{
    Env, RandomPolicy, Split, Task, TaskFamily, Transitions, VecEnv, pure_family, rollout,
};

fn task(params: Vec<f64>) -> Task {
    Task {
        split: Split::Train,
        index: 0,
        params,
    }
}

#[test]
fn point_moves_by_clipped_action_and_rewards_minus_distance() {
    let mut env = PointEnv::new(1.0, &task(vec![PI / 2.0])).unwrap();
    let g = env.goal();
    assert!((g[0] - 0.0).abs() < 1e-12 && (g[1] - 1.0).abs() < 1e-12);
    let mut obs = [9.0f32; 2];
    env.reset(0, &mut obs);
    assert_eq!(obs, [0.0, 0.0]);
    // An over-large action is clipped to 0.1 per axis.
    let out = env.step(&[5.0, 0.05], &mut obs);
    assert_eq!(obs, [0.1, 0.05]);
    let expected = -((0.1f64).powi(2) + (0.05f64 - 1.0).powi(2)).sqrt();
    assert!((out.reward as f64 - expected).abs() < 1e-6);
    assert!(!out.terminated && !out.truncated);
}

#[test]
fn point_straight_line_return_matches_closed_form() {
    // Heading straight up at 0.1 per step to the goal (0, 1): distance after step k is
    // 1 - 0.1 k for k <= 10 and then (k - 10) * 0.1 if we keep going; the sum over 20
    // steps is 4.5 + 5.5 = 10.0 (with a final distance of 1.0).
    let mut env = PointEnv::new(1.0, &task(vec![PI / 2.0])).unwrap();
    let mut buf = Transitions::new(2, 2);
    let stats = rollout(
        &mut env,
        &mut |_s, a| {
            a[0] = 0.0;
            a[1] = 0.1;
        },
        3,
        &mut buf,
    );
    assert_eq!(stats.len, 20);
    assert!((stats.ret + 10.0).abs() < 1e-4, "return {}", stats.ret);
    assert_eq!(buf.len(), 20);
    // The last transition is the time limit, not a terminal state.
    assert_eq!(buf.done[19], 0.0);
}

#[test]
fn pendulum_one_step_matches_hand_computation() {
    let mut env = PendulumEnv::new(&task(vec![2.0, 0.5, 0.1])).unwrap();
    env.set_state(PI / 2.0, 1.0);
    let mut obs = [0.0f32; 3];
    let out = env.step(&[1.0], &mut obs);
    // acc = 3*10/(2*0.5) * sin(pi/2) + 3/(2*0.25) * (1 - 0.1*1) = 30 + 6*0.9 = 35.4
    let thd = 1.0 + 0.05 * 35.4;
    let th = PI / 2.0 + 0.05 * thd;
    assert!((env.theta_dot - thd).abs() < 1e-12);
    assert!((env.theta - th).abs() < 1e-12);
    // Cost of the state before the step: (pi/2)^2 + 0.1 + 0.001.
    let cost = (PI / 2.0).powi(2) + 0.1 + 0.001;
    assert!((out.reward as f64 + cost).abs() < 1e-5);
    assert!((obs[0] as f64 - th.cos()).abs() < 1e-6);
    assert!((obs[1] as f64 - th.sin()).abs() < 1e-6);
    assert!((obs[2] as f64 - thd).abs() < 1e-5);
}

#[test]
fn pendulum_speed_and_torque_are_clipped() {
    let mut env = PendulumEnv::new(&task(vec![1.0, 1.0, 0.0])).unwrap();
    env.set_state(0.0, 7.99);
    let mut obs = [0.0f32; 3];
    let out = env.step(&[100.0], &mut obs);
    assert_eq!(env.theta_dot, 8.0);
    // The torque in the cost is the clipped one: 0.001 * 2^2.
    let cost = 0.1 * 7.99f64.powi(2) + 0.004;
    assert!((out.reward as f64 + cost).abs() < 1e-4);
}

/// Small oscillations about the hanging position: with `phi = theta - pi`, the step is
/// the linear map `M = [[1 - k dt^2, dt (1 - c dt)], [-k dt, 1 - c dt]]` on `(phi, w)`,
/// `k = 3g/(2l)`, `c = 3b/(m l^2)`. Semi-implicit Euler keeps `det M = 1 - c dt`, so the
/// quadratic energy shrinks by exactly that factor per step, and without damping the
/// discrete frequency is `(2/dt) asin(sqrt(k) dt / 2)`.
#[test]
fn pendulum_small_oscillations_match_linearised_closed_form() {
    let (m, l, b) = (1.5, 0.8, 0.15);
    let (k, c, dt) = (3.0 * 10.0 / (2.0 * l), 3.0 * b / (m * l * l), 0.05);
    let mut env = PendulumEnv::new(&task(vec![m, l, b])).unwrap();
    let phi0 = 1e-4;
    env.set_state(PI + phi0, 0.0);
    let mut obs = [0.0f32; 3];
    let n = 40;
    // The conserved quadratic form of the undamped symplectic map is
    // E = w^2 + k phi^2 - k dt phi w (its modified energy), and with damping the area of
    // the phase map shrinks by (1 - c dt) per step; compare magnitudes via det^(n/2).
    for _ in 0..n {
        env.step(&[0.0], &mut obs);
    }
    let phi = env.theta - PI;
    let w = env.theta_dot;
    let e = |phi: f64, w: f64| w * w + k * phi * phi - k * dt * phi * w;
    let ratio = (e(phi, w) / e(phi0, 0.0)).sqrt();
    let predicted = (1.0 - c * dt).powf(n as f64 / 2.0);
    // The modified energy is only approximately invariant under damping; 3% is tight
    // against the 50% total decay.
    assert!(
        (ratio / predicted - 1.0).abs() < 0.03,
        "amplitude ratio {ratio}, predicted {predicted}"
    );

    // Undamped: the sign changes of phi occur at the discrete frequency.
    let mut env = PendulumEnv::new(&task(vec![m, l, 0.0])).unwrap();
    env.set_state(PI + phi0, 0.0);
    let omega_d = 2.0 / dt * (k.sqrt() * dt / 2.0).asin();
    let steps = 400;
    let mut crossings = 0;
    let mut prev = phi0;
    for _ in 0..steps {
        env.step(&[0.0], &mut obs);
        let p = angle_normalize(env.theta - PI);
        if p.signum() != prev.signum() {
            crossings += 1;
        }
        prev = p;
    }
    let expected = (omega_d * dt * steps as f64 / PI).floor() as i64;
    assert!(
        (crossings as i64 - expected).abs() <= 1,
        "{crossings} crossings, expected {expected}"
    );
}

#[test]
fn nominal_pendulum_is_gymnasium_and_upright_is_unstable() {
    // At theta = 0 (upright) with zero speed nothing moves; a tiny tilt grows.
    let mut env = PendulumEnv::new(&task(vec![1.0, 1.0, 0.0])).unwrap();
    env.set_state(0.0, 0.0);
    let mut obs = [0.0f32; 3];
    let out = env.step(&[0.0], &mut obs);
    assert_eq!(out.reward, 0.0);
    assert_eq!(env.theta, 0.0);
    env.set_state(1e-3, 0.0);
    for _ in 0..10 {
        env.step(&[0.0], &mut obs);
    }
    // Linearised about upright, theta grows like cosh(sqrt(3g/2l) t): 3.5x after 0.5 s.
    let continuous = 1e-3 * (15.0f64.sqrt() * 0.5).cosh();
    assert!(
        (env.theta / continuous - 1.0).abs() < 0.2,
        "upright should be unstable: {} vs {continuous}",
        env.theta
    );
}

#[test]
fn damping_slows_the_pendulum() {
    // Energy (per unit inertia) left after 5 s of free swinging from 0.5 rad off the bottom.
    let energy_left = |b: f64| {
        let mut env = PendulumEnv::new(&task(vec![1.0, 1.0, b])).unwrap();
        env.set_state(PI + 0.5, 0.0);
        let mut obs = [0.0f32; 3];
        for _ in 0..100 {
            env.step(&[0.0], &mut obs);
        }
        let phi = angle_normalize(env.theta - PI);
        env.theta_dot.powi(2) + 15.0 * phi * phi
    };
    let (free, damped) = (energy_left(0.0), energy_left(0.2));
    // c = 3b/(m l^2) = 0.6 /s: the energy decays roughly like exp(-0.6 * 5) = 0.05.
    assert!(damped < 0.15 * free, "free {free}, damped {damped}");
}

#[test]
fn pendulum_rejects_bad_tasks() {
    assert!(PendulumEnv::new(&task(vec![1.0, 1.0])).is_err());
    assert!(PendulumEnv::new(&task(vec![-1.0, 1.0, 0.0])).is_err());
    assert!(PendulumEnv::new(&task(vec![1.0, f64::NAN, 0.0])).is_err());
}

#[test]
fn task_sampling_is_reproducible_disjoint_and_in_range() {
    for fam in [
        Box::new(PointFamily::default()) as Box<dyn TaskFamily>,
        Box::new(PendulumFamily::default()),
    ] {
        let a = fam.sample_tasks(30, 10, 7);
        let b = fam.sample_tasks(30, 10, 7);
        assert_eq!(a, b, "{}: same seed, same tasks", fam.name());
        let c = fam.sample_tasks(30, 10, 8);
        assert_ne!(
            a.train,
            c.train,
            "{}: another seed, other tasks",
            fam.name()
        );
        // More test tasks leave the training tasks alone.
        let d = fam.sample_tasks(30, 20, 7);
        assert_eq!(a.train, d.train);
        for t in &a.test {
            assert!(!a.train.iter().any(|u| u.params == t.params));
        }
        let info = fam.params();
        for t in a.train.iter().chain(&a.test) {
            assert_eq!(t.params.len(), info.len());
            for (v, p) in t.params.iter().zip(&info) {
                assert!(
                    *v >= p.range.0 - 1e-12 && *v <= p.range.1 + 1e-12,
                    "{} = {v} outside {:?}",
                    p.name,
                    p.range
                );
            }
        }
        assert!(a.train.iter().all(|t| t.split == Split::Train));
        assert_eq!(a.test[3].index, 3);
        // The draws fill the range rather than sitting at one end.
        let first: Vec<f64> = a.train.iter().map(|t| t.params[0]).collect();
        let (lo, hi) = info[0].range;
        let mid = 0.5 * (lo + hi);
        assert!(first.iter().any(|&v| v < mid) && first.iter().any(|&v| v > mid));
    }
}

#[test]
fn same_seed_same_actions_same_numbers() {
    for name in ["point", "pendulum"] {
        let fam = pure_family(name).unwrap();
        let tasks = fam.tasks(1);
        let run = || {
            let mut env = fam.make_env(&tasks.train[2]).unwrap();
            let mut pol = RandomPolicy::new(env.spec(), 5);
            let mut buf = Transitions::new(env.spec().obs_dim, env.spec().act_dim);
            rollout(env.as_mut(), &mut |s, a| pol.act(s, a), 11, &mut buf);
            buf
        };
        let (x, y) = (run(), run());
        assert_eq!(x.obs, y.obs);
        assert_eq!(x.rew, y.rew);
        assert_eq!(x.len(), fam.spec().episode_len);
    }
}

#[test]
fn set_task_switches_dynamics() {
    let fam = PendulumFamily::default();
    let tasks = fam.tasks(0);
    let mut env = fam.make_env(&tasks.train[0]).unwrap();
    let mut o1 = [0.0f32; 3];
    env.reset(4, &mut o1);
    env.step(&[1.0], &mut o1);
    env.set_task(&tasks.train[1]).unwrap();
    assert_eq!(env.task(), &tasks.train[1]);
    let mut o2 = [0.0f32; 3];
    env.reset(4, &mut o2);
    env.step(&[1.0], &mut o2);
    assert_ne!(o1, o2);
    // A freshly built environment for task 1 gives the same numbers as the switched one.
    let mut fresh = fam.make_env(&tasks.train[1]).unwrap();
    let mut o3 = [0.0f32; 3];
    fresh.reset(4, &mut o3);
    fresh.step(&[1.0], &mut o3);
    assert_eq!(o2, o3);
}

#[test]
fn vec_env_equals_sequential_stepping() {
    let fam = PendulumFamily::default();
    let tasks = fam.tasks(3);
    let k = 5;
    let mut venv = VecEnv::new(fam.make_envs(&tasks.train[..k]).unwrap()).unwrap();
    let seeds: Vec<u64> = (0..k as u64).collect();
    let mut obs = vec![0.0f32; 3 * k];
    venv.reset(&seeds, &mut obs);
    let actions: Vec<f32> = (0..k).map(|i| i as f32 * 0.3 - 0.6).collect();
    let mut outs = vec![
        trmrl_envs::StepOutcome {
            reward: 0.0,
            terminated: false,
            truncated: false
        };
        k
    ];
    for _ in 0..3 {
        venv.step(&actions, &mut obs, &mut outs);
    }
    for i in 0..k {
        let mut env = fam.make_env(&tasks.train[i]).unwrap();
        let mut o = [0.0f32; 3];
        env.reset(seeds[i], &mut o);
        let mut last = env.step(&actions[i..i + 1], &mut o);
        for _ in 0..2 {
            last = env.step(&actions[i..i + 1], &mut o);
        }
        assert_eq!(&obs[3 * i..3 * i + 3], &o);
        assert_eq!(outs[i], last);
    }
}

#[test]
fn frames_draw_to_png_and_gif() {
    let dir = std::env::temp_dir().join(format!("trmrl-envs-draw-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let fam = PointFamily::default();
    let mut env = fam.make_env(&fam.tasks(0).train[0]).unwrap();
    let mut o = [0.0f32; 2];
    env.reset(0, &mut o);
    let mut frames = vec![env.frame()];
    for _ in 0..3 {
        env.step(&[0.1, 0.1], &mut o);
        frames.push(env.frame());
    }
    let png = dir.join("strip.png");
    trmrl_envs::draw::frame_strip(&frames, &png, 2, 64).unwrap();
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let gif = dir.join("anim.gif");
    trmrl_envs::draw::animated_gif(&frames, &gif, 64, 50).unwrap();
    assert_eq!(&std::fs::read(&gif).unwrap()[..3], b"GIF");
    assert!(trmrl_envs::draw::frame_strip(&[], &png, 2, 64).is_err());
    std::fs::remove_dir_all(&dir).ok();
}

//! Correctness evidence for the walker family (issue 3): determinism, each parameter's
//! effect, in-place task switches against XML rebuilds, hand-computed rewards, task
//! sampling. Every test runs real MuJoCo 3.17.0.

// The tests index observations, bodies and environments by number on purpose: the
// numbers are the documented layout being checked.
#![allow(clippy::needless_range_loop)]

use std::f64::consts::PI;
use trmrl_envs::{Env, RandomPolicy, Split, Task, TaskFamily, Transitions, VecEnv, rollout};
use trmrl_walker::mjcf::{self, capsules};
use trmrl_walker::params::{BASE_DAMPING, BASE_FOOT, N_PARAMS};
use trmrl_walker::{WalkerConfig, WalkerEnv, WalkerFamily, WalkerParams};

fn task_of(p: &WalkerParams) -> Task {
    Task {
        split: Split::Train,
        index: 0,
        params: p.to_vec(),
    }
}

/// Runs `steps` control steps from reset `seed` with actions from a seeded uniform policy
/// and returns the observations and rewards.
fn trajectory(env: &mut dyn Env, seed: u64, steps: usize) -> (Vec<f32>, Vec<f32>) {
    let mut pol = RandomPolicy::new(env.spec(), seed + 100);
    let mut obs = vec![0.0f32; 24];
    let mut act = vec![0.0f32; 6];
    env.reset(seed, &mut obs);
    let mut all = obs.clone();
    let mut rew = Vec::new();
    for _ in 0..steps {
        pol.act(&obs, &mut act);
        rew.push(env.step(&act, &mut obs).reward);
        all.extend_from_slice(&obs);
    }
    (all, rew)
}

/// Nine zeros except the listed `(index, value)` pairs.
fn q(entries: &[(usize, f64)]) -> [f64; 9] {
    let mut v = [0.0; 9];
    for &(i, x) in entries {
        v[i] = x;
    }
    v
}

#[test]
fn same_seed_same_actions_bit_identical() {
    let fam = WalkerFamily::default();
    let tasks = fam.sample_tasks(3, 1, 11);
    let mut a = fam.make_env(&tasks.train[1]).unwrap();
    let mut b = fam.make_env(&tasks.train[1]).unwrap();
    let (oa, ra) = trajectory(a.as_mut(), 4, 60);
    let (ob, rb) = trajectory(b.as_mut(), 4, 60);
    assert_eq!(oa, ob);
    assert_eq!(ra, rb);
    // The same environment again, after another episode in between.
    trajectory(a.as_mut(), 9, 10);
    assert_eq!(trajectory(a.as_mut(), 4, 60).0, oa);
    // Another reset seed draws another initial pose.
    let (oc, _) = trajectory(a.as_mut(), 5, 1);
    assert_ne!(&oc[..24], &oa[..24]);
    assert!(ra.iter().all(|r| (0.0..=1.0).contains(r)));
}

/// A counterfactual step: from a snapshot, another action and back, and the episode goes on
/// bit-identically, in contact with the floor (after the fall) and through the time limit.
#[test]
fn snapshot_and_restore_step_bit_identically() {
    let fam = WalkerFamily::default();
    let tasks = fam.sample_tasks(3, 1, 11);
    let mut env = fam.make_env(&tasks.train[2]).unwrap();
    let (whole, rew) = trajectory(env.as_mut(), 4, 200);
    // Replay the first 120 steps, keep the state, try two other actions, come back.
    let mut pol = RandomPolicy::new(env.spec(), 4 + 100);
    let mut obs = vec![0.0f32; 24];
    let mut act = vec![0.0f32; 6];
    env.reset(4, &mut obs);
    for _ in 0..120 {
        pol.act(&obs, &mut act);
        env.step(&act, &mut obs);
    }
    let snap = env.snapshot().expect("the walker keeps snapshots");
    let mut other = vec![0.0f32; 24];
    let r1 = env.step(&[1.0; 6], &mut other).reward;
    env.restore(&snap).unwrap();
    let r2 = env.step(&[-1.0; 6], &mut obs).reward;
    assert_ne!(other, obs, "another action, another next state");
    assert_ne!(r1, r2);
    env.restore(&snap).unwrap();
    assert_eq!(env.elapsed(), 120);
    for t in 120..200 {
        pol.act(&obs, &mut act);
        let out = env.step(&act, &mut obs);
        assert_eq!(&obs[..], &whole[24 * (t + 1)..24 * (t + 2)], "step {t}");
        assert_eq!(out.reward, rew[t]);
        assert_eq!(out.truncated, t == 199);
    }
    let err = env.restore(&snap[1..]).unwrap_err().to_string();
    assert!(err.contains("snapshot has"), "{err}");
}

#[test]
fn spec_and_observation_layout() {
    let mut env = WalkerEnv::from_params(&WalkerParams::nominal()).unwrap();
    let spec = env.spec().clone();
    assert_eq!((spec.obs_dim, spec.act_dim, spec.episode_len), (24, 6, 200));
    assert!((spec.control_dt - 0.025).abs() < 1e-12, "40 Hz control");
    let (qp, qv) = (q(&[(2, 0.3)]), q(&[(1, 0.5), (4, -2.0)]));
    env.set_state(&qp, &qv);
    let mut obs = vec![0.0f32; 24];
    // A zero-length step is not available, so read the observation through a reset-free
    // path: step with zero action and compare the parts that are pure kinematics.
    env.step(&[0.0; 6], &mut obs);
    let d = env.data();
    for b in 0..7 {
        assert_eq!(obs[2 * b], d.xmat()[b + 1][0] as f32);
        assert_eq!(obs[2 * b + 1], d.xmat()[b + 1][2] as f32);
    }
    assert_eq!(obs[14], env.torso_height() as f32);
    for i in 0..9 {
        assert_eq!(obs[15 + i], env.qvel()[i] as f32);
    }
    // The torso pitched by 0.3 rad: its xx entry is cos(pitch) (it moved a little).
    assert!((obs[0] - 0.3f32.cos()).abs() < 0.05);
}

#[test]
fn reset_draws_limited_joints_in_range_and_pitch_anywhere() {
    let mut env = WalkerEnv::from_params(&WalkerParams::nominal()).unwrap();
    let mut obs = vec![0.0f32; 24];
    let mut pitch = Vec::new();
    for seed in 0..40 {
        env.reset(seed, &mut obs);
        let qp = env.qpos();
        assert_eq!((qp[0], qp[1]), (0.0, 0.0));
        assert!(env.qvel().iter().all(|&v| v == 0.0));
        for j in 0..6 {
            let (lo, hi) = mjcf::RANGES_DEG[j % 3];
            assert!(qp[3 + j] >= lo.to_radians() && qp[3 + j] <= hi.to_radians());
        }
        pitch.push(qp[2]);
    }
    assert!(pitch.iter().all(|p| p.abs() <= PI));
    assert!(pitch.iter().any(|&p| p < -PI / 2.0) && pitch.iter().any(|&p| p > PI / 2.0));
}

/// In-place edits of density, friction, damping and slope followed by `mj_setConst` give
/// the same trajectories, bit for bit, as a model compiled from XML for those parameters;
/// so does a task switch that changes the foot length (also in place).
#[test]
fn task_switch_matches_model_rebuilt_from_xml() {
    let fam = WalkerFamily::default();
    let tasks = fam.sample_tasks(2, 0, 3);
    let mut env = WalkerEnv::new(&tasks.train[0]).unwrap();
    // Same foot as task 0, everything else from task 1.
    let mut p1 = WalkerParams::from_task(&tasks.train[1]).unwrap();
    p1.foot_half_length = env.params().foot_half_length;
    let t1 = task_of(&p1);
    Env::set_task(&mut env, &t1).unwrap();
    assert_eq!(env.compiles(), 1, "numbers only: no XML compile");
    let mut fresh = WalkerEnv::new(&t1).unwrap();
    let (a, ra) = trajectory(&mut env, 7, 80);
    let (b, rb) = trajectory(&mut fresh, 7, 80);
    assert_eq!(a, b);
    assert_eq!(ra, rb);
    // The derived constants agree too.
    let (m1, m2) = (env.data().model(), fresh.data().model());
    assert_eq!(m1.body_subtreemass(), m2.body_subtreemass());
    assert_eq!(m1.dof_invweight0(), m2.dof_invweight0());
    // And the switch really changed the dynamics.
    let mut old = WalkerEnv::new(&tasks.train[0]).unwrap();
    assert_ne!(trajectory(&mut old, 7, 80).0, a);

    // A different foot length is written in place too, and matches a fresh compile: the
    // derived geometry numbers and the trajectories.
    Env::set_task(&mut env, &tasks.train[1]).unwrap();
    assert_eq!(env.compiles(), 1);
    let mut fresh = WalkerEnv::new(&tasks.train[1]).unwrap();
    {
        let (m1, m2) = (env.data().model(), fresh.data().model());
        assert_eq!(m1.geom_size(), m2.geom_size());
        assert_eq!(m1.geom_pos(), m2.geom_pos());
        assert_eq!(m1.geom_rbound(), m2.geom_rbound());
        assert_eq!(m1.geom_aabb(), m2.geom_aabb());
        assert_eq!(m1.body_ipos(), m2.body_ipos());
        assert_eq!(m1.body_mass(), m2.body_mass());
        assert_eq!(m1.body_inertia(), m2.body_inertia());
        for (a, b) in m1.bvh_aabb().iter().zip(m2.bvh_aabb()) {
            for k in 0..6 {
                assert!((a[k] - b[k]).abs() <= 1e-15, "bvh {a:?} vs {b:?}");
            }
        }
        assert_eq!(m1.dof_invweight0(), m2.dof_invweight0());
    }
    assert_eq!(trajectory(&mut env, 8, 120), trajectory(&mut fresh, 8, 120));
}

#[test]
fn masses_follow_densities() {
    let mut p = WalkerParams::nominal();
    p.density = [500.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0, 3500.0];
    let env = WalkerEnv::from_params(&p).unwrap();
    let m = env.data().model();
    let caps = capsules(BASE_FOOT);
    for b in 0..7 {
        let expected = p.density[b] * caps[b].volume();
        assert!((m.body_mass()[b + 1] - expected).abs() < 1e-12 * expected);
    }
    let total: f64 = (0..7).map(|b| p.density[b] * caps[b].volume()).sum();
    assert!((m.body_subtreemass()[1] - total).abs() < 1e-9);
}

/// A heavier torso falls differently onto its legs: same start, same zero action.
#[test]
fn heavier_bodies_change_the_fall_with_contact() {
    let fall = |torso_density: f64| {
        let mut p = WalkerParams::nominal();
        p.density[0] = torso_density;
        let mut env = WalkerEnv::from_params(&p).unwrap();
        // Knees bent, torso 0.05 m up: it drops, lands on the feet and the knees give way.
        env.set_state(
            &q(&[
                (0, 0.05),
                (3, 0.6),
                (4, -1.2),
                (5, 0.6),
                (6, 0.6),
                (7, -1.2),
                (8, 0.6),
            ]),
            &[0.0; 9],
        );
        let mut obs = vec![0.0f32; 24];
        let mut heights = Vec::new();
        for _ in 0..20 {
            env.step(&[0.0; 6], &mut obs);
            heights.push(env.torso_height());
        }
        heights
    };
    let (light, heavy) = (fall(1000.0), fall(4000.0));
    // Before touching down (first 0.05 m of free fall, ~0.1 s) mass does not matter.
    assert!(
        (light[1] - heavy[1]).abs() < 1e-6,
        "{} vs {}",
        light[1],
        heavy[1]
    );
    // After landing the torso's share of the mass changes how the legs fold.
    let diff = light
        .iter()
        .zip(&heavy)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(diff > 0.005, "largest height difference {diff}");
}

/// A capsule foot resting flat gives contacts at both ends of its cylinder: their spread
/// along the floor is the foot's full cylinder length `2 L`.
#[test]
fn longer_feet_change_the_contact_geometry() {
    for scale in [0.7, 1.0, 2.0] {
        let mut p = WalkerParams::nominal();
        p.foot_half_length = BASE_FOOT * scale;
        // Built for this foot, or switched to it in place from the nominal one.
        let mut built = WalkerEnv::from_params(&p).unwrap();
        let mut switched = WalkerEnv::from_params(&WalkerParams::nominal()).unwrap();
        Env::set_task(&mut switched, &task_of(&p)).unwrap();
        for env in [&mut built, &mut switched] {
            // Upright and 1 mm into the floor so that both feet touch along their length.
            env.set_state(&q(&[(0, -0.001)]), &[0.0; 9]);
            let d = env.data();
            let xs: Vec<f64> = d.contact().iter().map(|c| c.pos[0]).collect();
            assert!(!xs.is_empty(), "feet should touch the floor");
            let (lo, hi) = xs
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
            let l = p.foot_half_length;
            assert!((lo + mjcf::HEEL).abs() < 1e-6, "heel at {lo}");
            assert!(
                (hi - lo - 2.0 * l).abs() < 1e-6,
                "spread {} vs {}",
                hi - lo,
                2.0 * l
            );
        }
    }
}

/// In free flight (2 m up, no contact for the 0.25 s measured) a knee set spinning slows
/// faster with more damping.
#[test]
fn damping_slows_a_swinging_joint() {
    let knee_speed = |mult: f64| {
        let mut p = WalkerParams::nominal();
        p.damping = [BASE_DAMPING * mult; 6];
        let mut env = WalkerEnv::from_params(&p).unwrap();
        env.set_state(&q(&[(0, 2.0), (4, -1.5)]), &q(&[(4, 1.0)]));
        let mut obs = vec![0.0f32; 24];
        for _ in 0..10 {
            env.step(&[0.0; 6], &mut obs);
        }
        assert!(env.data().contact().is_empty());
        // Relative knee speed is what damping acts on.
        env.qvel()[4]
    };
    let (low, nominal, high) = (
        knee_speed(1.3f64.powi(-3)),
        knee_speed(1.0),
        knee_speed(1.3f64.powi(3)),
    );
    assert!(low > nominal && nominal > high, "{low} {nominal} {high}");
    assert!(high < 0.97 * low, "{low} vs {high}");
}

/// A slipperier foot slides further when the walker is pushed along the floor.
#[test]
fn friction_resists_sliding() {
    let slide = |mu: f64| {
        let mut p = WalkerParams::nominal();
        for f in &mut p.friction {
            f[0] = mu;
        }
        let mut env = WalkerEnv::from_params(&p).unwrap();
        env.set_state(&q(&[(0, -0.002)]), &q(&[(1, 1.0)]));
        let mut obs = vec![0.0f32; 24];
        let heel = |e: &WalkerEnv| e.limbs()[3].0[0];
        let start = heel(&env);
        for _ in 0..4 {
            env.step(&[0.0; 6], &mut obs);
        }
        heel(&env) - start
    };
    let (slippery, grippy) = (slide(0.05), slide(2.0));
    assert!(
        slippery > grippy + 0.01,
        "slippery {slippery}, grippy {grippy}"
    );
}

#[test]
fn reward_standing_still_upright_on_flat_ground() {
    let mut env = WalkerEnv::from_params(&WalkerParams::nominal()).unwrap();
    env.set_state(&[0.0; 9], &[0.0; 9]);
    assert!((env.torso_height() - 1.3).abs() < 1e-12);
    let r = env.reward_parts();
    assert_eq!((r.standing, r.upright, r.moving), (1.0, 1.0, 0.0));
    // stand = 1, move = 0: reward = 1 * (0 + 1) / 6.
    assert!((r.reward - 1.0 / 6.0).abs() < 1e-12);
}

#[test]
fn reward_lying_down() {
    let mut env = WalkerEnv::from_params(&WalkerParams::nominal()).unwrap();
    // Torso horizontal (pitch 90 deg), its centre one radius above the floor.
    env.set_state(&q(&[(0, 0.07 - 1.3), (2, PI / 2.0)]), &[0.0; 9]);
    assert!((env.torso_height() - 0.07).abs() < 1e-12);
    let r = env.reward_parts();
    // Gaussian tolerance written as 0.1^(d^2) with d = (1 - 0.07) / 0.5.
    let d: f64 = (1.0 - 0.07) / 0.5;
    let standing = 0.1f64.powf(d * d);
    assert!(
        (r.standing - standing).abs() < 1e-12,
        "{} vs {standing}",
        r.standing
    );
    assert!((r.upright - 0.5).abs() < 1e-12);
    let expected = (3.0 * standing + 0.5) / 4.0 / 6.0;
    assert!((r.reward - expected).abs() < 1e-12);
}

#[test]
fn reward_moving_along_a_slope() {
    let s = 0.2f64;
    let mut p = WalkerParams::nominal();
    p.slope = s;
    let mut sloped = WalkerEnv::from_params(&p).unwrap();
    let mut flat = WalkerEnv::from_params(&WalkerParams::nominal()).unwrap();
    for (speed, moving) in [(1.0, 1.0), (0.5, 0.5), (0.75, 0.75)] {
        // The whole walker translating uphill along the floor at `speed`.
        let v = q(&[(0, speed * s.sin()), (1, speed * s.cos())]);
        sloped.set_state(&[0.0; 9], &v);
        assert!((sloped.speed_along_floor() - speed).abs() < 1e-12);
        // The speed is the walker's one measure (the CLI test of `eval` sees it through the
        // oracle's wrapper).
        let mut m = [f64::NAN];
        assert_eq!(sloped.measure_names(), ["speed"]);
        sloped.measure(&mut m);
        assert_eq!(m[0], sloped.speed_along_floor());
        // 1.3 above the origin is 1.3 cos(s) above the tilted floor: still standing.
        assert!((sloped.torso_height() - 1.3 * s.cos()).abs() < 1e-12);
        let r = sloped.reward_parts();
        assert!((r.moving - moving).abs() < 1e-12);
        assert!((r.reward - (5.0 * moving + 1.0) / 6.0).abs() < 1e-12);
        // The same motion on flat ground counts only its horizontal part, speed * cos(s),
        // and penalises nothing for the vertical part.
        flat.set_state(&[0.0; 9], &v);
        let rf = flat.reward_parts();
        let hm = (1.0 - (1.0 - speed * s.cos()) / 0.5 * 0.5).clamp(0.0, 1.0);
        assert!((rf.moving - hm).abs() < 1e-12, "{} vs {hm}", rf.moving);
        assert!(rf.reward < r.reward);
    }
    // Moving downhill earns nothing for motion.
    sloped.set_state(&[0.0; 9], &q(&[(0, -s.sin()), (1, -s.cos())]));
    assert_eq!(sloped.reward_parts().moving, 0.0);
}

#[test]
fn a_task_with_a_target_speed_rewards_that_speed() {
    let mut p = WalkerParams::nominal();
    p.target_speed = 0.5;
    let mut env = WalkerEnv::from_params(&p).unwrap();
    for (speed, moving) in [(0.5, 1.0), (0.75, 0.5), (0.25, 0.5), (1.0, 0.0), (1.5, 0.0)] {
        env.set_state(&[0.0; 9], &q(&[(1, speed)]));
        let r = env.reward_parts();
        assert!((r.moving - moving).abs() < 1e-12, "{speed}: {}", r.moving);
    }
    // The same task vector through set_task: the target travels with the task.
    let mut nominal = WalkerEnv::from_params(&WalkerParams::nominal()).unwrap();
    let task = Task {
        split: trmrl_envs::Split::Test,
        index: 3,
        params: p.to_vec(),
    };
    nominal.set_task(&task).unwrap();
    nominal.set_state(&[0.0; 9], &q(&[(1, 1.5)]));
    assert_eq!(nominal.reward_parts().moving, 0.0);
    p.target_speed = -0.1;
    assert!(WalkerEnv::from_params(&p).is_err());
}

/// The authors' family draws the tasks it drew before the target speed existed: values of
/// `train/2` at task seed 0 as `trmrl env info --show 3` printed them then (4 decimals).
#[test]
fn the_authors_tasks_are_the_tasks_of_before() {
    let t = &WalkerFamily::default().tasks(0).train[2];
    for (j, before) in [
        (0, 741.3095),
        (7, 1.0157),
        (28, 0.0598),
        (34, 0.1591),
        (35, 0.1219),
    ] {
        assert!((t.params[j] - before).abs() < 6e-5, "{j}: {}", t.params[j]);
    }
    assert_eq!(t.params[36], 0.0);
    // A vector of 36 numbers, from before, reads as the same task with the authors' goal.
    let p = WalkerParams::from_slice(&t.params[..36]).unwrap();
    assert_eq!(p.to_vec(), t.params);
    assert!(WalkerParams::from_slice(&t.params[..35]).is_err());
}

#[test]
fn the_speed_preset_varies_the_goal_and_keeps_the_authors_tasks() {
    let paper = WalkerFamily::default().tasks(21);
    let speed = WalkerFamily::new(WalkerConfig::preset("speed").unwrap())
        .unwrap()
        .tasks(21);
    assert!(
        paper
            .train
            .iter()
            .chain(&paper.test)
            .all(|t| t.params[36] == 0.0)
    );
    let targets: Vec<f64> = speed.train.iter().map(|t| t.params[36]).collect();
    assert!(targets.iter().all(|v| (0.25..=1.75).contains(v)));
    assert!(targets.iter().any(|&v| v < 0.4) && targets.iter().any(|&v| v > 1.5));
    // The target is drawn after the physics: the first task's physics is the authors'.
    assert_eq!(paper.train[0].params[..36], speed.train[0].params[..36]);
    // The oracle sees the target among the varying parameters.
    let norm = trmrl_envs::oracle::ParamNormalizer::of(
        &WalkerFamily::new(WalkerConfig::preset("speed").unwrap()).unwrap(),
    );
    assert_eq!(norm.names.last().map(String::as_str), Some("target_speed"));
    let paper_norm = trmrl_envs::oracle::ParamNormalizer::of(&WalkerFamily::default());
    assert_eq!(paper_norm.len() + 1, norm.len());
}

#[test]
fn task_sampling_reproducible_disjoint_in_range() {
    let fam = WalkerFamily::default();
    let a = fam.tasks(21);
    assert_eq!((a.train.len(), a.test.len()), (120, 30));
    assert_eq!(a, fam.tasks(21));
    assert_ne!(a.train, fam.tasks(22).train);
    for t in &a.test {
        assert!(!a.train.iter().any(|u| u.params == t.params));
    }
    let info = fam.params();
    assert_eq!(info.len(), N_PARAMS);
    for t in a.train.iter().chain(&a.test) {
        for (v, p) in t.params.iter().zip(&info) {
            assert!(
                *v >= p.range.0 * (1.0 - 1e-12) - 1e-12 && *v <= p.range.1 * (1.0 + 1e-12) + 1e-12,
                "{} = {v} outside {:?}",
                p.name,
                p.range
            );
        }
    }
    // Exponents spread over their whole range: log_1.3 of the torso density's multiplier.
    let e: Vec<f64> = a
        .train
        .iter()
        .map(|t| (t.params[0] / 1000.0).ln() / 1.3f64.ln())
        .collect();
    assert!(e.iter().any(|&x| x < -2.0) && e.iter().any(|&x| x > 2.0));
    let slopes: Vec<f64> = a.train.iter().map(|t| t.params[35]).collect();
    assert!(slopes.iter().any(|&x| x < -0.1) && slopes.iter().any(|&x| x > 0.1));

    // With every kind switched off all tasks are the nominal walker.
    let cfg = WalkerConfig {
        n_train: 4,
        n_test: 2,
        ..WalkerConfig::default()
    }
    .only(&[])
    .unwrap();
    let fixed = WalkerFamily::new(cfg).unwrap().tasks(1);
    assert!(
        fixed
            .train
            .iter()
            .all(|t| t.params == WalkerParams::nominal().to_vec())
    );
}

#[test]
fn vec_env_on_two_threads_equals_sequential() {
    let fam = WalkerFamily::default();
    let tasks = fam.sample_tasks(4, 0, 5);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut venv = VecEnv::new(fam.make_envs(&tasks.train).unwrap()).unwrap();
    let seeds = [1, 2, 3, 4];
    let mut obs = vec![0.0f32; 4 * 24];
    let actions: Vec<f32> = (0..24).map(|i| ((i * 7 % 11) as f32 / 5.5) - 1.0).collect();
    let mut outs = vec![
        trmrl_envs::StepOutcome {
            reward: 0.0,
            terminated: false,
            truncated: false
        };
        4
    ];
    pool.install(|| {
        venv.reset(&seeds, &mut obs);
        for _ in 0..5 {
            venv.step(&actions, &mut obs, &mut outs);
        }
    });
    for i in 0..4 {
        let mut env = fam.make_env(&tasks.train[i]).unwrap();
        let mut o = vec![0.0f32; 24];
        env.reset(seeds[i], &mut o);
        let mut last = None;
        for _ in 0..5 {
            last = Some(env.step(&actions[6 * i..6 * i + 6], &mut o));
        }
        assert_eq!(&obs[24 * i..24 * i + 24], &o[..]);
        assert_eq!(outs[i], last.unwrap());
    }
}

#[test]
fn full_episode_through_rollout_truncates_at_200() {
    let fam = WalkerFamily::default();
    let tasks = fam.sample_tasks(1, 0, 2);
    let mut env = fam.make_env(&tasks.train[0]).unwrap();
    let mut pol = RandomPolicy::new(env.spec(), 1);
    let mut buf = Transitions::new(24, 6);
    let stats = rollout(env.as_mut(), &mut |s, a| pol.act(s, a), 3, &mut buf);
    assert_eq!(stats.len, 200);
    assert_eq!(buf.len(), 200);
    assert!(stats.ret >= 0.0 && stats.ret <= 200.0);
    assert!(buf.done.iter().all(|&d| d == 0.0));
    assert!(buf.obs.iter().all(|x| x.is_finite()));
}

#[test]
fn bad_tasks_are_one_line_errors() {
    let mut env = WalkerEnv::from_params(&WalkerParams::nominal()).unwrap();
    let mut t = task_of(&WalkerParams::nominal());
    t.params.truncate(35);
    let e = Env::set_task(&mut env, &t).unwrap_err().to_string();
    assert!(e.contains("walker") && !e.contains('\n'), "{e}");
    let mut t = task_of(&WalkerParams::nominal());
    t.params[34] = 0.0;
    assert!(WalkerEnv::new(&t).is_err());
    assert!(trmrl_walker::family("cheetah").is_err());
    assert!(trmrl_walker::check_mujoco().is_ok());
}

#[test]
fn frames_show_the_tilted_floor_and_the_limbs() {
    let mut p = WalkerParams::nominal();
    p.slope = 0.15;
    let mut env = WalkerEnv::from_params(&p).unwrap();
    env.set_state(&[0.0; 9], &[0.0; 9]);
    let frame = env.frame();
    // The first shape is the floor, rising at the slope.
    match &frame.shapes[0] {
        trmrl_envs::Shape::Line { a, b, .. } => {
            let rise = (b[1] - a[1]) / (b[0] - a[0]);
            assert!((rise - 0.15f64.tan()).abs() < 1e-9, "floor rises {rise}");
        }
        other => panic!("floor should be a line, got {other:?}"),
    }
    // Upright: the torso's axis is vertical, from 1.0 to 1.6 m.
    let limbs = env.limbs();
    assert!((limbs[0].0[1] - 1.0).abs() < 1e-12 && (limbs[0].1[1] - 1.6).abs() < 1e-12);
    let dir = std::env::temp_dir().join(format!("trmrl-walker-frame-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("strip.png");
    trmrl_envs::draw::frame_strip(&[frame.clone(), frame], &png, 2, 64).unwrap();
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    std::fs::remove_dir_all(&dir).ok();
}

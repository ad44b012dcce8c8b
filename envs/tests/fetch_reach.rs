//! FetchReach-v4 / FetchReachDense-v4: the arm's kinematics, the task's rules, and the figures
//! Gymnasium-Robotics reaches (proportional controller 100% success, random policy about 6%).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Instant;

use dojo_envs::fetch_reach::kinematics::{
    self, Ik, Joints, LOWER, N_JOINTS, UPPER, forward, gripper_down, jacobian, within_limits,
};
use dojo_envs::fetch_reach::{self, FetchReach, INITIAL_JOINTS};
use dojo_envs::{
    Batched, Env, EnvError, EnvRng, GoalSpec, ParamValue, Params, ResetOptions, RewardType, make,
    make_vec,
};
use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};

// ---- allocation counting, per thread so tests running in parallel do not disturb each other ----

struct CountingAlloc;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: defers to the system allocator; the counter is a const-initialised thread-local, which
// never allocates.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

// ---- helpers ----

const START: [f64; 3] = [1.3418, 0.7491, 0.5347];
const EPISODES: u64 = 50;

fn params(pairs: &[(&str, ParamValue)]) -> Params {
    pairs
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect()
}

fn dense_env() -> Batched<FetchReach> {
    Batched::new(FetchReach::new_dense(&Params::new(), 1).expect("default parameters are valid"))
}

fn sparse_env() -> Batched<FetchReach> {
    Batched::new(FetchReach::new(&Params::new(), 1).expect("default parameters are valid"))
}

/// Gymnasium-Robotics' reference controller: a = clip(10 (goal - grip), -1, 1), gripper 0.
fn proportional(obs: &[f32]) -> [f32; 4] {
    let mut a = [0.0; 4];
    for k in 0..3 {
        a[k] = (10.0 * (obs[13 + k] - obs[10 + k])).clamp(-1.0, 1.0);
    }
    a
}

struct Episode {
    ret: f64,
    final_distance: f32,
    steps: u32,
}

/// Runs one seeded episode to its time limit, checking on every step that the joints respect
/// their limits and that the goal lies in the box around the start.
fn run(
    env: &mut Batched<FetchReach>,
    seed: u64,
    mut policy: impl FnMut(&[f32]) -> [f32; 4],
) -> Episode {
    let obs = env
        .reset(Some(seed), &ResetOptions::default())
        .expect("reset")
        .to_vec();
    let range = 0.15;
    let start = env.physics().initial_grip_position();
    for k in 0..3 {
        let offset = f64::from(obs[13 + k]) - start[k];
        assert!(
            offset.abs() <= range + 1e-6,
            "goal offset {offset} on axis {k}"
        );
    }
    let mut obs = obs;
    let mut ret = 0.0;
    let mut steps = 0;
    loop {
        let action = policy(&obs);
        let step = env.step(&action).expect("step");
        ret += step.reward;
        steps += 1;
        obs.copy_from_slice(step.observation);
        let done = step.done();
        // No jumps: the gripper moves at most the 0.05 m per axis an action can ask for.
        let moved = GoalSpec::distance(&obs[5..8], &[0.0; 3]);
        assert!(
            moved <= 0.05 * 3f32.sqrt() + 1e-4,
            "seed {seed}: moved {moved} m"
        );
        let q = Joints::from(env.physics().joint_positions(0));
        assert!(
            within_limits(&q),
            "seed {seed}, step {steps}: joints {q:?} outside limits"
        );
        if done {
            break;
        }
    }
    Episode {
        ret,
        final_distance: GoalSpec::distance(&obs[10..13], &obs[13..16]),
        steps,
    }
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

// ---- the task figures ----

#[test]
fn proportional_controller_reaches_every_goal() {
    let mut env = dense_env();
    let episodes: Vec<Episode> = (0..EPISODES)
        .map(|s| run(&mut env, s, proportional))
        .collect();
    let returns: Vec<f64> = episodes.iter().map(|e| e.ret).collect();
    let successes = episodes.iter().filter(|e| e.final_distance < 0.05).count();
    let worst = episodes
        .iter()
        .map(|e| e.final_distance)
        .fold(0.0f32, f32::max);
    let (mean, std) = mean_std(&returns);
    println!(
        "proportional controller, FetchReachDense-v4: success {successes}/{EPISODES}, \
         return {mean:.3} +- {std:.3}, worst final distance {worst:.2e} m"
    );
    assert!(episodes.iter().all(|e| e.steps == 50));
    assert_eq!(successes, EPISODES as usize);
    assert!(mean > -1.0, "mean dense return {mean}");
}

#[test]
fn random_policy_rarely_succeeds() {
    let mut env = dense_env();
    let mut rng = EnvRng::seed_from_u64(12345);
    let mut episodes = Vec::new();
    for s in 0..EPISODES {
        episodes.push(run(&mut env, 1000 + s, |_| {
            std::array::from_fn(|_| rng.random_range(-1.0..1.0))
        }));
    }
    let returns: Vec<f64> = episodes.iter().map(|e| e.ret).collect();
    let successes = episodes.iter().filter(|e| e.final_distance < 0.05).count();
    let (mean, std) = mean_std(&returns);
    println!(
        "uniform random policy, FetchReachDense-v4: success {successes}/{EPISODES}, \
         return {mean:.3} +- {std:.3}"
    );
    assert!(
        (successes as f64) < 0.2 * EPISODES as f64,
        "{successes} successes"
    );
}

#[test]
fn goals_fill_the_box_around_the_start() {
    let mut env = sparse_env();
    let start = env.physics().initial_grip_position();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for seed in 0..500 {
        let obs = env.reset(Some(seed), &ResetOptions::default()).unwrap();
        for k in 0..3 {
            let offset = f64::from(obs[13 + k]) - start[k];
            assert!(offset.abs() <= 0.15 + 1e-6, "offset {offset}");
            lo[k] = lo[k].min(offset);
            hi[k] = hi[k].max(offset);
            // The episode starts at the start position, at rest.
            assert_eq!(obs[k], start[k] as f32);
            assert_eq!(obs[10 + k], start[k] as f32);
            assert_eq!(obs[5 + k], 0.0);
        }
    }
    // Uniform over the whole box, not a corner of it.
    for k in 0..3 {
        assert!(
            lo[k] < -0.14 && hi[k] > 0.14,
            "axis {k}: [{}, {}]",
            lo[k],
            hi[k]
        );
    }
}

// ---- kinematics ----

#[test]
fn start_configuration_puts_the_grip_at_gymnasiums_start_pointing_down() {
    let q = Joints::from(INITIAL_JOINTS);
    assert!(within_limits(&q));
    let frames = forward(&q);
    let error = (frames.grip - Vector3::from(START)).norm();
    assert!(
        error < 1e-3,
        "grip {:?} is {error} m from the start",
        frames.grip
    );
    // The gripper points along its x axis; pointing down means that axis is world -z.
    let pointing = frames.rotation.column(0).into_owned();
    assert!((pointing - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
    assert!((frames.rotation - gripper_down()).norm() < 1e-6);
    let env = sparse_env();
    assert_eq!(env.physics().joint_positions(0), INITIAL_JOINTS);
}

#[test]
fn all_zero_joints_stretch_the_arm_forward_along_x() {
    // Sum of the chain offsets: a check that the offsets are wired in the right order.
    let frames = forward(&Joints::zeros());
    let x = 0.405 + 0.2869 - 0.0869 + 0.1195 + 0.117 + 0.219 + 0.133 + 0.197 + 0.1245;
    let x = x + 0.1385 + 0.1664 + 0.02;
    let z = 0.3774 + kinematics::TORSO_LIFT + 0.3486 + 0.06;
    let expected = Vector3::new(x, 0.48 + 0.2641, z);
    assert!((frames.grip - expected).norm() < 1e-12, "{:?}", frames.grip);
    assert_eq!(frames.rotation, Matrix3::identity());
}

fn random_joints(rng: &mut EnvRng) -> Joints {
    Joints::from_fn(|i, _| {
        let (lo, hi) = (LOWER[i].max(-3.0), UPPER[i].min(3.0));
        rng.random_range(lo..hi)
    })
}

#[test]
fn jacobian_matches_finite_differences_of_forward_kinematics() {
    let mut rng = EnvRng::seed_from_u64(7);
    let h = 1e-6;
    for _ in 0..50 {
        let q = random_joints(&mut rng);
        let frames = forward(&q);
        let j = jacobian(&frames);
        for i in 0..N_JOINTS {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let (fp, fm) = (forward(&qp), forward(&qm));
            let v = (fp.grip - fm.grip) / (2.0 * h);
            // dR/dq R^T is the skew matrix of the angular velocity per unit joint rate.
            let s = (fp.rotation - fm.rotation) / (2.0 * h) * frames.rotation.transpose();
            let w = Vector3::new(s[(2, 1)], s[(0, 2)], s[(1, 0)]);
            let jv = j.fixed_view::<3, 1>(0, i).into_owned();
            let jw = j.fixed_view::<3, 1>(3, i).into_owned();
            assert!((jv - v).norm() < 1e-7, "joint {i}: J_v {jv:?} vs {v:?}");
            assert!((jw - w).norm() < 1e-7, "joint {i}: J_w {jw:?} vs {w:?}");
        }
    }
}

/// Whether a target is beyond the arm's reach with the gripper pointing down: the wrist (0.3249
/// m above the grip) must lie within the upper arm plus forearm (0.6735 m) of the shoulder-lift
/// joint, which the pan can swing around a 0.117 m circle about the pan axis.
fn beyond_full_extension(target: &Vector3<f64>) -> bool {
    let wrist = target + Vector3::new(0.0, 0.0, 0.1385 + 0.1664 + 0.02);
    let (pan_x, pan_y) = (0.405 + 0.2869 - 0.0869 + 0.1195, 0.48 + 0.2641);
    let shoulder_z = 0.3774 + kinematics::TORSO_LIFT + 0.3486 + 0.06;
    let horizontal = (wrist.x - pan_x).hypot(wrist.y - pan_y) - 0.117;
    let reach = 0.219 + 0.133 + 0.197 + 0.1245;
    horizontal.hypot(wrist.z - shoulder_z) > reach - 0.005
}

#[test]
fn ik_reaches_targets_in_the_goal_box_within_a_few_steps() {
    let mut rng = EnvRng::seed_from_u64(11);
    let ik = Ik::default();
    let down = gripper_down();
    let (mut reached, mut skipped, mut most_calls) = (0, 0, 0);
    while reached < 100 {
        let target = Vector3::from(START) + Vector3::from_fn(|_, _| rng.random_range(-0.15..0.15));
        if beyond_full_extension(&target) {
            skipped += 1;
            continue;
        }
        let mut q = Joints::from(INITIAL_JOINTS);
        let mut calls = 0;
        let frames = loop {
            calls += 1;
            let frames = ik.solve(&mut q, &target, &down);
            assert!(within_limits(&q), "{q:?}");
            if (frames.grip - target).norm() < 1e-3 || calls == 10 {
                break frames;
            }
        };
        let error = (frames.grip - target).norm();
        assert!(
            error < 1e-3,
            "target {target:?}: {error} m off after {calls} calls"
        );
        assert!((frames.rotation - down).norm() < 1e-2);
        most_calls = most_calls.max(calls);
        reached += 1;
    }
    println!("IK: 100 targets reached to < 1 mm in at most {most_calls} calls; {skipped} skipped");
    // Only a sliver of the box's far corners lies past full extension.
    assert!(skipped <= 3, "{skipped} targets skipped");
    assert!(most_calls <= 5);
}

#[test]
fn ik_never_leaves_the_joint_limits_even_for_targets_out_of_reach() {
    let mut rng = EnvRng::seed_from_u64(13);
    let ik = Ik::default();
    let down = gripper_down();
    for _ in 0..200 {
        let mut q = random_joints(&mut rng);
        let target = Vector3::from(START) + Vector3::from_fn(|_, _| rng.random_range(-2.0..2.0));
        for _ in 0..20 {
            let frames = ik.solve(&mut q, &target, &down);
            assert!(within_limits(&q), "{q:?}");
            assert!(frames.grip.iter().all(|x| x.is_finite()));
        }
    }
}

// ---- the environment's rules ----

#[test]
fn observation_layout_and_velocity() {
    let mut env = sparse_env();
    let obs0 = env
        .reset(Some(3), &ResetOptions::default())
        .unwrap()
        .to_vec();
    assert_eq!(obs0.len(), fetch_reach::OBS_DIM);
    let step = env.step(&[1.0, -0.5, 0.25, 1.0]).unwrap();
    let obs = step.observation;
    for k in 0..3 {
        // The gripper moved by 0.05 a, and the observed velocity * dt is that displacement.
        let moved = obs[k] - obs0[k];
        let asked = 0.05 * [1.0, -0.5, 0.25][k];
        assert!((moved - asked).abs() < 1e-5, "axis {k}: moved {moved}");
        assert!((obs[5 + k] - moved).abs() < 1e-6);
        assert_eq!(obs[10 + k], obs[k]);
        assert_eq!(obs[13 + k], obs0[13 + k], "the goal stays");
    }
    // Fingers blocked: positions and velocities 0, whatever a[3] says.
    assert_eq!([obs[3], obs[4], obs[8], obs[9]], [0.0; 4]);
    let v = env.physics().grip_velocity(0);
    assert!((v[0] - 0.05 / fetch_reach::DT).abs() < 1e-3);
}

#[test]
fn actions_are_clipped_and_spaces_match_gymnasium() {
    let mut a = sparse_env();
    let mut b = sparse_env();
    a.reset(Some(5), &ResetOptions::default()).unwrap();
    b.reset(Some(5), &ResetOptions::default()).unwrap();
    let oa = a
        .step(&[7.0, -3.0, 1.5, -9.0])
        .unwrap()
        .observation
        .to_vec();
    let ob = b.step(&[1.0, -1.0, 1.0, 0.0]).unwrap().observation.to_vec();
    assert_eq!(oa, ob);
    let spec = Env::spec(&a);
    assert_eq!(
        spec.action_space.as_box().expect("a box").low,
        vec![-1.0; 4]
    );
    assert_eq!(
        spec.action_space.as_box().expect("a box").high,
        vec![1.0; 4]
    );
    assert!(
        spec.observation_space
            .low
            .iter()
            .all(|x| *x == f32::NEG_INFINITY)
    );
    assert!(
        spec.observation_space
            .high
            .iter()
            .all(|x| *x == f32::INFINITY)
    );
    assert_eq!(spec.observation_space.dim(), 16);
    assert_eq!(spec.max_episode_steps, Some(50));
    let goal = spec.goal.as_ref().unwrap();
    assert_eq!(
        (
            goal.observation.clone(),
            goal.achieved_goal.clone(),
            goal.desired_goal.clone()
        ),
        (0..10, 10..13, 13..16)
    );
}

#[test]
fn sparse_and_dense_rewards() {
    let mut sparse = sparse_env();
    let mut dense = dense_env();
    for seed in 0..10 {
        let obs = sparse
            .reset(Some(seed), &ResetOptions::default())
            .unwrap()
            .to_vec();
        dense.reset(Some(seed), &ResetOptions::default()).unwrap();
        let mut obs = obs;
        let mut sparse_rewards = Vec::new();
        loop {
            let action = proportional(&obs);
            let s = sparse.step(&action).unwrap();
            let (rs, done) = (s.reward, s.done());
            obs.copy_from_slice(s.observation);
            let d = dense.step(&action).unwrap();
            assert_eq!(d.observation, &obs[..], "same seed, same actions, same arm");
            // Rewards are those of the position after the step.
            let distance = GoalSpec::distance(&obs[10..13], &obs[13..16]);
            assert_eq!(d.reward, -f64::from(distance));
            assert_eq!(rs, if distance > 0.05 { -1.0 } else { 0.0 });
            assert!(!d.terminated, "FetchReach never terminates");
            sparse_rewards.push(rs);
            if done {
                break;
            }
        }
        // The controller needs a few steps to get there and then stays: -1s, then 0s.
        let first_zero = sparse_rewards.iter().position(|r| *r == 0.0).unwrap();
        assert!(sparse_rewards[first_zero..].iter().all(|r| *r == 0.0));
    }
}

#[test]
fn goal_env_view_agrees_with_step() {
    for (id, reward_type) in [
        (fetch_reach::ID, RewardType::Sparse),
        (fetch_reach::ID_DENSE, RewardType::Dense),
    ] {
        let mut env = make(id, &Params::new()).unwrap();
        assert_eq!(env.spec().goal.as_ref().unwrap().reward_type, reward_type);
        let mut obs = env
            .reset(Some(21), &ResetOptions::default())
            .unwrap()
            .to_vec();
        let mut rng = EnvRng::seed_from_u64(2);
        for t in 0..50 {
            // Mix the controller with noise so both sparse outcomes occur.
            let mut action = proportional(&obs);
            if t % 3 == 0 {
                action = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            }
            let step = env.step(&action).unwrap();
            let reward = step.reward;
            obs.copy_from_slice(step.observation);
            let goal_env = env.as_goal_env().expect("FetchReach is a goal env");
            assert_eq!(goal_env.achieved_goal(), &obs[10..13]);
            assert_eq!(goal_env.desired_goal(), &obs[13..16]);
            let relabelled =
                goal_env.compute_reward(goal_env.achieved_goal(), goal_env.desired_goal());
            assert_eq!(relabelled, reward, "{id}, step {t}");
            // Hindsight: the achieved goal as the desired one is a success.
            let own = goal_env.compute_reward(&obs[10..13], &obs[10..13]);
            assert_eq!(own, 0.0);
        }
    }
}

#[test]
fn same_seed_same_trajectory() {
    let trajectory = |seed| {
        let mut env = make(fetch_reach::ID_DENSE, &Params::new()).unwrap();
        let mut rng = EnvRng::seed_from_u64(99);
        let mut out: Vec<u32> = Vec::new();
        let first = env.reset(Some(seed), &ResetOptions::default()).unwrap();
        out.extend(first.iter().map(|x| x.to_bits()));
        for _ in 0..50 {
            let action: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let step = env.step(&action).unwrap();
            out.extend(step.observation.iter().map(|x| x.to_bits()));
            out.push(step.reward.to_bits() as u32);
        }
        out
    };
    assert_eq!(trajectory(4), trajectory(4));
    assert_ne!(trajectory(4), trajectory(5));
}

#[test]
fn vectorised_copies_run_independently_and_reset_at_the_limit() {
    let mut vec_env = make_vec(fetch_reach::ID, &Params::new(), 3).unwrap();
    let obs = vec_env.reset(Some(8)).unwrap().to_vec();
    // Copy i is seeded with 8 + i: its goal is that of a single env reset with that seed.
    let mut single = sparse_env();
    for i in 0..3 {
        let o = Env::reset(&mut single, Some(8 + i as u64), &ResetOptions::default()).unwrap();
        assert_eq!(&obs[16 * i..16 * (i + 1)], o);
    }
    let actions = [0.3f32; 12];
    for t in 1..=50 {
        let step = vec_env.step(&actions).unwrap();
        assert_eq!(step.truncated.iter().all(|x| *x), t == 50);
    }
}

#[test]
fn reset_state_is_rejected() {
    let mut env = make(fetch_reach::ID, &Params::new()).unwrap();
    let err = env
        .reset(Some(0), &ResetOptions::with_state([0.0; 7]))
        .unwrap_err();
    assert!(matches!(err, EnvError::InvalidState { .. }), "{err}");
}

#[test]
fn parameters_are_validated() {
    let invalid = [
        ("distance_threshold", ParamValue::Number(0.0)),
        ("distance_threshold", ParamValue::Number(2.0)),
        ("distance_threshold", ParamValue::Text("far".into())),
        ("target_range", ParamValue::Number(-0.1)),
        ("target_range", ParamValue::Number(0.5)),
        ("reward_type", ParamValue::Text("shaped".into())),
        ("reward_type", ParamValue::Number(1.0)),
        ("max_episode_steps", ParamValue::Number(0.0)),
        ("max_episode_steps", ParamValue::Number(10.5)),
    ];
    for id in [fetch_reach::ID, fetch_reach::ID_DENSE] {
        for (name, value) in &invalid {
            let err = make(id, &params(&[(name, value.clone())])).err().unwrap();
            assert!(
                matches!(&err, EnvError::InvalidParameter { name: n, .. } if n == name),
                "{id} {name}={value}: {err}"
            );
        }
        let err = make(id, &params(&[("gravity", 9.81.into())]))
            .err()
            .unwrap();
        assert!(matches!(err, EnvError::UnknownParameter { .. }), "{err}");
    }
}

#[test]
fn parameters_change_the_task() {
    // reward_type overrides the id's default, both ways.
    let env = make(fetch_reach::ID, &params(&[("reward_type", "dense".into())])).unwrap();
    assert_eq!(
        env.spec().goal.as_ref().unwrap().reward_type,
        RewardType::Dense
    );
    let env = make(
        fetch_reach::ID_DENSE,
        &params(&[("reward_type", "sparse".into())]),
    )
    .unwrap();
    assert_eq!(
        env.spec().goal.as_ref().unwrap().reward_type,
        RewardType::Sparse
    );

    // target_range 0 puts the goal on the start; a tiny threshold still counts it a success.
    let p = params(&[
        ("target_range", 0.0.into()),
        ("distance_threshold", 0.001.into()),
        ("max_episode_steps", 7.0.into()),
    ]);
    let mut env = make(fetch_reach::ID, &p).unwrap();
    assert_eq!(env.spec().goal.as_ref().unwrap().distance_threshold, 0.001);
    let obs = env
        .reset(Some(1), &ResetOptions::default())
        .unwrap()
        .to_vec();
    assert_eq!(obs[10..13], obs[13..16]);
    let mut steps = 0;
    loop {
        let step = env.step(&[0.0; 4]).unwrap();
        steps += 1;
        assert_eq!(step.reward, 0.0);
        if step.done() {
            assert!(step.truncated && !step.terminated);
            break;
        }
    }
    assert_eq!(steps, 7);
}

#[test]
fn stepping_does_not_allocate() {
    let mut env = dense_env();
    let mut obs = [0.0f32; 16];
    obs.copy_from_slice(env.reset(Some(0), &ResetOptions::default()).unwrap());
    let before = allocations();
    for _ in 0..4 {
        for _ in 0..50 {
            let step = env.step(&proportional(&obs)).unwrap();
            obs.copy_from_slice(step.observation);
        }
        obs.copy_from_slice(env.reset(None, &ResetOptions::default()).unwrap());
    }
    assert_eq!(allocations() - before, 0);
}

/// `cargo test --release -p dojo-envs --test fetch_reach -- --ignored --nocapture speed`
#[test]
#[ignore = "timing; run in release on an idle machine"]
fn speed() {
    let mut env = dense_env();
    let mut rng = EnvRng::seed_from_u64(0);
    let mut obs = [0.0f32; 16];
    obs.copy_from_slice(env.reset(Some(0), &ResetOptions::default()).unwrap());
    let mut bench = |name: &str, random: bool| {
        let episodes = 20_000;
        let t = Instant::now();
        for _ in 0..episodes {
            for _ in 0..50 {
                let action = if random {
                    std::array::from_fn(|_| rng.random_range(-1.0..1.0))
                } else {
                    proportional(&obs)
                };
                let step = env.step(&action).unwrap();
                obs.copy_from_slice(step.observation);
            }
            obs.copy_from_slice(env.reset(None, &ResetOptions::default()).unwrap());
        }
        let us = t.elapsed().as_secs_f64() * 1e6 / (episodes * 50) as f64;
        println!("FetchReachDense-v4, {name} actions: {us:.3} us/step (Env::step, one instance)");
        us
    };
    let p = bench("proportional", false);
    let r = bench("uniform random", true);
    assert!(p < 5.0 && r < 5.0);
}

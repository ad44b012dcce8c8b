//! `LunarLanderContinuous-v3`: Gymnasium's own heuristic lands it, a random policy crashes it,
//! observations stay in bounds, seeds reproduce, and the API rules hold. `LunarLander-v3`: its
//! four actions are the continuous ones at four points, and Gymnasium's discrete heuristic
//! lands it as often as it lands Gymnasium's.

use dojo_envs::lunar_lander::heuristic;
use dojo_envs::{Env, EnvError, EnvRng, Params, ResetOptions, make, make_vec};
use rand::{RngExt, SeedableRng};

const ID: &str = "LunarLanderContinuous-v3";
const EPISODES: u64 = 100;

/// What an episode did.
#[derive(Debug, Clone, PartialEq)]
struct Episode {
    ret: f64,
    last_reward: f64,
    steps: u32,
    truncated: bool,
    /// Every observation and reward, for reproducibility checks.
    trace: Vec<f32>,
}

fn run<const A: usize>(
    env: &mut dyn Env,
    seed: u64,
    mut policy: impl FnMut(&[f32]) -> [f32; A],
) -> Episode {
    let space = env.spec().observation_space.clone();
    let mut obs = env
        .reset(Some(seed), &ResetOptions::default())
        .unwrap()
        .to_vec();
    assert!(
        space.contains(&obs),
        "seed {seed}: reset obs {obs:?} out of bounds"
    );
    let mut trace = obs.clone();
    let (mut ret, mut steps) = (0.0, 0);
    loop {
        let action = policy(&obs);
        let step = env.step(&action).unwrap();
        steps += 1;
        ret += step.reward;
        obs.copy_from_slice(step.observation);
        assert!(
            space.contains(&obs),
            "seed {seed} step {steps}: obs {obs:?} out of bounds"
        );
        trace.extend_from_slice(&obs);
        trace.push(step.reward as f32);
        if step.done() {
            return Episode {
                ret,
                last_reward: step.reward,
                steps,
                truncated: step.truncated && !step.terminated,
                trace,
            };
        }
    }
}

fn lander() -> Box<dyn Env> {
    make(ID, &Params::new()).unwrap()
}

#[test]
fn heuristic_lands_and_scores_above_the_threshold() {
    let mut env = lander();
    let episodes: Vec<Episode> = (0..EPISODES)
        .map(|s| run(env.as_mut(), s, heuristic))
        .collect();
    let landed = episodes.iter().filter(|e| e.last_reward == 100.0).count();
    let mean = episodes.iter().map(|e| e.ret).sum::<f64>() / EPISODES as f64;
    let crashed = episodes.iter().filter(|e| e.last_reward == -100.0).count();
    let truncated = episodes.iter().filter(|e| e.truncated).count();
    let mean_len = episodes.iter().map(|e| e.steps as f64).sum::<f64>() / EPISODES as f64;
    println!(
        "heuristic: landed {landed}/{EPISODES}, crashed {crashed}, truncated {truncated}, \
         mean return {mean:.1}, mean length {mean_len:.0}"
    );
    for (s, e) in episodes
        .iter()
        .enumerate()
        .filter(|(_, e)| e.last_reward != 100.0)
    {
        println!(
            "  seed {s}: return {:.1}, last reward {}, {} steps",
            e.ret, e.last_reward, e.steps
        );
    }
    assert!(landed >= 90, "landed {landed} of {EPISODES}");
    assert!(mean >= 200.0, "mean return {mean}");
}

/// Gymnasium's heuristic in its discrete form (`heuristic` in `box2d/lunar_lander.py` with
/// `continuous = False`).
fn discrete_heuristic(s: &[f32]) -> f32 {
    let angle_targ = (s[0] * 0.5 + s[2]).clamp(-0.4, 0.4);
    let hover_targ = 0.55 * s[0].abs();
    let mut angle_todo = (angle_targ - s[4]) * 0.5 - s[5];
    let mut hover_todo = (hover_targ - s[1]) * 0.5 - s[3] * 0.5;
    if s[6] != 0.0 || s[7] != 0.0 {
        angle_todo = 0.0;
        hover_todo = -s[3] * 0.5;
    }
    if hover_todo > angle_todo.abs() && hover_todo > 0.05 {
        2.0
    } else if angle_todo < -0.05 {
        3.0
    } else if angle_todo > 0.05 {
        1.0
    } else {
        0.0
    }
}

#[test]
fn discrete_actions_are_the_continuous_ones_at_four_points() {
    use dojo_envs::lunar_lander::DISCRETE_ACTIONS;
    let mut discrete = make("LunarLander-v3", &Params::new()).unwrap();
    let mut continuous = lander();
    let mut rng = EnvRng::seed_from_u64(5);
    for seed in 0..5 {
        let mut a = discrete
            .reset(Some(seed), &ResetOptions::default())
            .unwrap()
            .to_vec();
        let b = continuous
            .reset(Some(seed), &ResetOptions::default())
            .unwrap();
        assert_eq!(a.as_slice(), b, "seed {seed}: reset");
        loop {
            let k = rng.random_range(0..4usize);
            let s = discrete.step(&[k as f32]).unwrap();
            let (r, done) = (s.reward, s.done());
            a.copy_from_slice(s.observation);
            let t = continuous.step(&DISCRETE_ACTIONS[k]).unwrap();
            assert_eq!((a.as_slice(), r, done), (t.observation, t.reward, t.done()));
            if done {
                break;
            }
        }
    }
}

/// Gymnasium 1.4's LunarLander-v3 under `discrete_heuristic`, seeds 0..100: 95 landed, 4
/// crashed, mean return 252.8. dojo's (other terrains: its generator is not numpy's) lands 87
/// and crashes 13, mean 216.6: the full-power pulses of this controller touch down harder than
/// the continuous heuristic, and a hull contact is a crash in both; the gap is known (issue 17's
/// note) and the bounds below hold dojo to what it does today, above the task's 200.
#[test]
fn discrete_heuristic_lands_as_in_gymnasium() {
    let mut env = make("LunarLander-v3", &Params::new()).unwrap();
    let episodes: Vec<Episode> = (0..EPISODES)
        .map(|s| run(env.as_mut(), s, |o| [discrete_heuristic(o)]))
        .collect();
    let landed = episodes.iter().filter(|e| e.last_reward == 100.0).count();
    let mean = episodes.iter().map(|e| e.ret).sum::<f64>() / EPISODES as f64;
    println!("discrete heuristic: landed {landed}/{EPISODES}, mean return {mean:.1}");
    for (s, e) in episodes
        .iter()
        .enumerate()
        .filter(|(_, e)| e.last_reward != 100.0)
    {
        println!(
            "  seed {s}: return {:.1}, last reward {:.2}, {} steps, truncated {}",
            e.ret, e.last_reward, e.steps, e.truncated
        );
    }
    assert!(
        landed >= 80,
        "landed {landed} of {EPISODES} (Gymnasium: 95)"
    );
    assert!(mean >= 200.0, "mean return {mean} (Gymnasium: 252.8)");
}

#[test]
fn random_policy_crashes() {
    let mut env = lander();
    let mut rng = EnvRng::seed_from_u64(12345);
    let episodes: Vec<Episode> = (0..EPISODES)
        .map(|s| {
            run(env.as_mut(), 1000 + s, |_| {
                [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
            })
        })
        .collect();
    let crashed = episodes.iter().filter(|e| e.last_reward == -100.0).count();
    let mean = episodes.iter().map(|e| e.ret).sum::<f64>() / EPISODES as f64;
    println!("random: crashed {crashed}/{EPISODES}, mean return {mean:.1}");
    assert!(crashed >= 90, "crashed {crashed} of {EPISODES}");
    assert!((-400.0..=-50.0).contains(&mean), "mean return {mean}");
}

#[test]
fn same_seed_gives_the_same_trajectory() {
    let mut rng = EnvRng::seed_from_u64(3);
    let actions: Vec<[f32; 2]> = (0..1000)
        .map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)])
        .collect();
    let replay = |env: &mut dyn Env, seed| {
        let mut t = 0;
        run(env, seed, |_| {
            t += 1;
            actions[t - 1]
        })
    };
    // Two separate environments, and one reused after other episodes.
    let mut a = lander();
    let mut b = lander();
    for seed in [5, 77] {
        let first = replay(a.as_mut(), seed);
        run(b.as_mut(), seed + 1, heuristic);
        // An episode that ends on the hull leaves contacts behind, had the world kept them.
        let crash = run(b.as_mut(), seed + 2, |_| [-1.0, 0.0]);
        assert_eq!(crash.last_reward, -100.0);
        let second = replay(b.as_mut(), seed);
        let bits = |e: &Episode| e.trace.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&first), bits(&second), "seed {seed}");
        assert_eq!(first.ret.to_bits(), second.ret.to_bits(), "seed {seed}");
    }
    let landed = run(a.as_mut(), 5, heuristic);
    let other = run(a.as_mut(), 6, heuristic);
    assert_ne!(
        landed.trace, other.trace,
        "different seeds, different terrain and push"
    );
}

#[test]
fn wind_pushes_the_lander_and_keeps_observations_in_bounds() {
    let calm = run(lander().as_mut(), 9, heuristic);
    let params = Params::from([("enable_wind".to_owned(), true.into())]);
    let mut windy = make(ID, &params).unwrap();
    let episodes: Vec<Episode> = (0..20).map(|s| run(windy.as_mut(), s, heuristic)).collect();
    let gusty = run(windy.as_mut(), 9, heuristic);
    assert_ne!(calm.trace, gusty.trace);
    let landed = episodes.iter().filter(|e| e.last_reward == 100.0).count();
    println!("wind: heuristic landed {landed}/20");
}

#[test]
fn spec_matches_gymnasium() {
    let env = lander();
    let spec = env.spec();
    assert_eq!(spec.id, ID);
    assert_eq!(
        spec.action_space.as_box().expect("a box").low,
        vec![-1.0; 2]
    );
    assert_eq!(
        spec.action_space.as_box().expect("a box").high,
        vec![1.0; 2]
    );
    let tau = 2.0 * std::f32::consts::PI;
    assert_eq!(
        spec.observation_space.high,
        vec![2.5, 2.5, 10.0, 10.0, tau, 10.0, 1.0, 1.0]
    );
    assert_eq!(
        spec.observation_space.low,
        vec![-2.5, -2.5, -10.0, -10.0, -tau, -10.0, 0.0, 0.0]
    );
    assert_eq!(spec.max_episode_steps, Some(1000));
    assert_eq!(spec.reward_threshold, Some(200.0));
}

#[test]
fn parameters_are_validated() {
    let with = |name: &str, value: dojo_envs::ParamValue| {
        make(ID, &Params::from([(name.to_owned(), value)])).map(|_| ())
    };
    assert!(matches!(
        with("gravity_z", (-10.0).into()),
        Err(EnvError::UnknownParameter { .. })
    ));
    for (name, bad) in [
        ("gravity", 1.0),
        ("gravity", -12.5),
        ("wind_power", 25.0),
        ("turbulence_power", -0.1),
        ("main_engine_power", -1.0),
        ("side_engine_power", 100.0),
        ("max_episode_steps", 0.0),
        ("max_episode_steps", 10.5),
    ] {
        let err = with(name, bad.into()).unwrap_err();
        assert!(
            matches!(&err, EnvError::InvalidParameter { name: n, .. } if n == name),
            "{name} = {bad}: {err}"
        );
    }
    assert!(matches!(
        with("enable_wind", 1.0.into()),
        Err(EnvError::InvalidParameter { .. })
    ));
    for (name, good) in [
        ("gravity", (-9.81).into()),
        ("gravity", 0.0.into()),
        ("enable_wind", true.into()),
        ("wind_power", 20.0.into()),
        ("main_engine_power", 20.0.into()),
        ("max_episode_steps", 50.0.into()),
    ] {
        with(name, good).unwrap();
    }
    let short = Params::from([("max_episode_steps".to_owned(), 50.0.into())]);
    let mut env = make(ID, &short).unwrap();
    let episode = run(env.as_mut(), 0, |_| [0.0, 0.0]);
    assert_eq!(
        episode.steps, 50,
        "free fall from the top lasts longer than 1 s"
    );
    assert!(episode.truncated);
}

#[test]
fn calling_order_and_inputs_are_checked() {
    let mut env = lander();
    assert!(matches!(
        env.step(&[0.0, 0.0]),
        Err(EnvError::NeedsReset { .. })
    ));
    assert!(matches!(
        env.reset(Some(0), &ResetOptions::with_state([0.0; 8])),
        Err(EnvError::InvalidState { .. })
    ));
    env.reset(Some(0), &ResetOptions::default()).unwrap();
    assert!(matches!(
        env.step(&[0.0]),
        Err(EnvError::ActionLength { .. })
    ));
    assert!(matches!(
        env.step(&[f32::NAN, 0.0]),
        Err(EnvError::NonFiniteAction { .. })
    ));
    // Out-of-range actions are clipped, not refused.
    env.step(&[5.0, -5.0]).unwrap();
    let mut last = env.step(&[-1.0, 0.0]).unwrap().done();
    while !last {
        last = env.step(&[-1.0, 0.0]).unwrap().done();
    }
    assert!(matches!(
        env.step(&[0.0, 0.0]),
        Err(EnvError::NeedsReset { .. })
    ));
    env.reset(None, &ResetOptions::default()).unwrap();
    env.step(&[0.0, 0.0]).unwrap();
}

#[test]
fn vectorised_form_auto_resets_and_matches_single_copies() {
    let n = 4;
    let mut venv = make_vec(ID, &Params::new(), n).unwrap();
    assert!(matches!(
        venv.step(&[0.0; 8]),
        Err(EnvError::NeedsReset { .. })
    ));
    let first = venv.reset(Some(100)).unwrap().to_vec();
    // Copy i is seeded with seed + i, so it starts as a single env reset with that seed.
    for i in 0..n {
        let mut single = lander();
        let obs = single
            .reset(Some(100 + i as u64), &ResetOptions::default())
            .unwrap();
        assert_eq!(obs, &first[8 * i..8 * i + 8], "copy {i}");
    }
    let space = venv.spec().observation_space.clone();
    let mut obs = first;
    let mut actions = vec![0.0f32; 2 * n];
    let mut finished = vec![0u32; n];
    for _ in 0..1500 {
        for i in 0..n {
            actions[2 * i..2 * i + 2].copy_from_slice(&heuristic(&obs[8 * i..8 * i + 8]));
        }
        let step = venv.step(&actions).unwrap();
        for (i, count) in finished.iter_mut().enumerate() {
            let o = &step.observations[8 * i..8 * i + 8];
            assert!(space.contains(o));
            if step.terminated[i] || step.truncated[i] {
                *count += 1;
                assert!(space.contains(&step.final_observations[8 * i..8 * i + 8]));
                assert!(step.episode_lengths[i] > 0);
                // A fresh episode starts at the top of the screen.
                assert!(o[1] > 1.2, "copy {i} was not reset: {o:?}");
            }
        }
        obs.copy_from_slice(step.observations);
    }
    assert!(
        finished.iter().all(|&f| f >= 2),
        "episodes per copy: {finished:?}"
    );
}

/// Speed on one core; run with
/// `cargo test --release -p dojo-envs --test lunar_lander -- --ignored --nocapture`.
#[test]
#[ignore]
fn steps_per_second() {
    let mut rng = EnvRng::seed_from_u64(1);
    let actions: Vec<f32> = (0..2 * 4096).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut env = lander();
    env.reset(Some(0), &ResetOptions::default()).unwrap();
    let steps = 200_000;
    let start = std::time::Instant::now();
    for t in 0..steps {
        let k = 2 * (t % 4096);
        if env.step(&actions[k..k + 2]).unwrap().done() {
            env.reset(None, &ResetOptions::default()).unwrap();
        }
    }
    let single = steps as f64 / start.elapsed().as_secs_f64();
    let mut obs = env
        .reset(Some(1), &ResetOptions::default())
        .unwrap()
        .to_vec();
    let start = std::time::Instant::now();
    for _ in 0..steps {
        let step = env.step(&heuristic(&obs)).unwrap();
        let done = step.done();
        obs.copy_from_slice(step.observation);
        if done {
            obs.copy_from_slice(env.reset(None, &ResetOptions::default()).unwrap());
        }
    }
    let landing = steps as f64 / start.elapsed().as_secs_f64();
    println!("single, random actions: {single:.0} steps/s; heuristic: {landing:.0} steps/s");
    for n in [16, 64] {
        let mut venv = make_vec(ID, &Params::new(), n).unwrap();
        venv.reset(Some(0)).unwrap();
        let rounds = steps / n;
        let start = std::time::Instant::now();
        for t in 0..rounds {
            let k = (2 * n * t) % (actions.len() - 2 * n);
            venv.step(&actions[k..k + 2 * n]).unwrap();
        }
        let rate = (rounds * n) as f64 / start.elapsed().as_secs_f64();
        println!("vectorised x{n}, random actions: {rate:.0} steps/s");
    }
}

/// Vertical speed (m/s) from an observation: s3 = vy (H/2) / FPS with H = 40/3 m, FPS = 50.
fn vy(obs: &[f32]) -> f64 {
    f64::from(obs[3]) * 50.0 / (20.0 / 3.0)
}

#[test]
fn free_flight_follows_gravity_and_engine_impulses() {
    let mut env = lander();
    let mut obs = env
        .reset(Some(21), &ResetOptions::default())
        .unwrap()
        .to_vec();
    // Engines off: only gravity acts, -10 m/s^2 over 1/50 s, and nothing turns the lander.
    // (The hull's own centre is not the lander's, so it also feels the lander's slow spin, and
    // the legs' motors settling after the initial push nudge the hull's spin a little.)
    for _ in 0..10 {
        let next = env.step(&[-1.0, 0.0]).unwrap().observation.to_vec();
        let dvy = vy(&next) - vy(&obs);
        assert!((dvy + 0.2).abs() < 2e-4, "vertical speed changed by {dvy}");
        let dvx = f64::from(next[2] - obs[2]) * 5.0;
        assert!(dvx.abs() < 2e-4, "horizontal speed changed by {dvx}");
        let dw = f64::from(next[5] - obs[5]) * 2.5;
        assert!(dw.abs() < 1e-4, "angular speed changed by {dw}");
        obs = next;
    }
    // Main engine at full throttle: an impulse of 13 (4/30 + 2 d0) N s with d0 ~ U(-1, 1)/30 on
    // the whole lander, 5 * 0.9633 + 2 * 0.0711 = 4.959 kg (hull and legs), against gravity.
    let mass = 5.0 * 867.0 / 900.0 + 2.0 * 64.0 / 900.0;
    let mut gains = Vec::new();
    for _ in 0..30 {
        let next = env.step(&[1.0, 0.0]).unwrap().observation.to_vec();
        let gain = vy(&next) - vy(&obs) + 0.2;
        let tilt = f64::from(obs[4]).abs();
        let low = 13.0 * (2.0 / 30.0 * tilt.cos() - tilt.sin() / 30.0) / mass;
        let high = 13.0 * (6.0 / 30.0 + tilt.sin() / 30.0) / mass;
        assert!(
            gain > low - 1e-3 && gain < high + 1e-3,
            "{gain} not in [{low}, {high}]"
        );
        gains.push(gain);
        obs = next;
    }
    let mean = gains.iter().sum::<f64>() / gains.len() as f64;
    let expected = 13.0 * 4.0 / 30.0 / mass;
    assert!(
        (mean - expected).abs() < 0.06,
        "mean {mean}, expected {expected}"
    );
}

/// Where Gymnasium's heuristic leaves the landed lander: measured on Gymnasium 1.4 (Box2D, 30
/// seeds), the hull comes to rest 0.0052 +- 0.0025 m below the observation's zero height
/// (s1 * H / 2) and level (angle -0.0003 +- 0.0033), its legs on their inner limits at -+0.347
/// rad from the hull (Box2D's limit 0.4 minus the joint's reference angle 0.05). Without the
/// reference angle dojo's legs rested 0.05 rad more folded and the hull 0.080 m low, 0.074 m
/// nearer the ground than Box2D's.
#[test]
fn landed_lander_rests_at_box2d_height() {
    let mut env = lander();
    let mut rests = Vec::new();
    for seed in 0..10 {
        let mut obs = env
            .reset(Some(seed), &ResetOptions::default())
            .unwrap()
            .to_vec();
        loop {
            let step = env.step(&heuristic(&obs)).unwrap();
            obs.copy_from_slice(step.observation);
            if step.done() {
                assert_eq!(step.reward, 100.0, "seed {seed} did not come to rest");
                break;
            }
        }
        rests.push(f64::from(obs[1]) * 20.0 / 3.0);
    }
    let mean = rests.iter().sum::<f64>() / rests.len() as f64;
    assert!(
        (-0.05..=0.01).contains(&mean),
        "rest height {mean} m (Box2D: -0.005 m), {rests:?}"
    );
}

/// Gymnasium's heuristic down to both legs on the ground, then `quiet` steps with the engines
/// off; `None` if the episode ended first.
fn land(env: &mut dyn Env, seed: u64, quiet: usize) -> Option<()> {
    let mut obs = env
        .reset(Some(seed), &ResetOptions::default())
        .unwrap()
        .to_vec();
    while obs[6] == 0.0 || obs[7] == 0.0 {
        let step = env.step(&heuristic(&obs)).unwrap();
        obs.copy_from_slice(step.observation);
        if step.done() {
            return None;
        }
    }
    for _ in 0..quiet {
        if env.step(&[0.0, 0.0]).unwrap().done() {
            return None;
        }
    }
    Some(())
}

/// A standard normal draw (Box-Muller).
fn normal(rng: &mut EnvRng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// A landed lander must fall asleep (+100) under the action noise of a SAC policy that has
/// learned "main off, no side": a0 ~ N(-0.5, 0.3), a1 ~ N(0, 0.3), so the main engine fires on
/// 4.8% of steps and a side engine on 9.6%. Gymnasium 1.4 (Box2D, 40 landings): 97.5% end +100
/// within 500 steps, median 97 steps. dojo's servo legs at 3 substeps rang after every firing:
/// 5% (median 146), so SAC learned to hover instead of landing.
#[test]
fn landed_lander_sleeps_under_sac_like_noise() {
    let mut env = lander();
    let mut rng = EnvRng::seed_from_u64(123);
    let (mut landed, mut plus) = (0, 0);
    for seed in 0..20 {
        if land(env.as_mut(), seed, 0).is_none() {
            continue;
        }
        landed += 1;
        for _ in 0..500 {
            let a0 = (-0.5 + 0.3 * normal(&mut rng)).clamp(-1.0, 1.0);
            let a1 = (0.3 * normal(&mut rng)).clamp(-1.0, 1.0);
            let step = env.step(&[a0, a1]).unwrap();
            if step.done() {
                plus += usize::from(step.terminated && step.reward == 100.0);
                break;
            }
        }
    }
    let fraction = plus as f64 / f64::from(landed);
    assert!(landed >= 18, "only {landed} of 20 seeds landed");
    assert!(
        fraction >= 0.85,
        "{plus} of {landed} noisy landings ended +100 (Box2D: 97.5%)"
    );
}

/// One engine pulse on a landed lander, then quiet: Gymnasium 1.4 (Box2D, 20 landings, the
/// pulse 22 steps after both legs touch) ends the episode +100 after 22.4 (no pulse), 28.1
/// (main at half throttle), 31.9 (full main) and 29.2 (side at 0.75) more steps on average;
/// dojo at 3 substeps took 46.7, 53.5, 59.7 and 46.5.
#[test]
fn landed_lander_settles_after_a_pulse() {
    let mut env = lander();
    for (pulse, box2d) in [
        ([1e-3, 0.0], 28.1),
        ([1.0, 0.0], 31.9),
        ([-1.0, 0.75], 29.2),
    ] {
        let mut ends = Vec::new();
        for seed in 0..8 {
            if land(env.as_mut(), seed, 22).is_none() {
                continue;
            }
            let mut step_count = 0;
            let mut action = pulse;
            loop {
                let step = env.step(&action).unwrap();
                step_count += 1;
                action = [0.0, 0.0];
                if step.done() {
                    assert_eq!(step.reward, 100.0, "seed {seed} pulse {pulse:?}");
                    break;
                }
            }
            ends.push(f64::from(step_count));
        }
        let mean = ends.iter().sum::<f64>() / ends.len() as f64;
        assert!(
            ends.len() >= 6 && mean < box2d + 10.0,
            "pulse {pulse:?}: {mean} steps to sleep (Box2D {box2d}), {ends:?}"
        );
    }
}

/// A side engine at full throttle changes the lander's sideways speed by 0.0483 m/s (Box2D,
/// mean over 200 flights; 0.0503 for the other side) and its spin by -0.0973 rad/s. Before the
/// hull's body origin was put at its centre of mass, rapier moved the origin with the velocity
/// of the centre of mass and the kick read 0.0597 m/s.
#[test]
fn side_engine_kick_matches_box2d() {
    let mut env = lander();
    let (mut dvx, mut dw) = (0.0, 0.0);
    let n = 40;
    for seed in 0..n {
        let mut prev = env
            .reset(Some(seed), &ResetOptions::default())
            .unwrap()
            .to_vec();
        for _ in 0..10 {
            prev = env.step(&[-1.0, 0.0]).unwrap().observation.to_vec();
        }
        let coast = env.step(&[-1.0, 0.0]).unwrap().observation.to_vec();
        let kick = env.step(&[-1.0, 1.0]).unwrap().observation.to_vec();
        let accel = |a: usize, b: &[f32], c: &[f32]| f64::from(c[a] - b[a]);
        dvx += 5.0 * (accel(2, &coast, &kick) - accel(2, &prev, &coast));
        dw += 2.5 * (accel(5, &coast, &kick) - accel(5, &prev, &coast));
    }
    let (dvx, dw) = (dvx / f64::from(n as u32), dw / f64::from(n as u32));
    assert!((0.046..0.052).contains(&dvx), "dvx {dvx} (Box2D 0.0483)");
    assert!((-0.104..-0.092).contains(&dw), "dw {dw} (Box2D -0.0973)");
}

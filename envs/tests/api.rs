//! The environment interface: errors, parameters, determinism and the vectorised form.

use dojo_envs::{ActionSpace, ENVS, EnvError, ParamValue, Params, ResetOptions, make, make_vec};
use rand::{RngExt, SeedableRng};

fn params(pairs: &[(&str, ParamValue)]) -> Params {
    pairs
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect()
}

/// Every registered environment with its default parameters, and the discrete form of
/// CartPole-v1 (the one id with two action interfaces).
fn forms() -> Vec<(&'static str, Params)> {
    let mut forms: Vec<_> = ENVS.iter().map(|e| (e.id, Params::new())).collect();
    forms.push(("CartPole-v1", params(&[("continuous", false.into())])));
    forms
}

/// `base` with `pairs` set on top.
fn merged(base: &Params, pairs: &[(&str, ParamValue)]) -> Params {
    let mut p = base.clone();
    p.extend(params(pairs));
    p
}

/// The action that value `x` in `[-1, 1]` stands for: `x` itself in a box, in a discrete
/// space the index of the `n`-th of `[-1, 1]` that `x` falls in.
fn act(space: &ActionSpace, x: f32) -> f32 {
    match space {
        ActionSpace::Box(_) => x,
        ActionSpace::Discrete(d) => (((x + 1.0) * 0.5 * d.n as f32) as usize).min(d.n - 1) as f32,
    }
}

#[test]
fn unknown_id_names_the_available_ones() {
    let Err(err) = make("Pendulum-v0", &Params::new()) else {
        panic!("made an unknown env")
    };
    assert!(matches!(err, EnvError::UnknownEnv { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("Pendulum-v0") && msg.contains("Pendulum-v1"),
        "{msg}"
    );
}

#[test]
fn unknown_parameter_names_it_and_the_allowed_ones() {
    let Err(err) = make("Pendulum-v1", &params(&[("gravity", 9.81.into())])) else {
        panic!("accepted an unknown parameter")
    };
    let msg = err.to_string();
    assert!(matches!(err, EnvError::UnknownParameter { .. }), "{msg}");
    assert!(msg.contains("gravity") && msg.contains("g, m, l"), "{msg}");
}

#[test]
fn out_of_range_and_mistyped_values_name_the_range() {
    for (id, name, value) in [
        ("Pendulum-v1", "g", ParamValue::Number(-1.0)),
        ("Pendulum-v1", "m", ParamValue::Number(f64::NAN)),
        ("Pendulum-v1", "l", ParamValue::Text("long".into())),
        ("CartPole-v1", "masspole", ParamValue::Number(1e6)),
        ("CartPole-v1", "max_episode_steps", ParamValue::Number(2.5)),
    ] {
        let Err(err) = make(id, &params(&[(name, value.clone())])) else {
            panic!("{id} accepted {name} = {value}")
        };
        let msg = err.to_string();
        assert!(matches!(err, EnvError::InvalidParameter { .. }), "{msg}");
        assert!(msg.contains(name) && msg.contains('['), "{msg}");
    }
}

#[test]
fn valid_parameters_change_the_physics() {
    let step = |g: f64| {
        let mut env = make("Pendulum-v1", &params(&[("g", g.into())])).expect("pendulum");
        env.reset(None, &ResetOptions::with_state([1.0, 0.0]))
            .expect("reset");
        env.step(&[0.0]).expect("step").observation[2]
    };
    let (a, b) = (step(10.0), step(9.81));
    assert!((a / b - 10.0 / 9.81).abs() < 1e-5, "{a} vs {b}");
}

#[test]
fn step_before_reset_wrong_length_and_nan_are_errors() {
    for (id, base) in forms() {
        let mut env = make(id, &base).expect("make");
        let n = env.spec().action_space.dim();
        assert!(
            matches!(env.step(&vec![0.0; n]), Err(EnvError::NeedsReset { .. })),
            "{id}"
        );
        env.reset(Some(0), &ResetOptions::default()).expect("reset");
        assert!(
            matches!(
                env.step(&vec![0.0; n + 1]),
                Err(EnvError::ActionLength { .. })
            ),
            "{id}"
        );
        let mut bad = vec![0.0; n];
        bad[n - 1] = f32::NAN;
        assert!(
            matches!(env.step(&bad), Err(EnvError::NonFiniteAction { .. })),
            "{id}"
        );
        bad[n - 1] = f32::INFINITY;
        assert!(
            matches!(env.step(&bad), Err(EnvError::NonFiniteAction { .. })),
            "{id}"
        );
        // The rejected calls did not advance the episode.
        env.step(&vec![0.0; n])
            .expect("a valid step after rejected ones");
    }
}

#[test]
fn discrete_actions_outside_the_space_are_errors_that_name_it() {
    for (id, base) in forms() {
        let mut env = make(id, &base).expect("make");
        let Some(space) = env.spec().action_space.as_discrete().copied() else {
            continue;
        };
        env.reset(Some(0), &ResetOptions::default()).expect("reset");
        for bad in [-1.0, 0.5, space.n as f32, 1e9] {
            let err = env.step(&[bad]).expect_err("an action outside the space");
            let msg = err.to_string();
            assert!(matches!(err, EnvError::InvalidAction { .. }), "{id}: {msg}");
            assert!(
                msg.contains(&format!("Discrete({})", space.n)),
                "{id}: {msg}"
            );
        }
        // The refused actions did not advance the episode, and every index is accepted.
        for k in 0..space.n {
            env.step(&[k as f32]).expect("a valid action");
        }
    }
}

#[test]
fn cartpole_discrete_actions_are_the_continuous_force_at_plus_and_minus_one() {
    let discrete = params(&[("continuous", false.into())]);
    let mut a = make("CartPole-v1", &discrete).expect("discrete");
    let mut b = make("CartPole-v1", &Params::new()).expect("continuous");
    assert_eq!(a.spec().action_space.as_discrete().map(|d| d.n), Some(2));
    a.reset(Some(3), &ResetOptions::default()).expect("reset");
    b.reset(Some(3), &ResetOptions::default()).expect("reset");
    for t in 0..30 {
        let k = [0, 1, 1, 0, 1][t % 5];
        let sa = a.step(&[k as f32]).expect("step");
        let (oa, ra, da) = (sa.observation.to_vec(), sa.reward, sa.done());
        let sb = b.step(&[2.0 * k as f32 - 1.0]).expect("step");
        assert_eq!(
            (oa.as_slice(), ra, da),
            (sb.observation, sb.reward, sb.done())
        );
        if da {
            break;
        }
    }
}

#[test]
fn step_after_the_episode_ended_is_an_error() {
    let mut env = make("Pendulum-v1", &params(&[("max_episode_steps", 3.0.into())])).expect("make");
    env.reset(Some(1), &ResetOptions::default()).expect("reset");
    let flags: Vec<_> = (0..3)
        .map(|_| env.step(&[0.5]).expect("step").truncated)
        .collect();
    assert_eq!(flags, [false, false, true]);
    assert!(matches!(env.step(&[0.5]), Err(EnvError::NeedsReset { .. })));
}

#[test]
fn explicit_state_is_validated() {
    let mut env = make("CartPole-v1", &Params::new()).expect("make");
    for bad in [vec![0.0; 3], vec![0.0, 0.0, f64::NAN, 0.0]] {
        let err = env
            .reset(None, &ResetOptions::with_state(bad))
            .expect_err("bad state");
        assert!(matches!(err, EnvError::InvalidState { .. }));
    }
    let obs = env
        .reset(None, &ResetOptions::with_state([0.1, -0.2, 0.03, 0.4]))
        .expect("reset");
    assert_eq!(obs, [0.1, -0.2, 0.03, 0.4]);
}

fn rollout(id: &str, base: &Params, seed: u64, steps: usize) -> Vec<u64> {
    let mut env = make(id, base).expect("make");
    let space = env.spec().action_space.clone();
    let n = space.dim();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut trace = Vec::new();
    let mut obs = env
        .reset(Some(seed), &ResetOptions::default())
        .expect("reset")
        .to_vec();
    for _ in 0..steps {
        trace.extend(obs.iter().map(|x| u64::from(x.to_bits())));
        let action: Vec<f32> = (0..n)
            .map(|_| act(&space, rng.random_range(-1.0..1.0)))
            .collect();
        let step = env.step(&action).expect("step");
        trace.push(step.reward.to_bits());
        obs = if step.done() {
            env.reset(None, &ResetOptions::default())
                .expect("reset")
                .to_vec()
        } else {
            step.observation.to_vec()
        };
    }
    trace
}

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    for (id, base) in forms() {
        let run = |seed, steps| rollout(id, &base, seed, steps);
        assert_eq!(run(7, 600), run(7, 600), "{id}");
        assert_ne!(run(7, 50), run(8, 50), "{id}: the seed is ignored");
    }
}

#[test]
fn vectorised_copies_reset_themselves_and_keep_final_observations() {
    for (id, base) in forms() {
        let limit = 5u32;
        let p = merged(&base, &[("max_episode_steps", f64::from(limit).into())]);
        let n = 3;
        let mut venv = make_vec(id, &p, n).expect("make_vec");
        let mut single = make(id, &p).expect("make");
        let (d, a) = (
            venv.spec().observation_space.dim(),
            venv.spec().action_space.dim(),
        );
        let first = venv.reset(Some(40)).expect("reset").to_vec();
        // Copy i is seeded with seed + i and follows the same trajectory as a single env.
        let single_first = single
            .reset(Some(41), &ResetOptions::default())
            .expect("reset")
            .to_vec();
        assert_eq!(&first[d..2 * d], single_first.as_slice(), "{id}");
        let actions = vec![act(&venv.spec().action_space, 0.1); n * a];
        let mut returns = vec![0.0; n];
        for t in 1..=limit {
            let single_last = single
                .step(&actions[..a])
                .expect("single step")
                .observation
                .to_vec();
            let step = venv.step(&actions).expect("vec step");
            for (r, reward) in returns.iter_mut().zip(step.rewards) {
                *r += reward;
            }
            if t < limit {
                assert!(!step.truncated.iter().any(|&x| x), "{id}: truncated early");
                continue;
            }
            for (i, ret) in returns.iter().enumerate() {
                assert!(step.done(i), "{id}: copy {i} did not end at the limit");
                assert_eq!(step.episode_lengths[i], limit);
                assert!((step.episode_returns[i] - ret).abs() < 1e-9);
            }
            if !step.terminated[1] {
                assert_eq!(
                    &step.final_observations[d..2 * d],
                    single_last.as_slice(),
                    "{id}"
                );
                assert_ne!(
                    &step.observations[d..2 * d],
                    single_last.as_slice(),
                    "{id}: not reset"
                );
            }
        }
        assert!(
            venv.step(&actions[..a]).is_err(),
            "{id}: short action batch accepted"
        );
    }
}

#[test]
fn observations_stay_in_their_space() {
    for (id, base) in forms() {
        let mut venv = make_vec(id, &base, 4).expect("make_vec");
        let space = venv.spec().observation_space.clone();
        let actions_space = venv.spec().action_space.clone();
        let a = actions_space.dim();
        let d = space.dim();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        venv.reset(Some(3)).expect("reset");
        for _ in 0..2000 {
            let actions: Vec<f32> = (0..4 * a)
                .map(|_| act(&actions_space, rng.random_range(-1.0..1.0)))
                .collect();
            let step = venv.step(&actions).expect("step");
            for row in step.observations.chunks(d) {
                assert!(
                    space.contains(row),
                    "{id}: {row:?} outside the observation space"
                );
            }
        }
    }
}

#[test]
fn a_reset_does_not_depend_on_the_previous_episode() {
    for id in ["Pendulum-v1", "CartPole-v1"] {
        let state = [0.011, -0.3, 0.023, 0.7];
        let state = if id == "Pendulum-v1" {
            &state[..2]
        } else {
            &state[..]
        };
        let run = |history: usize| {
            let mut env = make(id, &Params::new()).expect("make");
            env.reset(Some(5), &ResetOptions::default()).expect("reset");
            for _ in 0..history {
                if env.step(&[0.7]).expect("step").done() {
                    env.reset(None, &ResetOptions::default()).expect("reset");
                }
            }
            let first = env
                .reset(None, &ResetOptions::with_state(state))
                .expect("reset")
                .to_vec();
            let next = env.step(&[-0.4]).expect("step").observation.to_vec();
            (first, next)
        };
        assert_eq!(run(0), run(37), "{id}");
    }
}

/// Random actions for `steps` vectorised steps; returns every observation and reward bit.
fn vec_trace(
    venv: &mut dyn dojo_envs::VecEnv,
    rng: &mut rand_pcg::Pcg64Mcg,
    steps: usize,
) -> Vec<u64> {
    let space = venv.spec().action_space.clone();
    let width = venv.num_envs() * space.dim();
    let d = venv.spec().observation_space.dim();
    let mut trace = Vec::new();
    for _ in 0..steps {
        let actions: Vec<f32> = (0..width)
            .map(|_| act(&space, rng.random_range(-1.0..1.0)))
            .collect();
        let step = venv.step(&actions).expect("step");
        trace.extend(step.observations.iter().map(|x| u64::from(x.to_bits())));
        trace.extend(step.rewards.iter().map(|r| r.to_bits()));
        for i in (0..step.rewards.len()).filter(|&i| step.done(i)) {
            trace.extend(
                step.final_observations[i * d..(i + 1) * d]
                    .iter()
                    .map(|x| u64::from(x.to_bits())),
            );
        }
    }
    trace
}

#[test]
fn saved_state_continues_bit_for_bit() {
    for (id, base) in forms() {
        // A short time limit so the saved state sits in the middle of later episodes.
        let p = merged(&base, &[("max_episode_steps", 40.0.into())]);
        let mut venv = make_vec(id, &p, 3).expect("make_vec");
        venv.reset(Some(9)).expect("reset");
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(2);
        vec_trace(venv.as_mut(), &mut rng, 97);
        let state = venv.save_state().expect("save");
        let mut rng_copy = rng.clone();
        let straight = vec_trace(venv.as_mut(), &mut rng, 150);

        let mut restored = make_vec(id, &p, 3).expect("make_vec");
        restored.load_state(&state).expect("load");
        assert_eq!(
            restored.observations(),
            make_observations_after_load(id, &p, &state).as_slice()
        );
        let resumed = vec_trace(restored.as_mut(), &mut rng_copy, 150);
        let first_difference = resumed.iter().zip(&straight).position(|(a, b)| a != b);
        assert!(
            resumed == straight,
            "{id}: resumed trace differs from element {first_difference:?}"
        );

        // Single environments too.
        let mut env = make(id, &p).expect("make");
        env.reset(Some(4), &ResetOptions::default()).expect("reset");
        let space = env.spec().action_space.clone();
        let n = space.dim();
        for t in 0..23 {
            let a = act(&space, if t % 2 == 0 { 0.3 } else { -0.3 });
            if env.step(&vec![a; n]).expect("step").done() {
                env.reset(None, &ResetOptions::default()).expect("reset");
            }
        }
        let state = env.save_state().expect("save");
        let last = vec![act(&space, -0.2); n];
        let next = env.step(&last).expect("step").observation.to_vec();
        let mut other = make(id, &p).expect("make");
        other.load_state(&state).expect("load");
        assert_eq!(
            other.observation(),
            env_observation_before(&state, id, &p).as_slice()
        );
        assert_eq!(
            other.step(&last).expect("step").observation,
            next.as_slice(),
            "{id}"
        );
    }
}

fn make_observations_after_load(id: &str, p: &Params, state: &[u8]) -> Vec<f32> {
    let mut venv = make_vec(id, p, 3).expect("make_vec");
    venv.load_state(state).expect("load");
    venv.observations().to_vec()
}

fn env_observation_before(state: &[u8], id: &str, p: &Params) -> Vec<f32> {
    let mut env = make(id, p).expect("make");
    env.load_state(state).expect("load");
    env.observation().to_vec()
}

#[test]
fn a_state_from_elsewhere_is_rejected() {
    let mut pendulum = make_vec("Pendulum-v1", &Params::new(), 2).expect("make_vec");
    pendulum.reset(Some(0)).expect("reset");
    let state = pendulum.save_state().expect("save");
    let mut three = make_vec("Pendulum-v1", &Params::new(), 3).expect("make_vec");
    assert!(matches!(
        three.load_state(&state),
        Err(EnvError::InvalidState { .. })
    ));
    let mut cartpole = make_vec("CartPole-v1", &Params::new(), 2).expect("make_vec");
    assert!(matches!(
        cartpole.load_state(&state),
        Err(EnvError::InvalidState { .. })
    ));
    assert!(matches!(
        cartpole.load_state(b"{not json"),
        Err(EnvError::InvalidState { .. })
    ));
}

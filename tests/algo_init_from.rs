//! `init_from` at the learning layer (`algo::init_from`), for every algorithm: the new learner
//! acts as the source did at its checkpoint and goes on counting from its steps and episodes,
//! with its own hyperparameters; with the replay buffer it trains at once, without it only
//! after its own `learning_starts`; what shapes the networks or the buffer must match.

use dojo::algo::{self, Algo, HyperParams, LearnError, Learner, LearnerSpec, VecSink};
use dojo_envs::Params;
use serde_json::{Value, json};

fn params(pairs: &[(&str, Value)]) -> HyperParams {
    pairs
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect()
}

/// A small Pendulum spec of `algo`, learning from step 300 (PPO: rollouts of 2 x 128 steps;
/// DQN: on CartPole's discrete actions).
fn spec(algo: Algo) -> LearnerSpec {
    if matches!(algo, Algo::A2c | Algo::Reinforce) {
        // The categorical learners on Gymnasium's discrete CartPole.
        let mut env_params = Params::new();
        env_params.insert("continuous".into(), dojo_envs::ParamValue::Bool(false));
        return LearnerSpec {
            algo,
            env_id: "CartPole-v1".into(),
            env_params,
            hyperparams: params(&[("net_arch", json!([32, 32]))]),
            seed: 5,
            total_steps: 1000,
        };
    }
    let mut hyperparams = params(&[("net_arch", json!([32, 32])), ("batch_size", json!(32))]);
    match algo {
        Algo::Ppo => hyperparams.extend(params(&[("n_steps", json!(128)), ("n_envs", json!(2))])),
        _ => hyperparams.extend(params(&[
            ("learning_starts", json!(300)),
            ("buffer_size", json!(5000)),
        ])),
    }
    let (env_id, env_params) = match algo {
        Algo::Dqn => (
            "CartPole-v1",
            Params::from([("continuous".into(), dojo_envs::ParamValue::Bool(false))]),
        ),
        _ => ("Pendulum-v1", Params::new()),
    };
    LearnerSpec {
        algo,
        env_id: env_id.into(),
        env_params,
        hyperparams,
        seed: 5,
        total_steps: 1000,
    }
}

/// `spec(algo)` as a new job would give it: another seed and budget, a changed step size.
fn forked(algo: Algo) -> LearnerSpec {
    let mut spec = spec(algo);
    spec.seed = 9;
    spec.total_steps = 3000;
    spec.hyperparams.insert("learning_rate".into(), json!(7e-4));
    spec
}

/// Deterministic actions on a few fixed observations, as bits.
fn actions(learner: &dyn Learner) -> Vec<u32> {
    let pendulum = [[1.0, 0.0, 0.0], [0.0, 1.0, -2.0], [-0.6, -0.8, 5.0]];
    let cartpole = [
        [0.0, 0.1, 0.02, -0.3],
        [0.5, -1.0, -0.1, 0.8],
        [-1.0, 0.0, 0.15, 1.5],
    ];
    let observations: Vec<&[f32]> = if learner.spec().env_id == "CartPole-v1" {
        cartpole.iter().map(|o| &o[..]).collect()
    } else {
        pendulum.iter().map(|o| &o[..]).collect()
    };
    observations
        .iter()
        .flat_map(|obs| learner.act(obs, true).expect("act"))
        .map(f32::to_bits)
        .collect()
}

/// A source trained to step 800 and its checkpoint.
fn source(algo: Algo) -> (Box<dyn Learner>, Vec<u8>) {
    let mut learner = algo::build(spec(algo)).expect("build");
    let mut sink = VecSink::default();
    while learner.total_steps() < 800 {
        learner.step(&mut sink).expect("step");
    }
    let bytes = learner.save().expect("save");
    (learner, bytes)
}

#[test]
fn a_learner_started_from_a_checkpoint_acts_as_its_source_and_counts_on() {
    for algo in Algo::ALL {
        let (source, bytes) = source(algo);
        let learner = algo::init_from(forked(algo), &bytes, false).expect("init_from");
        assert_eq!(
            actions(&*learner),
            actions(&*source),
            "{algo}: the source's policy"
        );
        assert_eq!(learner.total_steps(), source.total_steps(), "{algo}");
        assert_eq!(learner.episodes(), source.episodes(), "{algo}");
        assert_eq!(learner.spec().seed, 9, "{algo}");
        assert_eq!(
            learner.config_json()["learning_rate"],
            json!(7e-4),
            "{algo}"
        );
        // Its own generators: its next unit is not the source's.
        let (mut a, mut b) = (
            algo::init_from(forked(algo), &bytes, false).expect("init_from"),
            algo::restore(&bytes).expect("restore"),
        );
        let (mut sa, mut sb) = (VecSink::default(), VecSink::default());
        let t = a.total_steps();
        while a.total_steps() < t + 400 {
            a.step(&mut sa).expect("step");
            b.step(&mut sb).expect("step");
        }
        let returns = |s: &VecSink| s.0.iter().map(|e| e.episode_return).collect::<Vec<_>>();
        assert_ne!(returns(&sa), returns(&sb), "{algo}");
    }
}

#[test]
fn with_its_replay_buffer_an_off_policy_learner_trains_at_once_and_without_after_learning_starts() {
    for algo in [Algo::Ddpg, Algo::Td3, Algo::Sac] {
        let (source, bytes) = source(algo);
        let mut sink = VecSink::default();
        let mut with_buffer = algo::init_from(forked(algo), &bytes, true).expect("init_from");
        // Two gradient steps: TD3's actor moves at every second one.
        for _ in 0..2 {
            with_buffer.step(&mut sink).expect("step");
        }
        assert_ne!(
            actions(&*with_buffer),
            actions(&*source),
            "{algo}: trained at once"
        );
        let mut without = algo::init_from(forked(algo), &bytes, false).expect("init_from");
        while without.total_steps() < 800 + 300 {
            without.step(&mut sink).expect("step");
        }
        assert_eq!(
            actions(&*without),
            actions(&*source),
            "{algo}: 300 steps of filling its own buffer first"
        );
        for _ in 0..2 {
            without.step(&mut sink).expect("step");
        }
        assert_ne!(
            actions(&*without),
            actions(&*source),
            "{algo}: then it trains"
        );
    }
}

#[test]
fn what_shapes_the_state_must_be_the_sources() {
    let refusal = |r: Result<Box<dyn Learner>, LearnError>| match r {
        Err(LearnError::CannotInherit { reason }) => reason,
        Err(e) => panic!("not CannotInherit: {e}"),
        Ok(_) => panic!("accepted"),
    };
    for algo in Algo::ALL {
        let (_, bytes) = source(algo);
        let mut wider = forked(algo);
        wider.hyperparams.insert("net_arch".into(), json!([64, 64]));
        let reason = refusal(algo::init_from(wider, &bytes, false));
        assert!(
            reason.contains("net_arch is [32,32], this spec's [64,64]"),
            "{reason}"
        );
        let other = forked(if algo == Algo::Sac {
            Algo::Td3
        } else {
            Algo::Sac
        });
        let reason = refusal(algo::init_from(other, &bytes, false));
        assert!(reason.contains(&format!("written by {algo}")), "{reason}");
    }
    let (_, bytes) = source(Algo::Ppo);
    let reason = refusal(algo::init_from(forked(Algo::Ppo), &bytes, true));
    assert!(reason.contains("ppo has no replay buffer"), "{reason}");
    let (_, bytes) = source(Algo::Sac);
    let mut smaller = forked(Algo::Sac);
    smaller
        .hyperparams
        .insert("buffer_size".into(), json!(4000));
    assert!(algo::init_from(smaller.clone(), &bytes, false).is_ok());
    let reason = refusal(algo::init_from(smaller, &bytes, true));
    assert!(
        reason.contains("buffer_size is 5000, this spec's 4000"),
        "{reason}"
    );
}

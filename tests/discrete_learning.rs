//! DQN learns the discrete tasks at small fixed-seed budgets, resumes exactly, acts with
//! integer actions, and refuses box action spaces by name.
//!
//! Figures (this machine, `cargo test --release`) are printed by each test and stated in
//! their docs. They run in f32, DQN's default (`precision` is also set explicitly, so the
//! figures stay f32 whatever the default becomes).

use dojo::algo::{self, Algo, HyperParams, LearnError, LearnerSpec};
use dojo_envs::{ParamValue, Params};
use serde_json::{Value, json};

mod learning_common;

/// A DQN spec on `env_id` (CartPole with Gymnasium's two discrete actions) on top of the zoo
/// preset, with `extra` overrides.
fn spec(env_id: &str, steps: u64, seed: u64, extra: &[(&str, Value)]) -> LearnerSpec {
    let mut hyperparams: HyperParams = [("precision".to_owned(), json!("f32"))].into();
    hyperparams.extend(extra.iter().map(|(k, v)| ((*k).to_owned(), v.clone())));
    let mut env_params = Params::new();
    if env_id == "CartPole-v1" {
        env_params.insert("continuous".into(), ParamValue::Bool(false));
    }
    LearnerSpec {
        algo: Algo::Dqn,
        env_id: env_id.to_owned(),
        env_params,
        hyperparams,
        seed,
        total_steps: steps,
    }
}

/// Trains `spec` to its budget and evaluates 10 deterministic episodes; prints and returns
/// the mean and the seconds it took.
fn evaluation(spec: LearnerSpec) -> (f64, f64) {
    let what = format!(
        "{} on {} ({} steps)",
        spec.algo, spec.env_id, spec.total_steps
    );
    let started = std::time::Instant::now();
    let (learner, sink) = learning_common::train(spec);
    let seconds = started.elapsed().as_secs_f64();
    let eval = learner.evaluate(10, 99).expect("evaluate");
    let last = sink.0.last().expect("episodes");
    println!(
        "{what}: evaluation mean {:.1}, last 100 training episodes {:.1}, {seconds:.1} s",
        eval.mean_return, last.mean_100
    );
    assert!(
        last.losses.contains_key("losses/td_loss")
            && last.losses.contains_key("charts/exploration_rate"),
        "{:?}",
        last.losses
    );
    (eval.mean_return, seconds)
}

/// The zoo's CartPole-v1 preset ([256, 256], 128 gradient steps every 256 environment
/// steps, target copied every 10 steps) at its budget of 50,000 steps: 500 (the maximum) at
/// seed 1, about 14 s on one core. (Seeds 2 and 3 reach 488 and 500; at 30,000-40,000 steps
/// some seeds are still below 200, which is DQN on CartPole, not a small budget's margin.)
#[test]
fn dqn_learns_cartpole() {
    let (mean, _) = evaluation(spec("CartPole-v1", 50_000, 1, &[]));
    assert!(mean >= 400.0, "DQN evaluates to {mean:.1} on CartPole-v1");
}

/// The zoo's MountainCar-v0 preset with prioritised replay, at 80,000 of its 120,000 steps:
/// -110.8 +- 16.5 at seed 2, about 35 s on one core (76 s beside another run). At 60,000
/// steps the greedy policy does not reach the flag yet (-200); at 120,000 it scores -110.
#[test]
fn dqn_with_prioritized_replay_learns_mountain_car() {
    let per = [("prioritized_replay", json!(true))];
    let (mean, _) = evaluation(spec("MountainCar-v0", 80_000, 2, &per));
    assert!(
        mean >= -120.0,
        "DQN+PER evaluates to {mean:.1} on MountainCar-v0"
    );
}

/// N steps, checkpoint, restore, M more must equal N + M straight through: N lands
/// mid-episode, after learning started and between two target updates.
fn assert_resume_is_exact(extra: &[(&str, Value)]) {
    let small = [
        ("net_arch", json!([32, 32])),
        ("batch_size", json!(32)),
        ("learning_starts", json!(300)),
        ("train_freq", json!(4)),
        ("gradient_steps", json!(2)),
        ("target_update_interval", json!(50)),
        ("buffer_size", json!(1000)),
    ];
    let all: Vec<_> = small.iter().chain(extra).cloned().collect();
    let (n, m) = (1337, 421);
    learning_common::assert_resume_is_exact(spec("CartPole-v1", n + m, 5, &all), n, m);
}

#[test]
fn dqn_resume_is_exact() {
    assert_resume_is_exact(&[]);
}

/// With the buffer wrapped (1000 slots, 1758 steps), so the priorities of overwritten slots
/// and the annealed beta matter too.
#[test]
fn dqn_with_per_double_and_dueling_resume_is_exact() {
    assert_resume_is_exact(&[
        ("prioritized_replay", json!(true)),
        ("double_q", json!(true)),
        ("dueling", json!(true)),
        ("tau", json!(0.5)),
    ]);
}

#[test]
fn dqn_acts_with_the_index_of_an_action() {
    for dueling in [false, true] {
        let extra = [("dueling", json!(dueling)), ("net_arch", json!([16]))];
        let (learner, _) = learning_common::train(spec("CartPole-v1", 300, 2, &extra));
        let obs = [0.01, -0.2, 0.03, 0.3];
        let action = learner.act(&obs, true).expect("act");
        assert!(action == [0.0] || action == [1.0], "{action:?}");
        // The policy that leaves training acts the same, and evaluation runs on it.
        let policy = learner.policy();
        let mut rng = <dojo::algo::noise::LearnRng as rand::SeedableRng>::seed_from_u64(1);
        assert_eq!(policy.act(&obs, true, &mut rng).expect("act"), action);
        assert_eq!(policy.net.out_features(), 2, "a Q-value per action");
        assert!(learner.act(&obs[..3], true).is_err());
        learner.evaluate(1, 3).expect("evaluate");
    }
}

#[test]
fn dqn_refuses_box_actions_and_bad_settings_by_name() {
    let mut pendulum = spec("CartPole-v1", 10, 0, &[]);
    pendulum.env_id = "Pendulum-v1".into();
    pendulum.env_params = Params::new();
    for attempt in [
        algo::build(pendulum.clone()).err(),
        algo::resolve(&pendulum).err(),
    ] {
        let e = attempt.expect("refused");
        let message = e.to_string();
        assert!(
            matches!(e, LearnError::Incompatible { .. }) && message.contains("discrete"),
            "{message}"
        );
    }
    for (name, value, says) in [
        ("gradient_steps", json!(0), "-1 (one per environment step"),
        ("exploration_final_eps", json!(1.5), "[0, 1]"),
        ("prioritized_replay_eps", json!(0), "[1e-12, 1]"),
        ("target_update_interval", json!(0), "from 1"),
    ] {
        let e = algo::build(spec("CartPole-v1", 10, 0, &[(name, value)]))
            .err()
            .expect("refused")
            .to_string();
        assert!(e.contains(name) && e.contains(says), "{e}");
    }
}

#[test]
fn the_zoo_presets_are_quoted_as_written() {
    let cartpole = algo::preset(Algo::Dqn, "CartPole-v1");
    assert_eq!(cartpole["train_freq"], json!(256));
    assert_eq!(cartpole["gradient_steps"], json!(128));
    assert_eq!(cartpole["target_update_interval"], json!(10));
    let lunar = algo::preset(Algo::Dqn, "LunarLander-v3");
    assert_eq!(lunar["gradient_steps"], json!(-1));
    assert_eq!(lunar, algo::preset(Algo::Dqn, "Acrobot-v1"));
    let car = algo::preset(Algo::Dqn, "MountainCar-v0");
    assert_eq!(
        (car["gamma"].clone(), car["learning_rate"].clone()),
        (json!(0.98), json!(4e-3))
    );
    let defaults = algo::default_hyperparams(Algo::Dqn);
    for (name, value) in [
        ("learning_rate", json!(1e-4)),
        ("buffer_size", json!(1_000_000)),
        ("learning_starts", json!(100)),
        ("batch_size", json!(32)),
        ("tau", json!(1.0)),
        ("train_freq", json!(4)),
        ("target_update_interval", json!(10_000)),
        ("exploration_final_eps", json!(0.05)),
        ("max_grad_norm", json!(10.0)),
        ("net_arch", json!([64, 64])),
        ("prioritized_replay_alpha", json!(0.6)),
        ("prioritized_replay_beta0", json!(0.4)),
    ] {
        assert_eq!(defaults[name], value, "{name}");
    }
}

//! The discrete policy-gradient learners: A2C, A3C (`workers = 2`) and REINFORCE learn
//! Gymnasium's discrete CartPole-v1 (`continuous = false`), A2C and REINFORCE resume bit for
//! bit, they refuse box action spaces, act with integer actions and take the zoo's presets.
//!
//! A random policy balances for about 20 steps; the cap is 500. Budgets are small and seeds
//! fixed; each run takes a few seconds in an optimised build (timings printed). Everything runs
//! in f32 (`precision` set explicitly).

use std::time::Instant;

use dojo::algo::{self, Algo, HyperParams, LearnError, Learner, LearnerSpec, VecSink};
use dojo_envs::Params;
use serde_json::json;

mod learning_common;

fn spec(
    algo: Algo,
    env: &str,
    steps: u64,
    seed: u64,
    extra: &[(&str, serde_json::Value)],
) -> LearnerSpec {
    let hyperparams: HyperParams = [("precision", json!("f32"))]
        .iter()
        .chain(extra)
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect();
    let mut env_params = Params::new();
    if env == "CartPole-v1" {
        env_params.insert("continuous".into(), dojo_envs::ParamValue::Bool(false));
    }
    LearnerSpec {
        algo,
        env_id: env.to_owned(),
        env_params,
        hyperparams,
        seed,
        total_steps: steps,
    }
}

/// Trains `spec` to its budget and evaluates 10 deterministic episodes; the evaluation mean,
/// the learner and its episodes.
fn train_and_evaluate(what: &str, spec: LearnerSpec) -> (f64, Box<dyn Learner>, VecSink) {
    let steps = spec.total_steps;
    let started = Instant::now();
    let (learner, sink) = learning_common::train(spec);
    let eval = learner.evaluate(10, 99).expect("evaluate");
    println!(
        "{what} on CartPole-v1, {steps} steps, {} episodes, {:.1} s: evaluation mean {:.1} +- {:.1}",
        sink.0.len(),
        started.elapsed().as_secs_f64(),
        eval.mean_return,
        eval.std_return
    );
    (eval.mean_return, learner, sink)
}

/// A2C as the zoo trains it on CartPole-v1 (8 copies, n_steps 5, RMSprop at 7e-4).
fn a2c_cartpole(steps: u64, seed: u64, workers: usize) -> LearnerSpec {
    spec(
        Algo::A2c,
        "CartPole-v1",
        steps,
        seed,
        &[("workers", json!(workers))],
    )
}

#[test]
fn a2c_learns_discrete_cartpole() {
    // A2C's evaluations swing on the way (seed 0: 197 at 100k steps, 353 at 150k, 500 from 200k
    // to 400k); 250k sits inside the stable stretch.
    let (mean, learner, sink) = train_and_evaluate("A2C", a2c_cartpole(250_000, 0, 1));
    assert!(mean >= 400.0, "A2C evaluates to {mean:.1}, below 400");
    assert_eq!(learner.config_json()["n_envs"], json!(8), "the zoo preset");
    // Episodes come once each, in order, with the update's statistics beside them.
    let episodes: Vec<u64> = sink.0.iter().map(|m| m.episode).collect();
    assert_eq!(episodes, (1..=episodes.len() as u64).collect::<Vec<_>>());
    let last = sink.0.last().expect("episodes");
    for key in [
        "losses/policy_loss",
        "losses/value_loss",
        "losses/entropy",
        "losses/grad_norm",
        "charts/learning_rate",
    ] {
        let v = last
            .losses
            .get(key)
            .unwrap_or_else(|| panic!("{key}: {:?}", last.losses));
        assert!(v.is_finite(), "{key} = {v}");
    }
    // Two actions: the entropy is at most ln 2, and learning made it smaller.
    let first = &sink.0[0].losses["losses/entropy"];
    assert!(*first <= 2f64.ln() + 1e-6 && last.losses["losses/entropy"] < *first);
}

#[test]
fn a3c_with_two_workers_learns_discrete_cartpole() {
    // Not bit-reproducible, and A2C's evaluations swing on the way to 500 (see above): which
    // dips a run meets depends on the threads' interleaving (one run under the loaded full
    // suite evaluated to 162 at 250k steps where quiet runs gave 500). So the claim is that the
    // workers learn: among evaluations every 50k steps up to 300k, one reaches 400.
    let started = Instant::now();
    let mut learner = algo::build(a2c_cartpole(300_000, 0, 2)).expect("build");
    let mut sink = VecSink::default();
    let mut evaluations = Vec::new();
    for budget in (50_000..=300_000).step_by(50_000) {
        while learner.total_steps() < budget {
            learner.step(&mut sink).expect("step");
            // Each unit is one rollout of 8 x 5 steps per worker.
            assert!(learner.total_steps().is_multiple_of(80));
        }
        evaluations.push(learner.evaluate(10, 99).expect("evaluate").mean_return);
    }
    println!(
        "A3C (2 workers) on CartPole-v1, evaluations every 50k steps to 300k: {evaluations:.0?}, \
         {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let best = evaluations.iter().copied().fold(f64::MIN, f64::max);
    assert!(
        best >= 400.0,
        "A3C's best evaluation is {best:.1}, below 400"
    );
    let episodes: Vec<u64> = sink.0.iter().map(|m| m.episode).collect();
    assert_eq!(episodes, (1..=episodes.len() as u64).collect::<Vec<_>>());
    let steps: Vec<u64> = sink.0.iter().map(|m| m.total_steps).collect();
    assert!(steps.windows(2).all(|w| w[0] <= w[1]), "steps in order");
}

/// REINFORCE with its baseline and normalised advantages, four episodes per update.
fn reinforce_cartpole(steps: u64, seed: u64) -> LearnerSpec {
    spec(
        Algo::Reinforce,
        "CartPole-v1",
        steps,
        seed,
        &[
            ("baseline", json!(true)),
            ("normalize_advantage", json!(true)),
            ("n_envs", json!(4)),
            ("learning_rate", json!(1e-3)),
            ("net_arch", json!([64, 64])),
        ],
    )
}

#[test]
fn reinforce_learns_discrete_cartpole() {
    let (mean, learner, sink) = train_and_evaluate("REINFORCE", reinforce_cartpole(150_000, 0));
    assert!(mean >= 300.0, "REINFORCE evaluates to {mean:.1}, below 300");
    // A unit is n_envs whole episodes: every update's episodes finish together.
    assert!(learner.episodes().is_multiple_of(4));
    let last = sink.0.last().expect("episodes");
    assert!(
        last.losses.contains_key("losses/value_loss"),
        "{:?}",
        last.losses
    );
}

#[test]
fn reinforce_without_baseline_learns_too() {
    // The handbook's plain REINFORCE (no baseline, no normalisation) at its defaults but the
    // network and step size, which make it quick.
    let spec = spec(
        Algo::Reinforce,
        "CartPole-v1",
        150_000,
        1,
        &[
            ("net_arch", json!([64, 64])),
            ("learning_rate", json!(1e-3)),
        ],
    );
    let (mean, learner, _) = train_and_evaluate("REINFORCE without baseline", spec);
    assert_eq!(learner.config_json()["baseline"], json!(false));
    assert!(
        mean >= 200.0,
        "plain REINFORCE evaluates to {mean:.1}, below 200"
    );
}

#[test]
fn a2c_and_reinforce_resume_exactly() {
    let a2c = spec(
        Algo::A2c,
        "CartPole-v1",
        4000,
        5,
        &[("net_arch", json!([16, 16])), ("normalize", json!(true))],
    );
    learning_common::assert_resume_is_exact(a2c, 2000, 2000);
    let reinforce = spec(
        Algo::Reinforce,
        "CartPole-v1",
        4000,
        5,
        &[
            ("net_arch", json!([16, 16])),
            ("baseline", json!(true)),
            ("n_envs", json!(2)),
        ],
    );
    learning_common::assert_resume_is_exact(reinforce, 1000, 1000);
}

#[test]
fn box_action_spaces_are_refused() {
    for algo in [Algo::A2c, Algo::Reinforce] {
        let mut s = spec(algo, "Pendulum-v1", 1000, 0, &[]);
        s.env_params = Params::new();
        let e = algo::build(s.clone()).err().expect("refused");
        assert!(matches!(e, LearnError::Incompatible { .. }), "{e}");
        assert!(e.to_string().contains("discrete"), "{e}");
        let e = algo::resolve(&s).expect_err("refused at submission");
        assert!(matches!(e, LearnError::Incompatible { .. }), "{e}");
    }
}

#[test]
fn actions_are_indices_and_the_policy_is_categorical() {
    for algo in [Algo::A2c, Algo::Reinforce] {
        let learner = algo::build(spec(algo, "CartPole-v1", 1000, 0, &[])).expect("build");
        let obs = [0.01f32, -0.02, 0.03, 0.0];
        let a = learner.act(&obs, true).expect("act");
        assert_eq!(a.len(), 1);
        assert!(a[0] == 0.0 || a[0] == 1.0, "{a:?}");
        assert_eq!(a, learner.act(&obs, true).expect("act"), "deterministic");
        // A fresh policy is close to uniform: both actions come up when sampling.
        let draws: Vec<f32> = (0..200)
            .map(|_| learner.act(&obs, false).expect("act")[0])
            .collect();
        assert!(draws.contains(&0.0) && draws.contains(&1.0));
        assert!(learner.act(&[1.0, 0.0], true).is_err());
        let eval = learner.evaluate(2, 1).expect("evaluate");
        assert!(eval.mean_return >= 1.0);
    }
}

#[test]
fn zoo_presets_and_defaults_are_sb3s() {
    let defaults = algo::default_hyperparams(Algo::A2c);
    for (name, value) in [
        ("learning_rate", json!(7e-4)),
        ("n_steps", json!(5)),
        ("gamma", json!(0.99)),
        ("gae_lambda", json!(1.0)),
        ("ent_coef", json!(0.0)),
        ("vf_coef", json!(0.5)),
        ("max_grad_norm", json!(0.5)),
        ("rms_prop_eps", json!(1e-5)),
        ("use_rms_prop", json!(true)),
        ("normalize_advantage", json!(false)),
        ("net_arch", json!([64, 64])),
        ("workers", json!(1)),
    ] {
        assert_eq!(defaults[name], value, "{name}");
    }
    let lunar = algo::preset(Algo::A2c, "LunarLander-v3");
    assert_eq!(lunar["learning_rate"], json!("lin_0.00083"));
    assert_eq!(lunar["gamma"], json!(0.995));
    assert_eq!(lunar["ent_coef"], json!(0.00001));
    let acrobot = algo::preset(Algo::A2c, "Acrobot-v1");
    assert_eq!(
        (&acrobot["normalize"], &acrobot["n_envs"]),
        (&json!(true), &json!(16))
    );
    assert!(algo::preset(Algo::Reinforce, "CartPole-v1").is_empty());
    let reinforce = algo::default_hyperparams(Algo::Reinforce);
    assert_eq!(reinforce["learning_rate"], json!(5e-4));
    assert_eq!(reinforce["net_arch"], json!([256, 256]));
    assert_eq!("a2c".parse::<Algo>().expect("parse"), Algo::A2c);
    assert_eq!("reinforce".parse::<Algo>().expect("parse"), Algo::Reinforce);
    // Out of range, with the reproducibility caveat in the rule's words.
    let e = algo::build(a2c_cartpole(1000, 0, 0))
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("workers") && e.contains("not bit-reproducible"),
        "{e}"
    );
}

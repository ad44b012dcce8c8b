//! PPO learns continuous CartPole, reports its per-update statistics with the episodes, adapts
//! the KL penalty by the paper's rule, acts as a clipped Gaussian, takes the zoo presets and
//! rejects bad configurations by name.
//!
//! The CartPole run uses the zoo's CartPole-v1 settings (8 envs, n_steps 32, 20 epochs, linear
//! decay of learning rate and clip range) over 50,000 steps, under a second in an optimised
//! build; a random policy balances for about 20 steps, the cap is 500. Everything here runs in
//! f32 (`precision` set explicitly); `bf16_learning.rs` has PPO in bf16.

use dojo::algo::ppo::Ppo;
use dojo::algo::{self, Algo, HyperParams, Learner, LearnerSpec, VecSink};
use dojo_envs::Params;
use serde_json::json;

mod learning_common;

fn spec(env: &str, steps: u64, seed: u64, extra: &[(&str, serde_json::Value)]) -> LearnerSpec {
    let hyperparams: HyperParams = [("precision", json!("f32"))]
        .iter()
        .chain(extra)
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect();
    LearnerSpec {
        algo: Algo::Ppo,
        env_id: env.to_owned(),
        env_params: Params::new(),
        hyperparams,
        seed,
        total_steps: steps,
    }
}

#[test]
fn ppo_learns_continuous_cartpole() {
    let steps = 50_000;
    let mut learner = algo::build(spec("CartPole-v1", steps, 0, &[])).expect("build");
    let mut sink = VecSink::default();
    while learner.total_steps() < steps {
        learner.step(&mut sink).expect("step");
        // One unit is one rollout of n_steps * n_envs = 32 * 8 transitions.
        assert!(learner.total_steps().is_multiple_of(256));
    }
    let eval = learner.evaluate(10, 99).expect("evaluate");
    println!(
        "PPO on CartPole-v1, {steps} steps: evaluation mean {:.1} +- {:.1}",
        eval.mean_return, eval.std_return
    );
    assert!(
        eval.mean_return >= 400.0,
        "PPO evaluates to {:.1} on CartPole, below 400",
        eval.mean_return
    );

    // Episodes come once each, in order, with the update statistics beside them.
    let episodes: Vec<u64> = sink.0.iter().map(|m| m.episode).collect();
    assert_eq!(episodes, (1..=episodes.len() as u64).collect::<Vec<_>>());
    assert_eq!(learner.episodes(), episodes.len() as u64);
    let last = sink.0.last().expect("episodes");
    for key in [
        "losses/policy_loss",
        "losses/value_loss",
        "losses/entropy",
        "losses/approx_kl",
        "losses/clipfrac",
        "losses/explained_variance",
        "charts/learning_rate",
        "charts/clip_range",
    ] {
        let v = last
            .losses
            .get(key)
            .unwrap_or_else(|| panic!("{key} missing: {:?}", last.losses));
        assert!(v.is_finite(), "{key} = {v}");
    }
    // The linear schedules have decayed (progress is past 0.9 at the last update).
    assert!(last.losses["charts/learning_rate"] < 1e-4);
    assert!(last.losses["charts/clip_range"] < 0.02);
    // A value function that learned something explains most of the returns' variance while
    // they still vary. Not at the last update: once every episode runs to the cap, a rollout's
    // returns are nearly constant and its explained variance is noise around zero (it swung
    // between -2.5 and 0.7 over the last 40 episodes of this run).
    let best_ev = sink
        .0
        .iter()
        .map(|m| m.losses["losses/explained_variance"])
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(best_ev > 0.8, "best explained variance {best_ev}");
    assert!(last.episode_return >= 1.0 && last.length >= 1 && last.steps_per_sec > 0.0);
}

#[test]
fn kl_penalty_coefficient_halves_and_doubles() {
    // KL after an update is far above a tiny target (beta doubles every update) and far below
    // a huge one (beta halves).
    for (target, factor) in [(1e-8, 2.0), (5.0, 0.5)] {
        let extra = [
            ("kl_target", json!(target)),
            ("kl_beta", json!(0.25)),
            ("n_steps", json!(64)),
        ];
        let mut ppo = Ppo::new(spec("Pendulum-v1", 10_000, 1, &extra)).expect("build");
        let mut beta = 0.25;
        for _ in 0..3 {
            ppo.step(&mut VecSink::default()).expect("step");
            beta *= factor;
            assert_eq!(ppo.kl_beta(), beta, "target {target}");
        }
    }
}

#[test]
fn the_policy_is_a_gaussian_clipped_to_the_box() {
    let learner = algo::build(spec(
        "Pendulum-v1",
        1000,
        0,
        &[("log_std_init", json!(-1.0))],
    ))
    .expect("build");
    let obs = [0.6f32, 0.8, -0.5];
    let mean = learner.act(&obs, true).expect("act");
    assert_eq!(mean, learner.act(&obs, true).expect("act"), "deterministic");
    assert!(
        mean[0].abs() < 0.2,
        "orthogonal init with gain 0.01: mean {mean:?}"
    );
    // Torque = 2 * clip(mean + e^-1 N(0, 1)): std about 2 * 0.368; clipping at 2.7 sigma is rare.
    let draws: Vec<f64> = (0..4000)
        .map(|_| f64::from(learner.act(&obs, false).expect("act")[0]))
        .collect();
    let m = draws.iter().sum::<f64>() / draws.len() as f64;
    let sd = (draws.iter().map(|x| (x - m).powi(2)).sum::<f64>() / draws.len() as f64).sqrt();
    assert!(
        (m - f64::from(mean[0])).abs() < 0.05,
        "sample mean {m} vs {mean:?}"
    );
    assert!((sd - 2.0 * (-1.0f64).exp()).abs() < 0.05, "sample std {sd}");
    assert!(draws.iter().all(|x| x.abs() <= 2.0));
    // The exported policy describes the same head.
    let (_, description) = learner.policy().export().expect("export");
    assert_eq!(description["head"], json!("gaussian"));
    assert!(learner.act(&[1.0, 0.0], true).is_err());
    assert!(learner.act(&[f32::NAN, 0.0, 0.0], true).is_err());
}

#[test]
fn zoo_presets_apply_under_overrides() {
    let config = algo::build(spec("Pendulum-v1", 10, 0, &[("n_epochs", json!(3))]))
        .expect("build")
        .config_json();
    assert_eq!(config["n_envs"], json!(4));
    assert_eq!(config["n_steps"], json!(1024));
    assert_eq!(config["gamma"], json!(0.9));
    assert_eq!(config["learning_rate"], json!(1e-3));
    assert_eq!(
        config["n_epochs"],
        json!(3),
        "user override over the preset"
    );
    let cartpole = algo::preset(Algo::Ppo, "CartPole-v1");
    assert_eq!(cartpole["learning_rate"], json!("lin_1e-3"));
    assert_eq!(cartpole["clip_range"], json!("lin_0.2"));
    assert_eq!(cartpole["batch_size"], json!(256));
    let lunar = algo::preset(Algo::Ppo, "LunarLanderContinuous-v3");
    assert_eq!(
        (
            lunar["n_envs"].clone(),
            lunar["gamma"].clone(),
            lunar["ent_coef"].clone()
        ),
        (json!(16), json!(0.999), json!(0.01))
    );
    let defaults = algo::default_hyperparams(Algo::Ppo);
    assert_eq!(defaults["n_steps"], json!(2048));
    assert_eq!(defaults["clip_range"], json!(0.2));
    assert_eq!(defaults["kl_target"], json!(null));
    assert_eq!(defaults["clip_range_vf"], json!(null));
    let resolved = algo::resolve(&spec("CartPole-v1", 10, 0, &[])).expect("resolve");
    assert!(
        resolved.buffer_bytes > 256 * 4 * 4,
        "{}",
        resolved.buffer_bytes
    );
    assert_eq!("ppo".parse::<Algo>().expect("parse"), Algo::Ppo);
}

fn build_err(extra: &[(&str, serde_json::Value)]) -> String {
    match algo::build(spec("Pendulum-v1", 10, 0, extra)) {
        Ok(_) => panic!("PPO built with {extra:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_configurations_are_named() {
    for (name, value) in [
        ("n_envs", json!(0)),
        ("gae_lambda", json!(1.5)),
        ("clip_range", json!("lin_x")),
        ("kl_target", json!(-1.0)),
        ("clip_range_vf", json!(0.0)),
        ("n_epochs", json!(0)),
        ("activation_fn", json!("sigmoid")),
        ("net_arch", json!([])),
        ("batch_size", json!(1)),
    ] {
        let msg = build_err(&[(name, value.clone())]);
        assert!(msg.contains(name), "{name} = {value}: {msg}");
    }
    let msg = build_err(&[("target_kl", json!(0.0))]);
    assert!(msg.contains("target_kl"), "{msg}");
}

/// The exported policy (safetensors bytes) of a PPO learner after `rollouts` units on
/// Pendulum, and the last update's statistics.
fn after_rollouts(
    extra: &[(&str, serde_json::Value)],
    rollouts: usize,
) -> (Vec<u8>, std::collections::BTreeMap<String, f64>) {
    let mut hp = vec![
        ("n_envs", json!(2)),
        ("n_steps", json!(100)),
        ("batch_size", json!(50)),
        ("n_epochs", json!(10)),
    ];
    hp.extend(extra.iter().cloned());
    let mut learner = Ppo::new(spec("Pendulum-v1", 10_000, 3, &hp)).expect("build");
    let mut sink = VecSink::default();
    for _ in 0..rollouts {
        learner.step(&mut sink).expect("step");
    }
    let (policy, _) = learner.policy().export().expect("export");
    let last = sink
        .0
        .last()
        .expect("a 200-step episode ended")
        .losses
        .clone();
    (policy, last)
}

#[test]
fn target_kl_stops_an_update_at_the_first_minibatch_too_far_from_the_rollout_policy() {
    let (free, free_stats) = after_rollouts(&[], 2);
    assert_eq!(free_stats["losses/epochs"], 10.0);
    // Never reached: the same run, bit for bit.
    let (loose, loose_stats) = after_rollouts(&[("target_kl", json!(10.0))], 2);
    assert_eq!(loose, free);
    assert_eq!(loose_stats["losses/epochs"], 10.0);
    // Reached at once: the first minibatch (KL exactly 0) is applied, the second is not, so
    // every update stops in its first epoch and the policy moves less.
    let (tight, tight_stats) = after_rollouts(&[("target_kl", json!(1e-8))], 2);
    assert_eq!(tight_stats["losses/epochs"], 1.0);
    assert_ne!(tight, free);
    // A moderate target stops somewhere in between.
    let (_, mid_stats) = after_rollouts(&[("target_kl", json!(0.002))], 2);
    let epochs = mid_stats["losses/epochs"];
    println!("target_kl 0.002: {epochs} epochs of 10 in the second update");
    assert!(epochs > 1.0 && epochs < 10.0, "{epochs}");
}

/// N rollouts, checkpoint, restore, M more must equal N + M straight through, in every tensor
/// and every piece of state, with the same episodes reported after the resume. Rollouts of 4 x 50
/// steps end mid-episode, so the vectorised environments' state has to travel in the checkpoint.
fn assert_resume_is_exact(env: &str, extra: &[(&str, serde_json::Value)]) {
    let mut hp = vec![
        ("n_envs", json!(4)),
        ("n_steps", json!(50)),
        ("batch_size", json!(64)),
        ("n_epochs", json!(3)),
    ];
    hp.extend_from_slice(extra);
    let (n, m) = (7 * 200, 5 * 200);
    learning_common::assert_resume_is_exact(spec(env, n + m, 5, &hp), n, m);
}

#[test]
fn resume_is_exact_on_pendulum() {
    assert_resume_is_exact("Pendulum-v1", &[]);
}

#[test]
fn resume_is_exact_on_cartpole_with_the_kl_penalty() {
    assert_resume_is_exact("CartPole-v1", &[("kl_target", json!(0.01))]);
}

#[test]
fn resume_is_exact_on_lunar_lander() {
    assert_resume_is_exact(
        "LunarLanderContinuous-v3",
        &[("n_envs", json!(2)), ("clip_range_vf", json!("lin_1.0"))],
    );
}

#[test]
fn a_corrupt_checkpoint_is_an_error() {
    let learner = algo::build(spec("Pendulum-v1", 10, 0, &[])).expect("build");
    let bytes = learner.save().expect("save");
    for broken in [
        &bytes[..bytes.len() / 2],
        &bytes[..4],
        b"not a checkpoint".as_slice(),
    ] {
        assert!(matches!(
            algo::restore(broken),
            Err(algo::LearnError::Checkpoint(_))
        ));
    }
}

#[test]
fn a_checkpoint_before_the_first_episode_restores() {
    // No episode has ended yet (Pendulum's last 200 steps, the rollout 4 x 50): the best return
    // is still undefined and must survive the round trip.
    let hp = [("n_steps", json!(50))];
    let mut learner = algo::build(spec("Pendulum-v1", 1000, 0, &hp)).expect("build");
    learner.step(&mut VecSink::default()).expect("step");
    assert_eq!(learner.episodes(), 0);
    let bytes = learner.save().expect("save");
    let restored = algo::restore(&bytes).expect("restore");
    assert_eq!(restored.total_steps(), 200);
    let parse = |b: &[u8]| dojo::checkpoint::Checkpoint::from_bytes(b).expect("parse");
    assert!(parse(&restored.save().expect("save")) == parse(&bytes));
}

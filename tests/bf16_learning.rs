//! The learners with `precision = "bf16"` (products on the AMX tiles): they reach the f32
//! tests' thresholds at the same small budgets, resume exactly, run deterministically for a
//! seed, really compute differently from f32, and resolve `"auto"` by the CPU.
//!
//! Where this CPU lacks AMX-BF16 each test prints `SKIPPED <name>: <reason>` and passes, so a
//! log says by name what did not run; the f32 tests (`learning.rs`, `ppo_learning.rs`) and the
//! portable products (`nn::amx`'s reference tests) run everywhere.

use dojo::algo::{self, Algo, HyperParams, LearnerSpec};
use dojo::checkpoint::Checkpoint;
use dojo::nn::detect_amx;
use dojo_envs::Params;
use learning_common::train;
use serde_json::{Value, json};

mod learning_common;

/// Whether bf16 can run here; prints why not, naming the test.
fn have_amx(test: &str) -> bool {
    match detect_amx() {
        Ok(_) => true,
        Err(reason) => {
            println!("SKIPPED {test}: {reason}");
            false
        }
    }
}

fn spec(algo: Algo, env: &str, steps: u64, seed: u64, hp: &[(&str, Value)]) -> LearnerSpec {
    let hyperparams: HyperParams = hp
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .chain([("precision".to_owned(), json!("bf16"))])
        .collect();
    LearnerSpec {
        algo,
        env_id: env.to_owned(),
        env_params: Params::new(),
        hyperparams,
        seed,
        total_steps: steps,
    }
}

/// `learning.rs`'s small Pendulum settings (64x64, batch 64, 1000 random steps), in bf16.
fn pendulum(algo: Algo, steps: u64, seed: u64) -> LearnerSpec {
    let small = [
        ("net_arch", json!([64, 64])),
        ("batch_size", json!(64)),
        ("learning_starts", json!(1000)),
    ];
    spec(algo, "Pendulum-v1", steps, seed, &small)
}

/// The evaluation mean after training `spec` (10 episodes, seed 99, as the f32 tests).
fn evaluation(spec: LearnerSpec) -> f64 {
    let what = format!("{} on {}", spec.algo, spec.env_id);
    let (learner, _) = train(spec);
    let mean = learner.evaluate(10, 99).expect("evaluate").mean_return;
    println!("{what} in bf16: evaluation mean {mean:.1}");
    mean
}

#[test]
fn sac_learns_pendulum_in_bf16() {
    if have_amx("sac_learns_pendulum_in_bf16") {
        let mean = evaluation(pendulum(Algo::Sac, 6000, 1));
        assert!(mean >= -400.0, "SAC in bf16 evaluates to {mean:.1}");
    }
}

#[test]
fn td3_learns_pendulum_in_bf16() {
    if have_amx("td3_learns_pendulum_in_bf16") {
        let mean = evaluation(pendulum(Algo::Td3, 7000, 1));
        assert!(mean >= -400.0, "TD3 in bf16 evaluates to {mean:.1}");
    }
}

#[test]
fn ppo_learns_continuous_cartpole_in_bf16() {
    // `ppo_learning.rs`'s run: the zoo's CartPole settings, 50,000 steps.
    if have_amx("ppo_learns_continuous_cartpole_in_bf16") {
        let mean = evaluation(spec(Algo::Ppo, "CartPole-v1", 50_000, 0, &[]));
        assert!(
            mean >= 400.0,
            "PPO in bf16 evaluates to {mean:.1} on CartPole"
        );
    }
}

#[test]
fn sac_with_hindsight_replay_reaches_fetch_goals_in_bf16() {
    // `learning.rs`'s run: the zoo preset (HER, normalisation, [64, 64]), 3000 steps. The
    // critic's first layer (17 inputs) runs in bf16 here too.
    if have_amx("sac_with_hindsight_replay_reaches_fetch_goals_in_bf16") {
        let (learner, _) = train(spec(Algo::Sac, "FetchReach-v4", 3000, 1, &[]));
        let eval = learner.evaluate(20, 7).expect("evaluate");
        let success = eval.success_rate.expect("a goal environment");
        println!("SAC+HER on FetchReach-v4 in bf16: success {success:.2}");
        assert!(success >= 0.9, "SAC+HER success rate in bf16 {success}");
    }
}

#[test]
fn resume_is_exact_in_bf16() {
    if !have_amx("resume_is_exact_in_bf16") {
        return;
    }
    let (n, m) = (1337, 421);
    for algo in [Algo::Sac, Algo::Td3] {
        learning_common::assert_resume_is_exact(pendulum(algo, n + m, 5), n, m);
    }
    let ppo = [
        ("n_envs", json!(4)),
        ("n_steps", json!(50)),
        ("batch_size", json!(64)),
        ("n_epochs", json!(3)),
    ];
    let (n, m) = (7 * 200, 5 * 200);
    learning_common::assert_resume_is_exact(spec(Algo::Ppo, "Pendulum-v1", n + m, 5, &ppo), n, m);
}

/// Every tensor and piece of state of a run, as its checkpoint holds them.
fn state(spec: LearnerSpec) -> Checkpoint {
    let (learner, _) = train(spec);
    Checkpoint::from_bytes(&learner.save().expect("save")).expect("parse")
}

#[test]
fn bf16_runs_are_deterministic_and_not_the_f32_run() {
    if !have_amx("bf16_runs_are_deterministic_and_not_the_f32_run") {
        return;
    }
    for algo in [Algo::Sac, Algo::Td3, Algo::Ppo] {
        let run = if algo == Algo::Ppo {
            spec(algo, "Pendulum-v1", 2048, 3, &[])
        } else {
            pendulum(algo, 1500, 3)
        };
        let (a, b) = (state(run.clone()), state(run.clone()));
        assert!(
            a == b,
            "{algo}: two bf16 runs differ in {:?}",
            a.differences(&b)
        );
        let mut f32_run = run;
        f32_run
            .hyperparams
            .insert("precision".to_owned(), json!("f32"));
        let f = state(f32_run);
        let config: Value = a.meta("config").expect("config");
        assert_eq!(config["precision"], "bf16", "{algo}");
        assert!(
            !a.differences(&f).is_empty(),
            "{algo}: bf16 computed exactly what f32 does"
        );
    }
}

#[test]
fn auto_resolves_to_bf16_where_the_cpu_has_amx_and_the_checkpoint_keeps_it() {
    let mut run = pendulum(Algo::Sac, 300, 0);
    run.hyperparams
        .insert("precision".to_owned(), json!("auto"));
    let expected = if detect_amx().is_ok() { "bf16" } else { "f32" };
    let resolved = algo::resolve(&run).expect("resolve");
    assert_eq!(resolved.config["precision"], expected);
    let (learner, _) = train(run);
    let bytes = learner.save().expect("save");
    let config: Value = Checkpoint::from_bytes(&bytes)
        .expect("parse")
        .meta("config")
        .expect("config");
    assert_eq!(config["precision"], expected);
    // Restored, it runs in what it was written with; the spec's "auto" is not asked again.
    let restored = algo::restore(&bytes).expect("restore");
    let again: Value = Checkpoint::from_bytes(&restored.save().expect("save"))
        .expect("parse")
        .meta("config")
        .expect("config");
    assert_eq!(again["precision"], expected);
}

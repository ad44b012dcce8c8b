//! The off-policy learners learn, resume exactly, and reject bad configurations by name.
//!
//! Budgets are small (64x64 networks, batch 64, a few thousand steps, a couple of seconds each
//! in an optimised build) with fixed seeds; a random policy scores about -1200 on Pendulum, the
//! threshold is -400, and these runs evaluate between about -100 and -250.
//!
//! They run in f32 (`precision` set explicitly, since the default "auto" is bf16 on a CPU with
//! AMX); `bf16_learning.rs` runs the same checks in bf16.

use dojo::algo::{self, Algo, HyperParams, LearnError, LearnerSpec, VecSink};
use dojo_envs::Params;
use serde_json::json;

mod learning_common;

fn small(algo: Algo, steps: u64, seed: u64, extra: &[(&str, serde_json::Value)]) -> LearnerSpec {
    let mut hyperparams: HyperParams = [
        ("net_arch", json!([64, 64])),
        ("batch_size", json!(64)),
        ("learning_starts", json!(1000)),
        ("precision", json!("f32")),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    hyperparams.extend(extra.iter().map(|(k, v)| ((*k).to_owned(), v.clone())));
    LearnerSpec {
        algo,
        env_id: "Pendulum-v1".to_owned(),
        env_params: Params::new(),
        hyperparams,
        seed,
        total_steps: steps,
    }
}

fn train(spec: LearnerSpec) -> (f64, VecSink) {
    let (learner, sink) = learning_common::train(spec);
    let eval = learner.evaluate(10, 99).expect("evaluate");
    (eval.mean_return, sink)
}

fn assert_learns(algo: Algo, steps: u64) {
    let (mean, sink) = train(small(algo, steps, 1, &[]));
    println!("{algo} on Pendulum-v1, {steps} steps: evaluation mean {mean:.1}");
    assert!(
        mean >= -400.0,
        "{algo} evaluates to {mean:.1}, worse than -400"
    );
    // Episodes are reported once each, in order, with their statistics filled.
    let episodes: Vec<u64> = sink.0.iter().map(|m| m.episode).collect();
    assert_eq!(episodes, (1..=episodes.len() as u64).collect::<Vec<_>>());
    let last = sink.0.last().expect("episodes");
    assert_eq!(last.total_steps, 200 * last.episode);
    assert!(
        last.losses.keys().any(|k| k.starts_with("losses/")),
        "{:?}",
        last.losses
    );
}

#[test]
fn sac_learns_pendulum() {
    assert_learns(Algo::Sac, 6000);
}

#[test]
fn td3_learns_pendulum() {
    assert_learns(Algo::Td3, 7000);
}

#[test]
fn ddpg_learns_pendulum() {
    assert_learns(Algo::Ddpg, 7000);
}

#[test]
fn sac_with_a_value_network_learns_pendulum() {
    let (mean, _) = train(small(
        Algo::Sac,
        7000,
        1,
        &[("use_value_network", json!(true))],
    ));
    println!("SAC2 on Pendulum-v1: evaluation mean {mean:.1}");
    assert!(mean >= -400.0, "SAC2 evaluates to {mean:.1}");
}

/// N steps, checkpoint, restore, M more steps must equal N + M steps straight through. N lands
/// mid-episode and after learning has started, so the environment replay, the buffer, the
/// optimisers and the generators all matter.
fn assert_resume_is_exact(algo: Algo, extra: &[(&str, serde_json::Value)]) {
    let (n, m) = (1337, 421);
    learning_common::assert_resume_is_exact(small(algo, n + m, 5, extra), n, m);
}

#[test]
fn sac_resume_is_exact() {
    assert_resume_is_exact(Algo::Sac, &[]);
}

#[test]
fn sac2_resume_is_exact() {
    assert_resume_is_exact(Algo::Sac, &[("use_value_network", json!(true))]);
}

#[test]
fn td3_resume_is_exact() {
    assert_resume_is_exact(Algo::Td3, &[]);
}

#[test]
fn ddpg_with_ou_noise_resume_is_exact() {
    assert_resume_is_exact(
        Algo::Ddpg,
        &[("noise_type", json!("ou")), ("noise_std", json!(0.2))],
    );
}

#[test]
fn sac_with_two_threads_computes_the_same_run() {
    let run = |threads: usize| {
        let spec = small(Algo::Sac, 1500, 8, &[("threads", json!(threads))]);
        let mut learner = algo::build(spec).expect("build");
        while learner.total_steps() < 1500 {
            learner.step(&mut VecSink::default()).expect("step");
        }
        dojo::checkpoint::Checkpoint::from_bytes(&learner.save().expect("save")).expect("parse")
    };
    // Only the recorded configuration may differ: every weight, moment and counter is the same.
    assert_eq!(run(1).differences(&run(2)), ["config", "spec"]);
}

/// The optimiser moments are tensors, not JSON in the header: the header of a large network's
/// checkpoint stays small (safetensors refuses headers over 100 MB, which a 2048x2048 SAC
/// once reached, failing every checkpoint of its job).
#[test]
fn checkpoint_headers_do_not_grow_with_the_networks() {
    for algo in [Algo::Sac, Algo::Td3, Algo::Ppo] {
        let mut spec = small(algo, 100, 0, &[("net_arch", json!([512, 512]))]);
        if algo == Algo::Ppo {
            spec.hyperparams.retain(|k, _| k == "net_arch");
        }
        let learner = algo::build(spec).expect("build");
        let bytes = learner.save().expect("save");
        let header = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
        assert!(header < 64 << 10, "{algo}: a {header}-byte header");
        let again = algo::restore(&bytes)
            .expect("restore")
            .save()
            .expect("save");
        let read = |b: &[u8]| dojo::checkpoint::Checkpoint::from_bytes(b).expect("parse");
        let differences = read(&again).differences(&read(&bytes));
        assert!(differences.is_empty(), "{algo}: {differences:?}");
    }
}

#[test]
fn a_checkpoint_before_the_first_episode_restores() {
    for algo in [Algo::Sac, Algo::Td3] {
        let mut learner = algo::build(small(algo, 100, 0, &[])).expect("build");
        for _ in 0..10 {
            learner.step(&mut VecSink::default()).expect("step");
        }
        let restored = algo::restore(&learner.save().expect("save")).expect("restore");
        assert_eq!(restored.total_steps(), 10);
    }
}

#[test]
fn a_diverging_learner_stops_with_an_error_naming_the_loss_and_step() {
    // Adam steps of size 1 with an undiscounted, undamped bootstrap: Q grows without bound.
    let spec = small(
        Algo::Sac,
        5000,
        0,
        &[
            ("learning_rate", json!(1.0)),
            ("gamma", json!(1.0)),
            ("tau", json!(1.0)),
            ("learning_starts", json!(100)),
        ],
    );
    let mut learner = algo::build(spec).expect("build");
    let mut sink = VecSink::default();
    let err = loop {
        match learner.step(&mut sink) {
            Ok(()) => assert!(learner.total_steps() < 5000, "no divergence in 5000 steps"),
            Err(e) => break e,
        }
    };
    let message = err.to_string();
    let LearnError::Diverged { what, value, step } = err else {
        panic!("expected Diverged, got {message}");
    };
    assert!(!value.is_finite(), "{what} = {value}");
    assert!((100..5000).contains(&step), "step {step}");
    assert!(
        message.contains(what) && message.contains(&format!("at step {step}")),
        "{message}"
    );
}

#[test]
fn a_corrupt_checkpoint_is_an_error() {
    let learner = algo::build(small(Algo::Td3, 10, 0, &[])).expect("build");
    let bytes = learner.save().expect("save");
    for broken in [
        &bytes[..bytes.len() / 2],
        &bytes[..4],
        b"not a checkpoint at all".as_slice(),
    ] {
        assert!(matches!(
            algo::restore(broken),
            Err(LearnError::Checkpoint(_))
        ));
    }
}

fn build_err(algo: Algo, env: &str, hp: &[(&str, serde_json::Value)]) -> String {
    let mut spec = small(algo, 10, 0, hp);
    spec.env_id = env.to_owned();
    match algo::build(spec) {
        Ok(_) => panic!("{algo} built with {hp:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_configurations_are_named() {
    let msg = build_err(Algo::Sac, "Pendulum-v1", &[("learnin_rate", json!(1e-3))]);
    assert!(
        msg.contains("learnin_rate") && msg.contains("learning_rate"),
        "{msg}"
    );
    let msg = build_err(Algo::Td3, "Pendulum-v1", &[("gamma", json!(1.5))]);
    assert!(msg.contains("gamma") && msg.contains("[0, 1]"), "{msg}");
    let msg = build_err(Algo::Sac, "Pendulum-v1", &[("ent_coef", json!("often"))]);
    assert!(msg.contains("ent_coef") && msg.contains("auto"), "{msg}");
    let msg = build_err(Algo::Ddpg, "Pendulum-v1", &[("noise_type", json!("pink"))]);
    assert!(msg.contains("noise_type"), "{msg}");
    let msg = build_err(Algo::Sac, "Pendulum-v1", &[("net_arch", json!([]))]);
    assert!(msg.contains("net_arch"), "{msg}");
    let msg = build_err(Algo::Sac, "Pendulum-v1", &[("batch_size", json!(-3))]);
    assert!(msg.contains("batch_size"), "{msg}");
    let msg = build_err(Algo::Sac, "Pendulum-v9", &[]);
    assert!(
        msg.contains("Pendulum-v9") && msg.contains("Pendulum-v1"),
        "{msg}"
    );
    let msg = "qlearning"
        .parse::<Algo>()
        .expect_err("unknown algo")
        .to_string();
    assert!(msg.contains("qlearning") && msg.contains("sac"), "{msg}");
}

#[test]
fn presets_apply_under_overrides() {
    let learner = algo::build(small(Algo::Td3, 10, 0, &[("tau", json!(0.02))])).expect("build");
    let config = learner.config_json();
    assert_eq!(config["gamma"], json!(0.98), "zoo preset for Pendulum");
    assert_eq!(config["noise_type"], json!("normal"));
    assert_eq!(config["tau"], json!(0.02), "user override");
    assert_eq!(
        config["learning_starts"],
        json!(1000),
        "user override over the preset"
    );
    let ddpg = algo::build(small(Algo::Ddpg, 10, 0, &[]))
        .expect("build")
        .config_json();
    assert_eq!(
        (ddpg["n_critics"].clone(), ddpg["policy_delay"].clone()),
        (json!(1), json!(1))
    );
}

#[test]
fn act_answers_in_environment_units_and_checks_its_input() {
    let learner = algo::build(small(Algo::Sac, 10, 0, &[])).expect("build");
    let action = learner.act(&[1.0, 0.0, 0.0], true).expect("act");
    assert_eq!(action.len(), 1);
    assert!(
        action[0].abs() <= 2.0,
        "Pendulum torque out of range: {action:?}"
    );
    assert_eq!(
        action,
        learner.act(&[1.0, 0.0, 0.0], true).expect("act"),
        "deterministic"
    );
    assert!(learner.act(&[1.0, 0.0], true).is_err());
    assert!(learner.act(&[f32::NAN, 0.0, 0.0], true).is_err());
}

fn fetch(steps: u64, seed: u64, extra: &[(&str, serde_json::Value)]) -> LearnerSpec {
    LearnerSpec {
        algo: Algo::Sac,
        env_id: "FetchReach-v4".to_owned(),
        env_params: Params::new(),
        hyperparams: [("precision", json!("f32"))]
            .iter()
            .chain(extra)
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect(),
        seed,
        total_steps: steps,
    }
}

fn success_rate(spec: LearnerSpec) -> f64 {
    let (learner, _) = learning_common::train(spec);
    learner
        .evaluate(20, 7)
        .expect("evaluate")
        .success_rate
        .expect("goal env")
}

#[test]
fn sac_with_hindsight_replay_reaches_fetch_goals() {
    // The zoo preset (HER with 4 future goals, normalisation, [64, 64], gamma 0.95) on the
    // sparse reward: 3000 steps are 60 episodes.
    let with_her = success_rate(fetch(3000, 1, &[]));
    let without = success_rate(fetch(3000, 1, &[("n_sampled_goal", json!(0))]));
    println!(
        "FetchReach-v4 after 3000 steps: success {with_her:.2} with HER, {without:.2} without"
    );
    assert!(with_her >= 0.9, "SAC+HER success rate {with_her}");
    assert!(
        without < 0.5,
        "without relabeling the sparse task should not be solved yet: {without}"
    );
}

#[test]
fn sac_with_hindsight_replay_resumes_exactly() {
    let (n, m) = (1234, 466);
    let spec = fetch(n + m, 3, &[("learning_starts", json!(500))]);
    learning_common::assert_resume_is_exact(spec, n, m);
}

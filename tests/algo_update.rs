//! UpdateJob at the learning layer: a learner changed at step S and one saved at S, restored
//! and changed the same way (what a paused job does) go on identically, bit for bit, for every
//! algorithm; and the change checked without a learner (`algo::check_update`, what UpdateJob
//! stores before any runner has it) resolves to the configuration the learner then has.

use dojo::algo::{self, Algo, HyperParams, Learner, LearnerSpec, VecSink};
use dojo_envs::Params;
use serde_json::{Value, json};

fn params(pairs: &[(&str, Value)]) -> HyperParams {
    pairs
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect()
}

/// A small Pendulum spec of `algo`, learning from step 300 (PPO: rollouts of 4 x 128 steps;
/// DQN: on CartPole's discrete actions).
fn spec(algo: Algo) -> LearnerSpec {
    if matches!(algo, Algo::A2c | Algo::Reinforce) {
        return discrete_spec(algo);
    }
    let mut hyperparams = params(&[("net_arch", json!([32, 32])), ("batch_size", json!(32))]);
    match algo {
        Algo::Ppo => hyperparams.extend(params(&[
            ("n_steps", json!(128)),
            ("n_envs", json!(4)),
            ("n_epochs", json!(4)),
            ("clip_range", json!("lin_0.2")),
        ])),
        Algo::Sac => hyperparams.extend(params(&[
            ("learning_starts", json!(300)),
            ("ent_coef", json!(0.2)),
            ("learning_rate", json!("lin_1e-3")),
        ])),
        Algo::Dqn => hyperparams.extend(params(&[
            ("learning_starts", json!(300)),
            ("target_update_interval", json!(100)),
        ])),
        _ => hyperparams.extend(params(&[
            ("learning_starts", json!(300)),
            ("noise_type", json!("normal")),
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
        total_steps: 1600,
    }
}

/// The categorical learners on Gymnasium's discrete CartPole (A2C: the zoo's 8 x 5 rollouts).
fn discrete_spec(algo: Algo) -> LearnerSpec {
    let mut env_params = Params::new();
    env_params.insert("continuous".into(), dojo_envs::ParamValue::Bool(false));
    LearnerSpec {
        algo,
        env_id: "CartPole-v1".into(),
        env_params,
        hyperparams: params(&[
            ("net_arch", json!([32, 32])),
            ("learning_rate", json!(1e-3)),
        ]),
        seed: 5,
        total_steps: 1600,
    }
}

/// A change of every kind each algorithm allows.
fn changes(algo: Algo) -> HyperParams {
    match algo {
        Algo::A2c | Algo::Reinforce => params(&[
            ("learning_rate", json!("lin_5e-4")),
            ("ent_coef", json!(0.01)),
            ("vf_coef", json!(0.25)),
            ("max_grad_norm", json!(0.3)),
        ]),
        Algo::Ppo => params(&[
            ("learning_rate", json!("lin_5e-4")),
            ("clip_range", json!(0.1)),
            ("ent_coef", json!(0.01)),
            ("target_kl", json!(0.05)),
            ("n_epochs", json!(2)),
        ]),
        Algo::Sac => params(&[
            ("learning_rate", json!(5e-4)),
            ("tau", json!(0.02)),
            ("ent_coef", json!(0.05)),
            ("target_entropy", json!(-0.5)),
        ]),
        Algo::Dqn => params(&[
            ("learning_rate", json!("lin_5e-4")),
            ("exploration_fraction", json!(0.3)),
            ("exploration_final_eps", json!(0.2)),
            ("target_update_interval", json!(77)),
        ]),
        _ => params(&[
            ("learning_rate", json!("lin_5e-4")),
            ("tau", json!(0.02)),
            ("noise_std", json!(0.3)),
        ]),
    }
}

fn run_to(learner: &mut dyn Learner, steps: u64, sink: &mut VecSink) {
    while learner.total_steps() < steps {
        learner.step(sink).expect("step");
    }
}

/// Episode returns and losses, as the history shows them.
fn history(sink: &VecSink) -> Vec<String> {
    sink.0
        .iter()
        .map(|m| format!("{} {} {:?}", m.episode, m.episode_return, m.losses))
        .collect()
}

#[test]
fn a_learner_changed_after_a_restore_goes_on_as_one_changed_while_running() {
    for algo in Algo::ALL {
        let (at, end) = (800, 2400);
        let u = changes(algo);

        let mut running = algo::build(spec(algo)).expect("build");
        let mut straight = VecSink::default();
        run_to(&mut *running, at, &mut straight);
        let at = running.total_steps();
        let changed = running.update_hyperparams(&u).expect("update");
        assert_eq!(
            changed.len(),
            u.len(),
            "{algo}: every value differs: {changed:?}"
        );
        running.set_total_steps(end);
        run_to(&mut *running, end, &mut straight);

        let mut paused = algo::build(spec(algo)).expect("build");
        let mut before = VecSink::default();
        run_to(&mut *paused, at, &mut before);
        let mut resumed = algo::restore(&paused.save().expect("save")).expect("restore");
        drop(paused);
        assert_eq!(resumed.update_hyperparams(&u).expect("update"), changed);
        resumed.set_total_steps(end);
        let mut after = VecSink::default();
        run_to(&mut *resumed, end, &mut after);

        before.0.extend(after.0);
        assert_eq!(history(&straight), history(&before), "{algo}");
        assert_eq!(resumed.total_steps(), running.total_steps());
        let read = |l: &dyn Learner| {
            dojo::checkpoint::Checkpoint::from_bytes(&l.save().expect("save")).expect("parse")
        };
        let differences = read(&*running).differences(&read(&*resumed));
        assert!(differences.is_empty(), "{algo}: {differences:?} differ");
        // The change made a difference: the run without it learns something else.
        let mut unchanged = algo::build(spec(algo)).expect("build");
        unchanged.set_total_steps(end);
        let mut other = VecSink::default();
        run_to(&mut *unchanged, end, &mut other);
        assert_ne!(history(&other), history(&straight), "{algo}");
    }
}

#[test]
fn a_change_checked_without_a_learner_resolves_as_the_learner_does() {
    for algo in Algo::ALL {
        let u = changes(algo);
        let (config, expected) = algo::check_update(&spec(algo), &u).expect("check");
        let mut learner = algo::build(spec(algo)).expect("build");
        assert_eq!(learner.update_hyperparams(&u).expect("update"), expected);
        assert_eq!(learner.config_json(), config, "{algo}");
        // The checkpoint carries the change: a restored learner has it without being told.
        let restored = algo::restore(&learner.save().expect("save")).expect("restore");
        assert_eq!(restored.config_json(), config, "{algo}");
        assert_eq!(restored.spec().hyperparams, learner.spec().hyperparams);
        // Setting the values it has changes nothing.
        assert_eq!(learner.update_hyperparams(&u).expect("again"), []);
    }
}

#[test]
fn each_algorithm_lists_what_it_can_change() {
    for (algo, names) in [
        (Algo::Ddpg, "learning_rate, tau, noise_std"),
        (Algo::Td3, "learning_rate, tau, noise_std"),
        (Algo::Sac, "learning_rate, tau, ent_coef, target_entropy"),
        (
            Algo::Ppo,
            "learning_rate, clip_range, ent_coef, target_kl, n_epochs",
        ),
        (
            Algo::Dqn,
            "learning_rate, exploration_fraction, exploration_final_eps, target_update_interval",
        ),
    ] {
        assert_eq!(algo::changeable_hyperparameters(algo).join(", "), names);
        let e = algo::check_update(&spec(algo), &params(&[("gamma", json!(0.9))]))
            .expect_err("gamma is fixed")
            .to_string();
        assert!(
            e.ends_with(&format!(
                "gamma cannot change during a run; those that can: {names}"
            )),
            "{e}"
        );
    }
}

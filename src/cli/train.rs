//! `dojo train`: one learner, locally, without a server.

use std::time::Instant;

use anyhow::{Context, bail};
use dojo::algo::{self, Algo, EpisodeMetrics, HyperParams, LearnerSpec, hyper::parse_assignment};
use dojo_envs::{ParamValue, Params, parse_value};
use serde_json::json;

/// Arguments of `dojo train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// Algorithm: ddpg, td3, sac, ppo or dqn.
    #[arg(long)]
    algo: String,
    /// Environment id, e.g. Pendulum-v1.
    #[arg(long)]
    env: String,
    /// Environment steps to train for (default 20000).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed of the run.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Hyperparameter override, `key=value` (repeatable), e.g. `--set learning_rate=1e-3`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Environment parameter, `key=value` (repeatable), e.g. `--env-set g=9.81`.
    #[arg(long = "env-set", value_name = "KEY=VALUE")]
    env_set: Vec<String>,
    /// Deterministic evaluation episodes at the end.
    #[arg(long, default_value_t = 10)]
    eval_episodes: u32,
    /// Also evaluate whenever training crosses a multiple of this many steps (0: only at the
    /// end), with `--eval-episodes` episodes, as the zoo's `--eval-freq`.
    #[arg(long, default_value_t = 0)]
    eval_every: u64,
    /// Print a log line every this many episodes.
    #[arg(long, default_value_t = 10)]
    log_every: u64,
    /// End with one JSON line summarising the run.
    #[arg(long)]
    json: bool,
}

fn env_params(env: &str, assignments: &[String]) -> anyhow::Result<Params> {
    let entry = dojo_envs::entry(env)?;
    let mut params = Params::new();
    for text in assignments {
        let (key, value) = text
            .split_once('=')
            .with_context(|| format!("--env-set {text:?}: expected key=value"))?;
        let spec = entry
            .params
            .iter()
            .find(|p| p.name == key)
            .with_context(|| {
                let names: Vec<_> = entry.params.iter().map(|p| p.name).collect();
                format!(
                    "{env} has no parameter {key:?}; its parameters are: {}",
                    names.join(", ")
                )
            })?;
        let value: ParamValue = parse_value(spec, value).with_context(|| {
            format!("--env-set {key}={value}: expected {}", spec.kind.allowed())
        })?;
        params.insert(key.to_owned(), value);
    }
    Ok(params)
}

fn hyperparams(assignments: &[String]) -> anyhow::Result<HyperParams> {
    assignments
        .iter()
        .map(|t| parse_assignment(t).with_context(|| format!("--set {t:?}: expected key=value")))
        .collect()
}

/// Runs `dojo train`.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let algo: Algo = args.algo.parse()?;
    let env_params = env_params(&args.env, &args.env_set)?;
    let steps = args.steps.unwrap_or(20_000);
    if steps == 0 {
        bail!("--steps must be at least 1");
    }
    let spec = LearnerSpec {
        algo,
        env_id: args.env.clone(),
        env_params,
        hyperparams: hyperparams(&args.set)?,
        seed: args.seed,
        total_steps: steps,
    };
    let mut learner = algo::build(spec)?;
    let started = Instant::now();
    let progress = indicatif::ProgressBar::new(steps);
    progress.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} steps {per_sec} eta {eta} {msg}",
        )
        .context("progress bar template")?,
    );
    let (mut sum, mut last): (f64, Option<EpisodeMetrics>) = (0.0, None);
    let log_every = args.log_every.max(1);
    let mut sink = |m: &EpisodeMetrics| {
        sum += m.episode_return;
        if m.episode.is_multiple_of(log_every) {
            let mut line = format!(
                "episode: {}, score: {:.2}, length: {}, average: {:.2}, avg100: {:.2}, best: {:.2}",
                m.episode,
                m.episode_return,
                m.length,
                sum / m.episode as f64,
                m.mean_100,
                m.best_return
            );
            for (name, value) in &m.losses {
                let name = name.strip_prefix("losses/").unwrap_or(name);
                line.push_str(&format!(", {name}: {value:.4}"));
            }
            // A hidden bar (output not a terminal) would swallow its println.
            if progress.is_hidden() {
                eprintln!("{line}");
            } else {
                progress.println(line);
            }
        }
        progress.set_message(format!("avg100 {:.1}", m.mean_100));
        last = Some(m.clone());
    };
    while learner.total_steps() < steps {
        let before = learner.total_steps();
        learner.step(&mut sink)?;
        let now = learner.total_steps();
        if now % 256 == 0 {
            progress.set_position(now);
        }
        // A unit can take several steps (PPO's rollouts), so evaluate when it crosses a multiple.
        if args.eval_every > 0 && now / args.eval_every > before / args.eval_every && now < steps {
            let eval = learner.evaluate(args.eval_episodes, args.seed.wrapping_add(now))?;
            let line = format!(
                "evaluation at {now} steps ({:.0} s): {:.2} +- {:.2} over {} episodes, mean length {:.0}",
                started.elapsed().as_secs_f64(),
                eval.mean_return,
                eval.std_return,
                eval.episodes,
                eval.mean_length
            );
            if progress.is_hidden() {
                eprintln!("{line}");
            } else {
                progress.println(line);
            }
        }
    }
    progress.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    let eval = learner.evaluate(args.eval_episodes, args.seed.wrapping_add(1_000_003))?;
    eprintln!(
        "{algo} on {} for {} steps: {} episodes in {wall_s:.1} s; evaluation {:.2} +- {:.2} over {} episodes",
        args.env,
        learner.total_steps(),
        learner.episodes(),
        eval.mean_return,
        eval.std_return,
        eval.episodes
    );
    if args.json {
        let mut summary = json!({
            "algo": algo.name(),
            "env": args.env,
            // PPO trains in whole rollouts, so this can exceed the budget asked for.
            "steps": learner.total_steps(),
            "episodes": learner.episodes(),
            "wall_s": wall_s,
            "eval_mean": eval.mean_return,
            "eval_std": eval.std_return,
        });
        if let Some(rate) = eval.success_rate {
            summary["eval_success"] = json!(rate);
        }
        println!("{summary}");
    }
    Ok(())
}

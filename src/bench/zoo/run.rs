//! Running one planned run, in this process or as a job on a `dojo serve`, into the same
//! [`RunResult`].
//!
//! Both ways evaluate on the same episodes: the periodic evaluations at the steps and with the
//! seeds the job runner uses ([`crate::job::due`], [`crate::job::eval_seed`]), and the final
//! one with [`RunPlan::final_seed`]. On a server the final evaluation is run here, one `Act`
//! call per step on the job's final policy, because a job evaluates only at its one cadence
//! and episode count; [`evaluate_with`] reproduces [`crate::algo::Learner::evaluate`]'s episode
//! loop for that (its test checks the two agree exactly).

use std::time::{Duration, Instant};

use dojo_envs::{Params, ResetOptions};
use rand::{Rng, SeedableRng};
use tonic::transport::Channel;

use crate::algo::noise::LearnRng;
use crate::algo::{self, EpisodeMetrics, EvalMetrics};
use crate::job;
use crate::server::pb::{self, dojo_service_client::DojoServiceClient, metric_event::Event};

use super::ZooError;
use super::cells::RunPlan;

/// One periodic evaluation of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalPoint {
    /// Env steps of training when it ran.
    pub step: u64,
    /// Mean return.
    pub mean: f64,
    /// Standard deviation of the returns.
    pub std: f64,
    /// Success rate (goal environments).
    pub success_rate: Option<f64>,
    /// Seconds since the run started, when the evaluation had finished.
    pub wall_s: f64,
}

/// What one run produced.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Env steps trained.
    pub steps: u64,
    /// Seconds of building, training and periodic evaluation (not the final evaluation).
    pub wall_s: f64,
    /// The periodic evaluations.
    pub curve: Vec<EvalPoint>,
    /// The final evaluation.
    pub final_eval: EvalMetrics,
}

impl RunResult {
    /// Env steps per second over the run's wall time.
    pub fn steps_per_sec(&self) -> f64 {
        self.steps as f64 / self.wall_s.max(1e-9)
    }
}

/// Trains `plan` in this thread, evaluating as a job on a server would.
pub fn local(plan: &RunPlan) -> Result<RunResult, ZooError> {
    let started = Instant::now();
    let mut learner = algo::build(plan.learner_spec())?;
    let mut curve = Vec::new();
    let mut last_eval = 0;
    // The runner's loop: what the last unit made due, then the budget, then one unit.
    loop {
        let t = learner.total_steps();
        if job::due(plan.eval_every, last_eval, t) {
            let e = learner.evaluate(plan.eval_episodes, job::eval_seed(plan.seed, t))?;
            last_eval = t;
            curve.push(EvalPoint {
                step: t,
                mean: e.mean_return,
                std: e.std_return,
                success_rate: e.success_rate,
                wall_s: started.elapsed().as_secs_f64(),
            });
        }
        if t >= plan.budget {
            break;
        }
        learner.step(&mut |_: &EpisodeMetrics| {})?;
    }
    let wall_s = started.elapsed().as_secs_f64();
    let final_eval = learner.evaluate(plan.final_episodes, plan.final_seed())?;
    Ok(RunResult {
        steps: learner.total_steps(),
        wall_s,
        curve,
        final_eval,
    })
}

/// Deterministic episodes of `env_id` with actions (in environment units) from `act`, seeded
/// from `seed` as [`crate::algo::Learner::evaluate`] seeds them, with its statistics.
pub async fn evaluate_with<F, Fut>(
    env_id: &str,
    episodes: u32,
    seed: u64,
    total_steps: u64,
    mut act: F,
) -> Result<EvalMetrics, ZooError>
where
    F: FnMut(Vec<f32>) -> Fut,
    Fut: Future<Output = Result<Vec<f32>, ZooError>>,
{
    let mut env = dojo_envs::make(env_id, &Params::new())?;
    let goal = env.spec().goal.clone();
    let mut seeds = LearnRng::seed_from_u64(seed);
    let (mut returns, mut successes, mut steps) = (Vec::new(), 0u32, 0u64);
    for _ in 0..episodes {
        let mut obs = env
            .reset(Some(seeds.next_u64()), &ResetOptions::default())?
            .to_vec();
        let mut ret = 0.0;
        loop {
            let action = act(obs.clone()).await?;
            let step = env.step(&action)?;
            steps += 1;
            ret += step.reward;
            obs.copy_from_slice(step.observation);
            if step.done() {
                break;
            }
        }
        if let Some(g) = &goal {
            successes += u32::from(
                g.is_success(&obs[g.achieved_goal.clone()], &obs[g.desired_goal.clone()]),
            );
        }
        returns.push(ret);
    }
    let successes = goal.map(|_| successes);
    Ok(EvalMetrics::from_episodes(
        total_steps,
        &returns,
        steps,
        successes,
    ))
}

/// A hyperparameter's JSON value as protobuf.
fn to_proto(v: &serde_json::Value) -> prost_types::Value {
    use prost_types::value::Kind;
    let kind = match v {
        serde_json::Value::Null => Kind::NullValue(0),
        serde_json::Value::Bool(b) => Kind::BoolValue(*b),
        serde_json::Value::Number(n) => Kind::NumberValue(n.as_f64().unwrap_or(f64::NAN)),
        serde_json::Value::String(s) => Kind::StringValue(s.clone()),
        serde_json::Value::Array(xs) => Kind::ListValue(prost_types::ListValue {
            values: xs.iter().map(to_proto).collect(),
        }),
        serde_json::Value::Object(m) => Kind::StructValue(prost_types::Struct {
            fields: m.iter().map(|(k, v)| (k.clone(), to_proto(v))).collect(),
        }),
    };
    prost_types::Value { kind: Some(kind) }
}

fn seconds(t: Option<&prost_types::Timestamp>) -> f64 {
    t.map_or(0.0, |t| t.seconds as f64 + f64::from(t.nanos) * 1e-9)
}

/// How often, and how long apart, a broken stream is reopened (a server restarting resumes
/// its jobs, and the stream resumes after the last event seen).
const STREAM_RETRIES: u32 = 30;
const STREAM_RETRY_WAIT: Duration = Duration::from_secs(2);

/// Submits `plan` as a job to the server behind `client`, follows its events to its end, and
/// runs the final evaluation on its final policy.
pub async fn remote(
    mut client: DojoServiceClient<Channel>,
    plan: &RunPlan,
) -> Result<RunResult, ZooError> {
    let cell = plan.cell;
    let spec = pb::JobSpec {
        name: format!("zoo {} {} seed {}", cell.env, cell.algo, plan.seed),
        labels: [("bench".to_owned(), "zoo".to_owned())].into(),
        env_id: cell.env.to_owned(),
        algo: cell.algo.name().to_owned(),
        hyperparams: plan
            .hyperparams
            .iter()
            .map(|(k, v)| (k.clone(), to_proto(v)))
            .collect(),
        seed: plan.seed,
        total_steps: plan.budget,
        eval_every_steps: plan.eval_every,
        eval_episodes: plan.eval_episodes,
        ..Default::default()
    };
    let job_id = client
        .start_job(pb::StartJobRequest {
            spec: Some(spec),
            ..Default::default()
        })
        .await?
        .into_inner()
        .job_id;
    let (mut started, mut ended) = (None, None);
    let mut evals = Vec::new();
    let (mut after, mut retries) = (0, 0);
    while ended.is_none() {
        let request = pb::StreamMetricsRequest {
            job_id: job_id.clone(),
            from_episode: 0,
            after_sequence: after,
        };
        let broken = match client.stream_metrics(request).await {
            Ok(stream) => {
                let mut stream = stream.into_inner();
                loop {
                    match stream.message().await {
                        Ok(Some(e)) => {
                            after = e.sequence;
                            let time = seconds(e.time.as_ref());
                            match e.event {
                                Some(Event::Evaluation(v)) => evals.push((time, v)),
                                Some(Event::StateChange(s)) => {
                                    match pb::JobState::try_from(s.state) {
                                        Ok(pb::JobState::Running) => {
                                            started.get_or_insert(time);
                                        }
                                        Ok(pb::JobState::Succeeded) => ended = Some(time),
                                        Ok(
                                            state @ (pb::JobState::Failed | pb::JobState::Stopped),
                                        ) => {
                                            return Err(ZooError::Job {
                                                job_id,
                                                state: state.as_str_name().to_owned(),
                                                reason: s.reason,
                                            });
                                        }
                                        _ => {}
                                    }
                                }
                                _ => {}
                            }
                        }
                        // The stream ends with the job; without its end, the server went away.
                        Ok(None) => break None,
                        Err(status) => break Some(status),
                    }
                }
            }
            Err(status) => Some(status),
        };
        if ended.is_some() {
            break;
        }
        retries += 1;
        if retries > STREAM_RETRIES {
            return Err(match broken {
                Some(status) => status.into(),
                None => ZooError::Rpc(format!("the stream of {job_id} ended before the job")),
            });
        }
        tokio::time::sleep(STREAM_RETRY_WAIT).await;
    }
    let started = started.unwrap_or_default();
    let wall_s = ended.unwrap_or_default() - started;
    let job = client
        .get_job(pb::GetJobRequest {
            job_id: job_id.clone(),
        })
        .await?
        .into_inner();
    let curve = evals
        .into_iter()
        .map(|(time, e)| EvalPoint {
            step: e.total_steps,
            mean: e.mean_return,
            std: e.std_return,
            success_rate: e.success_rate,
            wall_s: time - started,
        })
        .collect();
    let act = |observation: Vec<f32>| {
        let (mut client, job_id) = (client.clone(), job_id.clone());
        async move {
            let request = pb::ActRequest {
                job_id,
                observation,
                policy: pb::PolicyChoice::Current.into(),
                stochastic: false,
                seed: 0,
            };
            Ok(client.act(request).await?.into_inner().action)
        }
    };
    let final_eval = evaluate_with(
        cell.env,
        plan.final_episodes,
        plan.final_seed(),
        job.steps_done,
        act,
    )
    .await?;
    Ok(RunResult {
        steps: job.steps_done,
        wall_s,
        curve,
        final_eval,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::{Algo, Learner};
    use crate::bench::zoo::cells::{CELLS, RunPlan};

    /// The remote final evaluation (the policy's actions through `evaluate_with`) must equal
    /// the local one (`Learner::evaluate`) to the bit, or a server run's figures would differ
    /// from a local run's for reasons of the benchmark's own making.
    #[test]
    fn evaluating_through_the_policy_equals_the_learners_evaluation() {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .build()
            .expect("runtime");
        for cell in CELLS.iter().filter(|c| c.env != "LunarLanderContinuous-v3") {
            let mut plan = RunPlan::new(cell, 3, true).expect("plan");
            // Enough training that the policy is not its initialisation (and observation
            // statistics that are not their start), little enough to be quick; PPO's quick
            // budget is one rollout.
            if cell.algo != Algo::Ppo {
                plan.budget = 300;
                plan.hyperparams
                    .insert("learning_starts".into(), 200.into());
            }
            let mut learner: Box<dyn Learner> = algo::build(plan.learner_spec()).expect("build");
            while learner.total_steps() < plan.budget {
                learner.step(&mut |_: &EpisodeMetrics| {}).expect("step");
            }
            let want = learner.evaluate(2, 11).expect("evaluate");
            let policy = learner.policy();
            let mut rng = LearnRng::seed_from_u64(0);
            let act = |obs: Vec<f32>| {
                let action = policy.act(&obs, true, &mut rng).map_err(ZooError::from);
                std::future::ready(action)
            };
            let got = runtime
                .block_on(evaluate_with(cell.env, 2, 11, learner.total_steps(), act))
                .expect("evaluate_with");
            assert_eq!(got, want, "{} {}", cell.env, cell.algo);
        }
    }
}

//! What a client asks for (a [`JobSpec`]), its validation, and the stored record of a job.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::algo::{self, Algo, Change, EvalMetrics, HyperParams, LearnError, LearnerSpec};
use dojo_envs::{EnvError, Params, shorten};

use super::{CheckpointChoice, EarlyStop, EarlyStopState, JobError, JobState, Retention};

/// Largest step budget a job may ask for.
pub const MAX_TOTAL_STEPS: u64 = 10_000_000_000;
/// Evaluation episodes when the spec leaves it at 0.
pub const DEFAULT_EVAL_EPISODES: u32 = 5;
/// Checkpoint cadence when the spec leaves it at 0.
pub const DEFAULT_CHECKPOINT_EVERY: u64 = 10_000;
/// Largest FLOP count of one indivisible piece of training (a gradient step, a PPO minibatch
/// step) a job may ask for: about 0.4 s on one core at the 170 GFLOP/s dojo's kernels reach,
/// 150 times the SAC zoo update. A stop request reaches a learner between two such pieces.
pub const MAX_UPDATE_FLOPS: f64 = 64e9;
/// Longest client `request_id`.
pub const MAX_REQUEST_ID_LEN: usize = 128;
/// Most checkpoints a spec may ask to keep (`keep_checkpoints`): bounds the files of a job and
/// the length of its ListCheckpoints reply.
pub const MAX_KEEP_CHECKPOINTS: u32 = 1000;

/// A job as submitted: environment, algorithm, seed, budget and cadences.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JobSpec {
    /// Display name.
    pub name: String,
    /// Labels for filtering.
    pub labels: BTreeMap<String, String>,
    /// Environment id.
    pub env_id: String,
    /// Environment parameters.
    pub env_params: Params,
    /// Algorithm name.
    pub algo: String,
    /// Hyperparameter overrides.
    pub hyperparams: HyperParams,
    /// Seed.
    pub seed: u64,
    /// Budget in environment steps.
    pub total_steps: u64,
    /// Succeed when the 100-episode mean return reaches this.
    pub stop_score: Option<f64>,
    /// Evaluate every this many steps (0: never).
    pub eval_every_steps: u64,
    /// Episodes per evaluation (0: [`DEFAULT_EVAL_EPISODES`]).
    pub eval_episodes: u32,
    /// Checkpoint every this many steps (0: [`DEFAULT_CHECKPOINT_EVERY`]).
    pub checkpoint_every_steps: u64,
    /// Early stopping: end SUCCEEDED after this many evaluations in a row without an
    /// improvement of more than `min_delta` (0: off). Needs `eval_every_steps` > 0.
    #[serde(default)]
    pub patience: u32,
    /// The improvement of the evaluation mean return that resets `patience`: an evaluation
    /// improves when its mean exceeds the reference by more than this (0: any increase).
    #[serde(default)]
    pub min_delta: f64,
    /// Evaluations at the start that never count against `patience` (they still set the
    /// reference mean), as Stable-Baselines3's `min_evals`.
    #[serde(default)]
    pub patience_warmup_evals: u32,
    /// Checkpoints kept: the latest this many plus the one of the best evaluation mean (0:
    /// only the latest, as before retention existed).
    #[serde(default)]
    pub keep_checkpoints: u32,
    /// Start from a checkpoint of another job instead of fresh networks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<InitFrom>,
}

/// Where a job starts from: a kept checkpoint of another job of the server (StartJob's
/// `init_from`), and whether it takes that job's replay buffer too.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InitFrom {
    /// The source job's id.
    pub job: u64,
    /// Which of its checkpoints.
    pub checkpoint: CheckpointChoice,
    /// Also take the replay buffer.
    pub replay_buffer: bool,
}

impl JobSpec {
    /// Evaluation episodes with the default applied.
    pub fn eval_episodes(&self) -> u32 {
        if self.eval_episodes == 0 {
            DEFAULT_EVAL_EPISODES
        } else {
            self.eval_episodes
        }
    }

    /// Checkpoint cadence with the default applied.
    pub fn checkpoint_every(&self) -> u64 {
        if self.checkpoint_every_steps == 0 {
            DEFAULT_CHECKPOINT_EVERY
        } else {
            self.checkpoint_every_steps
        }
    }

    /// The early-stopping rule, when `patience` is set.
    pub fn early_stop(&self) -> Option<EarlyStop> {
        (self.patience > 0).then_some(EarlyStop {
            patience: self.patience,
            min_delta: self.min_delta,
            warmup_evals: self.patience_warmup_evals,
        })
    }

    /// What checkpoints the job keeps.
    pub fn retention(&self) -> Retention {
        Retention {
            keep: self.keep_checkpoints,
        }
    }
}

/// Checks the early-stopping and retention fields: patience needs evaluations to count, and
/// `min_delta` and the warm-up mean nothing without it (a spec setting them alone is a
/// mistake better reported than ignored).
fn check_early_stop(spec: &JobSpec) -> Result<(), JobError> {
    if spec.patience > 0 && spec.eval_every_steps == 0 {
        return Err(JobError::invalid(
            "spec.patience",
            format!(
                "patience {} counts evaluations, and this spec has none: set \
                 spec.eval_every_steps > 0",
                spec.patience
            ),
        ));
    }
    if !(spec.min_delta.is_finite() && spec.min_delta >= 0.0) {
        return Err(JobError::invalid(
            "spec.min_delta",
            format!("{} is out of range; allowed: a number >= 0", spec.min_delta),
        ));
    }
    if spec.patience == 0 && spec.min_delta > 0.0 {
        return Err(JobError::invalid(
            "spec.min_delta",
            "has no effect without spec.patience > 0 (early stopping is off)",
        ));
    }
    if spec.patience == 0 && spec.patience_warmup_evals > 0 {
        return Err(JobError::invalid(
            "spec.patience_warmup_evals",
            "has no effect without spec.patience > 0 (early stopping is off)",
        ));
    }
    if spec.keep_checkpoints > MAX_KEEP_CHECKPOINTS {
        return Err(JobError::invalid(
            "spec.keep_checkpoints",
            format!(
                "{} is out of range; allowed: 0 (only the latest) to {MAX_KEEP_CHECKPOINTS}",
                spec.keep_checkpoints
            ),
        ));
    }
    Ok(())
}

/// A spec that passed validation, with what it resolves to.
#[derive(Debug, Clone)]
pub struct Validated {
    /// The spec as it is stored: the one submitted, with the algorithm under its canonical
    /// name, so a job submitted as "Sac" is shown, listed and filtered as "sac".
    pub spec: JobSpec,
    /// What the learner is built from.
    pub learner: LearnerSpec,
    /// Every hyperparameter with its value.
    pub config: serde_json::Value,
    /// Estimated bytes while running: the learner's buffer and model bytes from `algo::resolve`.
    pub memory_bytes: u64,
}

fn check_label(key: &str, value: &str) -> Result<(), JobError> {
    let key_ok = (1..=63).contains(&key.len())
        && key
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b"_.-".contains(&b));
    let field = || format!("spec.labels[{:?}]", shorten(key));
    if !key_ok {
        return Err(JobError::invalid(
            field(),
            "label keys are 1-63 characters of a-z, 0-9, '_', '.', '-'",
        ));
    }
    if value.chars().count() > 200 {
        return Err(JobError::invalid(
            field(),
            "label values are at most 200 characters",
        ));
    }
    Ok(())
}

/// Checks every field of `spec` and resolves it, without allocating the learner. Errors name
/// the field (`spec.hyperparams.batch_size`) and what it allows.
pub fn validate(spec: &JobSpec) -> Result<Validated, JobError> {
    if spec.name.chars().count() > 200 {
        return Err(JobError::invalid("spec.name", "at most 200 characters"));
    }
    if spec.labels.len() > 64 {
        return Err(JobError::invalid("spec.labels", "at most 64 labels"));
    }
    for (k, v) in &spec.labels {
        check_label(k, v)?;
    }
    if spec.env_id.is_empty() {
        let ids: Vec<_> = dojo_envs::ENVS.iter().map(|e| e.id).collect();
        return Err(JobError::invalid(
            "spec.env_id",
            format!("required; one of {}", ids.join(", ")),
        ));
    }
    if spec.algo.is_empty() {
        return Err(JobError::invalid(
            "spec.algo",
            format!("required; one of {}", Algo::ALL.map(Algo::name).join(", ")),
        ));
    }
    let given = |name: &str| spec.hyperparams.contains_key(name);
    let algo: Algo = spec.algo.parse().map_err(|e| learn_error(e, &given))?;
    if !(1..=MAX_TOTAL_STEPS).contains(&spec.total_steps) {
        return Err(JobError::invalid(
            "spec.total_steps",
            format!(
                "{} is out of range; allowed: an integer in [1, {MAX_TOTAL_STEPS}]",
                spec.total_steps
            ),
        ));
    }
    if let Some(s) = spec.stop_score
        && !s.is_finite()
    {
        return Err(JobError::invalid(
            "spec.stop_score",
            format!("{s} is not a finite number"),
        ));
    }
    if spec.eval_episodes > 1000 {
        return Err(JobError::invalid(
            "spec.eval_episodes",
            format!(
                "{} is out of range; allowed: 0 (default {DEFAULT_EVAL_EPISODES}) to 1000",
                spec.eval_episodes
            ),
        ));
    }
    if spec.eval_every_steps > MAX_TOTAL_STEPS {
        return Err(JobError::invalid(
            "spec.eval_every_steps",
            format!("allowed: 0 (never) to {MAX_TOTAL_STEPS}"),
        ));
    }
    if spec.checkpoint_every_steps > MAX_TOTAL_STEPS {
        return Err(JobError::invalid(
            "spec.checkpoint_every_steps",
            format!("allowed: 0 (default {DEFAULT_CHECKPOINT_EVERY}) to {MAX_TOTAL_STEPS}"),
        ));
    }
    check_early_stop(spec)?;
    let learner = LearnerSpec {
        algo,
        env_id: spec.env_id.clone(),
        env_params: spec.env_params.clone(),
        hyperparams: spec.hyperparams.clone(),
        seed: spec.seed,
        total_steps: spec.total_steps,
    };
    check_names(
        &spec.env_id,
        &spec.algo,
        spec.env_params.keys().map(String::as_str),
        spec.hyperparams.keys().map(String::as_str),
    )?;
    let resolved = algo::resolve(&learner).map_err(|e| learn_error(e, &given))?;
    let memory_bytes = resolved.buffer_bytes.saturating_add(resolved.model_bytes);
    if resolved.update_flops > MAX_UPDATE_FLOPS {
        return Err(JobError::ResourceExhausted(format!(
            "one gradient step of this job would take about {:.0} GFLOP; the server allows at \
             most {:.0} GFLOP, so that StopJob can interrupt training within its bound (lower \
             spec.hyperparams.net_arch or batch_size)",
            resolved.update_flops / 1e9,
            MAX_UPDATE_FLOPS / 1e9
        )));
    }
    let spec = JobSpec {
        algo: algo.name().to_owned(),
        ..spec.clone()
    };
    Ok(Validated {
        spec,
        learner,
        config: resolved.config,
        memory_bytes,
    })
}

/// What an UpdateJob changes; `None` (and no hyperparameters) leaves a setting as it is.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JobChanges {
    /// New budget in environment steps.
    pub total_steps: Option<u64>,
    /// New stop score; `Some(None)` clears it.
    pub stop_score: Option<Option<f64>>,
    /// New evaluation cadence (0: none).
    pub eval_every_steps: Option<u64>,
    /// New episodes per evaluation (0: [`DEFAULT_EVAL_EPISODES`]).
    pub eval_episodes: Option<u32>,
    /// New values of hyperparameters the algorithm can change mid-run.
    pub hyperparams: HyperParams,
}

/// A job's spec with an UpdateJob applied.
#[derive(Debug, Clone)]
pub struct Updated {
    /// The spec after the change: the new job settings, and the changed hyperparameters as
    /// overrides (as given, `"lin_3e-4"` stays a string).
    pub spec: JobSpec,
    /// Every hyperparameter with its value after the change.
    pub config: serde_json::Value,
    /// What differs: hyperparameters by name, then the job settings; a value set to what it
    /// is already is left out.
    pub changes: Vec<Change>,
}

/// Applies `changes` to a job's stored `spec`, checked as StartJob checks a spec: the
/// hyperparameters by the algorithm's `CHANGEABLE` list and [`algo::check_update`], then the
/// whole new spec by [`validate`]. Errors name the UpdateJob field (`hyperparams.tau`,
/// `total_steps`).
pub fn apply_changes(spec: &JobSpec, changes: &JobChanges) -> Result<Updated, JobError> {
    let algo: Algo = spec
        .algo
        .parse()
        .map_err(|e: LearnError| JobError::Corrupt(e.to_string()))?;
    let learner = LearnerSpec {
        algo,
        env_id: spec.env_id.clone(),
        env_params: spec.env_params.clone(),
        hyperparams: spec.hyperparams.clone(),
        seed: spec.seed,
        total_steps: spec.total_steps,
    };
    let (_, mut changed) =
        algo::check_update(&learner, &changes.hyperparams).map_err(|e| match &e {
            LearnError::Unchangeable { name, .. }
            | LearnError::InvalidHyperparameter { name, .. }
                if changes.hyperparams.contains_key(name) =>
            {
                JobError::invalid(format!("hyperparams.{}", shorten(name)), e.to_string())
            }
            _ => JobError::invalid("hyperparams", e.to_string()),
        })?;
    let mut new = spec.clone();
    for c in &changed {
        if let Some(value) = changes.hyperparams.get(&c.name) {
            new.hyperparams.insert(c.name.clone(), value.clone());
        }
    }
    let mut setting = |name: &str, from: serde_json::Value, to: serde_json::Value| {
        if from != to {
            changed.push(Change {
                name: name.to_owned(),
                from,
                to,
            });
        }
    };
    if let Some(n) = changes.total_steps {
        setting("total_steps", spec.total_steps.into(), n.into());
        new.total_steps = n;
    }
    if let Some(score) = changes.stop_score {
        setting("stop_score", spec.stop_score.into(), score.into());
        new.stop_score = score;
    }
    if let Some(n) = changes.eval_every_steps {
        setting("eval_every_steps", spec.eval_every_steps.into(), n.into());
        new.eval_every_steps = n;
    }
    if let Some(n) = changes.eval_episodes {
        setting("eval_episodes", spec.eval_episodes.into(), n.into());
        new.eval_episodes = n;
    }
    // The same checks as StartJob's, reported under the UpdateJob request's field names.
    let valid = validate(&new).map_err(|e| match e {
        JobError::InvalidArgument { field, message } => JobError::InvalidArgument {
            field: field.strip_prefix("spec.").unwrap_or(&field).to_owned(),
            message,
        },
        other => other,
    })?;
    Ok(Updated {
        spec: valid.spec,
        config: valid.config,
        changes: changed,
    })
}

/// `earlier` changes not yet in force followed by `later` ones: one entry per name, from its
/// first old value to its last new one (an entry back at its old value is dropped).
pub fn merge_changes(earlier: &[Change], later: Vec<Change>) -> Vec<Change> {
    let mut merged = earlier.to_vec();
    for c in later {
        match merged.iter().position(|m| m.name == c.name) {
            Some(i) if merged[i].from == c.to => {
                merged.remove(i);
            }
            Some(i) => merged[i].to = c.to,
            None => merged.push(c),
        }
    }
    merged
}

/// Checks that every environment parameter and hyperparameter name exists, for a known
/// environment and algorithm (an unknown one is left for [`validate`] to report). An unknown
/// name is what to fix first, so this runs before any value is read: `validate` calls it, and
/// so does a caller that found a value it cannot even represent (a NaN, a list where an
/// environment parameter belongs), before reporting that value.
pub fn check_names<'n>(
    env_id: &str,
    algo: &str,
    env_params: impl IntoIterator<Item = &'n str>,
    hyperparams: impl IntoIterator<Item = &'n str> + Clone,
) -> Result<(), JobError> {
    let given = |name: &str| hyperparams.clone().into_iter().any(|n| n == name);
    if let Ok(entry) = dojo_envs::entry(env_id) {
        dojo_envs::check_names(entry.id, entry.params, env_params)
            .map_err(|e| learn_error(e.into(), &given))?;
    }
    if let Ok(algo) = algo.parse::<Algo>() {
        algo::check_hyperparameter_names(algo, hyperparams.clone())
            .map_err(|e| learn_error(e, &given))?;
    }
    Ok(())
}

/// Names the spec field a learning-layer error is about; `given` says which hyperparameters
/// the spec sets.
fn learn_error(e: LearnError, given: &dyn Fn(&str) -> bool) -> JobError {
    let field = match &e {
        LearnError::UnknownAlgo { .. } | LearnError::Incompatible { .. } => "spec.algo".to_owned(),
        LearnError::UnknownHyperparameter { name, .. }
        | LearnError::InvalidHyperparameter { name, .. } => {
            if given(name) {
                format!("spec.hyperparams.{}", shorten(name))
            } else {
                // A preset value the override of another field made invalid.
                "spec.hyperparams".to_owned()
            }
        }
        LearnError::Env(EnvError::UnknownEnv { .. }) => "spec.env_id".to_owned(),
        LearnError::Env(
            EnvError::UnknownParameter { name, .. } | EnvError::InvalidParameter { name, .. },
        ) => format!("spec.env_params.{}", shorten(name)),
        LearnError::Env(_) => "spec.env_params".to_owned(),
        _ => "spec".to_owned(),
    };
    JobError::invalid(field, e.to_string())
}

/// A job as stored: spec, state and progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// Numeric id (the public id is `job-<id>`).
    pub id: u64,
    /// The spec as submitted.
    pub spec: JobSpec,
    /// Current state.
    pub state: JobState,
    /// Why it is in that state.
    pub reason: String,
    /// The resolved hyperparameters.
    pub config: serde_json::Value,
    /// Estimated memory while running.
    pub memory_bytes: u64,
    /// Submission time (ms since the epoch).
    pub created_ms: i64,
    /// First start (ms since the epoch).
    pub started_ms: Option<i64>,
    /// End (ms since the epoch).
    pub ended_ms: Option<i64>,
    /// Environment steps at the last recorded episode.
    pub steps_done: u64,
    /// Episodes recorded.
    pub episodes_done: u64,
    /// Latest 100-episode mean.
    pub mean_100: Option<f64>,
    /// Best episode return.
    pub best_return: Option<f64>,
    /// Latest evaluation.
    pub last_eval: Option<EvalMetrics>,
    /// Step of the latest checkpoint (0: none).
    pub checkpoint_step: u64,
    /// Score of the best policy kept so far (evaluation mean, else 100-episode mean).
    pub best_score: Option<f64>,
    /// The client's idempotency key of the StartJob that created the job.
    #[serde(default)]
    pub request_id: Option<String>,
    /// Changes an UpdateJob made to `spec` and `config` that the job's runner has not yet
    /// put in force (it does at its next unit, and records them then as an update event).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pending_changes: Vec<Change>,
    /// The spec as StartJob submitted it, once an UpdateJob has changed `spec`: a retry of
    /// that StartJob (its `request_id`) is the same request as long as it matches this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub submitted_spec: Option<JobSpec>,
    /// Early stopping's count, updated with each evaluation in its transaction, so a restart
    /// goes on counting where the recorded history ends.
    #[serde(default)]
    pub early_stop: EarlyStopState,
    /// With `spec.init_from`: the step of the checkpoint it starts from, chosen at submission
    /// (0 otherwise).
    #[serde(default)]
    pub init_from_step: u64,
}

impl JobRecord {
    /// The spec its StartJob submitted (validated: the algorithm's canonical name).
    pub fn submitted(&self) -> &JobSpec {
        self.submitted_spec.as_ref().unwrap_or(&self.spec)
    }
}

/// The public id of job `id`.
pub fn public_id(id: u64) -> String {
    format!("job-{id}")
}

/// Parses a public id in its one canonical form (`job-7`: no sign, no leading zero, as
/// [`public_id`] writes it); `field` names the request field in the error.
pub fn parse_id(text: &str, field: &str) -> Result<u64, JobError> {
    text.strip_prefix("job-")
        .filter(|n| n.bytes().all(|b| b.is_ascii_digit()) && !n.starts_with('0'))
        .and_then(|n| n.parse::<u64>().ok())
        .ok_or_else(|| {
            if text.is_empty() {
                JobError::invalid(field, "required: a job id like \"job-1\"")
            } else {
                JobError::invalid(
                    field,
                    format!("{:?} is not a job id like \"job-1\"", shorten(text)),
                )
            }
        })
}

/// Checks a client's idempotency key: 1 to [`MAX_REQUEST_ID_LEN`] printable ASCII characters
/// (a UUID fits).
pub fn check_request_id(key: &str) -> Result<(), JobError> {
    let ok =
        (1..=MAX_REQUEST_ID_LEN).contains(&key.len()) && key.bytes().all(|b| b.is_ascii_graphic());
    if ok {
        Ok(())
    } else {
        Err(JobError::invalid(
            "request_id",
            format!(
                "{:?} is not 1 to {MAX_REQUEST_ID_LEN} printable ASCII characters without spaces",
                shorten(key)
            ),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pendulum() -> JobSpec {
        JobSpec {
            env_id: "Pendulum-v1".into(),
            algo: "sac".into(),
            total_steps: 1000,
            ..JobSpec::default()
        }
    }

    fn refused(spec: &JobSpec) -> String {
        match validate(spec) {
            Err(e @ JobError::InvalidArgument { .. }) => e.to_string(),
            other => panic!("expected INVALID_ARGUMENT, got {other:?}"),
        }
    }

    #[test]
    fn patience_needs_evaluations_and_its_options_need_patience() {
        let spec = JobSpec {
            patience: 5,
            ..pendulum()
        };
        let message = refused(&spec);
        assert!(
            message.starts_with("spec.patience: ") && message.contains("spec.eval_every_steps"),
            "{message}"
        );
        let spec = JobSpec {
            eval_every_steps: 500,
            ..spec
        };
        assert!(validate(&spec).is_ok());
        for min_delta in [-1.0, f64::NAN, f64::INFINITY] {
            let message = refused(&JobSpec {
                min_delta,
                ..spec.clone()
            });
            assert!(message.starts_with("spec.min_delta: "), "{message}");
        }
        let off = JobSpec {
            patience: 0,
            ..spec.clone()
        };
        for (spec, field) in [
            (
                JobSpec {
                    min_delta: 1.0,
                    ..off.clone()
                },
                "spec.min_delta",
            ),
            (
                JobSpec {
                    patience_warmup_evals: 3,
                    ..off.clone()
                },
                "spec.patience_warmup_evals",
            ),
            (
                JobSpec {
                    keep_checkpoints: MAX_KEEP_CHECKPOINTS + 1,
                    ..off.clone()
                },
                "spec.keep_checkpoints",
            ),
        ] {
            let message = refused(&spec);
            assert!(message.starts_with(&format!("{field}: ")), "{message}");
        }
    }

    /// A record stored by a dojo before early stopping and retention reads with them off.
    #[test]
    fn a_record_from_before_patience_and_retention_reads_with_both_off() {
        let spec = serde_json::json!({
            "name": "", "labels": {}, "env_id": "Pendulum-v1", "env_params": {}, "algo": "sac",
            "hyperparams": {}, "seed": 1, "total_steps": 1000, "stop_score": null,
            "eval_every_steps": 0, "eval_episodes": 0, "checkpoint_every_steps": 0
        });
        let spec: JobSpec = serde_json::from_value(spec).expect("an older spec");
        assert_eq!((spec.early_stop(), spec.retention().keep), (None, 0));
        let record = serde_json::json!({
            "id": 1, "spec": spec, "state": "RUNNING", "reason": "", "config": null,
            "memory_bytes": 0, "created_ms": 0, "started_ms": null, "ended_ms": null,
            "steps_done": 0, "episodes_done": 0, "mean_100": null, "best_return": null,
            "last_eval": null, "checkpoint_step": 0, "best_score": null
        });
        let record: JobRecord = serde_json::from_value(record).expect("an older record");
        assert_eq!(record.early_stop, EarlyStopState::default());
    }
}

//! Proto <-> domain conversion. Every malformed field becomes an `InvalidArgument` naming it.

use std::collections::BTreeMap;

use prost_types::value::Kind;

use crate::algo::{self, Algo, EpisodeMetrics, EvalMetrics};
use crate::job::{self, Event, EventKind, JobError, JobRecord, JobState};
use dojo_envs::{ParamKind, ParamValue, shorten};

use super::pb;

/// 2^64, the first double past u64's range.
const U64_END: f64 = 18_446_744_073_709_551_616.0;
/// -2^63, i64's least value, exact as a double.
const I64_MIN: f64 = -9_223_372_036_854_775_808.0;

/// A protobuf Value as JSON; `field` names it in errors.
pub fn json_from_value(v: &prost_types::Value, field: &str) -> Result<serde_json::Value, JobError> {
    Ok(match &v.kind {
        None | Some(Kind::NullValue(_)) => serde_json::Value::Null,
        // protobuf numbers are doubles; whole ones become JSON integers so integer
        // hyperparameters (batch_size: 64) accept them, over the whole range of u64 and i64
        // (every whole double in it converts exactly), so a range check, not a type error,
        // answers a huge one.
        Some(Kind::NumberValue(x)) if x.fract() == 0.0 && (0.0..U64_END).contains(x) => {
            serde_json::Value::from(*x as u64)
        }
        Some(Kind::NumberValue(x)) if x.fract() == 0.0 && (I64_MIN..0.0).contains(x) => {
            serde_json::Value::from(*x as i64)
        }
        Some(Kind::NumberValue(x)) => serde_json::Number::from_f64(*x)
            .map(serde_json::Value::Number)
            .ok_or_else(|| JobError::invalid(field, format!("{x} is not a finite number")))?,
        Some(Kind::StringValue(s)) => serde_json::Value::String(s.clone()),
        Some(Kind::BoolValue(b)) => serde_json::Value::Bool(*b),
        Some(Kind::ListValue(l)) => serde_json::Value::Array(
            l.values
                .iter()
                .enumerate()
                .map(|(i, x)| json_from_value(x, &format!("{field}[{i}]")))
                .collect::<Result<_, _>>()?,
        ),
        Some(Kind::StructValue(s)) => serde_json::Value::Object(
            s.fields
                .iter()
                .map(|(k, x)| {
                    let path = format!("{field}.{}", shorten(k));
                    Ok((k.clone(), json_from_value(x, &path)?))
                })
                .collect::<Result<_, JobError>>()?,
        ),
    })
}

/// JSON as a protobuf Value. Whole numbers in JSON are sent as doubles, as protobuf has no
/// integer Value.
pub fn value_from_json(v: &serde_json::Value) -> prost_types::Value {
    let kind = match v {
        serde_json::Value::Null => Kind::NullValue(0),
        serde_json::Value::Bool(b) => Kind::BoolValue(*b),
        serde_json::Value::Number(n) => Kind::NumberValue(n.as_f64().unwrap_or(f64::NAN)),
        serde_json::Value::String(s) => Kind::StringValue(s.clone()),
        serde_json::Value::Array(a) => Kind::ListValue(prost_types::ListValue {
            values: a.iter().map(value_from_json).collect(),
        }),
        serde_json::Value::Object(o) => Kind::StructValue(struct_from_json_map(o)),
    };
    prost_types::Value { kind: Some(kind) }
}

fn struct_from_json_map(o: &serde_json::Map<String, serde_json::Value>) -> prost_types::Struct {
    prost_types::Struct {
        fields: o
            .iter()
            .map(|(k, v)| (k.clone(), value_from_json(v)))
            .collect(),
    }
}

/// A JSON object as a Struct (anything else becomes an empty Struct).
pub fn struct_from_json(v: &serde_json::Value) -> prost_types::Struct {
    match v {
        serde_json::Value::Object(o) => struct_from_json_map(o),
        _ => prost_types::Struct::default(),
    }
}

fn param_value(v: &prost_types::Value, field: &str) -> Result<ParamValue, JobError> {
    match &v.kind {
        Some(Kind::NumberValue(x)) if x.is_finite() => Ok(ParamValue::Number(*x)),
        Some(Kind::BoolValue(b)) => Ok(ParamValue::Bool(*b)),
        Some(Kind::StringValue(s)) => Ok(ParamValue::Text(s.clone())),
        _ => Err(JobError::invalid(
            field,
            "expected a finite number, a boolean or a string",
        )),
    }
}

/// The domain spec of a request's spec.
pub fn spec_from_proto(spec: Option<pb::JobSpec>) -> Result<job::JobSpec, JobError> {
    let spec = spec.ok_or_else(|| JobError::invalid("spec", "required"))?;
    // In name order, so that of several bad values the same one is reported every time.
    let env_params: BTreeMap<_, _> = spec.env_params.iter().collect();
    let hyperparams: BTreeMap<_, _> = spec.hyperparams.iter().collect();
    let values = env_params
        .iter()
        .map(|(k, v)| {
            let field = format!("spec.env_params.{}", shorten(k));
            Ok(((*k).clone(), param_value(v, &field)?))
        })
        .collect::<Result<_, JobError>>()
        .and_then(|env_params| {
            let hyperparams = hyperparams
                .iter()
                .map(|(k, v)| {
                    let field = format!("spec.hyperparams.{}", shorten(k));
                    Ok(((*k).clone(), json_from_value(v, &field)?))
                })
                .collect::<Result<_, JobError>>()?;
            Ok((env_params, hyperparams))
        });
    let (env_params, hyperparams) = match values {
        Ok(values) => values,
        Err(bad_value) => {
            // An unknown name is what to fix, whatever its value: the job layer reports it
            // first when it validates, so it does here too.
            let env_names: Vec<&str> = env_params.keys().map(|k| k.as_str()).collect();
            let hyper_names: Vec<&str> = hyperparams.keys().map(|k| k.as_str()).collect();
            job::check_names(
                &spec.env_id,
                &spec.algo,
                env_names.iter().copied(),
                hyper_names.iter().copied(),
            )?;
            return Err(bad_value);
        }
    };
    Ok(job::JobSpec {
        name: spec.name,
        labels: spec.labels.into_iter().collect(),
        env_id: spec.env_id,
        env_params,
        algo: spec.algo,
        hyperparams,
        seed: spec.seed,
        total_steps: spec.total_steps,
        stop_score: spec.stop_score,
        eval_every_steps: spec.eval_every_steps,
        eval_episodes: spec.eval_episodes,
        checkpoint_every_steps: spec.checkpoint_every_steps,
        patience: spec.patience,
        min_delta: spec.min_delta,
        patience_warmup_evals: spec.patience_warmup_evals,
        keep_checkpoints: spec.keep_checkpoints,
        init_from: spec.init_from.map(init_from_from_proto).transpose()?,
    })
}

/// The domain `init_from` of a request's.
fn init_from_from_proto(i: pb::InitFrom) -> Result<job::InitFrom, JobError> {
    use job::CheckpointChoice;
    use pb::CheckpointSelector as Selector;
    let job = job::parse_id(&i.job_id, "spec.init_from.job_id")?;
    let checkpoint = match Selector::try_from(i.checkpoint) {
        Ok(Selector::Unspecified | Selector::Latest) => CheckpointChoice::Latest,
        Ok(Selector::Best) => CheckpointChoice::Best,
        Ok(Selector::Step) => CheckpointChoice::Step(i.step),
        Err(_) => {
            return Err(JobError::invalid(
                "spec.init_from.checkpoint",
                format!(
                    "{} is not a CheckpointSelector; allowed: LATEST (1, or 0), BEST (2), STEP (3)",
                    i.checkpoint
                ),
            ));
        }
    };
    if i.step != 0 && !matches!(checkpoint, CheckpointChoice::Step(_)) {
        return Err(JobError::invalid(
            "spec.init_from.step",
            "is read only with checkpoint = CHECKPOINT_SELECTOR_STEP",
        ));
    }
    Ok(job::InitFrom {
        job,
        checkpoint,
        replay_buffer: i.replay_buffer,
    })
}

/// The proto `init_from` of a domain one.
fn init_from_to_proto(i: &job::InitFrom) -> pb::InitFrom {
    use job::CheckpointChoice;
    use pb::CheckpointSelector as Selector;
    let (checkpoint, step) = match i.checkpoint {
        CheckpointChoice::Latest => (Selector::Latest, 0),
        CheckpointChoice::Best => (Selector::Best, 0),
        CheckpointChoice::Step(step) => (Selector::Step, step),
    };
    pb::InitFrom {
        job_id: job::public_id(i.job),
        checkpoint: checkpoint as i32,
        step,
        replay_buffer: i.replay_buffer,
    }
}

/// The domain changes of an UpdateJob request.
pub fn changes_from_proto(r: &pb::UpdateJobRequest) -> Result<job::JobChanges, JobError> {
    let stop_score = match (r.stop_score, r.clear_stop_score) {
        (Some(_), true) => {
            return Err(JobError::invalid(
                "clear_stop_score",
                "set stop_score or clear_stop_score, not both",
            ));
        }
        (Some(score), false) => Some(Some(score)),
        (None, true) => Some(None),
        (None, false) => None,
    };
    // In name order, so that of several bad values the same one is reported every time.
    let hyperparams: BTreeMap<_, _> = r.hyperparams.iter().collect();
    let hyperparams = hyperparams
        .into_iter()
        .map(|(k, v)| {
            let field = format!("hyperparams.{}", shorten(k));
            Ok((k.clone(), json_from_value(v, &field)?))
        })
        .collect::<Result<_, JobError>>()?;
    Ok(job::JobChanges {
        total_steps: r.total_steps,
        stop_score,
        eval_every_steps: r.eval_every_steps,
        eval_episodes: r.eval_episodes,
        hyperparams,
    })
}

fn param_value_to_proto(v: &ParamValue) -> prost_types::Value {
    let kind = match v {
        ParamValue::Number(x) => Kind::NumberValue(*x),
        ParamValue::Bool(b) => Kind::BoolValue(*b),
        ParamValue::Text(s) => Kind::StringValue(s.clone()),
    };
    prost_types::Value { kind: Some(kind) }
}

/// The proto spec of a domain spec.
pub fn spec_to_proto(spec: &job::JobSpec) -> pb::JobSpec {
    pb::JobSpec {
        name: spec.name.clone(),
        labels: spec.labels.clone().into_iter().collect(),
        env_id: spec.env_id.clone(),
        env_params: spec
            .env_params
            .iter()
            .map(|(k, v)| (k.clone(), param_value_to_proto(v)))
            .collect(),
        algo: spec.algo.clone(),
        hyperparams: spec
            .hyperparams
            .iter()
            .map(|(k, v)| (k.clone(), value_from_json(v)))
            .collect(),
        seed: spec.seed,
        total_steps: spec.total_steps,
        stop_score: spec.stop_score,
        eval_every_steps: spec.eval_every_steps,
        eval_episodes: spec.eval_episodes,
        checkpoint_every_steps: spec.checkpoint_every_steps,
        patience: spec.patience,
        min_delta: spec.min_delta,
        patience_warmup_evals: spec.patience_warmup_evals,
        keep_checkpoints: spec.keep_checkpoints,
        init_from: spec.init_from.as_ref().map(init_from_to_proto),
    }
}

/// The proto state of a domain state.
pub fn state_to_proto(s: JobState) -> pb::JobState {
    match s {
        JobState::Pending => pb::JobState::Pending,
        JobState::Running => pb::JobState::Running,
        JobState::Paused => pb::JobState::Paused,
        JobState::Succeeded => pb::JobState::Succeeded,
        JobState::Stopped => pb::JobState::Stopped,
        JobState::Failed => pb::JobState::Failed,
    }
}

/// A request's state filter: `None` for UNSPECIFIED.
pub fn state_filter(raw: i32) -> Result<Option<JobState>, JobError> {
    match pb::JobState::try_from(raw) {
        Ok(pb::JobState::Unspecified) => Ok(None),
        Ok(pb::JobState::Pending) => Ok(Some(JobState::Pending)),
        Ok(pb::JobState::Running) => Ok(Some(JobState::Running)),
        Ok(pb::JobState::Succeeded) => Ok(Some(JobState::Succeeded)),
        Ok(pb::JobState::Stopped) => Ok(Some(JobState::Stopped)),
        Ok(pb::JobState::Failed) => Ok(Some(JobState::Failed)),
        Ok(pb::JobState::Paused) => Ok(Some(JobState::Paused)),
        Err(_) => Err(JobError::invalid(
            "state",
            format!("{raw} is not a JobState; allowed: 0 (any) to 6"),
        )),
    }
}

/// A request's policy choice.
pub fn which(raw: i32, field: &str) -> Result<job::Which, JobError> {
    match pb::PolicyChoice::try_from(raw) {
        Ok(pb::PolicyChoice::Unspecified | pb::PolicyChoice::Current) => Ok(job::Which::Current),
        Ok(pb::PolicyChoice::Best) => Ok(job::Which::Best),
        Err(_) => Err(JobError::invalid(
            field,
            format!("{raw} is not a PolicyChoice; allowed: 0, 1 (current) or 2 (best)"),
        )),
    }
}

/// Whether an ExportPolicy asks for ONNX (else safetensors); INVALID_ARGUMENT naming `field`
/// for a value outside the enum.
pub fn onnx_format(raw: i32, field: &str) -> Result<bool, JobError> {
    match pb::ExportFormat::try_from(raw) {
        Ok(pb::ExportFormat::Unspecified | pb::ExportFormat::Safetensors) => Ok(false),
        Ok(pb::ExportFormat::Onnx) => Ok(true),
        Err(_) => Err(JobError::invalid(
            field,
            format!("{raw} is not an ExportFormat; allowed: 0, 1 (safetensors) or 2 (ONNX)"),
        )),
    }
}

/// Whether a RenderEpisode asks for a GIF (else frames); INVALID_ARGUMENT naming `field` for a
/// value outside the enum.
pub fn render_gif(raw: i32, field: &str) -> Result<bool, JobError> {
    match pb::RenderFormat::try_from(raw) {
        Ok(pb::RenderFormat::Unspecified | pb::RenderFormat::Frames) => Ok(false),
        Ok(pb::RenderFormat::Gif) => Ok(true),
        Err(_) => Err(JobError::invalid(
            field,
            format!("{raw} is not a RenderFormat; allowed: 0, 1 (frames) or 2 (GIF)"),
        )),
    }
}

/// A colour as 0xRRGGBBAA.
fn rgba(c: dojo_envs::Rgba) -> u32 {
    u32::from_be_bytes(c.0)
}

/// A frame of shapes as its proto message.
pub fn frame(f: &dojo_envs::Frame) -> pb::Frame {
    use dojo_envs::Geometry;
    use pb::shape::Geometry as G;
    let shapes = f
        .shapes
        .iter()
        .map(|s| pb::Shape {
            name: s.name.to_owned(),
            color: rgba(s.color),
            geometry: Some(match &s.geometry {
                Geometry::Polygon(points) => G::Polygon(pb::Polygon {
                    xy: points.iter().flatten().copied().collect(),
                }),
                Geometry::Circle { center, radius } => G::Circle(pb::Circle {
                    x: center[0],
                    y: center[1],
                    radius: *radius,
                }),
                Geometry::Line { from, to, width } => G::Line(pb::Line {
                    x0: from[0],
                    y0: from[1],
                    x1: to[0],
                    y1: to[1],
                    width: *width,
                }),
            }),
        })
        .collect();
    pb::Frame {
        x_min: f.view.x_min,
        y_min: f.view.y_min,
        x_max: f.view.x_max,
        y_max: f.view.y_max,
        background: rgba(f.background),
        shapes,
    }
}

/// A rendered episode as RenderEpisode's response; `gif` replaces the frames when present.
pub fn rendered(episode: job::Episode, gif: Option<Vec<u8>>) -> pb::RenderEpisodeResponse {
    let frames = match gif {
        Some(_) => Vec::new(),
        None => episode.frames.iter().map(frame).collect(),
    };
    pb::RenderEpisodeResponse {
        frames,
        steps: episode.rewards.len() as u32,
        actions: episode.actions,
        action_dim: episode.action_dim as u32,
        rewards: episode.rewards,
        episode_return: episode.episode_return,
        terminated: episode.terminated,
        truncated: episode.truncated,
        policy_step: episode.policy_step,
        random_policy: episode.random_policy,
        dt: f64::from(episode.dt),
        gif: gif.unwrap_or_default(),
        env_id: episode.env_id,
    }
}

/// Milliseconds since the epoch as a Timestamp.
pub fn timestamp(ms: i64) -> prost_types::Timestamp {
    prost_types::Timestamp {
        seconds: ms.div_euclid(1000),
        nanos: (ms.rem_euclid(1000) * 1_000_000) as i32,
    }
}

fn evaluation(e: &EvalMetrics) -> pb::EvaluationEvent {
    pb::EvaluationEvent {
        total_steps: e.total_steps,
        episodes: e.episodes,
        mean_return: e.mean_return,
        std_return: e.std_return,
        success_rate: e.success_rate,
    }
}

fn episode(m: &EpisodeMetrics) -> pb::EpisodeEvent {
    pb::EpisodeEvent {
        episode: m.episode,
        total_steps: m.total_steps,
        episode_return: m.episode_return,
        length: m.length,
        mean_100: m.mean_100,
        best_return: m.best_return,
        success: m.success,
        steps_per_sec: m.steps_per_sec,
        losses: m.losses.clone().into_iter().collect(),
    }
}

/// The proto job of a record.
pub fn job(r: &JobRecord) -> pb::Job {
    pb::Job {
        job_id: job::public_id(r.id),
        spec: Some(spec_to_proto(&r.spec)),
        state: state_to_proto(r.state) as i32,
        reason: r.reason.clone(),
        resolved_hyperparams: Some(struct_from_json(&r.config)),
        steps_done: r.steps_done,
        episodes_done: r.episodes_done,
        mean_100: r.mean_100,
        best_return: r.best_return,
        last_evaluation: r.last_eval.as_ref().map(evaluation),
        checkpoint_step: r.checkpoint_step,
        memory_bytes: r.memory_bytes,
        created_at: Some(timestamp(r.created_ms)),
        started_at: r.started_ms.map(timestamp),
        ended_at: r.ended_ms.map(timestamp),
        early_stop: (r.spec.patience > 0).then(|| early_stop(&r.early_stop)),
        init_from_step: r.init_from_step,
    }
}

fn early_stop(s: &job::EarlyStopState) -> pb::EarlyStopProgress {
    pb::EarlyStopProgress {
        evaluations: s.evaluations,
        without_improvement: s.without_improvement,
        reference_mean_return: s.reference.map(|r| r.mean),
        reference_step: s.reference.map_or(0, |r| r.step),
    }
}

/// The proto checkpoint of a kept one.
pub fn checkpoint(c: &job::CheckpointInfo) -> pb::Checkpoint {
    pb::Checkpoint {
        total_steps: c.step,
        time: (c.written_ms != 0).then(|| timestamp(c.written_ms)),
        latest: c.latest,
        best: c.best,
        eval_mean_return: c.eval_mean,
        bytes: c.bytes,
    }
}

/// The proto event of a domain event.
pub fn event(e: &Event) -> pb::MetricEvent {
    use pb::metric_event::Event as E;
    let inner = match &e.kind {
        EventKind::Episode(m) => E::Episode(episode(m)),
        EventKind::Evaluation(m) => E::Evaluation(evaluation(m)),
        EventKind::Checkpoint {
            total_steps,
            episodes,
            bytes,
        } => E::Checkpoint(pb::CheckpointEvent {
            total_steps: *total_steps,
            episodes: *episodes,
            bytes: *bytes,
        }),
        EventKind::State { state, reason } => E::StateChange(pb::StateChangeEvent {
            state: state_to_proto(*state) as i32,
            reason: reason.clone(),
        }),
        EventKind::Update {
            total_steps,
            changes,
        } => E::Update(pb::UpdateEvent {
            total_steps: *total_steps,
            changes: changes
                .iter()
                .map(|c| pb::SettingChange {
                    name: c.name.clone(),
                    old_value: Some(value_from_json(&c.from)),
                    new_value: Some(value_from_json(&c.to)),
                })
                .collect(),
            summary: job::update_summary(*total_steps, changes),
        }),
    };
    pb::MetricEvent {
        sequence: e.seq,
        time: Some(timestamp(e.time_ms)),
        event: Some(inner),
    }
}

fn space(s: &dojo_envs::BoxSpace) -> pb::Space {
    pb::Space {
        shape: s.shape.iter().map(|&n| n as u32).collect(),
        low: s.low.clone(),
        high: s.high.clone(),
        n: None,
    }
}

fn action_space(s: &dojo_envs::ActionSpace) -> pb::Space {
    match s {
        dojo_envs::ActionSpace::Box(b) => space(b),
        dojo_envs::ActionSpace::Discrete(d) => pb::Space {
            shape: vec![1],
            low: vec![0.0],
            high: vec![d.n.saturating_sub(1) as f32],
            n: Some(d.n as u32),
        },
    }
}

/// Every environment with its default spaces and parameters.
pub fn environments() -> Result<Vec<pb::Environment>, JobError> {
    use pb::parameter::Kind as K;
    let mut out = Vec::new();
    for entry in dojo_envs::ENVS {
        let spec = dojo_envs::spec(entry.id, &dojo_envs::Params::new())
            .map_err(|e| JobError::Learn(e.into()))?;
        let parameters = entry
            .params
            .iter()
            .map(|p| pb::Parameter {
                name: p.name.to_owned(),
                doc: p.doc.to_owned(),
                allowed: p.kind.allowed(),
                kind: Some(match &p.kind {
                    ParamKind::Float { default, min, max } => K::Float(pb::FloatParameter {
                        default: *default,
                        min: *min,
                        max: *max,
                    }),
                    ParamKind::Int { default, min, max } => K::Int(pb::IntParameter {
                        default: *default,
                        min: *min,
                        max: *max,
                    }),
                    ParamKind::Bool { default } => K::Bool(pb::BoolParameter { default: *default }),
                    ParamKind::Choice { default, options } => K::Choice(pb::ChoiceParameter {
                        default: (*default).to_owned(),
                        options: options.iter().map(|o| (*o).to_owned()).collect(),
                    }),
                }),
            })
            .collect();
        out.push(pb::Environment {
            id: entry.id.to_owned(),
            summary: entry.summary.to_owned(),
            observation_space: Some(space(&spec.observation_space)),
            action_space: Some(action_space(&spec.action_space)),
            max_episode_steps: spec.max_episode_steps,
            reward_threshold: spec.reward_threshold,
            goal_conditioned: spec.goal.is_some(),
            parameters,
        });
    }
    Ok(out)
}

fn algo_summary(a: Algo) -> &'static str {
    match a {
        Algo::Ddpg => {
            "Deep Deterministic Policy Gradient (Lillicrap et al. 2016), Gaussian or \
             Ornstein-Uhlenbeck exploration noise"
        }
        Algo::Td3 => {
            "Twin Delayed DDPG (Fujimoto et al. 2018): twin critics, delayed policy updates, \
             target policy smoothing"
        }
        Algo::Sac => {
            "Soft Actor-Critic (Haarnoja et al. 2018): twin critics, tanh-squashed Gaussian \
             policy, automatic entropy tuning, optional value network (SAC2)"
        }
        Algo::Ppo => {
            "Proximal Policy Optimization (Schulman et al. 2017): clipped objective or adaptive \
             KL penalty, GAE, minibatch epochs over vectorised rollouts"
        }
        Algo::A2c => {
            "Advantage Actor-Critic (Mnih et al. 2016) for discrete actions: n-step returns over \
             vectorised rollouts, one RMSprop (or Adam) step per rollout; workers > 1 is A3C, \
             asynchronous threads sharing the weights (not bit-reproducible)"
        }
        Algo::Reinforce => {
            "REINFORCE (Williams 1992) for discrete actions: Monte-Carlo policy gradient over \
             whole episodes, optional learned state-value baseline"
        }
        Algo::Dqn => {
            "Deep Q-Network (Mnih et al. 2015) on discrete actions: epsilon-greedy, target \
             network, Huber loss; optional Double DQN, dueling network and prioritised replay"
        }
    }
}

/// Every algorithm with its defaults and the zoo presets.
pub fn algorithms() -> Vec<pb::Algorithm> {
    Algo::ALL
        .into_iter()
        .map(|a| pb::Algorithm {
            name: a.name().to_owned(),
            summary: algo_summary(a).to_owned(),
            action_spaces: a.action_spaces().iter().map(|k| (*k).to_owned()).collect(),
            defaults: Some(struct_from_json(&algo::default_hyperparams(a))),
            presets: dojo_envs::ENVS
                .iter()
                .filter_map(|e| {
                    let preset = algo::preset(a, e.id);
                    (!preset.is_empty()).then(|| pb::Preset {
                        env_id: e.id.to_owned(),
                        hyperparams: Some(prost_types::Struct {
                            fields: preset
                                .iter()
                                .map(|(k, v)| (k.clone(), value_from_json(v)))
                                .collect::<BTreeMap<_, _>>()
                                .into_iter()
                                .collect(),
                        }),
                    })
                })
                .collect(),
        })
        .collect()
}

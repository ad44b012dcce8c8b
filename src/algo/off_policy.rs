//! What every off-policy learner does around its update: act, step the environment, store the
//! transition, keep episode statistics, and decide when to train (SB3's OffPolicyAlgorithm).
//!
//! The environment of each episode is reset with a seed drawn from the learner's generator and
//! the episode's actions are logged. A checkpoint therefore holds the environment exactly: on
//! restore the episode is replayed from its seed and actions (environments are deterministic),
//! which continues a run bit for bit without any environment having to serialise its physics.

use std::collections::VecDeque;
use std::time::Instant;

use dojo_envs::{BoxSpace, Env, EnvSpec, ResetOptions, make};
use rand::{Rng, RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::buffer::{GoalStrategy, Her, ReplayBatch, ReplayBuffer};

use super::metrics::{EpisodeMetrics, EvalMetrics};
use super::noise::LearnRng;
use super::normalize::ObsNormalizer;
use super::policy::{Policy, PolicyHead, unscale_action};
use super::{Interrupt, LearnError, LearnerSpec};
use crate::checkpoint::{Checkpoint, CheckpointWriter};
use crate::nn::Mlp;

/// What shapes the replay buffer and its hindsight index: a job started from a checkpoint
/// with its buffer (`init_from`) shares these with the source.
pub const BUFFER_SHAPING: &[&str] = &["buffer_size", "n_sampled_goal", "goal_selection_strategy"];

/// The training-loop settings every off-policy algorithm has (SB3 names).
#[derive(Debug, Clone, Copy)]
pub struct LoopSettings {
    /// Replay capacity.
    pub buffer_size: usize,
    /// Uniformly random actions for this many steps before the policy acts and training starts.
    pub learning_starts: u64,
    /// Train every this many environment steps.
    pub train_freq: u32,
    /// Gradient steps per training round.
    pub gradient_steps: u32,
    /// Hindsight goals per real one on goal environments (0: no relabeling).
    pub n_sampled_goal: u32,
    /// Where hindsight goals come from.
    pub goal_selection_strategy: GoalStrategy,
    /// Normalise observations with running statistics.
    pub normalize: bool,
}

/// Running mean of named losses over one episode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LossLog {
    names: Vec<String>,
    sums: Vec<f64>,
    counts: Vec<u32>,
}

impl LossLog {
    /// A log of the given metric names.
    pub fn new(names: &[&str]) -> Self {
        Self {
            names: names.iter().map(|n| (*n).to_owned()).collect(),
            sums: vec![0.0; names.len()],
            counts: vec![0; names.len()],
        }
    }

    /// Adds a value for metric `i`.
    pub fn add(&mut self, i: usize, value: f64) {
        self.sums[i] += value;
        self.counts[i] += 1;
    }

    /// Means since the last drain, as CleanRL-style keys; then starts over.
    fn drain(&mut self) -> std::collections::BTreeMap<String, f64> {
        let out = self
            .names
            .iter()
            .zip(self.sums.iter().zip(&self.counts))
            .filter(|(_, (_, c))| **c > 0)
            .map(|(n, (s, c))| (n.clone(), s / f64::from(*c)))
            .collect();
        self.sums.fill(0.0);
        self.counts.fill(0);
        out
    }
}

/// Counters and episode state that a checkpoint must carry.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Progress {
    total_steps: u64,
    episodes: u64,
    episode_seed: u64,
    episode_return: f64,
    episode_len: u32,
    recent_returns: VecDeque<f64>,
    /// `None` before the first episode (JSON has no -infinity).
    best_return: Option<f64>,
    /// The step the replay buffer started filling at: 0, or for a run started from another's
    /// checkpoint without its buffer, that checkpoint's step. `learning_starts` counts from it.
    #[serde(default)]
    buffer_start: u64,
}

/// What a learner's actions are and how they reach the environment.
#[derive(Debug, Clone)]
enum Actions {
    /// Reals in `[-1, 1]`, scaled into the environment's box (SAC, TD3, DDPG).
    Box(BoxSpace),
    /// An index in `0..n`, stored and sent as one f32 (DQN, and in evaluations A2C and
    /// REINFORCE).
    Discrete(usize),
}

impl Actions {
    /// The actions `spec`'s algorithm takes on `env`; a space it cannot act in is refused
    /// by name ([`super::box_actions`], [`super::discrete_actions`]).
    fn of(spec: &LearnerSpec, env: &EnvSpec) -> Result<Self, LearnError> {
        let algo = spec.algo;
        Ok(if algo.action_spaces().contains(&"discrete") {
            Actions::Discrete(super::discrete_actions(algo, env)?)
        } else {
            Actions::Box(super::box_actions(algo, env)?)
        })
    }

    /// The environment's action for a policy action: scaled into the box, or the index as it is.
    fn to_env(&self, action: &[f32], out: &mut [f32]) {
        match self {
            Actions::Box(b) => unscale_action(b, action, out),
            Actions::Discrete(_) => out.copy_from_slice(action),
        }
    }
}

/// The environment, the replay buffer and the bookkeeping of one off-policy run.
pub struct Collector {
    spec: EnvSpec,
    /// The policy's actions and their way to the environment.
    actions: Actions,
    env: Box<dyn Env>,
    settings: LoopSettings,
    /// Observation the next action is chosen for.
    pub obs: Vec<f32>,
    /// Replay of every transition.
    pub buffer: ReplayBuffer,
    /// Hindsight relabeling, on goal environments.
    her: Option<Her>,
    /// Running observation statistics, when normalising.
    normalizer: Option<ObsNormalizer>,
    /// `obs` as the policy sees it (normalised when normalising).
    policy_obs: Vec<f32>,
    /// Batch buffers reused by every sample.
    pub batch: ReplayBatch,
    /// The learner's generator (actions, noise, sampling, episode seeds, initialisation).
    pub rng: LearnRng,
    /// Per-episode loss means.
    pub losses: LossLog,
    progress: Progress,
    /// Environment actions of the current episode, for exact replay on restore.
    episode_actions: Vec<f32>,
    env_action: Vec<f32>,
    episode_started: Instant,
}

impl Collector {
    /// Makes the environment and an empty buffer, and starts the first episode.
    pub fn new(
        spec: &LearnerSpec,
        settings: LoopSettings,
        loss_names: &[&str],
        rng: LearnRng,
    ) -> Result<Self, LearnError> {
        let env = make(&spec.env_id, &spec.env_params)?;
        let env_spec = env.spec().clone();
        let actions = Actions::of(spec, &env_spec)?;
        let (d, a) = (
            env_spec.observation_space.dim(),
            env_spec.action_space.dim(),
        );
        let her = match &env_spec.goal {
            Some(goal) if settings.n_sampled_goal > 0 => Some(Her::new(
                goal.clone(),
                settings.goal_selection_strategy,
                settings.n_sampled_goal,
                settings.buffer_size,
            )),
            _ => None,
        };
        let mut collector = Self {
            buffer: ReplayBuffer::new(settings.buffer_size, d, a),
            her,
            normalizer: settings.normalize.then(|| ObsNormalizer::new(d)),
            policy_obs: vec![0.0; d],
            batch: ReplayBatch::default(),
            obs: vec![0.0; d],
            env_action: vec![0.0; a],
            episode_actions: Vec::new(),
            actions,
            spec: env_spec,
            env,
            settings,
            rng,
            losses: LossLog::new(loss_names),
            progress: Progress {
                total_steps: 0,
                episodes: 0,
                episode_seed: 0,
                episode_return: 0.0,
                episode_len: 0,
                recent_returns: VecDeque::with_capacity(100),
                best_return: None,
                buffer_start: 0,
            },
            episode_started: Instant::now(),
        };
        collector.start_episode()?;
        Ok(collector)
    }

    fn start_episode(&mut self) -> Result<(), LearnError> {
        self.progress.episode_seed = self.rng.next_u64();
        self.progress.episode_return = 0.0;
        self.progress.episode_len = 0;
        self.episode_actions.clear();
        let obs = self
            .env
            .reset(Some(self.progress.episode_seed), &ResetOptions::default())?;
        self.obs.copy_from_slice(obs);
        self.observed();
        self.episode_started = Instant::now();
        Ok(())
    }

    /// Updates the statistics with the new `obs` and the policy's view of it.
    fn observed(&mut self) {
        match &mut self.normalizer {
            Some(norm) => {
                norm.update(&self.obs);
                norm.normalize(&self.obs, &mut self.policy_obs);
            }
            None => self.policy_obs.copy_from_slice(&self.obs),
        }
    }

    /// The current observation as the policy sees it (normalised when normalising).
    pub fn policy_obs(&self) -> &[f32] {
        &self.policy_obs
    }

    /// The policy that `actor` (with output `head`) is, as this run sees observations.
    pub fn policy(&self, spec: &LearnerSpec, head: PolicyHead, actor: &Mlp) -> Policy {
        Policy {
            algo: spec.algo,
            env_id: spec.env_id.clone(),
            head,
            net: actor.f32_copy(),
            obs_dim: self.obs_dim(),
            action_space: self.spec.action_space.clone(),
            normalizer: self.normalizer.clone(),
        }
    }

    /// The observation statistics, when normalising.
    pub fn normalizer(&self) -> Option<&ObsNormalizer> {
        self.normalizer.as_ref()
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.spec.observation_space.dim()
    }

    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.spec.action_space.dim()
    }

    /// Environment steps taken.
    pub fn total_steps(&self) -> u64 {
        self.progress.total_steps
    }

    /// Episodes finished.
    pub fn episodes(&self) -> u64 {
        self.progress.episodes
    }

    /// Whether actions should still be uniformly random (before `learning_starts`).
    pub fn warming_up(&self) -> bool {
        self.steps_in_buffer() < self.settings.learning_starts
    }

    /// Steps since the replay buffer started filling (all of them but in a run started from
    /// another's checkpoint without its buffer).
    fn steps_in_buffer(&self) -> u64 {
        self.progress.total_steps - self.progress.buffer_start
    }

    /// A uniformly random action: in `[-1, 1]` per component for a box (SB3 samples the action
    /// space, then scales), an index uniform in `0..n` for a discrete space.
    pub fn random_action(&mut self, out: &mut [f32]) {
        match self.actions {
            Actions::Box(_) => {
                for a in out.iter_mut() {
                    *a = self.rng.random_range(-1.0..=1.0);
                }
            }
            Actions::Discrete(n) => out[0] = self.rng.random_range(0..n) as f32,
        }
    }

    /// Steps the environment with a policy action (in `[-1, 1]` for a box, the index for a
    /// discrete space), stores the transition (the action as given) and returns the finished
    /// episode's metrics if this step ended one (losses not yet filled).
    pub fn step(&mut self, scaled_action: &[f32]) -> Result<Option<EpisodeMetrics>, LearnError> {
        self.actions.to_env(scaled_action, &mut self.env_action);
        let step = self.env.step(&self.env_action)?;
        self.episode_actions.extend_from_slice(&self.env_action);
        let (terminated, truncated) = (step.terminated, step.truncated && !step.terminated);
        // On an ended episode `step.observation` is the real final observation: exactly what a
        // truncated transition must bootstrap from.
        let row = self.buffer.position();
        if let Some(her) = &mut self.her {
            her.before_add(row);
        }
        self.buffer.add(
            &self.obs,
            scaled_action,
            step.reward as f32,
            step.observation,
            terminated,
            truncated,
        );
        if let Some(her) = &mut self.her {
            her.after_add(row, terminated || truncated);
        }
        self.obs.copy_from_slice(step.observation);
        let reward = step.reward;
        let p = &mut self.progress;
        p.total_steps += 1;
        p.episode_return += reward;
        p.episode_len += 1;
        if !(terminated || truncated) {
            self.observed();
            return Ok(None);
        }
        p.episodes += 1;
        if p.recent_returns.len() == 100 {
            p.recent_returns.pop_front();
        }
        p.recent_returns.push_back(p.episode_return);
        let best = p
            .best_return
            .map_or(p.episode_return, |b| b.max(p.episode_return));
        p.best_return = Some(best);
        let success = self.spec.goal.as_ref().map(|g| {
            g.is_success(
                &self.obs[g.achieved_goal.clone()],
                &self.obs[g.desired_goal.clone()],
            )
        });
        let seconds = self.episode_started.elapsed().as_secs_f64().max(1e-9);
        let metrics = EpisodeMetrics {
            episode: p.episodes,
            total_steps: p.total_steps,
            episode_return: p.episode_return,
            length: p.episode_len,
            mean_100: p.recent_returns.iter().sum::<f64>() / p.recent_returns.len() as f64,
            best_return: best,
            success,
            steps_per_sec: f64::from(p.episode_len) / seconds,
            losses: Default::default(),
        };
        self.start_episode()?;
        Ok(Some(metrics))
    }

    /// Fills in the episode's loss means.
    pub fn finish_metrics(&mut self, metrics: &mut EpisodeMetrics) {
        metrics.losses = self.losses.drain();
    }

    /// Whether a training round is due after the step just taken (SB3: past `learning_starts`,
    /// every `train_freq` steps).
    pub fn should_train(&self) -> bool {
        let t = self.progress.total_steps;
        self.steps_in_buffer() > self.settings.learning_starts
            && t.is_multiple_of(u64::from(self.settings.train_freq))
    }

    /// Gradient steps per round.
    pub fn gradient_steps(&self) -> u32 {
        self.settings.gradient_steps
    }

    /// Samples a minibatch into `self.batch`: relabeled on goal environments, normalised when
    /// normalising.
    pub fn sample(&mut self, batch_size: usize) {
        match &self.her {
            Some(her) => her.sample(&self.buffer, batch_size, &mut self.rng, &mut self.batch),
            None => self
                .buffer
                .sample(batch_size, &mut self.rng, &mut self.batch),
        }
        if let Some(norm) = &self.normalizer {
            norm.normalize_rows(&mut self.batch.observations);
            norm.normalize_rows(&mut self.batch.next_observations);
        }
    }

    /// Fills `self.batch` with the rows listed in `self.batch.indices` (chosen by the learner,
    /// as prioritised replay does), normalised when normalising.
    pub fn gather(&mut self) {
        self.buffer.gather(&mut self.batch);
        if let Some(norm) = &self.normalizer {
            norm.normalize_rows(&mut self.batch.observations);
            norm.normalize_rows(&mut self.batch.next_observations);
        }
    }

    /// Training progress in [0, 1] for schedules.
    pub fn progress(&self, total: u64) -> f64 {
        self.progress.total_steps as f64 / total.max(1) as f64
    }

    /// Writes the collector's state under `collector.*`.
    pub fn save(&self, w: &mut CheckpointWriter) -> Result<(), LearnError> {
        w.meta("collector.progress", &self.progress)?;
        w.meta("collector.rng", &self.rng)?;
        w.meta("collector.losses", &self.losses)?;
        w.meta("collector.buffer", &self.buffer.header())?;
        w.f32("collector.obs", &self.obs);
        w.f32("collector.episode_actions", &self.episode_actions);
        self.buffer.save_arrays("collector.buffer", w);
        if let Some(her) = &self.her {
            her.save("collector.her", w)?;
        }
        if let Some(norm) = &self.normalizer {
            w.meta("collector.normalizer", norm)?;
        }
        Ok(())
    }

    /// Takes the step and episode counts and the observation statistics of checkpoint `c`
    /// (and with `replay_buffer` its replay buffer and hindsight index) into this fresh
    /// collector, for a run started from another's checkpoint: training goes on counting from
    /// the source's step, while the episode in progress and the generator stay this run's.
    /// Without the buffer, `learning_starts` counts from here, as the fresh buffer fills.
    pub fn inherit(&mut self, c: &Checkpoint, replay_buffer: bool) -> Result<(), LearnError> {
        let source: Progress = c.meta("collector.progress")?;
        self.progress.total_steps = source.total_steps;
        self.progress.episodes = source.episodes;
        if replay_buffer {
            self.buffer
                .load(&c.meta("collector.buffer")?, "collector.buffer", c)?;
            if let Some(her) = &mut self.her {
                her.load("collector.her", c)?;
            }
            self.progress.buffer_start = source.buffer_start;
        } else {
            self.progress.buffer_start = source.total_steps;
        }
        if self.normalizer.is_some() {
            // The source's statistics, then this run's first observation counted in them
            // (it was counted in the fresh ones that these replace).
            self.normalizer = Some(c.meta("collector.normalizer")?);
            self.observed();
        }
        Ok(())
    }

    /// Restores the state written by [`Collector::save`] and replays the current episode.
    pub fn restore(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        self.progress = c.meta("collector.progress")?;
        self.rng = c.meta("collector.rng")?;
        self.losses = c.meta("collector.losses")?;
        self.buffer
            .load(&c.meta("collector.buffer")?, "collector.buffer", c)?;
        self.episode_actions = c.f32("collector.episode_actions")?;
        if let Some(her) = &mut self.her {
            her.load("collector.her", c)?;
        }
        if self.normalizer.is_some() {
            self.normalizer = Some(c.meta("collector.normalizer")?);
        }
        let saved_obs = c.f32("collector.obs")?;
        let obs = self
            .env
            .reset(Some(self.progress.episode_seed), &ResetOptions::default())?;
        self.obs.copy_from_slice(obs);
        let a = self.act_dim();
        if !self.episode_actions.len().is_multiple_of(a) {
            return Err(LearnError::bad_checkpoint(
                "episode action log is not whole actions",
            ));
        }
        for action in self.episode_actions.chunks(a) {
            let step = self.env.step(action)?;
            self.obs.copy_from_slice(step.observation);
        }
        if self.obs != saved_obs {
            return Err(LearnError::bad_checkpoint(
                "replaying the episode did not reproduce the saved observation",
            ));
        }
        match &self.normalizer {
            Some(norm) => norm.normalize(&self.obs, &mut self.policy_obs),
            None => self.policy_obs.copy_from_slice(&self.obs),
        }
        self.episode_started = Instant::now();
        Ok(())
    }
}

/// Runs deterministic evaluation episodes of `policy` on a fresh environment, abandoned between
/// two steps once `interrupt` is due.
pub fn evaluate(
    spec: &LearnerSpec,
    total_steps: u64,
    episodes: u32,
    seed: u64,
    normalizer: Option<&ObsNormalizer>,
    interrupt: &Interrupt,
    mut policy: impl FnMut(&[f32], &mut [f32]),
) -> Result<EvalMetrics, LearnError> {
    let mut env = make(&spec.env_id, &spec.env_params)?;
    let env_spec = env.spec().clone();
    let actions = Actions::of(spec, &env_spec)?;
    let mut scaled = vec![0.0; env_spec.action_space.dim()];
    let mut action = scaled.clone();
    let mut seeds = LearnRng::seed_from_u64(seed);
    let mut seen = vec![0.0; env_spec.observation_space.dim()];
    let (mut returns, mut successes, mut steps) = (Vec::new(), 0u32, 0u64);
    for _ in 0..episodes {
        let mut obs = env
            .reset(Some(seeds.next_u64()), &ResetOptions::default())?
            .to_vec();
        let mut ret = 0.0;
        loop {
            interrupt.check()?;
            match normalizer {
                Some(norm) => norm.normalize(&obs, &mut seen),
                None => seen.copy_from_slice(&obs),
            }
            policy(&seen, &mut scaled);
            actions.to_env(&scaled, &mut action);
            let step = env.step(&action)?;
            steps += 1;
            ret += step.reward;
            obs.copy_from_slice(step.observation);
            if step.done() {
                break;
            }
        }
        if let Some(g) = &env_spec.goal {
            successes += u32::from(
                g.is_success(&obs[g.achieved_goal.clone()], &obs[g.desired_goal.clone()]),
            );
        }
        returns.push(ret);
    }
    let successes = env_spec.goal.as_ref().map(|_| successes);
    Ok(EvalMetrics::from_episodes(
        total_steps,
        &returns,
        steps,
        successes,
    ))
}

/// Checks a loss or statistic for divergence.
pub fn finite(what: &'static str, value: f64, step: u64) -> Result<f64, LearnError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(LearnError::Diverged { what, value, step })
    }
}

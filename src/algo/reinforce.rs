//! REINFORCE: Monte-Carlo policy gradient (Williams 1992, "Simple Statistical Gradient-Following
//! Algorithms for Connectionist Reinforcement Learning"), as the handbook's chapter 6.3, with
//! the learned state-value baseline of its equation 6.19 as an option, for discrete actions.
//!
//! A categorical policy (softmax over the logits of a `[256, 256]` ReLU network, the handbook's)
//! plays `n_envs` whole episodes, one on each environment copy, side by side. Each episode's
//! discounted returns `G_t = r_t + gamma G_{t+1}` (equation 6.17) weigh its log-probabilities,
//! and one Adam step over all the update's transitions minimises
//!
//! `L = -mean(A_t log pi(a_t|s_t)) - ent_coef * mean(H(pi(.|s_t)))`,
//!
//! with `A_t = G_t`, or with `baseline` `A_t = G_t - V(s_t)` and `vf_coef * mean((G_t -
//! V(s_t))^2)` added to train `V` (a separate network of the same shape). Optionally the
//! advantages are normalised over the update and the joint gradient norm clipped.
//!
//! Differences from the handbook's listing, each on purpose: the loss is the mean over the
//! update's transitions rather than a sum over the episode (Adam is nearly blind to the scale,
//! and a mean makes `max_grad_norm` and `learning_rate` independent of episode length); the
//! returns are the discounted sums of equation 6.17 (the listing's `calculate_return` multiplies
//! every reward by one `gamma`); episodes cut by the time limit end there (Monte-Carlo returns do
//! not bootstrap). SB3 has no REINFORCE; the names are SB3's where it has one for the meaning.
//!
//! A unit is one update: it starts every copy's episode from a seed drawn from the learner's
//! generator and ends when all have finished, so between units no episode is in progress and a
//! checkpoint needs no environment state to resume bit for bit.
//!
//! Reading order: config, the learner's state, one unit (`play_episodes`, `update`), the loss,
//! checkpointing.

use std::time::Instant;

use dojo_envs::{Env, EnvSpec, ResetOptions, make};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::buffer::RolloutBatch;
use crate::checkpoint::{Checkpoint, CheckpointWriter};
use crate::nn::{
    Activation, Adam, AdamConfig, Init, Mlp, MlpCache, NnError, Precision, clip_grad_norm_many,
    grad_norm,
};

use super::categorical::{self, PgLoss, PgScratch};
use super::hyper::{self, Change, Config, HyperParams, Schedule, Validator};
use super::metrics::{EpisodeMetrics, EvalMetrics, MetricsSink};
use super::noise::LearnRng;
use super::off_policy::finite;
use super::on_policy::EpisodeLog;
use super::policy::{
    MAX_HIDDEN_LAYERS, MAX_WIDTH, Policy, PolicyHead, forward_flops, sizes, trained_bytes,
};
use super::ppo::{ActivationFn, normalize, value_loss_backward};
use super::{Interrupt, LearnError, Learner, LearnerSpec};

// --- configuration ---------------------------------------------------------------------------

/// REINFORCE hyperparameters, defaulted as the handbook's `REINFORCEAgent` and named as SB3
/// names the same meanings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReinforceConfig {
    /// Adam step size; a number or `"lin_<start>"` (decays to 0 over the run), start in
    /// [1e-8, 1]. Default 5e-4 (the handbook's `alpha`).
    pub learning_rate: Schedule,
    /// Discount factor, in [0, 1]. Default 0.99.
    pub gamma: f64,
    /// Environment copies, each playing one whole episode per update: the episodes per
    /// gradient step, in [1, 1024]. Default 1 (the handbook trains after every episode).
    pub n_envs: usize,
    /// Subtract a learned state value `V(s)` from the returns (REINFORCE with baseline).
    /// Default false.
    pub baseline: bool,
    /// Coefficient of the baseline's loss `mean((G - V)^2)`, in [0, 100]; unused without
    /// `baseline`. Default 0.5.
    pub vf_coef: f64,
    /// Normalise the update's advantages (mean 0, unbiased std 1). Default false.
    pub normalize_advantage: bool,
    /// Entropy bonus coefficient, in [0, 10]. Default 0.
    pub ent_coef: f64,
    /// Largest joint gradient norm of the networks, in [1e-8, 1e6]; null (the default, as the
    /// handbook) does not clip.
    pub max_grad_norm: Option<f64>,
    /// Hidden widths of the policy (and of the baseline), each in [1, 4096]. Default [256, 256].
    pub net_arch: Vec<usize>,
    /// Hidden activation, "tanh" or "relu". Default "relu" (the handbook's).
    pub activation_fn: ActivationFn,
    /// SB3's orthogonal initialisation (gain sqrt(2) hidden, 0.01 policy output, 1 value
    /// output); false (the default) uses PyTorch's default initialisation.
    pub ortho_init: bool,
    /// Arithmetic of the matrix products: "f32", "bf16" (bf16 operands and f32 accumulation
    /// on the AMX tiles, for layers at least 16 wide on both sides) or "auto" (bf16 where the
    /// CPU has AMX-BF16). Resolved when the run starts. Default "f32": bf16 was not measured to
    /// learn as well here, and "auto" is the default only where it was (issue 14's rule).
    #[serde(default)]
    pub precision: Precision,
}

impl Default for ReinforceConfig {
    fn default() -> Self {
        Self {
            learning_rate: Schedule::Constant(5e-4),
            gamma: 0.99,
            n_envs: 1,
            baseline: false,
            vf_coef: 0.5,
            normalize_advantage: false,
            ent_coef: 0.0,
            max_grad_norm: None,
            net_arch: vec![256, 256],
            activation_fn: ActivationFn::Relu,
            ortho_init: false,
            precision: Precision::F32,
        }
    }
}

/// What a running REINFORCE job may change (UpdateJob): the step size or its schedule, the
/// entropy and baseline coefficients and the clip, all read when an update is made.
pub const CHANGEABLE: &[&str] = &["learning_rate", "ent_coef", "vf_coef", "max_grad_norm"];

impl Config for ReinforceConfig {
    const ALGO: &'static str = "reinforce";
    const CHANGEABLE: &'static [&'static str] = CHANGEABLE;
    const SHAPING: &'static [&'static str] = &["net_arch", "activation_fn", "baseline"];

    /// The zoo has no REINFORCE, so no presets.
    fn preset(_env_id: &str) -> HyperParams {
        HyperParams::new()
    }

    fn visit(&self, v: &mut Validator<'_>) {
        v.schedule("learning_rate", self.learning_rate, 1e-8, 1.0);
        v.number("gamma", self.gamma, 0.0, 1.0);
        v.whole("n_envs", self.n_envs, 1, 1024);
        v.flag("baseline");
        v.number("vf_coef", self.vf_coef, 0.0, 100.0);
        v.flag("normalize_advantage");
        v.number("ent_coef", self.ent_coef, 0.0, 10.0);
        v.optional_number("max_grad_norm", self.max_grad_norm, 1e-8, 1e6);
        v.widths("net_arch", &self.net_arch, 1, MAX_WIDTH, MAX_HIDDEN_LAYERS);
        v.one_of("activation_fn", &["tanh", "relu"]);
        v.flag("ortho_init");
        v.one_of("precision", &["f32", "bf16", "auto"]);
    }

    fn precision_mut(&mut self) -> &mut Precision {
        &mut self.precision
    }
}

/// The network obs -> `out` (the policy's logits, or the baseline's value).
fn network(
    obs: usize,
    out: usize,
    init: Init,
    config: &ReinforceConfig,
    rng: &mut LearnRng,
) -> Result<Mlp, NnError> {
    let init = if config.ortho_init {
        init
    } else {
        Init::TorchDefault
    };
    let sizes = sizes(obs, &config.net_arch, out);
    Mlp::new(
        &sizes,
        config.activation_fn.nn(),
        Activation::Identity,
        init,
        rng,
    )
}

// --- the learner's state ---------------------------------------------------------------------

/// Counters and statistics a checkpoint must carry.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Progress {
    total_steps: u64,
    n_updates: u64,
    log: EpisodeLog,
}

/// One copy's episode as it is played: preallocated to the time limit.
struct Trajectory {
    observations: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f64>,
    /// The observation the next action is chosen for.
    obs: Vec<f32>,
    done: bool,
}

/// Preallocated buffers of the episodes and the update: neither loop allocates.
struct Scratch {
    /// The unfinished copies' observations side by side, and which copies they are.
    act_obs: Vec<f32>,
    active: Vec<usize>,
    act_cache: MlpCache,
    row_log_probs: Vec<f32>,
    /// The update's transitions (`advantages` and `returns` filled by `update`).
    batch: RolloutBatch,
    policy_cache: MlpCache,
    value_cache: Option<MlpCache>,
    pg: PgScratch,
    d_value: Vec<f32>,
}

/// A REINFORCE learner.
pub struct Reinforce {
    spec: LearnerSpec,
    config: ReinforceConfig,
    env_spec: EnvSpec,
    n_actions: usize,
    envs: Vec<Box<dyn Env>>,
    trajectories: Vec<Trajectory>,
    policy: Mlp,
    policy_opt: Adam,
    /// The baseline `V(s)` and its optimiser, with `baseline`.
    value: Option<(Mlp, Adam)>,
    rng: LearnRng,
    progress: Progress,
    scratch: Scratch,
    /// Episodes of the current unit, reported after its update.
    pending: Vec<EpisodeMetrics>,
}

/// One update's statistics.
#[derive(Debug, Clone, Copy, Default)]
struct UpdateStats {
    pg: Option<PgLoss>,
    value_loss: Option<f64>,
    grad_norm: f64,
    learning_rate: f64,
    transitions: usize,
}

impl UpdateStats {
    /// CleanRL-style keys, attached to every episode of the update.
    fn to_map(self) -> std::collections::BTreeMap<String, f64> {
        let mut m = std::collections::BTreeMap::new();
        if let Some(pg) = self.pg {
            m.insert("losses/policy_loss".into(), pg.policy_loss);
            m.insert("losses/entropy".into(), pg.entropy);
        }
        if let Some(v) = self.value_loss {
            m.insert("losses/value_loss".into(), v);
        }
        m.insert("losses/grad_norm".into(), self.grad_norm);
        m.insert("charts/learning_rate".into(), self.learning_rate);
        m.insert("losses/transitions".into(), self.transitions as f64);
        m
    }
}

impl Reinforce {
    /// A fresh learner from `spec`, resolving REINFORCE's defaults.
    pub fn new(spec: LearnerSpec) -> Result<Self, LearnError> {
        let config: ReinforceConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
        Self::with_config(spec, config)
    }

    /// The longest episode of `env`: REINFORCE keeps whole episodes, so it needs a time limit.
    pub fn episode_limit(env: &EnvSpec) -> Result<usize, LearnError> {
        env.max_episode_steps
            .map(|m| m as usize)
            .ok_or_else(|| LearnError::Incompatible {
                algo: "reinforce",
                env: env.id.clone(),
                reason: "reinforce keeps whole episodes and needs an environment with a time \
                         limit"
                    .to_owned(),
            })
    }

    /// Bytes the episodes' storage takes for `d`-dimensional observations, `n_envs` copies and
    /// episodes of at most `limit` steps.
    pub fn buffer_bytes(config: &ReinforceConfig, d: usize, limit: usize) -> u64 {
        let rows = (config.n_envs * limit) as u64;
        // Per row: the trajectory (observation, action, f64 reward) and the batch's copy
        // (observation, action, value, log-probability, advantage, return).
        rows * (4 * (2 * d as u64 + 6) + 8)
    }

    /// Bytes the networks, optimisers and work buffers take (the episodes' storage aside).
    pub fn model_bytes(config: &ReinforceConfig, d: usize, n: usize, limit: usize) -> u64 {
        let (arch, p) = (&config.net_arch, config.precision);
        let rows = config.n_envs * limit;
        let policy = sizes(d, arch, n);
        let mut bytes = trained_bytes(&policy, p)
            + MlpCache::bytes_for(&policy, config.n_envs, p)
            + MlpCache::bytes_for(&policy, rows, p)
            + PgScratch::bytes_for(rows, n);
        if config.baseline {
            let value = sizes(d, arch, 1);
            bytes += trained_bytes(&value, p) + MlpCache::bytes_for(&value, rows, p);
        }
        bytes + 4 * (rows + config.n_envs * (d + 1)) as u64
    }

    /// Multiply-add FLOPs of the update, the largest indivisible piece of a unit (forward and
    /// backward over every transition of `n_envs` episodes at the time limit).
    pub fn update_flops(config: &ReinforceConfig, d: usize, n: usize, limit: usize) -> f64 {
        let arch = &config.net_arch;
        let mut per_row = forward_flops(&sizes(d, arch, n), 1);
        if config.baseline {
            per_row += forward_flops(&sizes(d, arch, 1), 1);
        }
        3.0 * per_row * (config.n_envs * limit) as f64
    }

    fn with_config(spec: LearnerSpec, config: ReinforceConfig) -> Result<Self, LearnError> {
        let mut rng = LearnRng::seed_from_u64(spec.seed);
        let n = config.n_envs;
        let envs = (0..n)
            .map(|_| make(&spec.env_id, &spec.env_params))
            .collect::<Result<Vec<_>, _>>()?;
        let env_spec = envs[0].spec().clone();
        let n_actions = super::discrete_actions(super::Algo::Reinforce, &env_spec)?;
        let limit = Self::episode_limit(&env_spec)?;
        let d = env_spec.observation_space.dim();
        let mut policy = network(d, n_actions, Init::sb3_policy(), &config, &mut rng)?;
        let mut value = match config.baseline {
            true => Some(network(d, 1, Init::sb3_value(), &config, &mut rng)?),
            false => None,
        };
        for net in std::iter::once(&mut policy).chain(value.as_mut()) {
            net.set_precision(config.precision).map_err(|reason| {
                hyper::precision_unavailable("reinforce", config.precision, &reason)
            })?;
        }
        let adam = |params: usize| {
            Adam::new(
                params,
                AdamConfig {
                    learning_rate: config.learning_rate.initial() as f32,
                    ..AdamConfig::default()
                },
            )
        };
        let rows = n * limit;
        let scratch = Scratch {
            act_obs: vec![0.0; n * d],
            active: Vec::with_capacity(n),
            act_cache: MlpCache::new(&policy, n),
            row_log_probs: vec![0.0; n_actions],
            batch: RolloutBatch::with_capacity(rows, d, 1),
            policy_cache: MlpCache::new(&policy, rows),
            value_cache: value.as_ref().map(|v| MlpCache::new(v, rows)),
            pg: PgScratch::new(rows, n_actions),
            d_value: vec![0.0; rows],
        };
        let trajectories = (0..n)
            .map(|_| Trajectory {
                observations: Vec::with_capacity(limit * d),
                actions: Vec::with_capacity(limit),
                rewards: Vec::with_capacity(limit),
                obs: vec![0.0; d],
                done: true,
            })
            .collect();
        Ok(Self {
            policy_opt: adam(policy.num_params()),
            value: value.map(|v| {
                let opt = adam(v.num_params());
                (v, opt)
            }),
            policy,
            envs,
            trajectories,
            env_spec,
            n_actions,
            rng,
            progress: Progress {
                total_steps: 0,
                n_updates: 0,
                log: EpisodeLog::default(),
            },
            scratch,
            pending: Vec::with_capacity(n),
            config,
            spec,
        })
    }

    /// The resolved configuration.
    pub fn config(&self) -> &ReinforceConfig {
        &self.config
    }

    fn obs_dim(&self) -> usize {
        self.env_spec.observation_space.dim()
    }

    // --- the episodes -------------------------------------------------------------------------

    /// One whole episode on every copy, side by side: a batched forward pass over the copies
    /// still playing, one sampled action each. Finished episodes go to `self.pending`.
    fn play_episodes(&mut self, interrupt: &Interrupt) -> Result<(), LearnError> {
        let (d, n_actions) = (self.obs_dim(), self.n_actions);
        let Self {
            envs,
            trajectories,
            policy,
            rng,
            progress,
            scratch: s,
            pending,
            ..
        } = self;
        for (env, t) in envs.iter_mut().zip(trajectories.iter_mut()) {
            let obs = env.reset(Some(rng.next_u64()), &ResetOptions::default())?;
            t.obs.copy_from_slice(obs);
            t.observations.clear();
            t.actions.clear();
            t.rewards.clear();
            t.done = false;
        }
        loop {
            s.active.clear();
            s.active
                .extend((0..trajectories.len()).filter(|&e| !trajectories[e].done));
            if s.active.is_empty() {
                return Ok(());
            }
            interrupt.check()?;
            for (k, &e) in s.active.iter().enumerate() {
                s.act_obs[k * d..(k + 1) * d].copy_from_slice(&trajectories[e].obs);
            }
            // Algorithm: a ~ Categorical(softmax(logits(s))) for every copy still playing.
            let logits = policy.forward(&mut s.act_cache, &s.act_obs, s.active.len());
            for (k, &e) in s.active.iter().enumerate() {
                categorical::log_softmax(
                    &logits[k * n_actions..(k + 1) * n_actions],
                    &mut s.row_log_probs,
                );
                let a = categorical::sample(&s.row_log_probs, rng) as f32;
                let t = &mut trajectories[e];
                t.observations.extend_from_slice(&t.obs);
                t.actions.push(a);
                let step = envs[e].step(&[a])?;
                t.rewards.push(step.reward);
                t.obs.copy_from_slice(step.observation);
                progress.total_steps += 1;
                if step.done() {
                    t.done = true;
                    let ret = t.rewards.iter().sum();
                    let len = t.rewards.len() as u32;
                    pending.push(progress.log.finish(progress.total_steps, ret, len, None));
                }
            }
        }
    }

    // --- the update ---------------------------------------------------------------------------

    /// One gradient step on the episodes just played.
    fn update(&mut self) -> Result<UpdateStats, LearnError> {
        let c = &self.config;
        let d = self.obs_dim();
        let progress = self.progress.total_steps as f64 / self.spec.total_steps.max(1) as f64;
        let lr = c.learning_rate.value(progress);
        let step = self.progress.total_steps;
        let s = &mut self.scratch;
        // Algorithm: G_t = r_t + gamma G_{t+1} backwards through each episode (equation 6.17).
        let mut row = 0;
        for t in &self.trajectories {
            let len = t.actions.len();
            s.batch.observations[row * d..(row + len) * d].copy_from_slice(&t.observations);
            s.batch.actions[row..row + len].copy_from_slice(&t.actions);
            let mut g = 0.0f64;
            for i in (0..len).rev() {
                g = t.rewards[i] + c.gamma * g;
                s.batch.returns[row + i] = g as f32;
            }
            row += len;
        }
        let b = row;
        s.batch.len = b;
        // The baseline's loss first: its forward pass leaves V(s) in the cache for A = G - V.
        let value_loss = match (&mut self.value, &mut s.value_cache) {
            (Some((value, _)), Some(cache)) => {
                let loss = value_loss_backward(
                    value,
                    cache,
                    &s.batch,
                    None,
                    c.vf_coef as f32,
                    &mut s.d_value,
                );
                s.batch.old_values[..b].copy_from_slice(&cache.output()[..b]);
                Some(finite("value_loss", loss, step)?)
            }
            _ => {
                s.batch.old_values[..b].fill(0.0);
                None
            }
        };
        for i in 0..b {
            s.batch.advantages[i] = s.batch.returns[i] - s.batch.old_values[i];
        }
        if c.normalize_advantage && b > 1 {
            normalize(&mut s.batch.advantages[..b]);
        }
        let pg = categorical::policy_gradient_backward(
            &mut self.policy,
            &mut s.policy_cache,
            &s.batch,
            self.n_actions,
            c.ent_coef as f32,
            &mut s.pg,
        );
        finite("policy_loss", pg.policy_loss, step)?;
        // Clipped jointly, as one optimiser over both networks would clip them.
        let policy = &mut self.policy;
        let grad_norm = match (&mut self.value, c.max_grad_norm) {
            (Some((value, _)), Some(max)) => {
                clip_grad_norm_many(&mut [policy.grads_mut(), value.grads_mut()], max as f32)
            }
            (None, Some(max)) => clip_grad_norm_many(&mut [policy.grads_mut()], max as f32),
            (Some((value, _)), None) => grad_norm(&[policy.grads(), value.grads()]),
            (None, None) => grad_norm(&[policy.grads()]),
        };
        let grad_norm = finite("grad_norm", f64::from(grad_norm), step)?;
        self.policy_opt.set_learning_rate(lr as f32);
        self.policy_opt.step_mlp(&mut self.policy);
        if let Some((value, opt)) = &mut self.value {
            opt.set_learning_rate(lr as f32);
            opt.step_mlp(value);
        }
        self.progress.n_updates += 1;
        Ok(UpdateStats {
            pg: Some(pg),
            value_loss,
            grad_norm,
            learning_rate: lr,
            transitions: b,
        })
    }
}

// --- the Learner interface -------------------------------------------------------------------

impl Learner for Reinforce {
    fn spec(&self) -> &LearnerSpec {
        &self.spec
    }

    fn config_json(&self) -> serde_json::Value {
        serde_json::to_value(&self.config).unwrap_or_default()
    }

    fn total_steps(&self) -> u64 {
        self.progress.total_steps
    }

    fn episodes(&self) -> u64 {
        self.progress.log.episodes
    }

    /// `n_envs` whole episodes and one update on them; the episodes are reported afterwards,
    /// carrying that update's statistics.
    fn step_interruptible(
        &mut self,
        sink: &mut dyn MetricsSink,
        interrupt: &Interrupt,
    ) -> Result<(), LearnError> {
        let started = Instant::now();
        let steps_before = self.progress.total_steps;
        self.pending.clear();
        self.play_episodes(interrupt)?;
        interrupt.check()?;
        let stats = self.update()?.to_map();
        let seconds = started.elapsed().as_secs_f64().max(1e-9);
        let sps = (self.progress.total_steps - steps_before) as f64 / seconds;
        for mut metrics in self.pending.drain(..) {
            metrics.steps_per_sec = sps;
            metrics.losses = stats.clone();
            sink.episode(&metrics);
        }
        Ok(())
    }

    fn evaluate_interruptible(
        &self,
        episodes: u32,
        seed: u64,
        interrupt: &Interrupt,
    ) -> Result<EvalMetrics, LearnError> {
        let policy = self.policy.f32_copy();
        let mut cache = MlpCache::new(&policy, 1);
        super::off_policy::evaluate(
            &self.spec,
            self.total_steps(),
            episodes,
            seed,
            None,
            interrupt,
            |obs, action| {
                action[0] = categorical::argmax(policy.forward(&mut cache, obs, 1)) as f32
            },
        )
    }

    fn act(&self, observation: &[f32], deterministic: bool) -> Result<Vec<f32>, LearnError> {
        let mut rng = LearnRng::seed_from_u64(rand::random());
        self.policy().act(observation, deterministic, &mut rng)
    }

    fn policy(&self) -> Policy {
        Policy {
            algo: self.spec.algo,
            env_id: self.spec.env_id.clone(),
            head: PolicyHead::Categorical,
            net: self.policy.f32_copy(),
            obs_dim: self.obs_dim(),
            action_space: self.env_spec.action_space.clone(),
            normalizer: None,
        }
    }

    /// Networks, optimisers, generator and counters. Between units no episode is in progress,
    /// and the next ones start from seeds the generator draws, so no environment state is kept.
    fn save(&self) -> Result<Vec<u8>, LearnError> {
        let mut w = CheckpointWriter::new();
        w.meta("spec", &self.spec)?;
        w.meta("config", &self.config)?;
        w.f32("policy.params", self.policy.params());
        self.policy_opt.save(&mut w, "policy_opt")?;
        if let Some((value, opt)) = &self.value {
            w.f32("value.params", value.params());
            opt.save(&mut w, "value_opt")?;
        }
        w.meta("rng", &self.rng)?;
        w.meta("progress", &self.progress)?;
        Ok(w.into_bytes()?)
    }

    fn update_hyperparams(&mut self, changes: &HyperParams) -> Result<Vec<Change>, LearnError> {
        let r = hyper::retune(
            &self.spec.env_id,
            &self.spec.hyperparams,
            &self.config,
            changes,
        )?;
        self.config = r.config;
        self.spec.hyperparams = r.overrides;
        Ok(r.changes)
    }

    fn set_total_steps(&mut self, total_steps: u64) {
        self.spec.total_steps = total_steps;
    }
}

// --- checkpointing ---------------------------------------------------------------------------

impl Reinforce {
    /// Rebuilds a learner from a checkpoint written by [`Learner::save`].
    pub fn restore(spec: LearnerSpec, c: &Checkpoint) -> Result<Self, LearnError> {
        let config: ReinforceConfig = c.meta("config")?;
        let mut learner = Self::with_config(spec, config)?;
        learner.load_networks(c)?;
        learner.rng = c.meta("rng")?;
        learner.progress = c.meta("progress")?;
        Ok(learner)
    }

    /// Takes the networks, their optimiser states and the step, episode and update counts of
    /// checkpoint `c` into this fresh learner (a job started from another's checkpoint).
    pub fn inherit(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        self.load_networks(c)?;
        let source: Progress = c.meta("progress")?;
        self.progress.total_steps = source.total_steps;
        self.progress.n_updates = source.n_updates;
        self.progress.log.episodes = source.log.episodes;
        Ok(())
    }

    fn load_networks(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        c.f32_into("policy.params", &mut self.policy.params_mut())?;
        self.policy_opt = Adam::load(c, "policy_opt")?;
        let mut check = vec![(self.policy_opt.num_params(), self.policy.num_params())];
        if let Some((value, opt)) = &mut self.value {
            c.f32_into("value.params", &mut value.params_mut())?;
            *opt = Adam::load(c, "value_opt")?;
            check.push((opt.num_params(), value.num_params()));
        }
        for (opt, n) in check {
            if opt != n {
                return Err(LearnError::bad_checkpoint(format!(
                    "optimiser state for {opt} parameters, the network has {n}"
                )));
            }
        }
        Ok(())
    }
}

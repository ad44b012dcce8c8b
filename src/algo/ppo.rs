//! PPO: Proximal Policy Optimization (Schulman, Wolski, Dhariwal, Radford and Klimov, 2017,
//! "Proximal Policy Optimization Algorithms"), as Stable-Baselines3's `PPO` with `MlpPolicy`.
//!
//! A Gaussian policy with a state-independent log standard deviation and a separate value
//! network (both `[64, 64]` tanh, orthogonally initialised as SB3 does) collect `n_steps` steps
//! from each of `n_envs` vectorised environments. GAE(lambda) turns the rollout into advantages
//! and returns (see [`crate::buffer::RolloutBuffer`], which also bootstraps time-limit
//! truncations from the final observation's value); then `n_epochs` passes over shuffled
//! minibatches minimise
//!
//! `L = L_policy - ent_coef * H + vf_coef * MSE(returns, V)`,
//!
//! with `L_policy` either the clipped surrogate `-mean(min(r A, clip(r, 1 - eps, 1 + eps) A))`
//! (the default) or the paper's adaptive KL penalty `-mean(r A) + beta * KL` (set `kl_target`),
//! the value prediction optionally clipped around its rollout value (SB3's `clip_range_vf`),
//! the gradient of all three networks' parameters clipped to `max_grad_norm` jointly, one Adam
//! (eps 1e-5) step per minibatch. `r = pi(a|s) / pi_old(a|s)`, with log-probabilities summed
//! over action dimensions, and advantages normalised per minibatch as SB3 does. With
//! `target_kl`, the update stops at the first minibatch whose approximate KL exceeds
//! `1.5 * target_kl`, without applying it (SB3's early stopping).
//!
//! Actions live in the policy's space `[-1, 1]` as for every dojo learner: the Gaussian's sample
//! is stored unclipped (its log-probability is what the ratio needs) and clipped to `[-1, 1]`
//! only for the environment, as SB3 clips to the box rather than squashing. (SB3's policy acts in
//! the environment's units, so its unit initial std is a std of one torque unit on Pendulum; here
//! it is one half-range.)
//!
//! Reading order: config, the learner's state, one unit of training (`step` = one rollout and
//! its epochs: `collect_rollout`, then `update`), the two losses, checkpointing.

use std::collections::{BTreeMap, VecDeque};
use std::time::Instant;

use dojo_envs::{BoxSpace, EnvSpec, VecEnv, make_vec};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::buffer::{RolloutBatch, RolloutBuffer, RolloutStep};
use crate::nn::{
    Activation, Adam, AdamConfig, Init, Mlp, MlpCache, NnError, Precision, clip_grad_norm_many,
};

use super::hyper::{self, Change, Config, HyperParams, Schedule, Validator};
use super::metrics::{EpisodeMetrics, EvalMetrics, MetricsSink};
use super::noise::{LearnRng, standard_normal};
use super::off_policy::{self, finite};
use super::on_policy::{hex_decode, hex_encode};
use super::policy::{
    MAX_HIDDEN_LAYERS, MAX_WIDTH, Policy, PolicyHead, forward_flops, sizes, trained_bytes,
    unscale_action,
};
use super::{Interrupt, LearnError, Learner, LearnerSpec};
use crate::checkpoint::{Checkpoint, CheckpointWriter};

// --- configuration ---------------------------------------------------------------------------

/// Hidden-layer activation of policy and value networks (SB3's `activation_fn`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActivationFn {
    /// `nn.Tanh`, SB3's default for PPO.
    Tanh,
    /// `nn.ReLU`.
    Relu,
}

impl ActivationFn {
    /// The layers' activation (A2C and REINFORCE share this option).
    pub(crate) fn nn(self) -> Activation {
        match self {
            ActivationFn::Tanh => Activation::Tanh,
            ActivationFn::Relu => Activation::Relu,
        }
    }
}

/// PPO hyperparameters, named and defaulted as Stable-Baselines3's `PPO` (and its `MlpPolicy`'s
/// `policy_kwargs`), plus the adaptive-KL variant of the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PpoConfig {
    /// Adam step size; a number or `"lin_<start>"` (decays to 0 over the run), start in
    /// [1e-8, 1]. Default 3e-4.
    pub learning_rate: Schedule,
    /// Steps per environment copy in each rollout, in [1, 1e6]; a rollout is
    /// `n_steps * n_envs` transitions (at most 1e7). Default 2048.
    pub n_steps: usize,
    /// Minibatch size in [1, 65536] (at least 2 with `normalize_advantage`); the last minibatch
    /// of an epoch takes the remainder, as in SB3. Default 64.
    pub batch_size: usize,
    /// Passes over each rollout, in [1, 1000]. Default 10.
    pub n_epochs: u32,
    /// Discount factor, in [0, 1]. Default 0.99.
    pub gamma: f64,
    /// GAE's lambda, in [0, 1]: 0 is the one-step TD error, 1 the Monte-Carlo return. Default 0.95.
    pub gae_lambda: f64,
    /// Clip range eps of the probability ratio; a number or `"lin_<start>"`, start in
    /// [1e-6, 10]. Default 0.2. Unused with `kl_target`.
    pub clip_range: Schedule,
    /// Normalise advantages per minibatch (mean 0, unbiased std 1). Default true.
    pub normalize_advantage: bool,
    /// Entropy bonus coefficient, in [0, 10]. Default 0.
    pub ent_coef: f64,
    /// Value loss coefficient, in [0, 100]. Default 0.5.
    pub vf_coef: f64,
    /// Clip of the value prediction's change from its rollout value, in the returns' units; a
    /// number or `"lin_<start>"`, start in [1e-6, 1e6]; null (the default) leaves the value loss
    /// unclipped.
    pub clip_range_vf: Option<Schedule>,
    /// Largest joint gradient norm of policy, log-std and value parameters, in [1e-8, 1e6].
    /// Default 0.5.
    pub max_grad_norm: f64,
    /// Target KL of the adaptive-KL-penalty objective (the paper's d_targ, e.g. 0.01), in
    /// [1e-8, 10]; null (the default) uses the clipped objective. Not `target_kl`.
    pub kl_target: Option<f64>,
    /// SB3's early stopping, in [1e-8, 10]: the first minibatch whose approximate KL from the
    /// rollout's policy exceeds `1.5 * target_kl` is not applied, and the update of that
    /// rollout ends there. Null (the default) runs every epoch.
    #[serde(default)]
    pub target_kl: Option<f64>,
    /// Initial KL penalty coefficient beta, in [1e-8, 1e6], halved after an update whose KL is
    /// below `kl_target / 1.5` and doubled when above `1.5 * kl_target`. Default 1.
    pub kl_beta: f64,
    /// Vectorised environment copies (zoo's `n_envs`), in [1, 1024]. Default 1.
    pub n_envs: usize,
    /// Hidden widths of the policy and of the value network, each in [1, 4096] (SB3:
    /// `dict(pi=[64, 64], vf=[64, 64])`). Default [64, 64].
    pub net_arch: Vec<usize>,
    /// Hidden activation, "tanh" or "relu". Default "tanh".
    pub activation_fn: ActivationFn,
    /// Initial log standard deviation of the policy, in [-20, 5], in units of the scaled
    /// action space [-1, 1]. Default 0.
    pub log_std_init: f64,
    /// SB3's orthogonal initialisation (gain sqrt(2) hidden, 0.01 policy output, 1 value
    /// output, zero biases); false uses PyTorch's default. Default true.
    pub ortho_init: bool,
    /// Threads for each matrix product, in [1, 64]; 1 keeps a job on one core. Default 1.
    pub threads: usize,
    /// Arithmetic of the matrix products: "f32", "bf16" (bf16 operands and f32 accumulation
    /// on the AMX tiles, for layers at least 16 wide on both sides) or "auto" (bf16 where the
    /// CPU has AMX-BF16). Resolved when the run starts; the checkpoint keeps the resolved
    /// value; a field missing from an older checkpoint reads as "f32". Default "auto".
    #[serde(default)]
    pub precision: Precision,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            learning_rate: Schedule::Constant(3e-4),
            n_steps: 2048,
            batch_size: 64,
            n_epochs: 10,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_range: Schedule::Constant(0.2),
            normalize_advantage: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            clip_range_vf: None,
            max_grad_norm: 0.5,
            kl_target: None,
            target_kl: None,
            kl_beta: 1.0,
            n_envs: 1,
            net_arch: vec![64, 64],
            activation_fn: ActivationFn::Tanh,
            log_std_init: 0.0,
            ortho_init: true,
            threads: 1,
            precision: Precision::Auto,
        }
    }
}

/// What a running PPO job may change (UpdateJob): the step size or its schedule, the clip
/// range or its schedule, the entropy coefficient, the early-stopping KL and the epochs per
/// rollout.
pub const CHANGEABLE: &[&str] = &[
    "learning_rate",
    "clip_range",
    "ent_coef",
    "target_kl",
    "n_epochs",
];

impl Config for PpoConfig {
    const ALGO: &'static str = "ppo";
    const CHANGEABLE: &'static [&'static str] = CHANGEABLE;
    // The activation does not shape the weights, but weights trained through one mean
    // nothing through another.
    const SHAPING: &'static [&'static str] = &["net_arch", "activation_fn"];

    /// rl-baselines3-zoo's PPO settings. The zoo's Pendulum entry also sets `use_sde`, which
    /// dojo does not implement; CartPole's is the discrete CartPole-v1 entry, used here for the
    /// continuous-force variant.
    fn preset(env_id: &str) -> HyperParams {
        use serde_json::json;
        match env_id {
            "Pendulum-v1" => hyper::params([
                ("n_envs", json!(4)),
                ("n_steps", json!(1024)),
                ("gae_lambda", json!(0.95)),
                ("gamma", json!(0.9)),
                ("n_epochs", json!(10)),
                ("ent_coef", json!(0.0)),
                ("learning_rate", json!(1e-3)),
                ("clip_range", json!(0.2)),
            ]),
            "LunarLanderContinuous-v3" => hyper::params([
                ("n_envs", json!(16)),
                ("n_steps", json!(1024)),
                ("batch_size", json!(64)),
                ("gae_lambda", json!(0.98)),
                ("gamma", json!(0.999)),
                ("n_epochs", json!(4)),
                ("ent_coef", json!(0.01)),
            ]),
            "CartPole-v1" => hyper::params([
                ("n_envs", json!(8)),
                ("n_steps", json!(32)),
                ("batch_size", json!(256)),
                ("gae_lambda", json!(0.8)),
                ("gamma", json!(0.98)),
                ("n_epochs", json!(20)),
                ("ent_coef", json!(0.0)),
                ("learning_rate", json!("lin_1e-3")),
                ("clip_range", json!("lin_0.2")),
            ]),
            _ => HyperParams::new(),
        }
    }

    fn visit(&self, v: &mut Validator<'_>) {
        v.schedule("learning_rate", self.learning_rate, 1e-8, 1.0);
        v.whole("n_steps", self.n_steps, 1, 1_000_000);
        v.whole("batch_size", self.batch_size, 1, 65_536);
        v.whole("n_epochs", self.n_epochs, 1, 1000);
        v.number("gamma", self.gamma, 0.0, 1.0);
        v.number("gae_lambda", self.gae_lambda, 0.0, 1.0);
        v.schedule("clip_range", self.clip_range, 1e-6, 10.0);
        v.flag("normalize_advantage");
        v.number("ent_coef", self.ent_coef, 0.0, 10.0);
        v.number("vf_coef", self.vf_coef, 0.0, 100.0);
        v.optional_schedule("clip_range_vf", self.clip_range_vf, 1e-6, 1e6);
        v.number("max_grad_norm", self.max_grad_norm, 1e-8, 1e6);
        v.optional_number("kl_target", self.kl_target, 1e-8, 10.0);
        v.optional_number("target_kl", self.target_kl, 1e-8, 10.0);
        v.number("kl_beta", self.kl_beta, 1e-8, 1e6);
        v.whole("n_envs", self.n_envs, 1, 1024);
        v.widths("net_arch", &self.net_arch, 1, MAX_WIDTH, MAX_HIDDEN_LAYERS);
        v.one_of("activation_fn", &["tanh", "relu"]);
        v.number("log_std_init", self.log_std_init, -20.0, 5.0);
        v.flag("ortho_init");
        v.whole("threads", self.threads, 1, 64);
        v.one_of("precision", &["f32", "bf16", "auto"]);
        // Rules over several fields, after each field's own range (which may have failed, so
        // the product must not overflow).
        let rollout = self.n_steps.saturating_mul(self.n_envs);
        v.rule("n_steps", rollout <= 10_000_000, self.n_steps, || {
            "n_steps * n_envs of at most 10,000,000 transitions".to_owned()
        });
        // A one-row minibatch has no standard deviation to normalise by (SB3 asserts the same).
        let normalizable = !self.normalize_advantage || (self.batch_size >= 2 && rollout >= 2);
        v.rule("batch_size", normalizable, self.batch_size, || {
            "at least 2, with n_steps * n_envs at least 2, when normalize_advantage is true"
                .to_owned()
        });
    }

    fn precision_mut(&mut self) -> &mut Precision {
        &mut self.precision
    }
}

/// The policy's mean network obs -> action mean (SB3's `mlp_extractor.policy_net` followed by
/// `action_net`); the log standard deviation is a separate state-independent vector.
pub fn policy_network(
    obs: usize,
    act: usize,
    config: &PpoConfig,
    rng: &mut LearnRng,
) -> Result<Mlp, NnError> {
    let init = if config.ortho_init {
        Init::sb3_policy()
    } else {
        Init::TorchDefault
    };
    Mlp::new(
        &sizes(obs, &config.net_arch, act),
        config.activation_fn.nn(),
        Activation::Identity,
        init,
        rng,
    )
}

/// The value network obs -> V(s) (SB3's `mlp_extractor.value_net` followed by `value_net`).
pub fn value_network(obs: usize, config: &PpoConfig, rng: &mut LearnRng) -> Result<Mlp, NnError> {
    let init = if config.ortho_init {
        Init::sb3_value()
    } else {
        Init::TorchDefault
    };
    Mlp::new(
        &sizes(obs, &config.net_arch, 1),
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
    episodes: u64,
    /// Rollouts trained on so far.
    n_updates: u64,
    recent_returns: VecDeque<f64>,
    /// Best episode return so far; `None` before the first episode (JSON has no -inf).
    best_return: Option<f64>,
    /// The adaptive KL penalty coefficient (unused by the clipped objective).
    kl_beta: f64,
}

/// A PPO learner.
pub struct Ppo {
    spec: LearnerSpec,
    config: PpoConfig,
    env_spec: EnvSpec,
    /// The environment's action box (policy actions in `[-1, 1]` are scaled into it).
    action_box: BoxSpace,
    env: Box<dyn VecEnv>,
    /// Observations the next actions are chosen for, `[n_envs * obs_dim]`.
    obs: Vec<f32>,
    policy: Mlp,
    log_std: Vec<f32>,
    log_std_grad: Vec<f32>,
    value: Mlp,
    // SB3 has one Adam over all parameters; Adam is element-wise, so three states with the same
    // step count are the same optimiser.
    policy_opt: Adam,
    log_std_opt: Adam,
    value_opt: Adam,
    rng: LearnRng,
    progress: Progress,
    buffer: RolloutBuffer,
    scratch: Scratch,
    /// Episodes that ended in the current rollout, reported after its update with its statistics
    /// (cleared, not freed: it grows to the largest rollout's count once).
    pending: Vec<EpisodeMetrics>,
}

/// Preallocated buffers of the rollout and the update: neither loop allocates.
struct Scratch {
    /// Caches for acting on `n_envs` observations at once.
    act_policy_cache: MlpCache,
    act_value_cache: MlpCache,
    /// Sampled actions (unclipped) and their environment-unit form, `[n_envs * act_dim]`.
    actions: Vec<f32>,
    clipped: Vec<f32>,
    env_actions: Vec<f32>,
    /// Per copy: V(s), log pi(a|s), V(final observation).
    values: Vec<f32>,
    log_probs: Vec<f32>,
    final_values: Vec<f32>,
    /// Caches and gradients for one minibatch.
    policy_cache: MlpCache,
    value_cache: MlpCache,
    batch: RolloutBatch,
    d_mean: Vec<f32>,
    d_value: Vec<f32>,
}

/// Means of one update's per-minibatch statistics (SB3's `train/...` values).
#[derive(Debug, Clone, Copy, Default)]
struct UpdateStats {
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    approx_kl: f64,
    clip_fraction: f64,
    loss: f64,
    explained_variance: Option<f64>,
    learning_rate: f64,
    clip_range: Option<f64>,
    kl_beta: Option<f64>,
    std: f64,
    /// Epochs begun (fewer than `n_epochs` when `target_kl` stopped the update).
    epochs: u32,
}

impl UpdateStats {
    /// CleanRL-style keys, attached to every episode that ended in the rollout.
    fn to_map(self) -> BTreeMap<String, f64> {
        let mut m = BTreeMap::new();
        let mut put = |k: &str, v: f64| {
            m.insert(k.to_owned(), v);
        };
        put("losses/policy_loss", self.policy_loss);
        put("losses/value_loss", self.value_loss);
        put("losses/entropy", self.entropy);
        put("losses/approx_kl", self.approx_kl);
        put("losses/clipfrac", self.clip_fraction);
        put("losses/loss", self.loss);
        put("losses/std", self.std);
        put("charts/learning_rate", self.learning_rate);
        if let Some(ev) = self.explained_variance {
            put("losses/explained_variance", ev);
        }
        if let Some(c) = self.clip_range {
            put("charts/clip_range", c);
        }
        if let Some(b) = self.kl_beta {
            put("losses/kl_beta", b);
        }
        put("losses/epochs", f64::from(self.epochs));
        m
    }
}

impl Ppo {
    /// A fresh learner from `spec`, resolving PPO's defaults and presets.
    pub fn new(spec: LearnerSpec) -> Result<Self, LearnError> {
        let config: PpoConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
        Self::with_config(spec, config)
    }

    /// Bytes the networks, optimisers and work buffers of a learner with `config` take, for
    /// `d`-dimensional observations and `a`-dimensional actions (the rollout buffer aside).
    pub fn model_bytes(config: &PpoConfig, d: usize, a: usize) -> u64 {
        let arch = &config.net_arch;
        let (n, b) = (
            config.n_envs,
            config.batch_size.min(config.n_steps * config.n_envs),
        );
        let (policy, value, p) = (sizes(d, arch, a), sizes(d, arch, 1), config.precision);
        trained_bytes(&policy, p)
            + trained_bytes(&value, p)
            + MlpCache::bytes_for(&policy, n, p)
            + MlpCache::bytes_for(&value, n, p)
            + MlpCache::bytes_for(&policy, b, p)
            + MlpCache::bytes_for(&value, b, p)
            + 4 * (b * (2 * d + 4 * a + 8) + n * (3 * a + 3)) as u64
    }

    /// Multiply-add FLOPs of the largest indivisible piece of a unit: a minibatch step
    /// (forward and backward of the policy and value networks), or a rollout step on all
    /// `n_envs` copies if that is larger.
    pub fn update_flops(config: &PpoConfig, d: usize, a: usize) -> f64 {
        let arch = &config.net_arch;
        let b = config.batch_size.min(config.n_steps * config.n_envs);
        let per_row = forward_flops(&sizes(d, arch, a), 1) + forward_flops(&sizes(d, arch, 1), 1);
        per_row * (3 * b).max(2 * config.n_envs) as f64
    }

    fn with_config(spec: LearnerSpec, config: PpoConfig) -> Result<Self, LearnError> {
        let mut rng = LearnRng::seed_from_u64(spec.seed);
        let n = config.n_envs;
        let mut env = make_vec(&spec.env_id, &spec.env_params, n)?;
        let env_spec = env.spec().clone();
        let action_box = super::box_actions(spec.algo, &env_spec)?;
        let (d, a) = (
            env_spec.observation_space.dim(),
            env_spec.action_space.dim(),
        );
        let mut policy = policy_network(d, a, &config, &mut rng)?;
        let mut value = value_network(d, &config, &mut rng)?;
        for net in [&mut policy, &mut value] {
            net.set_threads(config.threads);
            net.set_precision(config.precision)
                .map_err(|reason| hyper::precision_unavailable("ppo", config.precision, &reason))?;
        }
        // Copy i is seeded with seed + i, as SB3's VecEnv.seed does.
        let obs = env.reset(Some(spec.seed))?.to_vec();
        let adam = |params: usize| {
            Adam::new(
                params,
                AdamConfig {
                    learning_rate: config.learning_rate.initial() as f32,
                    eps: 1e-5,
                    ..AdamConfig::default()
                },
            )
        };
        let b = config.batch_size.min(config.n_steps * n);
        let scratch = Scratch {
            act_policy_cache: MlpCache::new(&policy, n),
            act_value_cache: MlpCache::new(&value, n),
            actions: vec![0.0; n * a],
            clipped: vec![0.0; n * a],
            env_actions: vec![0.0; n * a],
            values: vec![0.0; n],
            log_probs: vec![0.0; n],
            final_values: vec![0.0; n],
            policy_cache: MlpCache::new(&policy, b),
            value_cache: MlpCache::new(&value, b),
            batch: RolloutBatch::with_capacity(b, d, a),
            d_mean: vec![0.0; b * a],
            d_value: vec![0.0; b],
        };
        Ok(Self {
            buffer: RolloutBuffer::new(
                config.n_steps,
                n,
                d,
                a,
                config.gamma as f32,
                config.gae_lambda as f32,
            ),
            policy_opt: adam(policy.num_params()),
            log_std_opt: adam(a),
            value_opt: adam(value.num_params()),
            log_std: vec![config.log_std_init as f32; a],
            log_std_grad: vec![0.0; a],
            policy,
            value,
            obs,
            env,
            env_spec,
            action_box,
            rng,
            progress: Progress {
                total_steps: 0,
                episodes: 0,
                n_updates: 0,
                recent_returns: VecDeque::with_capacity(100),
                best_return: None,
                kl_beta: config.kl_beta,
            },
            scratch,
            pending: Vec::with_capacity(4 * n),
            config,
            spec,
        })
    }

    /// The resolved configuration.
    pub fn config(&self) -> &PpoConfig {
        &self.config
    }

    /// The policy's current log standard deviation, one per action dimension.
    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// The current adaptive KL penalty coefficient (meaningful with `kl_target`).
    pub fn kl_beta(&self) -> f64 {
        self.progress.kl_beta
    }

    fn obs_dim(&self) -> usize {
        self.env_spec.observation_space.dim()
    }

    fn act_dim(&self) -> usize {
        self.env_spec.action_space.dim()
    }

    // --- rollout collection -------------------------------------------------------------------

    /// `n_steps` vectorised steps into the rollout buffer, then GAE. Finished episodes go to
    /// `self.pending`.
    fn collect_rollout(&mut self, interrupt: &Interrupt) -> Result<(), LearnError> {
        let (n, a) = (self.config.n_envs, self.act_dim());
        let Self {
            env,
            env_spec,
            action_box,
            obs,
            policy,
            log_std,
            value,
            rng,
            progress,
            buffer,
            scratch: s,
            pending,
            ..
        } = self;
        let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
        buffer.reset();
        while !buffer.is_full() {
            interrupt.check()?;
            // Algorithm: a ~ N(mu(s), std^2), log pi(a|s) summed over dimensions, V(s).
            let mean = policy.forward(&mut s.act_policy_cache, obs, n);
            for e in 0..n {
                let mut log_prob = 0.0;
                for (j, &log_std_j) in log_std.iter().enumerate() {
                    let eps = standard_normal(rng);
                    let k = e * a + j;
                    s.actions[k] = mean[k] + log_std_j.exp() * eps;
                    log_prob += -0.5 * eps * eps - log_std_j - half_log_2pi;
                    // Plumbing: SB3 clips the sample to the box for the environment only.
                    s.clipped[k] = s.actions[k].clamp(-1.0, 1.0);
                }
                s.log_probs[e] = log_prob;
            }
            let v = value.forward(&mut s.act_value_cache, obs, n);
            s.values.copy_from_slice(v);
            for (scaled, out) in s
                .clipped
                .chunks_exact(a)
                .zip(s.env_actions.chunks_exact_mut(a))
            {
                unscale_action(action_box, scaled, out);
            }
            let step = env.step(&s.env_actions)?;

            // A truncated episode is bootstrapped from V of the observation it really ended in;
            // the environment has already reset that copy.
            let any_truncated = (0..n).any(|e| step.truncated[e] && !step.terminated[e]);
            if any_truncated {
                let v = value.forward(&mut s.act_value_cache, step.final_observations, n);
                s.final_values.copy_from_slice(v);
            }
            buffer.add(RolloutStep {
                observations: obs,
                actions: &s.actions,
                rewards: step.rewards,
                terminated: step.terminated,
                truncated: step.truncated,
                final_values: &s.final_values,
                values: &s.values,
                log_probs: &s.log_probs,
            });
            obs.copy_from_slice(step.observations);

            // Plumbing: episode statistics.
            progress.total_steps += n as u64;
            for e in 0..n {
                if !step.done(e) {
                    continue;
                }
                let p = &mut *progress;
                p.episodes += 1;
                let ret = step.episode_returns[e];
                if p.recent_returns.len() == 100 {
                    p.recent_returns.pop_front();
                }
                p.recent_returns.push_back(ret);
                let best = p.best_return.map_or(ret, |b| b.max(ret));
                p.best_return = Some(best);
                let d = env_spec.observation_space.dim();
                let last = &step.final_observations[e * d..(e + 1) * d];
                let success = env_spec.goal.as_ref().map(|g| {
                    g.is_success(
                        &last[g.achieved_goal.clone()],
                        &last[g.desired_goal.clone()],
                    )
                });
                pending.push(EpisodeMetrics {
                    episode: p.episodes,
                    total_steps: p.total_steps,
                    episode_return: ret,
                    length: step.episode_lengths[e],
                    mean_100: p.recent_returns.iter().sum::<f64>() / p.recent_returns.len() as f64,
                    best_return: best,
                    success,
                    steps_per_sec: 0.0,
                    losses: BTreeMap::new(),
                });
            }
        }
        // Algorithm: bootstrap the rollout's last step from V(s_T), then GAE.
        let last_values = value.forward(&mut s.act_value_cache, obs, n);
        buffer.compute_gae(last_values);
        Ok(())
    }

    // --- the update ---------------------------------------------------------------------------

    /// `n_epochs` passes of minibatch gradient steps over the rollout just collected.
    fn update(&mut self, interrupt: &Interrupt) -> Result<UpdateStats, LearnError> {
        let c = &self.config;
        // SB3 evaluates schedules after the rollout, at the progress it reached.
        let progress = self.progress.total_steps as f64 / self.spec.total_steps.max(1) as f64;
        let lr = c.learning_rate.value(progress);
        let objective = match c.kl_target {
            None => Objective::Clip {
                clip_range: c.clip_range.value(progress) as f32,
            },
            Some(_) => Objective::KlPenalty {
                beta: self.progress.kl_beta as f32,
            },
        };
        for opt in [
            &mut self.policy_opt,
            &mut self.log_std_opt,
            &mut self.value_opt,
        ] {
            opt.set_learning_rate(lr as f32);
        }
        let (bs, ent_coef, vf_coef) = (
            c.batch_size.min(self.buffer.len()),
            c.ent_coef as f32,
            c.vf_coef as f32,
        );
        let max_grad_norm = c.max_grad_norm as f32;
        let clip_range_vf = c.clip_range_vf.map(|s| s.value(progress) as f32);
        let n_minibatches = self.buffer.num_minibatches(bs);
        let step = self.progress.total_steps;
        let s = &mut self.scratch;
        let mut sums = UpdateStats::default();
        // Minibatches seen (their statistics count even when `target_kl` stops at one, as in
        // SB3), and the KL summed over those of the last epoch.
        let (mut seen, mut epoch_kl, mut epoch_seen) = (0usize, 0.0, 0usize);
        'epochs: for _epoch in 0..c.n_epochs {
            sums.epochs += 1;
            self.buffer.shuffle(&mut self.rng);
            (epoch_kl, epoch_seen) = (0.0, 0);
            for k in 0..n_minibatches {
                interrupt.check()?;
                let b = self.buffer.minibatch(k, bs, &mut s.batch);
                if c.normalize_advantage && b > 1 {
                    normalize(&mut s.batch.advantages[..b]);
                }
                let pl = policy_loss_backward(
                    &mut self.policy,
                    &mut s.policy_cache,
                    &self.log_std,
                    &mut self.log_std_grad,
                    &s.batch,
                    objective,
                    ent_coef,
                    &mut s.d_mean,
                );
                let value_loss = value_loss_backward(
                    &mut self.value,
                    &mut s.value_cache,
                    &s.batch,
                    clip_range_vf,
                    vf_coef,
                    &mut s.d_value,
                );
                sums.policy_loss += finite("policy_loss", pl.policy_loss, step)?;
                sums.value_loss += finite("value_loss", value_loss, step)?;
                sums.entropy += pl.entropy;
                sums.approx_kl += pl.approx_kl;
                sums.clip_fraction += pl.clip_fraction;
                sums.loss += pl.loss + f64::from(vf_coef) * value_loss;
                seen += 1;
                epoch_kl += pl.approx_kl;
                epoch_seen += 1;
                if c.target_kl.is_some_and(|t| pl.approx_kl > 1.5 * t) {
                    break 'epochs;
                }
                clip_grad_norm_many(
                    &mut [
                        self.policy.grads_mut(),
                        &mut self.log_std_grad,
                        self.value.grads_mut(),
                    ],
                    max_grad_norm,
                );
                self.policy_opt.step_mlp(&mut self.policy);
                self.log_std_opt.step(&mut self.log_std, &self.log_std_grad);
                self.value_opt.step_mlp(&mut self.value);
            }
        }
        // The paper's adaptive penalty: compare the KL this update reached with the target.
        let last_epoch_kl = epoch_kl / epoch_seen.max(1) as f64;
        if let Some(target) = c.kl_target {
            let beta = &mut self.progress.kl_beta;
            if last_epoch_kl < target / 1.5 {
                *beta /= 2.0;
            } else if last_epoch_kl > target * 1.5 {
                *beta *= 2.0;
            }
        }
        self.progress.n_updates += 1;
        let count = seen.max(1) as f64;
        Ok(UpdateStats {
            policy_loss: sums.policy_loss / count,
            value_loss: sums.value_loss / count,
            entropy: sums.entropy / count,
            approx_kl: sums.approx_kl / count,
            clip_fraction: sums.clip_fraction / count,
            loss: sums.loss / count,
            explained_variance: explained_variance(self.buffer.values(), self.buffer.returns()),
            learning_rate: lr,
            clip_range: match objective {
                Objective::Clip { clip_range } => Some(f64::from(clip_range)),
                Objective::KlPenalty { .. } => None,
            },
            kl_beta: c.kl_target.map(|_| self.progress.kl_beta),
            std: self.log_std.iter().map(|l| f64::from(l.exp())).sum::<f64>()
                / self.log_std.len() as f64,
            epochs: sums.epochs,
        })
    }

    /// The policy network with the log standard deviation appended as extra outputs of zero
    /// weight and bias `log_std`: one network giving `[mean, log_std]`, for [`Policy`].
    fn policy_with_log_std(&self) -> Mlp {
        let (d, a) = (self.obs_dim(), self.act_dim());
        let mut rng = LearnRng::seed_from_u64(0);
        let mut net = Mlp::new(
            &sizes(d, &self.config.net_arch, 2 * a),
            self.config.activation_fn.nn(),
            Activation::Identity,
            Init::TorchDefault,
            &mut rng,
        )
        .expect("the same architecture as the policy, which was built");
        let last = self.policy.layers().len() - 1;
        for l in 0..last {
            let (src, dst) = (self.policy.layer_range(l), net.layer_range(l));
            net.params_mut()[dst].copy_from_slice(&self.policy.params()[src]);
        }
        let (src, dst) = (self.policy.layer_range(last), net.layer_range(last));
        let (from_layer, to_layer) = (self.policy.layers()[last], net.layers()[last]);
        let n_in = from_layer.in_features;
        let from = &self.policy.params()[src];
        let mut params = net.params_mut();
        let to = &mut params[dst];
        // The means' weights are copied, the log-std weights are zero; the biases follow.
        for i in 0..n_in {
            for j in 0..a {
                to[to_layer.weight_index(i, j)] = from[from_layer.weight_index(i, j)];
                to[to_layer.weight_index(i, a + j)] = 0.0;
            }
        }
        for j in 0..a {
            to[n_in * 2 * a + j] = from[n_in * a + j];
            to[n_in * 2 * a + a + j] = self.log_std[j];
        }
        drop(params);
        net
    }

    // --- checkpointing ------------------------------------------------------------------------

    /// Rebuilds a learner from a checkpoint written by [`Learner::save`].
    pub fn restore(spec: LearnerSpec, c: &Checkpoint) -> Result<Self, LearnError> {
        let config: PpoConfig = c.meta("config")?;
        let mut learner = Self::with_config(spec, config)?;
        learner.load_networks(c)?;
        learner.rng = c.meta("rng")?;
        learner.progress = c.meta("progress")?;
        // The environments carry on exactly where they were: physics, generators, episode
        // counters, and so the observations the next actions are chosen for.
        let env_state: String = c.meta("env_state")?;
        learner.env.load_state(&hex_decode(&env_state)?)?;
        learner.obs.copy_from_slice(learner.env.observations());
        Ok(learner)
    }

    /// Takes the networks, their optimiser states, the adaptive KL coefficient and the step,
    /// episode and update counts of checkpoint `c` into this fresh learner, for a job started
    /// from another's checkpoint ([`crate::algo::init_from`] checked that the shapes agree).
    /// The environments, generators and episode statistics are this run's own.
    pub fn inherit(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        self.load_networks(c)?;
        let source: Progress = c.meta("progress")?;
        self.progress.total_steps = source.total_steps;
        self.progress.episodes = source.episodes;
        self.progress.n_updates = source.n_updates;
        self.progress.kl_beta = source.kl_beta;
        Ok(())
    }

    /// The policy (mean network and log std), the value network and their optimiser states.
    fn load_networks(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        c.f32_into("policy.params", &mut self.policy.params_mut())?;
        c.f32_into("log_std", &mut self.log_std)?;
        c.f32_into("value.params", &mut self.value.params_mut())?;
        self.policy_opt = Adam::load(c, "policy_opt")?;
        self.log_std_opt = Adam::load(c, "log_std_opt")?;
        self.value_opt = Adam::load(c, "value_opt")?;
        for (opt, n) in [
            (&self.policy_opt, self.policy.num_params()),
            (&self.log_std_opt, self.log_std.len()),
            (&self.value_opt, self.value.num_params()),
        ] {
            if opt.num_params() != n {
                return Err(LearnError::bad_checkpoint(format!(
                    "optimiser state for {} parameters, the network has {n}",
                    opt.num_params()
                )));
            }
        }
        Ok(())
    }
}

// --- the losses ------------------------------------------------------------------------------

/// Which policy objective an update minimises.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Objective {
    /// `-mean(min(r A, clip(r, 1 - clip_range, 1 + clip_range) A))`.
    Clip {
        /// The clip range eps.
        clip_range: f32,
    },
    /// `-mean(r A) + beta * mean(KL estimate)`.
    KlPenalty {
        /// The penalty coefficient.
        beta: f32,
    },
}

/// What [`policy_loss_backward`] computed, in f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyLoss {
    /// The differentiated quantity: `policy_loss - ent_coef * entropy`.
    pub loss: f64,
    /// The surrogate objective's loss (KL penalty included for [`Objective::KlPenalty`]).
    pub policy_loss: f64,
    /// Entropy of the Gaussian (the same in every state).
    pub entropy: f64,
    /// `mean((r - 1) - log r)`, an unbiased estimate of KL(old || new) (SB3's `approx_kl`).
    pub approx_kl: f64,
    /// Fraction of rows with `|r - 1| > clip_range` (0 for the KL objective).
    pub clip_fraction: f64,
}

/// The policy loss on a minibatch whose advantages are already normalised (if they are to be):
/// forward pass of `policy`, gradients into its grads and into `log_std_grad` (both zeroed
/// first). `d_mean` is scratch of at least `[batch.len * act_dim]`.
///
/// With `z = (a - mu) / std` and `log pi = sum_j(-z_j^2 / 2 - log_std_j - log(2 pi) / 2)`:
/// `d log pi / d mu_j = z_j / std_j` and `d log pi / d log_std_j = z_j^2 - 1`; the objective
/// gives `dL / d log pi` per row (`-A r / n` on rows where the unclipped term is the minimum, 0
/// where the clip is active; `(-A r + beta (r - 1)) / n` for the KL penalty, whose estimator
/// `(r - 1) - log r` has the gradient of the true KL(old || new) in expectation). The entropy
/// `sum_j(log_std_j + (1 + log(2 pi)) / 2)` adds `-ent_coef` to each `log_std_j` gradient.
#[allow(clippy::too_many_arguments)]
pub fn policy_loss_backward(
    policy: &mut Mlp,
    cache: &mut MlpCache,
    log_std: &[f32],
    log_std_grad: &mut [f32],
    batch: &RolloutBatch,
    objective: Objective,
    ent_coef: f32,
    d_mean: &mut [f32],
) -> PolicyLoss {
    let (b, a) = (batch.len, log_std.len());
    let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    let log_std_sum: f32 = log_std.iter().sum();
    let inv_b = 1.0 / b as f32;
    let mean = policy.forward(cache, &batch.observations, b);
    log_std_grad.fill(0.0);
    let (mut surrogate, mut kl, mut clipped) = (0.0f64, 0.0f64, 0usize);
    for i in 0..b {
        let row = i * a..(i + 1) * a;
        let (actions, mu) = (&batch.actions[row.clone()], &mean[row.clone()]);
        let mut log_prob = -log_std_sum - a as f32 * half_log_2pi;
        for j in 0..a {
            let z = (actions[j] - mu[j]) * (-log_std[j]).exp();
            log_prob -= 0.5 * z * z;
        }
        let log_ratio = log_prob - batch.old_log_probs[i];
        let ratio = log_ratio.exp();
        let adv = batch.advantages[i];
        let kl_i = (ratio - 1.0) - log_ratio;
        kl += f64::from(kl_i);
        // dL / d log pi_i, with dr / d log pi = r.
        let d_log_prob = match objective {
            Objective::Clip { clip_range } => {
                let surr1 = ratio * adv;
                let surr2 = ratio.clamp(1.0 - clip_range, 1.0 + clip_range) * adv;
                surrogate -= f64::from(surr1.min(surr2));
                clipped += usize::from((ratio - 1.0).abs() > clip_range);
                // surr2 < surr1 only where the clip is active, and there it is constant in r.
                if surr1 <= surr2 {
                    -adv * ratio * inv_b
                } else {
                    0.0
                }
            }
            Objective::KlPenalty { beta } => {
                surrogate += f64::from(-ratio * adv + beta * kl_i);
                (-adv * ratio + beta * (ratio - 1.0)) * inv_b
            }
        };
        for j in 0..a {
            let inv_std = (-log_std[j]).exp();
            let z = (actions[j] - mu[j]) * inv_std;
            d_mean[i * a + j] = d_log_prob * z * inv_std;
            log_std_grad[j] += d_log_prob * (z * z - 1.0);
        }
    }
    let entropy: f64 = log_std
        .iter()
        .map(|&l| f64::from(l) + 0.5 * (1.0 + (2.0 * std::f64::consts::PI).ln()))
        .sum();
    for g in log_std_grad.iter_mut() {
        *g -= ent_coef;
    }
    policy.backward_fresh(cache, &d_mean[..b * a]);
    let policy_loss = surrogate / b as f64;
    PolicyLoss {
        loss: policy_loss - f64::from(ent_coef) * entropy,
        policy_loss,
        entropy,
        approx_kl: kl / b as f64,
        clip_fraction: clipped as f64 / b as f64,
    }
}

/// The value loss `mean((returns - V_pred)^2)` on a minibatch (returned), with the gradient of
/// `vf_coef` times it into `value`'s grads (zeroed first); `d_value` is scratch of at least
/// `[batch.len]`.
///
/// `V_pred = V(s)`, or with `clip_range_vf = Some(c)` SB3's clipped prediction
/// `old_value + clip(V(s) - old_value, -c, c)`, whose gradient is zero where the clip is active.
pub fn value_loss_backward(
    value: &mut Mlp,
    cache: &mut MlpCache,
    batch: &RolloutBatch,
    clip_range_vf: Option<f32>,
    vf_coef: f32,
    d_value: &mut [f32],
) -> f64 {
    let b = batch.len;
    let v = value.forward(cache, &batch.observations, b);
    let mut loss = 0.0f64;
    for i in 0..b {
        let (pred, passes) = match clip_range_vf {
            None => (v[i], true),
            Some(c) => {
                let old = batch.old_values[i];
                let delta = v[i] - old;
                (old + delta.clamp(-c, c), delta.abs() <= c)
            }
        };
        let err = pred - batch.returns[i];
        loss += f64::from(err * err);
        d_value[i] = if passes {
            2.0 * vf_coef * err / b as f32
        } else {
            0.0
        };
    }
    value.backward_fresh(cache, &d_value[..b]);
    loss / b as f64
}

/// `(x - mean) / (std + 1e-8)` in place, with PyTorch's unbiased std, as SB3 normalises
/// advantages.
pub fn normalize(x: &mut [f32]) {
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    let var = x
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / (n - 1.0).max(1.0);
    let (mean, scale) = (mean as f32, 1.0 / (var.sqrt() as f32 + 1e-8));
    for v in x.iter_mut() {
        *v = (*v - mean) * scale;
    }
}

/// `1 - Var(returns - values) / Var(returns)`, SB3's `explained_variance`; `None` when the
/// returns do not vary.
pub fn explained_variance(values: &[f32], returns: &[f32]) -> Option<f64> {
    let var = |it: &mut dyn Iterator<Item = f64>| {
        let xs: (f64, f64, f64) =
            it.fold((0.0, 0.0, 0.0), |(n, s, q), x| (n + 1.0, s + x, q + x * x));
        let mean = xs.1 / xs.0;
        xs.2 / xs.0 - mean * mean
    };
    let var_y = var(&mut returns.iter().map(|&r| f64::from(r)));
    let var_diff = var(&mut returns
        .iter()
        .zip(values)
        .map(|(&r, &v)| f64::from(r) - f64::from(v)));
    (var_y > 0.0).then(|| 1.0 - var_diff / var_y)
}

// --- the Learner interface -------------------------------------------------------------------

impl Learner for Ppo {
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
        self.progress.episodes
    }

    /// One rollout of `n_steps * n_envs` transitions and its `n_epochs` of updates; episodes that
    /// ended in the rollout are reported afterwards, carrying that update's statistics.
    fn step_interruptible(
        &mut self,
        sink: &mut dyn MetricsSink,
        interrupt: &Interrupt,
    ) -> Result<(), LearnError> {
        let started = Instant::now();
        let steps_before = self.progress.total_steps;
        self.pending.clear();
        self.collect_rollout(interrupt)?;
        let stats = self.update(interrupt)?.to_map();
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
        // The policy that leaves training computes in f32 (see `Mlp::f32_copy`).
        let policy = self.policy.f32_copy();
        let mut cache = MlpCache::new(&policy, 1);
        off_policy::evaluate(
            &self.spec,
            self.total_steps(),
            episodes,
            seed,
            None,
            interrupt,
            |obs, out| {
                let mean = policy.forward(&mut cache, obs, 1);
                for (o, m) in out.iter_mut().zip(mean) {
                    *o = m.clamp(-1.0, 1.0);
                }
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
            head: PolicyHead::Gaussian,
            net: self.policy_with_log_std(),
            obs_dim: self.obs_dim(),
            action_space: self.env_spec.action_space.clone(),
            // PPO here sees raw observations (the zoo's PPO presets do not normalise them).
            normalizer: None,
        }
    }

    /// Networks, optimisers, generator, counters and the vectorised environments' own state
    /// (which includes their current observations). The rollout buffer is not saved: a step always starts a new one.
    fn save(&self) -> Result<Vec<u8>, LearnError> {
        let mut w = CheckpointWriter::new();
        w.meta("spec", &self.spec)?;
        w.meta("config", &self.config)?;
        w.f32("policy.params", self.policy.params());
        w.f32("log_std", &self.log_std);
        w.f32("value.params", self.value.params());
        self.policy_opt.save(&mut w, "policy_opt")?;
        self.log_std_opt.save(&mut w, "log_std_opt")?;
        self.value_opt.save(&mut w, "value_opt")?;
        w.meta("rng", &self.rng)?;
        w.meta("progress", &self.progress)?;
        w.meta("env_state", &hex_encode(&self.env.save_state()?))?;
        Ok(w.into_bytes()?)
    }

    fn update_hyperparams(&mut self, changes: &HyperParams) -> Result<Vec<Change>, LearnError> {
        let r = hyper::retune(
            &self.spec.env_id,
            &self.spec.hyperparams,
            &self.config,
            changes,
        )?;
        // Every changeable field is read from the config when a rollout's update begins.
        self.config = r.config;
        self.spec.hyperparams = r.overrides;
        Ok(r.changes)
    }

    fn set_total_steps(&mut self, total_steps: u64) {
        self.spec.total_steps = total_steps;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// A tiny PPO Pendulum learner: rollouts of 2 x 64 steps, minibatches of 32, 3 epochs.
    fn learner() -> Ppo {
        Ppo::new(LearnerSpec {
            algo: super::super::Algo::Ppo,
            env_id: "Pendulum-v1".into(),
            env_params: Default::default(),
            hyperparams: hyper::params([
                ("net_arch", json!([16, 16])),
                ("n_envs", json!(2)),
                ("n_steps", json!(64)),
                ("batch_size", json!(32)),
                ("n_epochs", json!(3)),
                ("learning_rate", json!(1e-3)),
            ]),
            seed: 3,
            total_steps: 10_000,
        })
        .expect("build")
    }

    /// One rollout and its update, with the update's statistics.
    fn unit(l: &mut Ppo) -> UpdateStats {
        let interrupt = Interrupt::new();
        l.collect_rollout(&interrupt).expect("rollout");
        l.update(&interrupt).expect("update")
    }

    #[test]
    fn changed_settings_are_what_the_next_update_uses() {
        let mut l = learner();
        let stats = unit(&mut l);
        assert_eq!((stats.epochs, stats.clip_range), (3, Some(0.2f32 as f64)));
        let changed = l
            .update_hyperparams(&hyper::params([
                ("learning_rate", json!(1e-4)),
                ("clip_range", json!(0.05)),
                ("n_epochs", json!(1)),
                ("ent_coef", json!(0.01)),
            ]))
            .expect("update");
        assert_eq!(changed.len(), 4, "{changed:?}");
        let stats = unit(&mut l);
        assert_eq!(stats.epochs, 1);
        assert_eq!(stats.clip_range, Some(0.05f32 as f64));
        assert_eq!(stats.learning_rate, 1e-4);
        for opt in [&l.policy_opt, &l.log_std_opt, &l.value_opt] {
            assert_eq!(opt.config.learning_rate, 1e-4);
        }
        assert_eq!(l.config.ent_coef, 0.01);
    }

    #[test]
    fn a_schedule_follows_a_changed_budget_and_target_kl_can_be_set_and_cleared() {
        let mut l = learner();
        l.update_hyperparams(&hyper::params([
            ("clip_range", json!("lin_0.2")),
            ("target_kl", json!(1e-8)),
        ]))
        .expect("update");
        // 128 of 10,000 steps done after the rollout, then the budget is halved.
        l.set_total_steps(5000);
        let stats = unit(&mut l);
        assert_eq!(
            stats.clip_range,
            Some((0.2 * (1.0 - 128.0 / 5000.0)) as f32 as f64)
        );
        assert_eq!(stats.epochs, 1, "stopped early by a tiny target_kl");
        l.update_hyperparams(&hyper::params([("target_kl", json!(null))]))
            .expect("clear");
        assert_eq!(unit(&mut l).epochs, 3);
    }

    #[test]
    fn fixed_and_out_of_range_changes_are_refused() {
        let mut l = learner();
        let e = l
            .update_hyperparams(&hyper::params([("n_steps", json!(32))]))
            .expect_err("fixed")
            .to_string();
        assert!(
            e.ends_with("those that can: learning_rate, clip_range, ent_coef, target_kl, n_epochs"),
            "{e}"
        );
        let e = l
            .update_hyperparams(&hyper::params([("n_epochs", json!(0))]))
            .expect_err("range")
            .to_string();
        assert!(e.contains("allowed: a whole number from 1 to 1000"), "{e}");
        assert_eq!(l.config.n_epochs, 3);
    }
}

//! A2C: Advantage Actor-Critic (Mnih et al. 2016, "Asynchronous Methods for Deep Reinforcement
//! Learning"), as Stable-Baselines3's `A2C` with `MlpPolicy`, for discrete action spaces; and
//! A3C, the paper's asynchronous form, as `workers = N`.
//!
//! A categorical policy (softmax over the logits of a `[64, 64]` tanh network) and a separate
//! value network, orthogonally initialised as SB3 does, collect `n_steps` steps from each of
//! `n_envs` vectorised environments. The rollout buffer's GAE turns them into advantages and
//! returns (with SB3's `gae_lambda = 1`, the n-step return bootstrapped from `V` of the state
//! after the rollout; time-limit truncations bootstrap from `V` of the final observation). Then
//! one gradient step over the whole rollout minimises
//!
//! `L = -mean(A log pi(a|s)) - ent_coef * mean(H(pi(.|s))) + vf_coef * mean((R - V(s))^2)`,
//!
//! with the gradient of both networks clipped to `max_grad_norm` jointly, and applied by
//! PyTorch's RMSprop (alpha 0.99, eps `rms_prop_eps`; SB3's default) or Adam (eps 1e-5,
//! `use_rms_prop = false`). Advantages are left as they are unless `normalize_advantage`.
//!
//! **A3C (`workers > 1`).** The handbook's chapter 7.3 runs worker processes that each copy the
//! global weights, collect an episode on their own environment, compute gradients on their own
//! network and send them to the global one. Here the workers are threads within the job: each
//! owns its environment copies, generator and local networks. In one unit every worker, on its
//! own thread, takes a snapshot of the global weights (under the lock), collects one rollout and
//! computes its gradient with the snapshot, then takes the lock again and applies that gradient
//! to the global weights with the one global optimiser. Workers interleave freely within the
//! unit, so a gradient may be computed on weights another worker has since changed (the
//! staleness asynchronous methods accept); the unit ends when every worker has applied its
//! update, so a checkpoint between units sees no worker halfway and is consistent. Which worker
//! takes the lock first depends on thread timing: **with `workers > 1` runs are not
//! bit-reproducible**. With `workers = 1` (the default) no thread is started, the worker runs
//! on the caller's thread, and a unit is exactly SB3's A2C iteration: runs are reproducible
//! and resume bit for bit.
//!
//! With `normalize` (the zoo's `normalize: true`, observations only as in dojo's other
//! learners), observations are normalised with running statistics as SB3's `VecNormalize`
//! (updated with each observation as it arrives, before the policy sees it). Each worker
//! normalises with a snapshot of the global statistics taken with the weights and its own
//! observations since; its observations are folded into the global statistics when it applies
//! its update, so with one worker the statistics are exactly the per-step ones.
//!
//! Reading order: config, the learner's state, one unit (`step`: `Worker::run` = snapshot,
//! `collect_rollout`, `gradient`, apply), the loss, checkpointing.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::Instant;

use dojo_envs::{EnvSpec, VecEnv, make_vec};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::buffer::{RolloutBatch, RolloutBuffer, RolloutStep};
use crate::checkpoint::{Checkpoint, CheckpointWriter};
use crate::nn::{
    Adam, AdamConfig, Init, Mlp, MlpCache, NnError, Precision, Rmsprop, RmspropConfig,
    clip_grad_norm_many,
};

use super::categorical::{self, PgLoss, PgScratch};
use super::hyper::{self, Change, Config, HyperParams, Schedule, Validator};
use super::metrics::{EvalMetrics, MetricsSink};
use super::noise::LearnRng;
use super::normalize::ObsNormalizer;
use super::off_policy::finite;
use super::on_policy::{EpisodeLog, hex_decode, hex_encode};
use super::policy::{MAX_HIDDEN_LAYERS, MAX_WIDTH, Policy, PolicyHead, forward_flops, sizes};
use super::ppo::{ActivationFn, explained_variance, normalize, value_loss_backward};
use super::{Interrupt, LearnError, Learner, LearnerSpec};

// --- configuration ---------------------------------------------------------------------------

/// A2C hyperparameters, named and defaulted as Stable-Baselines3's `A2C` (and its `MlpPolicy`'s
/// `policy_kwargs`), plus A3C's `workers`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct A2cConfig {
    /// Optimiser step size; a number or `"lin_<start>"` (decays to 0 over the run), start in
    /// [1e-8, 1]. Default 7e-4.
    pub learning_rate: Schedule,
    /// Steps per environment copy in each rollout, in [1, 1e6]; a rollout is
    /// `n_steps * n_envs` transitions (at most 1e7) and one gradient step. Default 5.
    pub n_steps: usize,
    /// Discount factor, in [0, 1]. Default 0.99.
    pub gamma: f64,
    /// GAE's lambda, in [0, 1]; 1 (the default) gives SB3's n-step returns.
    pub gae_lambda: f64,
    /// Entropy bonus coefficient, in [0, 10]. Default 0.
    pub ent_coef: f64,
    /// Value loss coefficient, in [0, 100]. Default 0.5.
    pub vf_coef: f64,
    /// Largest joint gradient norm of policy and value parameters, in [1e-8, 1e6]. Default 0.5.
    pub max_grad_norm: f64,
    /// RMSprop's eps (added to the root of the squared-gradient average), in [1e-12, 1].
    /// Default 1e-5.
    pub rms_prop_eps: f64,
    /// RMSprop (alpha 0.99, SB3's default) when true, Adam (eps 1e-5) when false. Default true.
    pub use_rms_prop: bool,
    /// Normalise the rollout's advantages (mean 0, unbiased std 1). Default false.
    pub normalize_advantage: bool,
    /// Vectorised environment copies per worker (zoo's `n_envs`), in [1, 1024]. Default 1.
    pub n_envs: usize,
    /// Hidden widths of the policy and of the value network, each in [1, 4096] (SB3:
    /// `dict(pi=[64, 64], vf=[64, 64])`). Default [64, 64].
    pub net_arch: Vec<usize>,
    /// Hidden activation, "tanh" or "relu". Default "tanh".
    pub activation_fn: ActivationFn,
    /// SB3's orthogonal initialisation (gain sqrt(2) hidden, 0.01 policy output, 1 value
    /// output, zero biases); false uses PyTorch's default. Default true.
    pub ortho_init: bool,
    /// Normalise observations with running statistics (the zoo's `normalize`; observations
    /// only, rewards stay as they are). Default false.
    pub normalize: bool,
    /// A3C's asynchronous workers, in [1, 64]: threads that each collect rollouts on their own
    /// `n_envs` copies and apply their gradients to the shared weights. 1 (the default) is A2C,
    /// exactly reproducible; more are not bit-reproducible (thread interleaving).
    pub workers: usize,
    /// Arithmetic of the matrix products: "f32", "bf16" (bf16 operands and f32 accumulation
    /// on the AMX tiles, for layers at least 16 wide on both sides) or "auto" (bf16 where the
    /// CPU has AMX-BF16). Resolved when the run starts; the checkpoint keeps the resolved
    /// value. Default "f32": bf16 was not measured to learn as well here (DQN on the same small
    /// networks did not), and "auto" is the default only where it was (issue 14's rule).
    #[serde(default)]
    pub precision: Precision,
}

impl Default for A2cConfig {
    fn default() -> Self {
        Self {
            learning_rate: Schedule::Constant(7e-4),
            n_steps: 5,
            gamma: 0.99,
            gae_lambda: 1.0,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            rms_prop_eps: 1e-5,
            use_rms_prop: true,
            normalize_advantage: false,
            n_envs: 1,
            net_arch: vec![64, 64],
            activation_fn: ActivationFn::Tanh,
            ortho_init: true,
            normalize: false,
            workers: 1,
            precision: Precision::F32,
        }
    }
}

/// What a running A2C job may change (UpdateJob): the step size or its schedule, and the loss
/// coefficients and clip, all read when an update is applied.
pub const CHANGEABLE: &[&str] = &["learning_rate", "ent_coef", "vf_coef", "max_grad_norm"];

impl Config for A2cConfig {
    const ALGO: &'static str = "a2c";
    const CHANGEABLE: &'static [&'static str] = CHANGEABLE;
    // The optimiser's kind shapes its state, the statistics shape what the networks expect.
    const SHAPING: &'static [&'static str] =
        &["net_arch", "activation_fn", "normalize", "use_rms_prop"];

    /// rl-baselines3-zoo's `a2c.yml`; its LunarLander-v2 entry (Gymnasium's v3 since) is
    /// LunarLander-v3's here. The zoo's `normalize: true` also normalises rewards during
    /// training; dojo normalises observations only, as for its other learners.
    fn preset(env_id: &str) -> HyperParams {
        use serde_json::json;
        match env_id {
            "CartPole-v1" => hyper::params([("n_envs", json!(8)), ("ent_coef", json!(0.0))]),
            "LunarLander-v3" => hyper::params([
                ("n_envs", json!(8)),
                ("gamma", json!(0.995)),
                ("n_steps", json!(5)),
                ("learning_rate", json!("lin_0.00083")),
                ("ent_coef", json!(0.00001)),
            ]),
            "Acrobot-v1" | "MountainCar-v0" => hyper::params([
                ("normalize", json!(true)),
                ("n_envs", json!(16)),
                ("ent_coef", json!(0.0)),
            ]),
            _ => HyperParams::new(),
        }
    }

    fn visit(&self, v: &mut Validator<'_>) {
        v.schedule("learning_rate", self.learning_rate, 1e-8, 1.0);
        v.whole("n_steps", self.n_steps, 1, 1_000_000);
        v.number("gamma", self.gamma, 0.0, 1.0);
        v.number("gae_lambda", self.gae_lambda, 0.0, 1.0);
        v.number("ent_coef", self.ent_coef, 0.0, 10.0);
        v.number("vf_coef", self.vf_coef, 0.0, 100.0);
        v.number("max_grad_norm", self.max_grad_norm, 1e-8, 1e6);
        v.number("rms_prop_eps", self.rms_prop_eps, 1e-12, 1.0);
        v.flag("use_rms_prop");
        v.flag("normalize_advantage");
        v.whole("n_envs", self.n_envs, 1, 1024);
        v.widths("net_arch", &self.net_arch, 1, MAX_WIDTH, MAX_HIDDEN_LAYERS);
        v.one_of("activation_fn", &["tanh", "relu"]);
        v.flag("ortho_init");
        v.flag("normalize");
        let workers_ok = (1..=64).contains(&self.workers);
        v.rule("workers", workers_ok, self.workers, || {
            "a whole number from 1 to 64 (1 is A2C and exactly reproducible; more run A3C's \
             asynchronous worker threads, whose interleaving makes a run not bit-reproducible)"
                .to_owned()
        });
        v.one_of("precision", &["f32", "bf16", "auto"]);
        let rollout = self.n_steps.saturating_mul(self.n_envs);
        v.rule("n_steps", rollout <= 10_000_000, self.n_steps, || {
            "n_steps * n_envs of at most 10,000,000 transitions".to_owned()
        });
        // One row has no standard deviation to normalise by (SB3 would divide by NaN).
        let normalizable = !self.normalize_advantage || rollout >= 2;
        v.rule(
            "normalize_advantage",
            normalizable,
            self.normalize_advantage,
            || "false when n_steps * n_envs is 1".to_owned(),
        );
    }

    fn precision_mut(&mut self) -> &mut Precision {
        &mut self.precision
    }
}

/// The policy network obs -> logits (SB3's `mlp_extractor.policy_net` then `action_net`).
pub fn policy_network(
    obs: usize,
    n_actions: usize,
    config: &A2cConfig,
    rng: &mut LearnRng,
) -> Result<Mlp, NnError> {
    let init = if config.ortho_init {
        Init::sb3_policy()
    } else {
        Init::TorchDefault
    };
    let hidden = config.activation_fn.nn();
    let sizes = sizes(obs, &config.net_arch, n_actions);
    Mlp::new(&sizes, hidden, crate::nn::Activation::Identity, init, rng)
}

/// The value network obs -> V(s) (SB3's `mlp_extractor.value_net` then `value_net`).
pub fn value_network(obs: usize, config: &A2cConfig, rng: &mut LearnRng) -> Result<Mlp, NnError> {
    let init = if config.ortho_init {
        Init::sb3_value()
    } else {
        Init::TorchDefault
    };
    let hidden = config.activation_fn.nn();
    let sizes = sizes(obs, &config.net_arch, 1);
    Mlp::new(&sizes, hidden, crate::nn::Activation::Identity, init, rng)
}

/// The optimiser of one network: SB3's A2C takes RMSprop by default, Adam on request.
#[derive(Debug, Clone)]
pub enum Optimizer {
    /// `th.optim.RMSprop(alpha=0.99, eps=rms_prop_eps, weight_decay=0)`.
    Rmsprop(Rmsprop),
    /// `th.optim.Adam(eps=1e-5)`.
    Adam(Adam),
}

impl Optimizer {
    /// A fresh optimiser of the configured kind for `params` parameters.
    pub fn new(config: &A2cConfig, params: usize) -> Self {
        let lr = config.learning_rate.initial() as f32;
        if config.use_rms_prop {
            Optimizer::Rmsprop(Rmsprop::new(
                params,
                RmspropConfig {
                    learning_rate: lr,
                    alpha: 0.99,
                    eps: config.rms_prop_eps as f32,
                },
            ))
        } else {
            let adam = AdamConfig {
                learning_rate: lr,
                eps: 1e-5,
                ..AdamConfig::default()
            };
            Optimizer::Adam(Adam::new(params, adam))
        }
    }

    /// Bytes the state of an optimiser of the configured kind takes for `params` parameters.
    pub fn bytes_for(config: &A2cConfig, params: usize) -> u64 {
        if config.use_rms_prop {
            Rmsprop::bytes_for(params)
        } else {
            Adam::bytes_for(params)
        }
    }

    /// Sets the step size of the following steps.
    pub fn set_learning_rate(&mut self, lr: f32) {
        match self {
            Optimizer::Rmsprop(o) => o.set_learning_rate(lr),
            Optimizer::Adam(o) => o.set_learning_rate(lr),
        }
    }

    /// One update of `params` from `grads`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        match self {
            Optimizer::Rmsprop(o) => o.step(params, grads),
            Optimizer::Adam(o) => o.step(params, grads),
        }
    }

    /// Parameters the state is for.
    pub fn num_params(&self) -> usize {
        match self {
            Optimizer::Rmsprop(o) => o.num_params(),
            Optimizer::Adam(o) => o.num_params(),
        }
    }

    fn save(&self, w: &mut CheckpointWriter, name: &str) -> Result<(), LearnError> {
        match self {
            Optimizer::Rmsprop(o) => o.save(w, name)?,
            Optimizer::Adam(o) => o.save(w, name)?,
        }
        Ok(())
    }

    fn load(config: &A2cConfig, c: &Checkpoint, name: &str) -> Result<Self, LearnError> {
        Ok(if config.use_rms_prop {
            Optimizer::Rmsprop(Rmsprop::load(c, name)?)
        } else {
            Optimizer::Adam(Adam::load(c, name)?)
        })
    }
}

// --- the learner's state ---------------------------------------------------------------------

/// Counters and statistics a checkpoint must carry.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Progress {
    total_steps: u64,
    /// Gradient steps applied so far (one per worker per unit).
    n_updates: u64,
    log: EpisodeLog,
}

/// The shared weights every worker reads and updates: SB3's policy with its optimiser.
struct Global {
    policy: Mlp,
    value: Mlp,
    policy_opt: Optimizer,
    value_opt: Optimizer,
    normalizer: Option<ObsNormalizer>,
    /// Environment steps of the updates applied so far, for the learning-rate schedule.
    steps: u64,
}

/// Preallocated buffers of one worker's rollout and gradient: neither allocates.
struct Scratch {
    act_policy_cache: MlpCache,
    act_value_cache: MlpCache,
    /// Per copy: the sampled index as f32, V(s), log pi(a|s), V(final observation).
    actions: Vec<f32>,
    values: Vec<f32>,
    log_probs: Vec<f32>,
    final_values: Vec<f32>,
    /// One row of log-probabilities while sampling.
    row_log_probs: Vec<f32>,
    /// Final observations normalised, `[n_envs * obs_dim]`.
    final_obs: Vec<f32>,
    policy_cache: MlpCache,
    value_cache: MlpCache,
    batch: RolloutBatch,
    pg: PgScratch,
    d_value: Vec<f32>,
}

/// An episode that ended in a worker's rollout, reported once the unit is over.
#[derive(Debug, Clone, Copy)]
struct Finished {
    /// The worker's environment steps in this unit when it ended.
    steps: u64,
    episode_return: f64,
    length: u32,
}

/// One worker: its environment copies, generator, local networks and rollout.
struct Worker {
    env: Box<dyn VecEnv>,
    /// Raw observations the next actions are chosen for, `[n_envs * obs_dim]`.
    obs: Vec<f32>,
    /// `obs` as the networks see it (normalised with `normalizer` when normalising).
    policy_obs: Vec<f32>,
    /// Copies of the global networks, taken at the start of each rollout.
    policy: Mlp,
    value: Mlp,
    /// The global statistics at the start of the rollout, updated with this worker's
    /// observations since.
    normalizer: Option<ObsNormalizer>,
    /// Raw observations received in this rollout, to fold into the global statistics.
    seen: Vec<f32>,
    rng: LearnRng,
    buffer: RolloutBuffer,
    scratch: Scratch,
    finished: Vec<Finished>,
    /// The statistics of this unit's update.
    stats: UpdateStats,
}

/// An A2C (or A3C) learner.
pub struct A2c {
    spec: LearnerSpec,
    config: A2cConfig,
    env_spec: EnvSpec,
    n_actions: usize,
    global: Global,
    workers: Vec<Worker>,
    progress: Progress,
}

/// One update's statistics (SB3's `train/...` values).
#[derive(Debug, Clone, Copy, Default)]
struct UpdateStats {
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    loss: f64,
    grad_norm: f64,
    explained_variance: Option<f64>,
    learning_rate: f64,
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
        put("losses/loss", self.loss);
        put("losses/grad_norm", self.grad_norm);
        put("charts/learning_rate", self.learning_rate);
        if let Some(ev) = self.explained_variance {
            put("losses/explained_variance", ev);
        }
        m
    }
}

impl A2c {
    /// A fresh learner from `spec`, resolving A2C's defaults and presets.
    pub fn new(spec: LearnerSpec) -> Result<Self, LearnError> {
        let config: A2cConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
        Self::with_config(spec, config)
    }

    /// Bytes the networks, optimisers and work buffers of a learner with `config` take, for
    /// `d`-dimensional observations and `n` actions (the rollout buffers aside).
    pub fn model_bytes(config: &A2cConfig, d: usize, n: usize) -> u64 {
        let arch = &config.net_arch;
        let (e, rows, p) = (
            config.n_envs,
            config.n_steps * config.n_envs,
            config.precision,
        );
        let (policy, value) = (sizes(d, arch, n), sizes(d, arch, 1));
        let nets = Mlp::bytes_for(&policy, false, p) + Mlp::bytes_for(&value, false, p);
        let global = nets
            + Optimizer::bytes_for(config, Mlp::num_params_for(&policy))
            + Optimizer::bytes_for(config, Mlp::num_params_for(&value));
        let worker = nets
            + MlpCache::bytes_for(&policy, e, p)
            + MlpCache::bytes_for(&value, e, p)
            + MlpCache::bytes_for(&policy, rows, p)
            + MlpCache::bytes_for(&value, rows, p)
            + PgScratch::bytes_for(rows, n)
            + 4 * (rows * (d + 6) + e * (2 * d + 5 + n)) as u64;
        global + config.workers as u64 * worker
    }

    /// Multiply-add FLOPs of the largest indivisible piece of a unit: a worker's gradient over
    /// its rollout (forward and backward of both networks), times the workers, which may share
    /// one core.
    pub fn update_flops(config: &A2cConfig, d: usize, n: usize) -> f64 {
        let arch = &config.net_arch;
        let rows = config.n_steps * config.n_envs;
        let per_row = forward_flops(&sizes(d, arch, n), 1) + forward_flops(&sizes(d, arch, 1), 1);
        per_row * 3.0 * rows as f64 * config.workers as f64
    }

    fn with_config(spec: LearnerSpec, config: A2cConfig) -> Result<Self, LearnError> {
        let mut rng = LearnRng::seed_from_u64(spec.seed);
        let n = config.n_envs;
        let env_spec = dojo_envs::spec(&spec.env_id, &spec.env_params)?;
        let n_actions = super::discrete_actions(super::Algo::A2c, &env_spec)?;
        let d = env_spec.observation_space.dim();
        let mut policy = policy_network(d, n_actions, &config, &mut rng)?;
        let mut value = value_network(d, &config, &mut rng)?;
        for net in [&mut policy, &mut value] {
            net.set_precision(config.precision)
                .map_err(|reason| hyper::precision_unavailable("a2c", config.precision, &reason))?;
        }
        let mut global = Global {
            policy_opt: Optimizer::new(&config, policy.num_params()),
            value_opt: Optimizer::new(&config, value.num_params()),
            normalizer: config.normalize.then(|| ObsNormalizer::new(d)),
            steps: 0,
            policy,
            value,
        };
        let rows = config.n_steps * n;
        let mut workers = Vec::with_capacity(config.workers);
        for w in 0..config.workers {
            let mut env = make_vec(&spec.env_id, &spec.env_params, n)?;
            // Copy i of worker w is seeded with seed + w * n_envs + i: worker 0 as SB3's VecEnv.
            let obs = env.reset(Some(spec.seed + (w * n) as u64))?.to_vec();
            if let Some(norm) = &mut global.normalizer {
                obs.chunks_exact(d).for_each(|row| norm.update(row));
            }
            let (policy, value) = (&global.policy, &global.value);
            let scratch = Scratch {
                act_policy_cache: MlpCache::new(policy, n),
                act_value_cache: MlpCache::new(value, n),
                actions: vec![0.0; n],
                values: vec![0.0; n],
                log_probs: vec![0.0; n],
                final_values: vec![0.0; n],
                row_log_probs: vec![0.0; n_actions],
                final_obs: vec![0.0; n * d],
                policy_cache: MlpCache::new(policy, rows),
                value_cache: MlpCache::new(value, rows),
                batch: RolloutBatch::with_capacity(rows, d, 1),
                pg: PgScratch::new(rows, n_actions),
                d_value: vec![0.0; rows],
            };
            workers.push(Worker {
                policy_obs: obs.clone(),
                obs,
                policy: policy.clone(),
                value: value.clone(),
                normalizer: global.normalizer.clone(),
                seen: Vec::with_capacity(rows * d),
                // Worker 0 continues the learner's generator; the others get their own streams.
                rng: if w == 0 {
                    rng.clone()
                } else {
                    LearnRng::seed_from_u64(
                        spec.seed ^ 0x9e37_79b9_7f4a_7c15u64.wrapping_mul(w as u64),
                    )
                },
                buffer: RolloutBuffer::new(
                    config.n_steps,
                    n,
                    d,
                    1,
                    config.gamma as f32,
                    config.gae_lambda as f32,
                ),
                scratch,
                finished: Vec::with_capacity(4 * n),
                stats: UpdateStats::default(),
                env,
            });
        }
        Ok(Self {
            spec,
            config,
            env_spec,
            n_actions,
            global,
            workers,
            progress: Progress {
                total_steps: 0,
                n_updates: 0,
                log: EpisodeLog::default(),
            },
        })
    }

    /// The resolved configuration.
    pub fn config(&self) -> &A2cConfig {
        &self.config
    }

    fn obs_dim(&self) -> usize {
        self.env_spec.observation_space.dim()
    }

    // --- one unit -----------------------------------------------------------------------------

    /// Every worker's rollout and update; with one worker on this thread, with more on one
    /// thread each, joined before returning.
    fn run_workers(&mut self, interrupt: &Interrupt) -> Result<(), LearnError> {
        self.global.steps = self.progress.total_steps;
        let ctx = Context {
            config: &self.config,
            total_steps: self.spec.total_steps,
            steps_before: self.progress.total_steps,
            n_actions: self.n_actions,
            obs_dim: self.env_spec.observation_space.dim(),
            interrupt,
        };
        let global = Mutex::new(&mut self.global);
        if let [worker] = self.workers.as_mut_slice() {
            return worker.run(&global, &ctx);
        }
        std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .workers
                .iter_mut()
                .map(|worker| {
                    let (global, ctx) = (&global, &ctx);
                    scope.spawn(move || worker.run(global, ctx))
                })
                .collect();
            // Join every worker before reporting any failure, so none outlives the unit.
            let results: Vec<_> = handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
                })
                .collect();
            results.into_iter().collect::<Result<(), LearnError>>()
        })
    }
}

/// What every worker of a unit reads.
struct Context<'a> {
    config: &'a A2cConfig,
    /// The run's budget, for the schedule.
    total_steps: u64,
    /// Environment steps before this unit, for divergence reports.
    steps_before: u64,
    n_actions: usize,
    obs_dim: usize,
    interrupt: &'a Interrupt,
}

/// The global state, even if another worker panicked holding it (the unit fails then anyway).
fn lock<'m, 'g>(global: &'m Mutex<&'g mut Global>) -> std::sync::MutexGuard<'m, &'g mut Global> {
    global
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Worker {
    /// Snapshot, rollout, gradient, apply: one A3C worker iteration (one A2C iteration alone).
    fn run(&mut self, global: &Mutex<&mut Global>, ctx: &Context<'_>) -> Result<(), LearnError> {
        {
            let g = lock(global);
            self.policy.copy_params_from(&g.policy)?;
            self.value.copy_params_from(&g.value)?;
            self.normalizer.clone_from(&g.normalizer);
        }
        self.finished.clear();
        self.seen.clear();
        self.collect_rollout(ctx)?;
        let (loss, grad_norm) = self.gradient(ctx)?;
        let rollout = self.buffer.len() as u64;
        let mut g = lock(global);
        let g = &mut **g;
        // Algorithm: apply the worker's gradient to the global weights. SB3 evaluates the
        // schedule after the rollout, at the progress it reached.
        g.steps += rollout;
        let progress = g.steps as f64 / ctx.total_steps.max(1) as f64;
        let lr = ctx.config.learning_rate.value(progress);
        g.policy_opt.set_learning_rate(lr as f32);
        g.value_opt.set_learning_rate(lr as f32);
        g.policy_opt
            .step(&mut g.policy.params_mut(), self.policy.grads());
        g.value_opt
            .step(&mut g.value.params_mut(), self.value.grads());
        if let Some(norm) = &mut g.normalizer {
            self.seen
                .chunks_exact(ctx.obs_dim)
                .for_each(|row| norm.update(row));
        }
        self.stats = UpdateStats {
            policy_loss: loss.pg.policy_loss,
            value_loss: loss.value_loss,
            entropy: loss.pg.entropy,
            loss: loss.loss,
            grad_norm,
            explained_variance: explained_variance(self.buffer.values(), self.buffer.returns()),
            learning_rate: lr,
        };
        Ok(())
    }

    /// Normalises `obs` into `policy_obs` with the worker's statistics (copies without them).
    fn observe(&mut self) {
        match &self.normalizer {
            Some(norm) => {
                self.policy_obs.copy_from_slice(&self.obs);
                norm.normalize_rows(&mut self.policy_obs);
            }
            None => self.policy_obs.copy_from_slice(&self.obs),
        }
    }

    /// `n_steps` vectorised steps into the rollout buffer, then GAE.
    fn collect_rollout(&mut self, ctx: &Context<'_>) -> Result<(), LearnError> {
        let (n, d, n_actions) = (self.obs.len() / ctx.obs_dim, ctx.obs_dim, ctx.n_actions);
        // The snapshot's statistics, which the last rollout's observations are already in.
        self.observe();
        self.buffer.reset();
        let mut steps = 0u64;
        while !self.buffer.is_full() {
            ctx.interrupt.check()?;
            let Self {
                env,
                obs,
                policy_obs,
                policy,
                value,
                normalizer,
                seen,
                rng,
                buffer,
                scratch: s,
                finished,
                ..
            } = self;
            // Algorithm: a ~ Categorical(softmax(logits(s))), log pi(a|s), V(s).
            let logits = policy.forward(&mut s.act_policy_cache, policy_obs, n);
            for e in 0..n {
                categorical::log_softmax(
                    &logits[e * n_actions..(e + 1) * n_actions],
                    &mut s.row_log_probs,
                );
                let a = categorical::sample(&s.row_log_probs, rng);
                s.actions[e] = a as f32;
                s.log_probs[e] = s.row_log_probs[a];
            }
            let v = value.forward(&mut s.act_value_cache, policy_obs, n);
            s.values.copy_from_slice(v);
            let step = env.step(&s.actions)?;

            // A truncated episode is bootstrapped from V of the observation it really ended in
            // (normalised as the policy would have seen it); the copy has already been reset.
            if (0..n).any(|e| step.truncated[e] && !step.terminated[e]) {
                s.final_obs.copy_from_slice(step.final_observations);
                if let Some(norm) = normalizer.as_ref() {
                    norm.normalize_rows(&mut s.final_obs);
                }
                let v = value.forward(&mut s.act_value_cache, &s.final_obs, n);
                s.final_values.copy_from_slice(v);
            }
            buffer.add(RolloutStep {
                observations: policy_obs,
                actions: &s.actions,
                rewards: step.rewards,
                terminated: step.terminated,
                truncated: step.truncated,
                final_values: &s.final_values,
                values: &s.values,
                log_probs: &s.log_probs,
            });
            obs.copy_from_slice(step.observations);
            // Plumbing: the statistics take each new observation before the policy sees it.
            if let Some(norm) = normalizer.as_mut() {
                for row in obs.chunks_exact(d) {
                    norm.update(row);
                }
                seen.extend_from_slice(obs);
            }
            steps += n as u64;
            for e in (0..n).filter(|&e| step.done(e)) {
                finished.push(Finished {
                    steps,
                    episode_return: step.episode_returns[e],
                    length: step.episode_lengths[e],
                });
            }
            self.observe();
        }
        // Algorithm: bootstrap the rollout's last step from V(s_T), then GAE.
        let s = &mut self.scratch;
        let last_values = self
            .value
            .forward(&mut s.act_value_cache, &self.policy_obs, n);
        self.buffer.compute_gae(last_values);
        Ok(())
    }

    /// The gradient of the loss over the whole rollout into the local networks' grads,
    /// clipped jointly to `max_grad_norm`; the loss and the norm before clipping.
    fn gradient(&mut self, ctx: &Context<'_>) -> Result<(A2cLoss, f64), LearnError> {
        let c = ctx.config;
        let s = &mut self.scratch;
        // The whole rollout as one batch, in its stored order (SB3 shuffles it, which changes
        // nothing but the order of a sum).
        let rows = self.buffer.len();
        self.buffer.minibatch(0, rows, &mut s.batch);
        if c.normalize_advantage {
            normalize(&mut s.batch.advantages[..rows]);
        }
        let loss = a2c_loss_backward(
            &mut self.policy,
            &mut self.value,
            &mut s.policy_cache,
            &mut s.value_cache,
            &s.batch,
            ctx.n_actions,
            c.ent_coef as f32,
            c.vf_coef as f32,
            &mut s.pg,
            &mut s.d_value,
        );
        finite("policy_loss", loss.pg.policy_loss, ctx.steps_before)?;
        finite("value_loss", loss.value_loss, ctx.steps_before)?;
        let grad_norm = clip_grad_norm_many(
            &mut [self.policy.grads_mut(), self.value.grads_mut()],
            c.max_grad_norm as f32,
        );
        let grad_norm = finite("grad_norm", f64::from(grad_norm), ctx.steps_before)?;
        Ok((loss, grad_norm))
    }
}

// --- the loss --------------------------------------------------------------------------------

/// What [`a2c_loss_backward`] computed, in f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct A2cLoss {
    /// The differentiated quantity, `policy_loss - ent_coef * entropy + vf_coef * value_loss`.
    pub loss: f64,
    /// The policy and entropy terms.
    pub pg: PgLoss,
    /// `mean((R - V(s))^2)`.
    pub value_loss: f64,
}

/// SB3's A2C loss on `batch` (advantages taken as constants, already normalised if they are to
/// be): `-mean(A log pi(a|s)) - ent_coef * mean(H) + vf_coef * mean((R - V(s))^2)`, with its
/// gradient into both networks' grads (zeroed first). The two networks share no parameters,
/// so the combined gradient is the policy terms' in `policy` and the value term's in `value`.
#[allow(clippy::too_many_arguments)]
pub fn a2c_loss_backward(
    policy: &mut Mlp,
    value: &mut Mlp,
    policy_cache: &mut MlpCache,
    value_cache: &mut MlpCache,
    batch: &RolloutBatch,
    n_actions: usize,
    ent_coef: f32,
    vf_coef: f32,
    pg_scratch: &mut PgScratch,
    d_value: &mut [f32],
) -> A2cLoss {
    let pg = categorical::policy_gradient_backward(
        policy,
        policy_cache,
        batch,
        n_actions,
        ent_coef,
        pg_scratch,
    );
    let value_loss = value_loss_backward(value, value_cache, batch, None, vf_coef, d_value);
    A2cLoss {
        loss: pg.loss + f64::from(vf_coef) * value_loss,
        pg,
        value_loss,
    }
}

// --- the Learner interface -------------------------------------------------------------------

impl Learner for A2c {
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

    /// Every worker's rollout of `n_steps * n_envs` transitions and its update; the episodes
    /// that ended are reported afterwards, worker by worker (as if the workers had run one after
    /// the other), each carrying its worker's update statistics.
    fn step_interruptible(
        &mut self,
        sink: &mut dyn MetricsSink,
        interrupt: &Interrupt,
    ) -> Result<(), LearnError> {
        let started = Instant::now();
        self.run_workers(interrupt)?;
        let unit_steps: u64 = self.workers.iter().map(|w| w.buffer.len() as u64).sum();
        let sps = unit_steps as f64 / started.elapsed().as_secs_f64().max(1e-9);
        let mut offset = self.progress.total_steps;
        for worker in &self.workers {
            let losses = worker.stats.to_map();
            for f in &worker.finished {
                let log = &mut self.progress.log;
                let mut metrics = log.finish(offset + f.steps, f.episode_return, f.length, None);
                metrics.steps_per_sec = sps;
                metrics.losses = losses.clone();
                sink.episode(&metrics);
            }
            offset += worker.buffer.len() as u64;
        }
        self.progress.total_steps = offset;
        self.progress.n_updates += self.workers.len() as u64;
        Ok(())
    }

    fn evaluate_interruptible(
        &self,
        episodes: u32,
        seed: u64,
        interrupt: &Interrupt,
    ) -> Result<EvalMetrics, LearnError> {
        // The policy that leaves training computes in f32 (see `Mlp::f32_copy`).
        let policy = self.global.policy.f32_copy();
        let mut cache = MlpCache::new(&policy, 1);
        super::off_policy::evaluate(
            &self.spec,
            self.total_steps(),
            episodes,
            seed,
            self.global.normalizer.as_ref(),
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
            net: self.global.policy.f32_copy(),
            obs_dim: self.obs_dim(),
            action_space: self.env_spec.action_space.clone(),
            normalizer: self.global.normalizer.clone(),
        }
    }

    /// Networks, optimisers, observation statistics, counters, and each worker's generator and
    /// environments (which include their current observations). The rollout buffers are not
    /// saved: a unit always starts new ones.
    fn save(&self) -> Result<Vec<u8>, LearnError> {
        let mut w = CheckpointWriter::new();
        w.meta("spec", &self.spec)?;
        w.meta("config", &self.config)?;
        w.f32("policy.params", self.global.policy.params());
        w.f32("value.params", self.global.value.params());
        self.global.policy_opt.save(&mut w, "policy_opt")?;
        self.global.value_opt.save(&mut w, "value_opt")?;
        w.meta("normalizer", &self.global.normalizer)?;
        w.meta("progress", &self.progress)?;
        for (i, worker) in self.workers.iter().enumerate() {
            w.meta(&format!("worker{i}.rng"), &worker.rng)?;
            let env = hex_encode(&worker.env.save_state()?);
            w.meta(&format!("worker{i}.env_state"), &env)?;
        }
        Ok(w.into_bytes()?)
    }

    fn update_hyperparams(&mut self, changes: &HyperParams) -> Result<Vec<Change>, LearnError> {
        let r = hyper::retune(
            &self.spec.env_id,
            &self.spec.hyperparams,
            &self.config,
            changes,
        )?;
        // Every changeable field is read from the config when a unit's updates are made.
        self.config = r.config;
        self.spec.hyperparams = r.overrides;
        Ok(r.changes)
    }

    fn set_total_steps(&mut self, total_steps: u64) {
        self.spec.total_steps = total_steps;
    }
}

// --- checkpointing ---------------------------------------------------------------------------

impl A2c {
    /// Rebuilds a learner from a checkpoint written by [`Learner::save`].
    pub fn restore(spec: LearnerSpec, c: &Checkpoint) -> Result<Self, LearnError> {
        let config: A2cConfig = c.meta("config")?;
        let mut learner = Self::with_config(spec, config)?;
        learner.load_networks(c)?;
        learner.progress = c.meta("progress")?;
        for (i, worker) in learner.workers.iter_mut().enumerate() {
            worker.rng = c.meta(&format!("worker{i}.rng"))?;
            // The environments carry on exactly where they were, current observations included.
            let env_state: String = c.meta(&format!("worker{i}.env_state"))?;
            worker.env.load_state(&hex_decode(&env_state)?)?;
            worker.obs.copy_from_slice(worker.env.observations());
        }
        Ok(learner)
    }

    /// Takes the networks, their optimiser states, the observation statistics and the step,
    /// episode and update counts of checkpoint `c` into this fresh learner, for a job started
    /// from another's checkpoint ([`crate::algo::init_from`] checked that the shapes agree).
    /// The environments, generators and episode statistics are this run's own.
    pub fn inherit(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        self.load_networks(c)?;
        let source: Progress = c.meta("progress")?;
        self.progress.total_steps = source.total_steps;
        self.progress.n_updates = source.n_updates;
        self.progress.log.episodes = source.log.episodes;
        Ok(())
    }

    /// The global networks, their optimiser states and the observation statistics.
    fn load_networks(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        let g = &mut self.global;
        c.f32_into("policy.params", &mut g.policy.params_mut())?;
        c.f32_into("value.params", &mut g.value.params_mut())?;
        g.policy_opt = Optimizer::load(&self.config, c, "policy_opt")?;
        g.value_opt = Optimizer::load(&self.config, c, "value_opt")?;
        for (opt, n) in [
            (&g.policy_opt, g.policy.num_params()),
            (&g.value_opt, g.value.num_params()),
        ] {
            if opt.num_params() != n {
                return Err(LearnError::bad_checkpoint(format!(
                    "optimiser state for {} parameters, the network has {n}",
                    opt.num_params()
                )));
            }
        }
        let normalizer: Option<ObsNormalizer> = c.meta("normalizer")?;
        if normalizer.is_some() != self.config.normalize {
            return Err(LearnError::bad_checkpoint(
                "observation statistics do not match the normalize setting",
            ));
        }
        g.normalizer = normalizer;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn learner(workers: usize) -> A2c {
        let mut env_params = dojo_envs::Params::new();
        env_params.insert("continuous".into(), dojo_envs::ParamValue::Bool(false));
        A2c::new(LearnerSpec {
            algo: super::super::Algo::A2c,
            env_id: "CartPole-v1".into(),
            env_params,
            hyperparams: hyper::params([
                ("net_arch", json!([16, 16])),
                ("workers", json!(workers)),
                ("precision", json!("f32")),
            ]),
            seed: 3,
            total_steps: 10_000,
        })
        .expect("build")
    }

    #[test]
    fn a_unit_is_one_rollout_and_one_update_per_worker() {
        for workers in [1, 3] {
            let mut l = learner(workers);
            let before = l.global.policy.params().to_vec();
            l.step(&mut super::super::VecSink::default()).expect("step");
            // The zoo's CartPole preset: 8 copies of 5 steps per worker.
            assert_eq!(l.total_steps(), 40 * workers as u64);
            assert_eq!(l.progress.n_updates, workers as u64);
            assert_ne!(l.global.policy.params(), before.as_slice());
            let steps = match &l.global.policy_opt {
                Optimizer::Rmsprop(o) => o.steps(),
                Optimizer::Adam(_) => panic!("rmsprop is the default"),
            };
            assert_eq!(steps, workers as u64);
        }
    }

    #[test]
    fn changed_settings_are_what_the_next_update_uses() {
        let mut l = learner(1);
        l.update_hyperparams(&hyper::params([("learning_rate", json!(1e-4))]))
            .expect("update");
        l.step(&mut super::super::VecSink::default()).expect("step");
        assert_eq!(l.workers[0].stats.learning_rate, 1e-4);
        let e = l
            .update_hyperparams(&hyper::params([("n_steps", json!(8))]))
            .expect_err("fixed")
            .to_string();
        assert!(
            e.contains("learning_rate, ent_coef, vf_coef, max_grad_norm"),
            "{e}"
        );
    }
}

//! DQN: Deep Q-Network (Mnih et al., 2015, "Human-level control through deep reinforcement
//! learning"), as Stable-Baselines3's `DQN`, with the handbook's extensions (chapter 5):
//! Double DQN (van Hasselt, Guez and Silver, 2016), the dueling architecture (Wang et al.,
//! 2016) and proportional prioritised replay (Schaul et al., 2016).
//!
//! One Q network maps an observation to a value per discrete action. It regresses on
//! `y = r + gamma (1 - terminated) Q'(s', a*)` under the Huber (smooth L1) loss, with `Q'` a
//! target network copied from it every `target_update_interval` environment steps (Polyak
//! averaged with `tau` when `tau < 1`) and `a* = argmax_a Q'(s', a)`, or with `double_q`
//! `argmax_a Q(s', a)` of the online network. The gradient is clipped to `max_grad_norm` by
//! global norm before one Adam step. Actions are epsilon-greedy, epsilon falling linearly from
//! `exploration_initial_eps` to `exploration_final_eps` over the first `exploration_fraction`
//! of the run.
//!
//! - `dueling`: the network's last layer is split into a state value `V` (output 0) and
//!   advantages `A` (outputs 1..=n), and `Q = V + A - mean(A)`. The body is shared, as SB3's
//!   feature extractor is; the combination is linear, so the policy that leaves training folds
//!   it into the last layer and is an ordinary network whose outputs are Q-values.
//! - `prioritized_replay`: minibatches are drawn in proportion to `(|delta| + eps)^alpha`
//!   (see [`crate::buffer::Prioritized`]), and each row's loss is weighted by its importance
//!   weight `(N P(i))^-beta / max_j w_j`, `beta` annealed from `prioritized_replay_beta0` to 1
//!   over the run.
//!
//! Reading order: config, the learner's state, one unit of training (`step`), one gradient
//! step (`train_step`), the loss, the policy, checkpointing.

use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::buffer::{Prioritized, SumTree, annealed_beta};
use crate::nn::{Activation, Adam, AdamConfig, Init, Mlp, MlpCache, Precision, clip_grad_norm};

use super::hyper::{self, Change, Config, HyperParams, Schedule, Validator};
use super::metrics::{EvalMetrics, MetricsSink};
use super::noise::LearnRng;
use super::off_policy::{self, Collector, LoopSettings, finite};
use super::policy::{
    MAX_HIDDEN_LAYERS, MAX_WIDTH, Policy, PolicyHead, argmax, forward_flops, sizes, trained_bytes,
};
use super::{Interrupt, LearnError, Learner, LearnerSpec};
use crate::buffer::GoalStrategy;
use crate::checkpoint::{Checkpoint, CheckpointWriter};

/// DQN hyperparameters, named and defaulted as Stable-Baselines3's `DQN`, plus the handbook's
/// extensions (off by default, which is SB3's DQN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DqnConfig {
    /// Adam step size; a number or `"lin_<start>"`. Default 1e-4.
    pub learning_rate: Schedule,
    /// Replay capacity in transitions. Default 1,000,000.
    pub buffer_size: usize,
    /// Uniformly random actions, and no training, for this many steps. Default 100 (SB3 2.x).
    pub learning_starts: u64,
    /// Minibatch size. Default 32.
    pub batch_size: usize,
    /// Polyak coefficient of the target update, in (0, 1]; 1 is a hard copy. Default 1.
    pub tau: f64,
    /// Discount factor, in [0, 1]. Default 0.99.
    pub gamma: f64,
    /// Environment steps between training rounds. Default 4.
    pub train_freq: u32,
    /// Gradient steps per round; -1 takes as many as the round's environment steps
    /// (`train_freq`), as SB3. Default 1.
    pub gradient_steps: i64,
    /// Environment steps between target network updates. Default 10,000.
    pub target_update_interval: u64,
    /// Fraction of the run over which epsilon falls to its final value, in [0, 1]. Default 0.1.
    pub exploration_fraction: f64,
    /// Epsilon at the start, in [0, 1]. Default 1.
    pub exploration_initial_eps: f64,
    /// Epsilon from `exploration_fraction` of the run on, in [0, 1]. Default 0.05.
    pub exploration_final_eps: f64,
    /// Largest global norm of the gradient; larger ones are scaled down to it. Default 10.
    pub max_grad_norm: f64,
    /// Hidden layer widths of the Q network. Default [64, 64].
    pub net_arch: Vec<usize>,
    /// Double DQN: the online network picks the next action, the target network values it.
    /// Default false.
    pub double_q: bool,
    /// Dueling network: a value and an advantage stream on the last layer. Default false.
    pub dueling: bool,
    /// Proportional prioritised replay with importance weights. Default false.
    pub prioritized_replay: bool,
    /// How strongly priorities shape sampling, in [0, 1] (0 is uniform). Default 0.6.
    pub prioritized_replay_alpha: f64,
    /// Importance-weight exponent at the start, in [0, 1]; annealed linearly to 1 over the run.
    /// Default 0.4.
    pub prioritized_replay_beta0: f64,
    /// Added to `|delta|` so no transition's priority is 0, in [1e-12, 1]. Default 1e-6.
    pub prioritized_replay_eps: f64,
    /// Threads for each backward pass; 1 keeps a job on one core. Default 1.
    pub threads: usize,
    /// Arithmetic of the matrix products: "f32", "bf16" (bf16 operands and f32 accumulation
    /// on the AMX tiles, for layers at least 16 wide on both sides) or "auto" (bf16 where the
    /// CPU has AMX-BF16). Resolved when the run starts; the checkpoint keeps the resolved
    /// value. Default "f32": on this AMX machine bf16 DQN evaluated to 103.5 and 141.9 on
    /// CartPole-v1 at the zoo's 50k steps (seeds 1, 2), f32 to 500.0 and 488.1; "auto" is the
    /// default only where bf16 was measured to learn as well (issue 14's rule).
    #[serde(default)]
    pub precision: Precision,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            learning_rate: Schedule::Constant(1e-4),
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 32,
            tau: 1.0,
            gamma: 0.99,
            train_freq: 4,
            gradient_steps: 1,
            target_update_interval: 10_000,
            exploration_fraction: 0.1,
            exploration_initial_eps: 1.0,
            exploration_final_eps: 0.05,
            max_grad_norm: 10.0,
            net_arch: vec![64, 64],
            double_q: false,
            dueling: false,
            prioritized_replay: false,
            prioritized_replay_alpha: 0.6,
            prioritized_replay_beta0: 0.4,
            prioritized_replay_eps: 1e-6,
            threads: 1,
            precision: Precision::F32,
        }
    }
}

impl DqnConfig {
    /// Epsilon at `progress` (the fraction of the budget spent), SB3's `LinearSchedule`: from
    /// the initial to the final value over `exploration_fraction` of the run, then constant.
    pub fn exploration_rate(&self, progress: f64) -> f64 {
        let (start, end, fraction) = (
            self.exploration_initial_eps,
            self.exploration_final_eps,
            self.exploration_fraction,
        );
        // A fraction of 0 is a schedule that has already ended (SB3 would divide by zero).
        if fraction <= 0.0 || progress > fraction {
            end
        } else {
            start + progress * (end - start) / fraction
        }
    }

    /// Gradient steps per training round (SB3's -1: one per environment step of the round).
    pub fn gradient_steps_per_round(&self) -> u32 {
        u32::try_from(self.gradient_steps).unwrap_or(self.train_freq)
    }

    /// Width of the network's output: a Q-value per action, and `V` first when dueling.
    pub fn outputs(&self, n_actions: usize) -> usize {
        n_actions + usize::from(self.dueling)
    }
}

/// What a running DQN job may change (UpdateJob): the step size or its schedule, the
/// exploration schedule's end and length (what SB3 users retune when a run explores too long
/// or settles too early, e.g. before `learn(reset_num_timesteps=False)`), and the target
/// update interval (the usual remedy for an unstable run). Not `gamma`: it changes what the
/// learned values mean, so every stored estimate would turn into a wrong target at once.
pub const CHANGEABLE: &[&str] = &[
    "learning_rate",
    "exploration_fraction",
    "exploration_final_eps",
    "target_update_interval",
];

impl Config for DqnConfig {
    const ALGO: &'static str = "dqn";
    const CHANGEABLE: &'static [&'static str] = CHANGEABLE;
    const SHAPING: &'static [&'static str] = &["net_arch", "dueling"];

    /// rl-baselines3-zoo's `hyperparams/dqn.yml` (commit 22e3ff2), quoted as written; its
    /// `n_timesteps` is the budget, not a hyperparameter, and `policy_kwargs` gives `net_arch`.
    fn preset(env_id: &str) -> HyperParams {
        use serde_json::json;
        match env_id {
            "CartPole-v1" => hyper::params([
                ("learning_rate", json!(2.3e-3)),
                ("batch_size", json!(64)),
                ("buffer_size", json!(100_000)),
                ("learning_starts", json!(1000)),
                ("gamma", json!(0.99)),
                ("target_update_interval", json!(10)),
                ("train_freq", json!(256)),
                ("gradient_steps", json!(128)),
                ("exploration_fraction", json!(0.16)),
                ("exploration_final_eps", json!(0.04)),
                ("net_arch", json!([256, 256])),
            ]),
            "MountainCar-v0" => hyper::params([
                ("learning_rate", json!(4e-3)),
                ("batch_size", json!(128)),
                ("buffer_size", json!(10_000)),
                ("learning_starts", json!(1000)),
                ("gamma", json!(0.98)),
                ("target_update_interval", json!(600)),
                ("train_freq", json!(16)),
                ("gradient_steps", json!(8)),
                ("exploration_fraction", json!(0.2)),
                ("exploration_final_eps", json!(0.07)),
                ("net_arch", json!([256, 256])),
            ]),
            // The zoo's LunarLander-v3 and Acrobot-v1 entries are the same values.
            "LunarLander-v3" | "Acrobot-v1" => hyper::params([
                ("learning_rate", json!(6.3e-4)),
                ("batch_size", json!(128)),
                ("buffer_size", json!(50_000)),
                ("learning_starts", json!(0)),
                ("gamma", json!(0.99)),
                ("target_update_interval", json!(250)),
                ("train_freq", json!(4)),
                ("gradient_steps", json!(-1)),
                ("exploration_fraction", json!(0.12)),
                ("exploration_final_eps", json!(0.1)),
                ("net_arch", json!([256, 256])),
            ]),
            _ => HyperParams::new(),
        }
    }

    fn visit(&self, v: &mut Validator<'_>) {
        v.schedule("learning_rate", self.learning_rate, 1e-8, 1.0);
        v.whole("buffer_size", self.buffer_size, 1, 100_000_000);
        v.whole("learning_starts", self.learning_starts, 0, u64::MAX);
        v.whole("batch_size", self.batch_size, 1, 65_536);
        v.number("tau", self.tau, 1e-6, 1.0);
        v.number("gamma", self.gamma, 0.0, 1.0);
        v.whole("train_freq", self.train_freq, 1, 1_000_000);
        let g = self.gradient_steps;
        v.rule(
            "gradient_steps",
            g == -1 || (1..=10_000).contains(&g),
            g,
            || "-1 (one per environment step of a round) or a whole number from 1 to 10000".into(),
        );
        v.whole(
            "target_update_interval",
            self.target_update_interval,
            1,
            100_000_000,
        );
        v.number("exploration_fraction", self.exploration_fraction, 0.0, 1.0);
        v.number(
            "exploration_initial_eps",
            self.exploration_initial_eps,
            0.0,
            1.0,
        );
        v.number(
            "exploration_final_eps",
            self.exploration_final_eps,
            0.0,
            1.0,
        );
        v.number("max_grad_norm", self.max_grad_norm, 1e-8, 1e6);
        v.widths("net_arch", &self.net_arch, 1, MAX_WIDTH, MAX_HIDDEN_LAYERS);
        v.flag("double_q");
        v.flag("dueling");
        v.flag("prioritized_replay");
        let p = self;
        v.number(
            "prioritized_replay_alpha",
            p.prioritized_replay_alpha,
            0.0,
            1.0,
        );
        v.number(
            "prioritized_replay_beta0",
            p.prioritized_replay_beta0,
            0.0,
            1.0,
        );
        v.number(
            "prioritized_replay_eps",
            p.prioritized_replay_eps,
            1e-12,
            1.0,
        );
        v.whole("threads", self.threads, 1, 64);
        v.one_of("precision", &["f32", "bf16", "auto"]);
    }

    fn precision_mut(&mut self) -> &mut Precision {
        &mut self.precision
    }
}

/// Slots of the per-episode means in [`LOSSES`].
const TD_LOSS: usize = 0;
const Q_VALUES: usize = 1;
const EXPLORATION_RATE: usize = 2;
/// Names of the per-episode means (CleanRL's keys; SB3 logs `train/loss` and
/// `rollout/exploration_rate`).
const LOSSES: [&str; 3] = [
    "losses/td_loss",
    "losses/q_values",
    "charts/exploration_rate",
];

/// A DQN learner.
pub struct Dqn {
    spec: LearnerSpec,
    config: DqnConfig,
    collector: Collector,
    /// Number of actions.
    n: usize,
    q_net: Mlp,
    q_target: Mlp,
    opt: Adam,
    /// Priorities of the replay buffer's slots, with `prioritized_replay`.
    per: Option<Prioritized>,
    /// Gradient steps taken (SB3's `_n_updates`).
    n_updates: u64,
    scratch: Scratch,
}

/// Preallocated buffers of one update: nothing is allocated inside `train_step`.
struct Scratch {
    /// The action of the current step, `[1]`: the index as an f32.
    action: Vec<f32>,
    act_cache: MlpCache,
    act_q: Vec<f32>,
    /// The online network on s, for the loss.
    online_cache: MlpCache,
    target_cache: MlpCache,
    /// Double DQN's online pass on s'.
    next_online_cache: MlpCache,
    next_q: Vec<f32>,
    next_online_q: Vec<f32>,
    targets: Vec<f32>,
    /// Importance weights of the batch's rows (all 1 without prioritised replay).
    weights: Vec<f32>,
    td: TdScratch,
}

/// The loss's buffers: the online network's Q-values and the gradients back to its outputs.
pub struct TdScratch {
    /// Q-values of the batch, `[batch, n]`.
    pub q: Vec<f32>,
    /// TD errors `Q(s, a) - y`, `[batch]`: the new priorities.
    pub td: Vec<f32>,
    /// dL/dQ, `[batch, n]`.
    pub d_q: Vec<f32>,
    /// dL/d(network output), `[batch, outputs]`.
    pub d_out: Vec<f32>,
}

impl TdScratch {
    /// Buffers for `batch` rows of `n` actions, with the dueling network's extra output.
    pub fn new(batch: usize, n: usize, dueling: bool) -> Self {
        let out = n + usize::from(dueling);
        Self {
            q: vec![0.0; batch * n],
            td: vec![0.0; batch],
            d_q: vec![0.0; batch * n],
            d_out: vec![0.0; batch * out],
        }
    }
}

impl Dqn {
    /// A fresh learner from `spec`, resolving DQN's defaults and presets.
    pub fn new(spec: LearnerSpec) -> Result<Self, LearnError> {
        let config: DqnConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
        Self::with_config(spec, config)
    }

    /// Bytes the networks, optimiser and work buffers of a learner with `config` take, for
    /// `d`-dimensional observations and `n` actions (the replay buffer aside).
    pub fn model_bytes(config: &DqnConfig, d: usize, n: usize) -> u64 {
        let (b, p, out) = (config.batch_size, config.precision, config.outputs(n));
        let net = sizes(d, &config.net_arch, out);
        // Caches: the online and target passes on the batch, double DQN's online pass on s'
        // (one row without it), acting (one row).
        let double_rows = if config.double_q { b } else { 1 };
        let doubles = usize::from(config.double_q);
        trained_bytes(&net, p)
            + Mlp::bytes_for(&net, true, p)
            + 2 * MlpCache::bytes_for(&net, b, p)
            + MlpCache::bytes_for(&net, double_rows, p)
            + MlpCache::bytes_for(&net, 1, p)
            + 4 * (b * ((3 + doubles) * n + out + 3) + n + 1) as u64
    }

    /// Bytes prioritised replay adds beside a replay buffer of `config`'s size (none without).
    pub fn priority_bytes(config: &DqnConfig) -> u64 {
        if config.prioritized_replay {
            SumTree::bytes_for(config.buffer_size) as u64
        } else {
            0
        }
    }

    /// Multiply-add FLOPs of one gradient step: the target network on s' (and with `double_q`
    /// the online one), the online network forward and backward on s.
    pub fn update_flops(config: &DqnConfig, d: usize, n: usize) -> f64 {
        let net = sizes(d, &config.net_arch, config.outputs(n));
        let f = forward_flops(&net, config.batch_size);
        f * (4.0 + f64::from(u8::from(config.double_q)))
    }

    /// A fresh learner with an already resolved config.
    fn with_config(spec: LearnerSpec, config: DqnConfig) -> Result<Self, LearnError> {
        let probe = dojo_envs::spec(&spec.env_id, &spec.env_params)?;
        let n = super::discrete_actions(super::Algo::Dqn, &probe)?;
        let d = probe.observation_space.dim();
        let mut rng = LearnRng::seed_from_u64(spec.seed);
        // SB3's QNetwork: ReLU MLP, PyTorch's default initialisation, linear output.
        let mut q_net = Mlp::new(
            &sizes(d, &config.net_arch, config.outputs(n)),
            Activation::Relu,
            Activation::Identity,
            Init::TorchDefault,
            &mut rng,
        )?;
        q_net.set_threads(config.threads);
        q_net
            .set_precision(config.precision)
            .map_err(|reason| hyper::precision_unavailable("dqn", config.precision, &reason))?;
        let settings = LoopSettings {
            buffer_size: config.buffer_size,
            learning_starts: config.learning_starts,
            train_freq: config.train_freq,
            gradient_steps: config.gradient_steps_per_round(),
            n_sampled_goal: 0,
            goal_selection_strategy: GoalStrategy::Future,
            normalize: false,
        };
        let b = config.batch_size;
        let scratch = Scratch {
            action: vec![0.0; 1],
            act_cache: MlpCache::new(&q_net, 1),
            act_q: vec![0.0; n],
            online_cache: MlpCache::new(&q_net, b),
            target_cache: MlpCache::new(&q_net, b),
            next_online_cache: MlpCache::new(&q_net, if config.double_q { b } else { 1 }),
            next_q: vec![0.0; b * n],
            next_online_q: vec![0.0; if config.double_q { b * n } else { 0 }],
            targets: vec![0.0; b],
            weights: vec![1.0; b],
            td: TdScratch::new(b, n, config.dueling),
        };
        let collector = Collector::new(&spec, settings, &LOSSES, rng)?;
        let per = config.prioritized_replay.then(|| {
            Prioritized::new(
                config.buffer_size,
                config.prioritized_replay_alpha,
                config.prioritized_replay_eps,
            )
        });
        let opt = Adam::new(
            q_net.num_params(),
            AdamConfig {
                learning_rate: config.learning_rate.initial() as f32,
                ..AdamConfig::default()
            },
        );
        Ok(Self {
            q_target: q_net.clone().forward_only(),
            q_net,
            opt,
            per,
            n,
            n_updates: 0,
            scratch,
            collector,
            config,
            spec,
        })
    }

    /// The resolved configuration.
    pub fn config(&self) -> &DqnConfig {
        &self.config
    }

    /// Epsilon for the step about to be taken.
    fn exploration_rate(&self) -> f64 {
        self.config
            .exploration_rate(self.collector.progress(self.spec.total_steps))
    }

    /// One gradient step on a minibatch: the TD target from the target network, the Huber
    /// loss (importance-weighted under prioritised replay), clipping, Adam, new priorities.
    fn train_step(&mut self) -> Result<(), LearnError> {
        let c = &self.config;
        let (b, n) = (c.batch_size, self.n);
        let progress = self.collector.progress(self.spec.total_steps);
        let lr = c.learning_rate.value(progress) as f32;
        let s = &mut self.scratch;

        // Plumbing: a minibatch, uniform or by priority with its importance weights.
        match &self.per {
            Some(per) => {
                let beta = annealed_beta(c.prioritized_replay_beta0, progress);
                let batch = &mut self.collector.batch;
                batch.indices.resize(b, 0);
                per.sample(
                    beta,
                    &mut self.collector.rng,
                    &mut batch.indices,
                    &mut s.weights,
                );
                self.collector.gather();
            }
            None => self.collector.sample(b),
        }
        let batch = &self.collector.batch;

        // Target: y = r + (1 - terminated) gamma Q'(s', a*), with a* the target network's
        // argmax, or with double_q the online network's.
        let out = self
            .q_target
            .forward(&mut s.target_cache, &batch.next_observations, b);
        q_values(out, n, c.dueling, b, &mut s.next_q);
        if c.double_q {
            let out = self
                .q_net
                .forward(&mut s.next_online_cache, &batch.next_observations, b);
            q_values(out, n, c.dueling, b, &mut s.next_online_q);
        }
        let gamma = c.gamma as f32;
        for i in 0..b {
            let row = i * n..(i + 1) * n;
            let next = if c.double_q {
                s.next_q[row.start + argmax(&s.next_online_q[row])]
            } else {
                s.next_q[row]
                    .iter()
                    .copied()
                    .fold(f32::NEG_INFINITY, f32::max)
            };
            s.targets[i] = batch.rewards[i] + (1.0 - batch.terminated[i]) * gamma * next;
        }

        // Loss, gradient clipping by global norm, one Adam step.
        let (loss, q_mean) = huber_td_backward(
            &mut self.q_net,
            &mut s.online_cache,
            &batch.observations,
            &batch.actions,
            &s.targets,
            &s.weights,
            c.dueling,
            (n, b),
            &mut s.td,
        );
        clip_grad_norm(self.q_net.grads_mut(), c.max_grad_norm as f32);
        self.opt.set_learning_rate(lr);
        self.opt.step_mlp(&mut self.q_net);
        self.n_updates += 1;

        // Prioritised replay: the rows' new priorities are their TD errors.
        if let Some(per) = &mut self.per {
            per.update(&batch.indices, &s.td.td[..b]);
        }
        let step = self.collector.total_steps();
        let losses = &mut self.collector.losses;
        losses.add(TD_LOSS, finite("td_loss", loss, step)?);
        losses.add(Q_VALUES, q_mean);
        Ok(())
    }

    /// The target network follows the online one (SB3's `_on_step`): every
    /// `target_update_interval` environment steps, copied (`tau` 1) or Polyak-averaged.
    fn update_target(&mut self) -> Result<(), LearnError> {
        if self
            .collector
            .total_steps()
            .is_multiple_of(self.config.target_update_interval)
        {
            self.q_target
                .soft_update_from(&self.q_net, self.config.tau as f32)?;
        }
        Ok(())
    }

    /// The greedy network that leaves training: the Q network in f32, its dueling head folded
    /// into an ordinary last layer whose outputs are the Q-values.
    pub fn greedy_network(&self) -> Result<Mlp, LearnError> {
        let net = self.q_net.f32_copy();
        if !self.config.dueling {
            return Ok(net);
        }
        Ok(fold_dueling(&net, self.n)?)
    }

    /// Rebuilds a learner from a checkpoint written by [`Learner::save`].
    pub fn restore(spec: LearnerSpec, c: &Checkpoint) -> Result<Self, LearnError> {
        let config: DqnConfig = c.meta("config")?;
        let mut learner = Self::with_config(spec, config)?;
        learner.load_networks(c)?;
        learner.collector.restore(c)?;
        if let Some(per) = &mut learner.per {
            per.load("per", c, learner.collector.buffer.len())?;
        }
        Ok(learner)
    }

    /// Takes the networks, the optimiser state and update count, and the step counts of
    /// checkpoint `c` (and with `replay_buffer` its replay buffer, with the priorities when the
    /// source had them, else every stored transition at the largest priority) into this fresh
    /// learner, for a job started from another's checkpoint.
    pub fn inherit(&mut self, c: &Checkpoint, replay_buffer: bool) -> Result<(), LearnError> {
        self.load_networks(c)?;
        self.collector.inherit(c, replay_buffer)?;
        if let Some(per) = &mut self.per
            && replay_buffer
        {
            let stored = self.collector.buffer.len();
            if c.has_tensor("per.priorities") {
                per.load("per", c, stored)?;
            } else {
                (0..stored).for_each(|i| per.insert(i));
            }
        }
        Ok(())
    }

    /// The network, its target, the optimiser state and the update count.
    fn load_networks(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        c.f32_into("q_net.params", &mut self.q_net.params_mut())?;
        c.f32_into("q_net_target.params", &mut self.q_target.params_mut())?;
        self.opt = Adam::load(c, "optimizer")?;
        self.n_updates = c.meta("n_updates")?;
        Ok(())
    }
}

/// Q-values `[batch, n]` from the network's outputs: the outputs themselves, or with `dueling`
/// `V + A_j - mean(A)` from rows `[V, A_0, ..., A_{n-1}]`.
pub fn q_values(out: &[f32], n: usize, dueling: bool, batch: usize, q: &mut [f32]) {
    if !dueling {
        q[..batch * n].copy_from_slice(&out[..batch * n]);
        return;
    }
    for (row, q) in out
        .chunks_exact(n + 1)
        .zip(q.chunks_exact_mut(n))
        .take(batch)
    {
        let (v, a) = (row[0], &row[1..]);
        let mean = a.iter().sum::<f32>() / n as f32;
        for (q, &a) in q.iter_mut().zip(a) {
            *q = v + (a - mean);
        }
    }
}

/// The gradient with respect to the network's outputs from `d_q` = dL/dQ: the same, or with
/// `dueling` dL/dV = sum_j dL/dQ_j and dL/dA_k = dL/dQ_k - mean_j dL/dQ_j.
pub fn outputs_grad(d_q: &[f32], n: usize, dueling: bool, batch: usize, d_out: &mut [f32]) {
    if !dueling {
        d_out[..batch * n].copy_from_slice(&d_q[..batch * n]);
        return;
    }
    for (dq, d) in d_q
        .chunks_exact(n)
        .zip(d_out.chunks_exact_mut(n + 1))
        .take(batch)
    {
        let sum: f32 = dq.iter().sum();
        d[0] = sum;
        let mean = sum / n as f32;
        for (d, &g) in d[1..].iter_mut().zip(dq) {
            *d = g - mean;
        }
    }
}

/// The Huber (smooth L1, threshold 1) TD loss `mean_i w_i huber(Q(s_i, a_i) - y_i)`, as SB3's
/// `F.smooth_l1_loss` with PER's importance weights `w` (all 1 for plain DQN): forward on
/// `obs`, gradient into `net`'s grads (overwritten), TD errors into `scratch.td`. `actions`
/// holds each row's action index as an f32. Returns the loss and the mean Q of the actions
/// taken.
#[allow(clippy::too_many_arguments)]
pub fn huber_td_backward(
    net: &mut Mlp,
    cache: &mut MlpCache,
    obs: &[f32],
    actions: &[f32],
    targets: &[f32],
    weights: &[f32],
    dueling: bool,
    (n, b): (usize, usize),
    scratch: &mut TdScratch,
) -> (f64, f64) {
    let out = net.forward(cache, obs, b);
    q_values(out, n, dueling, b, &mut scratch.q);
    scratch.d_q[..b * n].fill(0.0);
    let (mut loss, mut q_sum) = (0.0f64, 0.0f64);
    for i in 0..b {
        // The index was stored as an exact small integer; the clamp keeps a corrupt row in range.
        let a = (actions[i].max(0.0) as usize).min(n - 1);
        let q = scratch.q[i * n + a];
        let delta = q - targets[i];
        scratch.td[i] = delta;
        let huber = if delta.abs() < 1.0 {
            0.5 * delta * delta
        } else {
            delta.abs() - 0.5
        };
        loss += f64::from(weights[i] * huber);
        q_sum += f64::from(q);
        scratch.d_q[i * n + a] = weights[i] * delta.clamp(-1.0, 1.0) / b as f32;
    }
    let out_width = n + usize::from(dueling);
    outputs_grad(&scratch.d_q, n, dueling, b, &mut scratch.d_out);
    net.backward_fresh(cache, &scratch.d_out[..b * out_width]);
    (loss / b as f64, q_sum / b as f64)
}

/// `net` (outputs `[V, A_0, ..., A_{n-1}]`) with its last layer replaced by one computing
/// `Q_j = V + A_j - mean(A)` directly: the same function, as an ordinary Q network.
pub fn fold_dueling(net: &Mlp, n: usize) -> Result<Mlp, crate::nn::NnError> {
    let mut sizes = net.sizes();
    let last = sizes.len() - 2;
    *sizes.last_mut().expect("at least two sizes") = n;
    // The generator only fills weights that are overwritten below.
    let mut rng = LearnRng::seed_from_u64(0);
    let mut folded = Mlp::new(
        &sizes,
        Activation::Relu,
        Activation::Identity,
        Init::TorchDefault,
        &mut rng,
    )?;
    let (layer, folded_layer) = (net.layers()[last], folded.layers()[last]);
    let (src, dst) = (net.layer_range(last), folded.layer_range(last));
    let mut params = folded.params_mut();
    params[..dst.start].copy_from_slice(&net.params()[..src.start]);
    let (w, bias) = net.params()[src].split_at(layer.weight_len());
    let rows = layer.weights_to_rows(w);
    let h = layer.in_features;
    let fold = |row: &[f32], j: usize| {
        let mean = row[1..].iter().sum::<f32>() / n as f32;
        row[0] + (row[1 + j] - mean)
    };
    let mut q_rows = vec![0.0; h * n];
    for i in 0..h {
        for j in 0..n {
            q_rows[i * n + j] = fold(&rows[i * (n + 1)..(i + 1) * (n + 1)], j);
        }
    }
    let (qw, qb) = params[dst].split_at_mut(folded_layer.weight_len());
    folded_layer.weights_from_rows(&q_rows, qw);
    for (j, b) in qb.iter_mut().enumerate() {
        *b = fold(bias, j);
    }
    drop(params);
    Ok(folded)
}

impl Learner for Dqn {
    fn spec(&self) -> &LearnerSpec {
        &self.spec
    }

    fn config_json(&self) -> serde_json::Value {
        serde_json::to_value(&self.config).unwrap_or_default()
    }

    fn total_steps(&self) -> u64 {
        self.collector.total_steps()
    }

    fn episodes(&self) -> u64 {
        self.collector.episodes()
    }

    fn step_interruptible(
        &mut self,
        sink: &mut dyn MetricsSink,
        interrupt: &Interrupt,
    ) -> Result<(), LearnError> {
        // Epsilon-greedy (SB3's `predict`), uniformly random before `learning_starts`.
        let mut action = std::mem::take(&mut self.scratch.action);
        let epsilon = self.exploration_rate();
        if self.collector.warming_up() || self.collector.rng.random::<f64>() < epsilon {
            self.collector.random_action(&mut action);
        } else {
            let s = &mut self.scratch;
            let out = self
                .q_net
                .forward(&mut s.act_cache, self.collector.policy_obs(), 1);
            q_values(out, self.n, self.config.dueling, 1, &mut s.act_q);
            action[0] = argmax(&s.act_q) as f32;
        }
        self.collector.losses.add(EXPLORATION_RATE, epsilon);
        let row = self.collector.buffer.position();
        let finished = self.collector.step(&action);
        self.scratch.action = action;
        let finished = finished?;
        if let Some(per) = &mut self.per {
            per.insert(row);
        }
        // SB3's order: the target update of this step, then the round's gradient steps.
        self.update_target()?;
        if self.collector.should_train() {
            for _ in 0..self.collector.gradient_steps() {
                interrupt.check()?;
                self.train_step()?;
            }
        }
        if let Some(mut metrics) = finished {
            self.collector.finish_metrics(&mut metrics);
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
        // The policy's own network, so an evaluation here and one through `policy()` agree.
        let net = self.greedy_network()?;
        let mut cache = MlpCache::new(&net, 1);
        off_policy::evaluate(
            &self.spec,
            self.total_steps(),
            episodes,
            seed,
            None,
            interrupt,
            |obs, out| {
                out[0] = argmax(net.forward(&mut cache, obs, 1)) as f32;
            },
        )
    }

    fn act(&self, observation: &[f32], deterministic: bool) -> Result<Vec<f32>, LearnError> {
        // The greedy policy draws nothing; epsilon belongs to training.
        let mut rng = LearnRng::seed_from_u64(0);
        self.policy().act(observation, deterministic, &mut rng)
    }

    fn policy(&self) -> Policy {
        // Folding only fails on a shape `with_config` built correctly, so the fallback (the
        // unfolded network) is never taken.
        let net = self
            .greedy_network()
            .unwrap_or_else(|_| self.q_net.f32_copy());
        self.collector.policy(&self.spec, PolicyHead::Greedy, &net)
    }

    fn save(&self) -> Result<Vec<u8>, LearnError> {
        let mut w = CheckpointWriter::new();
        w.meta("spec", &self.spec)?;
        w.meta("config", &self.config)?;
        w.f32("q_net.params", self.q_net.params());
        w.f32("q_net_target.params", self.q_target.params());
        self.opt.save(&mut w, "optimizer")?;
        w.meta("n_updates", &self.n_updates)?;
        if let Some(per) = &self.per {
            per.save("per", &mut w, self.collector.buffer.len())?;
        }
        self.collector.save(&mut w)?;
        Ok(w.into_bytes()?)
    }

    fn update_hyperparams(&mut self, changes: &HyperParams) -> Result<Vec<Change>, LearnError> {
        let r = hyper::retune(
            &self.spec.env_id,
            &self.spec.hyperparams,
            &self.config,
            changes,
        )?;
        // Every changeable value is read from the config at each step.
        self.config = r.config;
        self.spec.hyperparams = r.overrides;
        Ok(r.changes)
    }

    fn set_total_steps(&mut self, total_steps: u64) {
        self.spec.total_steps = total_steps;
    }
}

//! TD3: Twin Delayed Deep Deterministic policy gradient (Fujimoto, van Hoof and Meger, 2018,
//! "Addressing Function Approximation Error in Actor-Critic Methods").
//!
//! A deterministic actor and `n_critics` Q networks. The TD target takes the minimum of the
//! target critics at a smoothed target action, and the actor and the targets are updated only
//! every `policy_delay` critic updates. With one critic, no delay and no smoothing this is DDPG
//! (see [`super::ddpg`]), which is why both run on this file.
//!
//! Reading order: config, the learner's state, one unit of training (`step`), one gradient
//! step (`train_step`), the two losses, checkpointing.

use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::buffer::GoalStrategy;
use crate::nn::{Adam, AdamConfig, Mlp, MlpCache, Precision};

use super::ddpg::DdpgConfig;
use super::hyper::{self, Change, Config, HyperParams, Schedule, Validator};
use super::metrics::{EvalMetrics, MetricsSink};
use super::noise::{ActionNoise, LearnRng, NoiseType, standard_normal};
use super::off_policy::{self, Collector, LoopSettings, finite};
use super::policy::{
    MAX_HIDDEN_LAYERS, MAX_WIDTH, Policy, PolicyHead, concat_rows, deterministic_actor,
    forward_flops, q_network, sizes, trained_bytes,
};
use super::{Algo, Interrupt, LearnError, Learner, LearnerSpec};
use crate::checkpoint::{Checkpoint, CheckpointWriter};

/// TD3 hyperparameters, named and defaulted as Stable-Baselines3's `TD3`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Td3Config {
    /// Adam step size for actor and critics; a number or `"lin_<start>"`. Default 1e-3.
    pub learning_rate: Schedule,
    /// Replay capacity in transitions. Default 1,000,000.
    pub buffer_size: usize,
    /// Random-action steps before learning. Default 100.
    pub learning_starts: u64,
    /// Minibatch size. Default 256.
    pub batch_size: usize,
    /// Polyak coefficient of the target networks, in (0, 1]. Default 0.005.
    pub tau: f64,
    /// Discount factor, in [0, 1]. Default 0.99.
    pub gamma: f64,
    /// Environment steps between training rounds. Default 1.
    pub train_freq: u32,
    /// Gradient steps per round. Default 1.
    pub gradient_steps: u32,
    /// Critic updates per actor and target update. Default 2 (DDPG: 1).
    pub policy_delay: u32,
    /// Std of the Gaussian noise on target actions (target smoothing). Default 0.2 (DDPG: 0).
    pub target_policy_noise: f64,
    /// Clip of that noise. Default 0.5.
    pub target_noise_clip: f64,
    /// Number of Q networks; the target uses their minimum. Default 2 (DDPG: 1).
    pub n_critics: usize,
    /// Hidden layer widths of actor and critics. Default [400, 300].
    pub net_arch: Vec<usize>,
    /// Exploration noise: "none", "normal" or "ou" (zoo's `noise_type`). Default none.
    pub noise_type: NoiseType,
    /// Std of the exploration noise in the scaled action space [-1, 1]. Default 0.1.
    pub noise_std: f64,
    /// Ornstein-Uhlenbeck mean reversion (the handbook: 0.15).
    pub ou_theta: f64,
    /// Ornstein-Uhlenbeck time step (the handbook: 1e-2).
    pub ou_dt: f64,
    /// Threads for each matrix product; 1 keeps a job on one core. Default 1.
    pub threads: usize,
    /// Hindsight goals per real goal on goal environments (SB3 HER's `n_sampled_goal`); 0
    /// turns relabeling off. Default 4.
    pub n_sampled_goal: u32,
    /// "future", "final" or "episode". Default "future".
    pub goal_selection_strategy: GoalStrategy,
    /// Normalise observations with running statistics (the zoo's `normalize`). Default false.
    pub normalize: bool,
    /// Arithmetic of the matrix products: "f32", "bf16" (bf16 operands and f32 accumulation
    /// on the AMX tiles, for layers at least 16 wide on both sides) or "auto" (bf16 where the
    /// CPU has AMX-BF16). Resolved when the run starts; the checkpoint keeps the resolved
    /// value; a field missing from an older checkpoint reads as "f32". Default "auto".
    #[serde(default)]
    pub precision: Precision,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            learning_rate: Schedule::Constant(1e-3),
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 256,
            tau: 0.005,
            gamma: 0.99,
            train_freq: 1,
            gradient_steps: 1,
            policy_delay: 2,
            target_policy_noise: 0.2,
            target_noise_clip: 0.5,
            n_critics: 2,
            net_arch: vec![400, 300],
            noise_type: NoiseType::None,
            noise_std: 0.1,
            ou_theta: 0.15,
            ou_dt: 1e-2,
            threads: 1,
            n_sampled_goal: 4,
            goal_selection_strategy: GoalStrategy::Future,
            normalize: false,
            precision: Precision::Auto,
        }
    }
}

/// rl-baselines3-zoo's TD3 and DDPG settings for the environments dojo hosts.
pub fn zoo_preset(env_id: &str) -> HyperParams {
    use serde_json::json;
    match env_id {
        "Pendulum-v1" | "LunarLanderContinuous-v3" => hyper::params([
            ("gamma", json!(0.98)),
            ("buffer_size", json!(200_000)),
            ("learning_starts", json!(10_000)),
            ("noise_type", json!("normal")),
            ("noise_std", json!(0.1)),
            ("gradient_steps", json!(1)),
            ("train_freq", json!(1)),
            ("learning_rate", json!(1e-3)),
            ("net_arch", json!([400, 300])),
        ]),
        _ => HyperParams::new(),
    }
}

/// What a running TD3 or DDPG job may change (UpdateJob): the step size or its schedule, the
/// targets' Polyak coefficient and the exploration noise's std.
pub const CHANGEABLE: &[&str] = &["learning_rate", "tau", "noise_std"];

/// What a TD3 or DDPG job started from a checkpoint shares with its source (`init_from`).
pub const SHAPING: &[&str] = &["net_arch", "n_critics", "normalize"];

/// What each field allows, shared by TD3 and DDPG (see [`Config::visit`]).
pub fn visit_td3(c: &Td3Config, v: &mut Validator<'_>) {
    v.schedule("learning_rate", c.learning_rate, 1e-8, 1.0);
    v.whole("buffer_size", c.buffer_size, 1, 100_000_000);
    v.whole("learning_starts", c.learning_starts, 0, u64::MAX);
    v.whole("batch_size", c.batch_size, 1, 65_536);
    v.number("tau", c.tau, 1e-6, 1.0);
    v.number("gamma", c.gamma, 0.0, 1.0);
    v.whole("train_freq", c.train_freq, 1, 1_000_000);
    v.whole("gradient_steps", c.gradient_steps, 1, 10_000);
    v.whole("policy_delay", c.policy_delay, 1, 1_000);
    v.number("target_policy_noise", c.target_policy_noise, 0.0, 10.0);
    v.number("target_noise_clip", c.target_noise_clip, 0.0, 10.0);
    v.whole("n_critics", c.n_critics, 1, 10);
    v.widths("net_arch", &c.net_arch, 1, MAX_WIDTH, MAX_HIDDEN_LAYERS);
    v.one_of("noise_type", &["none", "normal", "ou"]);
    v.number("noise_std", c.noise_std, 0.0, 10.0);
    v.number("ou_theta", c.ou_theta, 0.0, 100.0);
    v.number("ou_dt", c.ou_dt, 1e-6, 1.0);
    v.whole("threads", c.threads, 1, 64);
    v.whole("n_sampled_goal", c.n_sampled_goal, 0, 64);
    v.one_of("goal_selection_strategy", &["future", "final", "episode"]);
    v.flag("normalize");
    v.one_of("precision", &["f32", "bf16", "auto"]);
}

impl Config for Td3Config {
    const ALGO: &'static str = "td3";
    const CHANGEABLE: &'static [&'static str] = CHANGEABLE;
    const SHAPING: &'static [&'static str] = SHAPING;

    fn preset(env_id: &str) -> HyperParams {
        zoo_preset(env_id)
    }

    fn visit(&self, v: &mut Validator<'_>) {
        visit_td3(self, v);
    }

    fn precision_mut(&mut self) -> &mut Precision {
        &mut self.precision
    }
}

/// Names of the per-episode loss means.
const LOSSES: [&str; 3] = [
    "losses/critic_loss",
    "losses/actor_loss",
    "losses/qf1_values",
];

/// A TD3 (or DDPG) learner.
pub struct Td3 {
    spec: LearnerSpec,
    config: Td3Config,
    collector: Collector,
    actor: Mlp,
    actor_target: Mlp,
    critics: Vec<Mlp>,
    critic_targets: Vec<Mlp>,
    actor_opt: Adam,
    critic_opts: Vec<Adam>,
    noise: ActionNoise,
    /// Gradient steps taken, for the policy delay.
    n_updates: u64,
    scratch: Scratch,
}

/// Preallocated buffers of one update: nothing is allocated inside `train_step`.
struct Scratch {
    action: Vec<f32>,
    actor_cache: MlpCache,
    target_actor_cache: MlpCache,
    critic_caches: Vec<MlpCache>,
    target_caches: Vec<MlpCache>,
    q_input: Vec<f32>,
    next_actions: Vec<f32>,
    target_q: Vec<f32>,
    d_q: Vec<f32>,
    d_actions: Vec<f32>,
}

impl Td3 {
    /// A fresh learner from `spec`, resolving TD3's defaults and presets.
    pub fn new(spec: LearnerSpec) -> Result<Self, LearnError> {
        let config: Td3Config = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
        Self::with_config(spec, config)
    }

    /// Bytes the networks, optimisers and work buffers of a learner with `config` take, for
    /// `d`-dimensional observations and `a`-dimensional actions (the replay buffer aside).
    pub fn model_bytes(config: &Td3Config, d: usize, a: usize) -> u64 {
        let (arch, b, n) = (&config.net_arch, config.batch_size, config.n_critics as u64);
        let (actor, critic, p) = (sizes(d, arch, a), sizes(d + a, arch, 1), config.precision);
        trained_bytes(&actor, p)
            + Mlp::bytes_for(&actor, true, p)
            + n * (trained_bytes(&critic, p) + Mlp::bytes_for(&critic, true, p))
            + 2 * MlpCache::bytes_for(&actor, b, p)
            + 2 * n * MlpCache::bytes_for(&critic, b, p)
            + 4 * (b * (4 * (d + a) + 8)) as u64
    }

    /// Multiply-add FLOPs of one gradient step that includes the delayed actor update: the
    /// target actor and target critics on s', every critic forward and backward, the actor
    /// forward, the first critic's forward and input gradient on (s, pi(s)), the actor backward.
    pub fn update_flops(config: &Td3Config, d: usize, a: usize) -> f64 {
        let (arch, b, n) = (&config.net_arch, config.batch_size, config.n_critics as f64);
        let (fa, fq) = (
            forward_flops(&sizes(d, arch, a), b),
            forward_flops(&sizes(d + a, arch, 1), b),
        );
        4.0 * fa + n * 4.0 * fq + 2.0 * fq
    }

    /// A fresh learner with an already resolved config (DDPG passes its own).
    pub fn with_config(spec: LearnerSpec, config: Td3Config) -> Result<Self, LearnError> {
        let mut rng = LearnRng::seed_from_u64(spec.seed);
        let settings = LoopSettings {
            buffer_size: config.buffer_size,
            learning_starts: config.learning_starts,
            train_freq: config.train_freq,
            gradient_steps: config.gradient_steps,
            n_sampled_goal: config.n_sampled_goal,
            goal_selection_strategy: config.goal_selection_strategy,
            normalize: config.normalize,
        };
        let probe = dojo_envs::spec(&spec.env_id, &spec.env_params)?;
        let (d, a) = (probe.observation_space.dim(), probe.action_space.dim());
        let arch = &config.net_arch;
        let mut actor = deterministic_actor(d, a, arch, &mut rng)?;
        let mut critics = (0..config.n_critics)
            .map(|_| q_network(d, a, arch, &mut rng))
            .collect::<Result<Vec<_>, _>>()?;
        for net in std::iter::once(&mut actor).chain(critics.iter_mut()) {
            net.set_threads(config.threads);
            net.set_precision(config.precision).map_err(|reason| {
                hyper::precision_unavailable(spec.algo.name(), config.precision, &reason)
            })?;
        }
        let adam = |n: usize| {
            Adam::new(
                n,
                AdamConfig {
                    learning_rate: config.learning_rate.initial() as f32,
                    ..AdamConfig::default()
                },
            )
        };
        let b = config.batch_size;
        let scratch = Scratch {
            action: vec![0.0; a],
            actor_cache: MlpCache::new(&actor, b),
            target_actor_cache: MlpCache::new(&actor, b),
            critic_caches: critics.iter().map(|c| MlpCache::new(c, b)).collect(),
            target_caches: critics.iter().map(|c| MlpCache::new(c, b)).collect(),
            q_input: vec![0.0; b * (d + a)],
            next_actions: vec![0.0; b * a],
            target_q: vec![0.0; b],
            d_q: vec![0.0; b],
            d_actions: vec![0.0; b * a],
        };
        let collector = Collector::new(&spec, settings, &LOSSES, rng)?;
        Ok(Self {
            noise: ActionNoise::new(
                config.noise_type,
                a,
                config.noise_std as f32,
                config.ou_theta as f32,
                config.ou_dt as f32,
            ),
            actor_opt: adam(actor.num_params()),
            critic_opts: critics.iter().map(|c| adam(c.num_params())).collect(),
            actor_target: actor.clone().forward_only(),
            critic_targets: critics.iter().cloned().map(Mlp::forward_only).collect(),
            actor,
            critics,
            n_updates: 0,
            scratch,
            collector,
            config,
            spec,
        })
    }

    /// The resolved configuration.
    pub fn config(&self) -> &Td3Config {
        &self.config
    }

    /// One gradient step: the critics every time, the actor and targets every `policy_delay`.
    fn train_step(&mut self) -> Result<(), LearnError> {
        let c = &self.config;
        let b = c.batch_size;
        let (d, a) = (self.collector.obs_dim(), self.collector.act_dim());
        let lr = c
            .learning_rate
            .value(self.collector.progress(self.spec.total_steps)) as f32;
        self.collector.sample(b);
        let s = &mut self.scratch;
        let batch = &self.collector.batch;

        // Target: y = r + gamma (1 - terminated) min_i Q'_i(s', clip(pi'(s') + clip(noise))).
        let next =
            self.actor_target
                .forward(&mut s.target_actor_cache, &batch.next_observations, b);
        s.next_actions.copy_from_slice(next);
        if c.target_policy_noise > 0.0 {
            let (sigma, clip) = (c.target_policy_noise as f32, c.target_noise_clip as f32);
            for x in &mut s.next_actions {
                let eps = (sigma * standard_normal(&mut self.collector.rng)).clamp(-clip, clip);
                *x = (*x + eps).clamp(-1.0, 1.0);
            }
        }
        concat_rows(
            &batch.next_observations,
            d,
            &s.next_actions,
            a,
            b,
            &mut s.q_input,
        );
        s.target_q.fill(f32::INFINITY);
        for (target, cache) in self.critic_targets.iter().zip(&mut s.target_caches) {
            let q = target.forward(cache, &s.q_input, b);
            for (m, &qi) in s.target_q.iter_mut().zip(q) {
                *m = m.min(qi);
            }
        }
        let gamma = c.gamma as f32;
        for i in 0..b {
            s.target_q[i] = batch.rewards[i] + gamma * (1.0 - batch.terminated[i]) * s.target_q[i];
        }

        // Critics: sum over critics of MSE(Q_i(s, a), y), one Adam step each.
        concat_rows(&batch.observations, d, &batch.actions, a, b, &mut s.q_input);
        let mut critic_loss = 0.0;
        let mut q1_mean = 0.0;
        for (k, ((critic, cache), opt)) in self
            .critics
            .iter_mut()
            .zip(&mut s.critic_caches)
            .zip(&mut self.critic_opts)
            .enumerate()
        {
            let (loss, q_mean) =
                critic_mse_backward(critic, cache, &s.q_input, &s.target_q, &mut s.d_q, b, 1.0);
            critic_loss += loss;
            if k == 0 {
                q1_mean = q_mean;
            }
            opt.set_learning_rate(lr);
            opt.step_mlp(critic);
        }
        let step = self.collector.total_steps();
        self.collector
            .losses
            .add(0, finite("critic_loss", critic_loss, step)?);
        self.collector.losses.add(2, q1_mean);

        self.n_updates += 1;
        if self.n_updates.is_multiple_of(u64::from(c.policy_delay)) {
            // Actor: maximise Q_1(s, pi(s)) through the critic, whose weights stay as they are.
            let actor_loss = actor_loss_backward(
                &mut self.actor,
                &self.critics[0],
                &mut s.actor_cache,
                &mut s.critic_caches[0],
                &batch.observations,
                &mut s.q_input,
                &mut s.d_q,
                &mut s.d_actions,
                (d, a, b),
            );
            self.collector
                .losses
                .add(1, finite("actor_loss", actor_loss, step)?);
            self.actor_opt.set_learning_rate(lr);
            self.actor_opt.step_mlp(&mut self.actor);
            let tau = c.tau as f32;
            for (target, critic) in self.critic_targets.iter_mut().zip(&self.critics) {
                target.soft_update_from(critic, tau)?;
            }
            self.actor_target.soft_update_from(&self.actor, tau)?;
        }
        Ok(())
    }

    /// Rebuilds a learner from a checkpoint written by [`Learner::save`].
    pub fn restore(spec: LearnerSpec, c: &Checkpoint) -> Result<Self, LearnError> {
        let config: Td3Config = c.meta("config")?;
        let mut learner = Self::with_config(spec, config)?;
        learner.load_networks(c)?;
        learner.noise = c.meta("noise")?;
        learner.collector.restore(c)?;
        Ok(learner)
    }

    /// Takes the networks, their optimiser states and update count, the observation
    /// statistics and the step counts of checkpoint `c` (and with `replay_buffer` its replay
    /// buffer) into this fresh learner, for a job started from another's checkpoint
    /// ([`crate::algo::init_from`] checked that the shapes agree). The exploration noise's
    /// state is this run's own.
    pub fn inherit(&mut self, c: &Checkpoint, replay_buffer: bool) -> Result<(), LearnError> {
        self.load_networks(c)?;
        self.collector.inherit(c, replay_buffer)
    }

    /// The trained networks (targets included), their optimiser states, and the update count
    /// the policy delay runs on.
    fn load_networks(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        c.f32_into("actor.params", &mut self.actor.params_mut())?;
        c.f32_into("actor_target.params", &mut self.actor_target.params_mut())?;
        for (i, (critic, target)) in self
            .critics
            .iter_mut()
            .zip(&mut self.critic_targets)
            .enumerate()
        {
            let (name, target_name) = critic_names(i);
            c.f32_into(&format!("{name}.params"), &mut critic.params_mut())?;
            c.f32_into(&format!("{target_name}.params"), &mut target.params_mut())?;
        }
        self.actor_opt = Adam::load(c, "actor_opt")?;
        self.critic_opts = Adam::load_all(c, "critic_opts", self.critics.len())?;
        self.n_updates = c.meta("n_updates")?;
        Ok(())
    }
}

/// Checkpoint names of critic `i` and its target.
fn critic_names(i: usize) -> (String, String) {
    (
        format!("critic{}", i + 1),
        format!("critic{}_target", i + 1),
    )
}

/// Critic loss `scale * mean((Q(x) - y)^2)` (TD3: scale 1; SAC: 0.5): forward, gradient into
/// `critic`'s grads (zeroed first). Returns the loss and the mean Q value.
pub fn critic_mse_backward(
    critic: &mut Mlp,
    cache: &mut MlpCache,
    q_input: &[f32],
    target: &[f32],
    d_q: &mut [f32],
    b: usize,
    scale: f32,
) -> (f64, f64) {
    let q = critic.forward(cache, q_input, b);
    let (mut loss, mut q_sum) = (0.0f64, 0.0f64);
    for i in 0..b {
        let err = q[i] - target[i];
        loss += f64::from(scale * err * err);
        q_sum += f64::from(q[i]);
        d_q[i] = 2.0 * scale * err / b as f32;
    }
    critic.backward_fresh(cache, &d_q[..b]);
    (loss / b as f64, q_sum / b as f64)
}

/// Deterministic actor loss `-mean(Q(s, pi(s)))`: gradient into the actor's grads (zeroed
/// first), back-propagated through the critic's input without touching the critic's grads.
#[allow(clippy::too_many_arguments)]
pub fn actor_loss_backward(
    actor: &mut Mlp,
    critic: &Mlp,
    actor_cache: &mut MlpCache,
    critic_cache: &mut MlpCache,
    obs: &[f32],
    q_input: &mut [f32],
    d_q: &mut [f32],
    d_actions: &mut [f32],
    (d, a, b): (usize, usize, usize),
) -> f64 {
    let pi = actor.forward(actor_cache, obs, b);
    concat_rows(obs, d, pi, a, b, q_input);
    let q = critic.forward(critic_cache, q_input, b);
    let loss = -q.iter().map(|&x| f64::from(x)).sum::<f64>() / b as f64;
    d_q[..b].fill(-1.0 / b as f32);
    let d_input = critic.input_grad(critic_cache, &d_q[..b]);
    for i in 0..b {
        d_actions[i * a..(i + 1) * a].copy_from_slice(&d_input[i * (d + a) + d..(i + 1) * (d + a)]);
    }
    actor.backward_fresh(actor_cache, &d_actions[..b * a]);
    loss
}

impl Learner for Td3 {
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
        let mut action = std::mem::take(&mut self.scratch.action);
        if self.collector.warming_up() {
            self.collector.random_action(&mut action);
        } else {
            let out = self.actor.forward(
                &mut self.scratch.actor_cache,
                self.collector.policy_obs(),
                1,
            );
            action.copy_from_slice(out);
            self.noise.add_to(&mut action, &mut self.collector.rng);
            action.iter_mut().for_each(|x| *x = x.clamp(-1.0, 1.0));
        }
        let finished = self.collector.step(&action);
        self.scratch.action = action;
        let finished = finished?;
        if self.collector.should_train() {
            for _ in 0..self.collector.gradient_steps() {
                interrupt.check()?;
                self.train_step()?;
            }
        }
        if let Some(mut metrics) = finished {
            self.noise.reset();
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
        // The policy that leaves training computes in f32 (see `Mlp::f32_copy`).
        let actor = self.actor.f32_copy();
        let mut cache = MlpCache::new(&actor, 1);
        off_policy::evaluate(
            &self.spec,
            self.total_steps(),
            episodes,
            seed,
            self.collector.normalizer(),
            interrupt,
            |obs, out| {
                out.copy_from_slice(actor.forward(&mut cache, obs, 1));
            },
        )
    }

    fn act(&self, observation: &[f32], deterministic: bool) -> Result<Vec<f32>, LearnError> {
        // A deterministic policy needs no noise source; this one is never drawn from.
        let mut rng = LearnRng::seed_from_u64(0);
        self.policy().act(observation, deterministic, &mut rng)
    }

    fn policy(&self) -> Policy {
        self.collector
            .policy(&self.spec, PolicyHead::Deterministic, &self.actor)
    }

    fn save(&self) -> Result<Vec<u8>, LearnError> {
        let mut w = CheckpointWriter::new();
        w.meta("spec", &self.spec)?;
        w.meta("config", &self.config)?;
        w.f32("actor.params", self.actor.params());
        w.f32("actor_target.params", self.actor_target.params());
        for (i, (c, t)) in self.critics.iter().zip(&self.critic_targets).enumerate() {
            let (name, target_name) = critic_names(i);
            w.f32(&format!("{name}.params"), c.params());
            w.f32(&format!("{target_name}.params"), t.params());
        }
        self.actor_opt.save(&mut w, "actor_opt")?;
        Adam::save_all(&self.critic_opts, &mut w, "critic_opts")?;
        w.meta("noise", &self.noise)?;
        w.meta("n_updates", &self.n_updates)?;
        self.collector.save(&mut w)?;
        Ok(w.into_bytes()?)
    }

    fn update_hyperparams(&mut self, changes: &HyperParams) -> Result<Vec<Change>, LearnError> {
        let (env, overrides) = (&self.spec.env_id, &self.spec.hyperparams);
        // DDPG runs on this learner with its own defaults, so its changes resolve as DDPG's.
        let (config, overrides, changed) = match self.spec.algo {
            Algo::Ddpg => {
                let current = DdpgConfig(self.config.clone());
                let r = hyper::retune(env, overrides, &current, changes)?;
                (r.config.0, r.overrides, r.changes)
            }
            _ => {
                let r = hyper::retune(env, overrides, &self.config, changes)?;
                (r.config, r.overrides, r.changes)
            }
        };
        // The step size and tau are read from the config at every gradient step; the noise
        // process holds its own copy of its std.
        if config.noise_std != self.config.noise_std {
            self.noise.set_sigma(config.noise_std as f32);
        }
        self.config = config;
        self.spec.hyperparams = overrides;
        Ok(changed)
    }

    fn set_total_steps(&mut self, total_steps: u64) {
        self.spec.total_steps = total_steps;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::VecSink;
    use serde_json::json;

    /// A tiny DDPG or TD3 Pendulum learner that trains from step 50 on.
    fn learner(algo: Algo) -> Td3 {
        let spec = LearnerSpec {
            algo,
            env_id: "Pendulum-v1".into(),
            env_params: Default::default(),
            hyperparams: hyper::params([
                ("net_arch", json!([16, 16])),
                ("batch_size", json!(16)),
                ("buffer_size", json!(1000)),
                ("learning_starts", json!(50)),
                ("noise_type", json!("normal")),
            ]),
            seed: 3,
            total_steps: 1000,
        };
        match algo {
            Algo::Ddpg => super::super::ddpg::build(spec).expect("build"),
            _ => Td3::new(spec).expect("build"),
        }
    }

    fn run(learner: &mut Td3, steps: usize) {
        let mut sink = VecSink::default();
        for _ in 0..steps {
            learner.step(&mut sink).expect("step");
        }
    }

    fn learning_rates(l: &Td3) -> Vec<f32> {
        let opts = std::iter::once(&l.actor_opt).chain(&l.critic_opts);
        opts.map(|o| o.config.learning_rate).collect()
    }

    #[test]
    fn a_changed_learning_rate_reaches_every_optimiser_at_the_next_gradient_step() {
        let mut l = learner(Algo::Td3);
        run(&mut l, 60);
        assert_eq!(learning_rates(&l), [1e-3; 3]);
        let changed = l
            .update_hyperparams(&hyper::params([("learning_rate", json!(3e-4))]))
            .expect("update");
        let expected = Change {
            name: "learning_rate".into(),
            from: json!(0.001),
            to: json!(0.0003),
        };
        assert_eq!(changed, [expected]);
        assert_eq!(l.spec().hyperparams["learning_rate"], json!(3e-4));
        // Two steps: the actor's delayed update (policy_delay 2) runs in one of them.
        run(&mut l, 2);
        assert_eq!(learning_rates(&l), [3e-4; 3]);
    }

    #[test]
    fn a_linear_schedule_follows_a_changed_budget() {
        let mut l = learner(Algo::Ddpg);
        l.update_hyperparams(&hyper::params([("learning_rate", json!("lin_1e-3"))]))
            .expect("update");
        run(&mut l, 100);
        let at = |total: u64, t: u64| (1e-3 * (1.0 - t as f64 / total as f64)) as f32;
        assert_eq!(learning_rates(&l)[0], at(1000, 100));
        l.set_total_steps(4000);
        run(&mut l, 1);
        assert_eq!(learning_rates(&l)[0], at(4000, 101));
    }

    #[test]
    fn a_changed_tau_is_the_targets_polyak_coefficient() {
        let mut l = learner(Algo::Ddpg);
        run(&mut l, 60);
        assert_ne!(l.actor_target.params(), l.actor.params());
        l.update_hyperparams(&hyper::params([("tau", json!(1.0))]))
            .expect("update");
        run(&mut l, 1);
        // tau = 1 copies the networks into their targets (DDPG updates them every step).
        assert_eq!(l.actor_target.params(), l.actor.params());
        assert_eq!(l.critic_targets[0].params(), l.critics[0].params());
    }

    #[test]
    fn a_changed_noise_std_scales_the_exploration_noise() {
        let mut l = learner(Algo::Td3);
        assert_eq!(l.noise.sigma(), 0.1);
        l.update_hyperparams(&hyper::params([("noise_std", json!(0.5))]))
            .expect("update");
        assert_eq!((l.noise.sigma(), l.config.noise_std), (0.5, 0.5));
        // Noise of std 0 leaves the actor's action as it is: the noise process reads it.
        l.update_hyperparams(&hyper::params([("noise_std", json!(0.0))]))
            .expect("update");
        run(&mut l, 60);
        let obs = l.collector.policy_obs().to_vec();
        let mut action = l
            .actor
            .forward(&mut l.scratch.actor_cache, &obs, 1)
            .to_vec();
        let before = action.clone();
        l.noise.add_to(&mut action, &mut l.collector.rng);
        assert_eq!(action, before);
    }

    #[test]
    fn fixed_unknown_and_out_of_range_changes_are_refused_and_change_nothing() {
        let mut l = learner(Algo::Ddpg);
        let before = l.config.clone();
        for (name, value, says) in [
            (
                "net_arch",
                json!([8]),
                "ddpg: hyperparameter net_arch cannot change during a run; those that can: \
                 learning_rate, tau, noise_std",
            ),
            (
                "zzz",
                json!(1),
                "ddpg has no hyperparameter \"zzz\"; those that can change during a run: \
                 learning_rate, tau, noise_std",
            ),
            ("tau", json!(0), "allowed: a number in [1e-6, 1]"),
            (
                "learning_rate",
                json!("fast"),
                "allowed: a number in [1e-8, 1]",
            ),
        ] {
            let changes = hyper::params([("tau", json!(0.5)), (name, value)]);
            let e = l.update_hyperparams(&changes).expect_err(name).to_string();
            assert!(e.contains(says), "{e}");
        }
        assert_eq!(l.config, before);
        assert!(!l.spec.hyperparams.contains_key("tau"));
    }
}

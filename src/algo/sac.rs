//! SAC: Soft Actor-Critic (Haarnoja et al., 2018, "Soft Actor-Critic Algorithms and
//! Applications"), the handbook's chapter 8.
//!
//! A tanh-squashed Gaussian policy trained to maximise `Q - alpha log pi`, twin critics with
//! Polyak-averaged targets, and the temperature `alpha` tuned automatically towards a target
//! entropy of `-|A|`. With `use_value_network` it is the original formulation with a separate
//! state-value network `V` and its target (the handbook's "SAC2"): the critics then regress on
//! `r + gamma V'(s')`, and `V(s)` on `min_i Q_i(s, a~pi(s)) - alpha log pi(a|s)` at the current
//! state (the handbook's code evaluates it at the next state; that is its erratum).
//!
//! Reading order: config, state, one unit (`step`), one gradient step (`train_step`), the
//! losses, checkpointing.

use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::buffer::GoalStrategy;
use crate::nn::{Adam, AdamConfig, Mlp, MlpCache, Precision};

use super::hyper::{self, Change, Config, HyperParams, Schedule, Validator, number_or_word};
use super::metrics::{EvalMetrics, MetricsSink};
use super::noise::LearnRng;
use super::off_policy::{self, Collector, LoopSettings, finite};
use super::policy::{
    MAX_HIDDEN_LAYERS, MAX_WIDTH, Policy, PolicyHead, SquashedSample, concat_rows, forward_flops,
    gaussian_actor, q_network, sizes, trained_bytes,
};
use super::td3::critic_mse_backward;
use super::{Interrupt, LearnError, Learner, LearnerSpec};
use crate::checkpoint::{Checkpoint, CheckpointWriter};

/// The entropy coefficient: tuned (`"auto"`, or `"auto_<initial>"`) or fixed (a number).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EntCoef {
    /// Learned, starting at `initial` (SB3's "auto" starts at 1.0).
    Auto {
        /// Initial value of alpha.
        initial: f64,
    },
    /// Fixed alpha.
    Fixed(f64),
}

/// The entropy target for automatic tuning: `"auto"` (= -|A|) or a number.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TargetEntropy {
    /// `-dim(A)`, SB3's default.
    Auto,
    /// A given value.
    Value(f64),
}

impl TargetEntropy {
    /// The target for an `action_dim`-dimensional action space.
    pub fn value(self, action_dim: usize) -> f32 {
        match self {
            TargetEntropy::Auto => -(action_dim as f32),
            TargetEntropy::Value(h) => h as f32,
        }
    }
}

/// SAC hyperparameters, named and defaulted as Stable-Baselines3's `SAC`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SacConfig {
    /// Adam step size of actor, critics, value net and temperature; a number or
    /// `"lin_<start>"`. Default 3e-4.
    pub learning_rate: Schedule,
    /// Replay capacity. Default 1,000,000.
    pub buffer_size: usize,
    /// Random-action steps before learning. Default 100.
    pub learning_starts: u64,
    /// Minibatch size. Default 256.
    pub batch_size: usize,
    /// Polyak coefficient of the targets, in (0, 1]. Default 0.005.
    pub tau: f64,
    /// Discount factor. Default 0.99.
    pub gamma: f64,
    /// Environment steps between training rounds. Default 1.
    pub train_freq: u32,
    /// Gradient steps per round. Default 1.
    pub gradient_steps: u32,
    /// `"auto"`, `"auto_<initial>"` or a fixed number. Default "auto".
    pub ent_coef: EntCoef,
    /// Gradient steps between target updates. Default 1.
    pub target_update_interval: u32,
    /// `"auto"` (= -|A|) or a number. Default "auto".
    pub target_entropy: TargetEntropy,
    /// Hidden widths of actor, critics and value net. Default [256, 256].
    pub net_arch: Vec<usize>,
    /// The original SAC with a separate value network and target value network ("SAC2").
    pub use_value_network: bool,
    /// Threads for each matrix product. Default 1.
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

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            learning_rate: Schedule::Constant(3e-4),
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 256,
            tau: 0.005,
            gamma: 0.99,
            train_freq: 1,
            gradient_steps: 1,
            ent_coef: EntCoef::Auto { initial: 1.0 },
            target_update_interval: 1,
            target_entropy: TargetEntropy::Auto,
            net_arch: vec![256, 256],
            use_value_network: false,
            threads: 1,
            n_sampled_goal: 4,
            goal_selection_strategy: GoalStrategy::Future,
            normalize: false,
            precision: Precision::Auto,
        }
    }
}

/// What a running SAC job may change (UpdateJob): the step size or its schedule, the targets'
/// Polyak coefficient, a fixed entropy coefficient, and the entropy target of the tuning.
pub const CHANGEABLE: &[&str] = &["learning_rate", "tau", "ent_coef", "target_entropy"];

impl Config for SacConfig {
    const ALGO: &'static str = "sac";
    const CHANGEABLE: &'static [&'static str] = CHANGEABLE;
    const SHAPING: &'static [&'static str] = &["net_arch", "use_value_network", "normalize"];

    /// A tuned coefficient is a trained parameter with its own optimiser state, so it can be
    /// neither set nor replaced by a fixed one mid-run (nor a fixed one by a tuned one).
    fn check_change(&self, new: &Self) -> Result<(), LearnError> {
        match (self.ent_coef, new.ent_coef) {
            (old, new) if old == new => Ok(()),
            (EntCoef::Fixed(_), EntCoef::Fixed(_)) => Ok(()),
            (old, new) => Err(LearnError::InvalidHyperparameter {
                algo: Self::ALGO,
                name: "ent_coef".into(),
                value: format!("{}", serde_json::to_value(new).unwrap_or_default()),
                allowed: format!(
                    "a fixed ent_coef can change to another number in (0, 1000]; this run's is {} \
                     (a tuned one cannot change, nor can a run switch between tuned and fixed)",
                    serde_json::to_value(old).unwrap_or_default()
                ),
            }),
        }
    }

    fn preset(env_id: &str) -> HyperParams {
        use serde_json::json;
        match env_id {
            "Pendulum-v1" => hyper::params([("learning_rate", json!(1e-3))]),
            "LunarLanderContinuous-v3" => hyper::params([
                ("batch_size", json!(256)),
                ("learning_rate", json!("lin_7.3e-4")),
                ("buffer_size", json!(1_000_000)),
                ("ent_coef", json!("auto")),
                ("gamma", json!(0.99)),
                ("tau", json!(0.01)),
                ("train_freq", json!(1)),
                ("gradient_steps", json!(1)),
                ("learning_starts", json!(10_000)),
                ("net_arch", json!([400, 300])),
            ]),
            // rl-baselines3-zoo's her.yml: SAC with hindsight replay and normalisation.
            "FetchReach-v4" | "FetchReachDense-v4" => hyper::params([
                ("buffer_size", json!(1_000_000)),
                ("batch_size", json!(256)),
                ("gamma", json!(0.95)),
                ("learning_rate", json!(1e-3)),
                ("learning_starts", json!(1000)),
                ("net_arch", json!([64, 64])),
                ("n_sampled_goal", json!(4)),
                ("goal_selection_strategy", json!("future")),
                ("normalize", json!(true)),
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
        v.whole("gradient_steps", self.gradient_steps, 1, 10_000);
        let (EntCoef::Auto { initial: alpha } | EntCoef::Fixed(alpha)) = self.ent_coef;
        v.rule("ent_coef", alpha > 0.0 && alpha <= 1e3, alpha, || {
            "\"auto\", \"auto_<x>\" (tuned from x) or a number x (fixed), with x in (0, 1000]"
                .to_owned()
        });
        v.whole(
            "target_update_interval",
            self.target_update_interval,
            1,
            1_000_000,
        );
        let entropy = match self.target_entropy {
            TargetEntropy::Auto => None,
            TargetEntropy::Value(h) => Some(h),
        };
        v.rule(
            "target_entropy",
            entropy.is_none_or(|h| (-1e3..=1e3).contains(&h)),
            entropy.unwrap_or_default(),
            || "\"auto\" (-dim(action)) or a number in [-1000, 1000]".to_owned(),
        );
        v.widths("net_arch", &self.net_arch, 1, MAX_WIDTH, MAX_HIDDEN_LAYERS);
        v.flag("use_value_network");
        v.whole("threads", self.threads, 1, 64);
        v.whole("n_sampled_goal", self.n_sampled_goal, 0, 64);
        v.one_of("goal_selection_strategy", &["future", "final", "episode"]);
        v.flag("normalize");
        v.one_of("precision", &["f32", "bf16", "auto"]);
    }

    fn precision_mut(&mut self) -> &mut Precision {
        &mut self.precision
    }
}

/// Names of the per-episode loss means (CleanRL's keys).
const LOSSES: [&str; 6] = [
    "losses/qf_loss",
    "losses/actor_loss",
    "losses/alpha",
    "losses/alpha_loss",
    "losses/qf1_values",
    "losses/vf_loss",
];

/// A SAC learner.
pub struct Sac {
    spec: LearnerSpec,
    config: SacConfig,
    collector: Collector,
    target_entropy: f32,
    actor: Mlp,
    critics: [Mlp; 2],
    /// Target critics (standard SAC) or unused copies (SAC2, whose target is the value net's).
    critic_targets: [Mlp; 2],
    /// SAC2's value network and its target.
    value: Option<[Mlp; 2]>,
    log_ent_coef: f32,
    actor_opt: Adam,
    critic_opts: [Adam; 2],
    value_opt: Option<Adam>,
    ent_coef_opt: Adam,
    /// Two workers for the twin critics when `threads` >= 2; `None` runs them in turn.
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
    scratch: Scratch,
}

struct Scratch {
    action: Vec<f32>,
    actor_cache: MlpCache,
    next_actor_cache: MlpCache,
    critic_caches: [MlpCache; 2],
    target_caches: [MlpCache; 2],
    value_caches: [MlpCache; 2],
    pi: SquashedSample,
    next_pi: SquashedSample,
    q_input: Vec<f32>,
    target_q: Vec<f32>,
    min_q: Vec<f32>,
    argmin: Vec<u8>,
    rows: Vec<usize>,
    q_values: [Vec<f32>; 2],
    d_q: Vec<f32>,
    d_actions: Vec<f32>,
    d_log_prob: Vec<f32>,
    d_head: Vec<f32>,
}

impl Sac {
    /// A fresh learner from `spec`, resolving SAC's defaults and presets.
    pub fn new(spec: LearnerSpec) -> Result<Self, LearnError> {
        let config: SacConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
        Self::with_config(spec, config)
    }

    /// Bytes the networks, optimisers and work buffers of a learner with `config` take, for
    /// `d`-dimensional observations and `a`-dimensional actions (the replay buffer aside).
    pub fn model_bytes(config: &SacConfig, d: usize, a: usize) -> u64 {
        let (arch, b, p) = (&config.net_arch, config.batch_size, config.precision);
        let (actor, critic) = (sizes(d, arch, 2 * a), sizes(d + a, arch, 1));
        let mut bytes = trained_bytes(&actor, p)
            + 2 * trained_bytes(&critic, p)
            + 2 * Mlp::bytes_for(&critic, true, p)
            + 2 * MlpCache::bytes_for(&actor, b, p)
            + 4 * MlpCache::bytes_for(&critic, b, p);
        if config.use_value_network {
            let value = sizes(d, arch, 1);
            bytes += trained_bytes(&value, p)
                + Mlp::bytes_for(&value, true, p)
                + 2 * MlpCache::bytes_for(&value, b, p);
        }
        // Samples, critic inputs and per-row gradients: a few dozen floats per row.
        bytes + 4 * (b * (8 * (d + a) + 32)) as u64
    }

    /// Multiply-add FLOPs of one gradient step: the actor forward on s and s', the target
    /// critics on (s', a'), both critics forward and backward (weights, and inputs past the
    /// first layer), both critics forward on (s, pi(s)) and each row's input gradient through
    /// the critic that is its minimum, the actor backward; with `use_value_network` the value
    /// network's forward, backward and target pass.
    pub fn update_flops(config: &SacConfig, d: usize, a: usize) -> f64 {
        let (arch, b) = (&config.net_arch, config.batch_size);
        let (actor, critic) = (sizes(d, arch, 2 * a), sizes(d + a, arch, 1));
        let (fa, fa1) = (forward_flops(&actor, b), forward_flops(&actor[..2], b));
        let (fq, fq1) = (forward_flops(&critic, b), forward_flops(&critic[..2], b));
        let value = if config.use_value_network {
            4.0 * forward_flops(&sizes(d, arch, 1), b)
        } else {
            0.0
        };
        4.0 * fa - fa1 + 11.0 * fq - 2.0 * fq1 + value
    }

    fn with_config(spec: LearnerSpec, config: SacConfig) -> Result<Self, LearnError> {
        let mut rng = LearnRng::seed_from_u64(spec.seed);
        let probe = dojo_envs::spec(&spec.env_id, &spec.env_params)?;
        let (d, a) = (probe.observation_space.dim(), probe.action_space.dim());
        let arch = &config.net_arch;
        let mut actor = gaussian_actor(d, a, arch, &mut rng)?;
        let mut critics = [
            q_network(d, a, arch, &mut rng)?,
            q_network(d, a, arch, &mut rng)?,
        ];
        let mut value = if config.use_value_network {
            let v = Mlp::new(
                &sizes(d, arch, 1),
                crate::nn::Activation::Relu,
                crate::nn::Activation::Identity,
                crate::nn::Init::TorchDefault,
                &mut rng,
            )?;
            Some([v.clone(), v.forward_only()])
        } else {
            None
        };
        for net in std::iter::once(&mut actor)
            .chain(critics.iter_mut())
            .chain(value.iter_mut().flat_map(|v| v.iter_mut()))
        {
            net.set_threads(config.threads);
            net.set_precision(config.precision)
                .map_err(|reason| hyper::precision_unavailable("sac", config.precision, &reason))?;
        }
        let lr = config.learning_rate.initial() as f32;
        let adam = |n: usize| {
            Adam::new(
                n,
                AdamConfig {
                    learning_rate: lr,
                    ..AdamConfig::default()
                },
            )
        };
        let b = config.batch_size;
        let value_caches = match &value {
            Some([v, _]) => [MlpCache::new(v, b), MlpCache::new(v, b)],
            None => [MlpCache::new(&critics[0], 1), MlpCache::new(&critics[0], 1)],
        };
        let scratch = Scratch {
            action: vec![0.0; a],
            actor_cache: MlpCache::new(&actor, b),
            next_actor_cache: MlpCache::new(&actor, b),
            critic_caches: [MlpCache::new(&critics[0], b), MlpCache::new(&critics[1], b)],
            target_caches: [MlpCache::new(&critics[0], b), MlpCache::new(&critics[1], b)],
            value_caches,
            pi: SquashedSample::new(b, a),
            next_pi: SquashedSample::new(b, a),
            q_input: vec![0.0; b * (d + a)],
            target_q: vec![0.0; b],
            min_q: vec![0.0; b],
            argmin: vec![0; b],
            rows: vec![0; b],
            q_values: [vec![0.0; b], vec![0.0; b]],
            d_q: vec![0.0; b],
            d_actions: vec![0.0; b * a],
            d_log_prob: vec![0.0; b],
            d_head: vec![0.0; b * 2 * a],
        };
        let target_entropy = config.target_entropy.value(a);
        let initial_alpha = match config.ent_coef {
            EntCoef::Auto { initial } | EntCoef::Fixed(initial) => initial,
        };
        let settings = LoopSettings {
            buffer_size: config.buffer_size,
            learning_starts: config.learning_starts,
            train_freq: config.train_freq,
            gradient_steps: config.gradient_steps,
            n_sampled_goal: config.n_sampled_goal,
            goal_selection_strategy: config.goal_selection_strategy,
            normalize: config.normalize,
        };
        let collector = Collector::new(&spec, settings, &LOSSES, rng)?;
        Ok(Self {
            target_entropy,
            log_ent_coef: (initial_alpha as f32).ln(),
            actor_opt: adam(actor.num_params()),
            critic_opts: [adam(critics[0].num_params()), adam(critics[1].num_params())],
            value_opt: value.as_ref().map(|[v, _]| adam(v.num_params())),
            ent_coef_opt: adam(1),
            pool: learner_pool(config.threads)?,
            critic_targets: critics.clone().map(Mlp::forward_only),
            actor,
            critics,
            value,
            scratch,
            collector,
            config,
            spec,
        })
    }

    /// The resolved configuration.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    /// Runs `n` gradient steps on the replay buffer as it is, without acting: for benchmarks of
    /// the update alone. The buffer must hold transitions.
    pub fn train_steps(&mut self, n: u32) -> Result<(), LearnError> {
        if self.collector.buffer.is_empty() {
            return Err(LearnError::Incompatible {
                algo: "sac",
                env: self.spec.env_id.clone(),
                reason: "train_steps needs a replay buffer with transitions".into(),
            });
        }
        for g in 0..n {
            self.train_step(u64::from(g))?;
        }
        Ok(())
    }

    /// The current entropy coefficient alpha.
    pub fn ent_coef(&self) -> f32 {
        self.log_ent_coef.exp()
    }

    /// One gradient step, inside the learner's pool when it has one (so the networks' own
    /// parallel backward passes run on the same two workers).
    fn train_step(&mut self, gradient_step: u64) -> Result<(), LearnError> {
        match self.pool.clone() {
            Some(pool) => pool.install(|| self.train_step_inner(gradient_step)),
            None => self.train_step_inner(gradient_step),
        }
    }

    fn train_step_inner(&mut self, gradient_step: u64) -> Result<(), LearnError> {
        let c = &self.config;
        let b = c.batch_size;
        let (d, a) = (self.collector.obs_dim(), self.collector.act_dim());
        let lr = c
            .learning_rate
            .value(self.collector.progress(self.spec.total_steps)) as f32;
        let step = self.collector.total_steps();
        self.collector.sample(b);
        let s = &mut self.scratch;
        let batch = &self.collector.batch;

        // a ~ pi(.|s) with the reparameterisation, kept for the temperature and actor losses;
        // and (standard SAC) a' ~ pi(.|s') for the target. The noise is drawn first, in that
        // order, so the two forward passes can run side by side.
        s.pi.fill_noise(&mut self.collector.rng, b * a);
        let with_next = self.value.is_none();
        if with_next {
            s.next_pi.fill_noise(&mut self.collector.rng, b * a);
        }
        let actor = &self.actor;
        let (pi, pi_cache) = (&mut s.pi, &mut s.actor_cache);
        let (next_pi, next_cache) = (&mut s.next_pi, &mut s.next_actor_cache);
        join(
            self.pool.is_some() && with_next,
            || pi.squash(actor.forward(pi_cache, &batch.observations, b), a, b),
            || {
                if with_next {
                    next_pi.squash(actor.forward(next_cache, &batch.next_observations, b), a, b);
                }
            },
        );

        // Temperature: minimise -log_alpha (log pi + target_entropy), with alpha for this update
        // taken before the step (as SB3).
        let alpha = self.log_ent_coef.exp();
        if let EntCoef::Auto { .. } = c.ent_coef {
            let (loss, grad) =
                temperature_loss(self.log_ent_coef, &s.pi.log_prob[..b], self.target_entropy);
            self.collector
                .losses
                .add(3, finite("alpha_loss", loss, step)?);
            self.ent_coef_opt.set_learning_rate(lr);
            let mut p = [self.log_ent_coef];
            self.ent_coef_opt.step(&mut p, &[grad]);
            self.log_ent_coef = p[0];
        }
        self.collector.losses.add(2, f64::from(alpha));

        // TD target: r + gamma (1 - terminated) [min_i Q'_i(s', a') - alpha log pi(a'|s')], or
        // with SAC2 r + gamma (1 - terminated) V'(s').
        let gamma = c.gamma as f32;
        match &self.value {
            None => {
                concat_rows(
                    &batch.next_observations,
                    d,
                    &s.next_pi.actions,
                    a,
                    b,
                    &mut s.q_input,
                );
                min_q(
                    self.pool.is_some(),
                    &self.critic_targets,
                    &mut s.target_caches,
                    &s.q_input,
                    b,
                    &mut s.target_q,
                    &mut s.argmin,
                );
                for i in 0..b {
                    let soft_v = s.target_q[i] - alpha * s.next_pi.log_prob[i];
                    s.target_q[i] = batch.rewards[i] + gamma * (1.0 - batch.terminated[i]) * soft_v;
                }
            }
            Some([_, value_target]) => {
                let v_next =
                    value_target.forward(&mut s.value_caches[1], &batch.next_observations, b);
                for (i, v) in v_next.iter().enumerate() {
                    s.target_q[i] = batch.rewards[i] + gamma * (1.0 - batch.terminated[i]) * v;
                }
            }
        }

        // Critics: 0.5 * sum_i MSE(Q_i(s, a), target).
        concat_rows(&batch.observations, d, &batch.actions, a, b, &mut s.q_input);
        let (q_input, target_q) = (&s.q_input, &s.target_q);
        let update = |critic: &mut Mlp, cache: &mut MlpCache, opt: &mut Adam, d_q: &mut [f32]| {
            let result = critic_mse_backward(critic, cache, q_input, target_q, d_q, b, 0.5);
            opt.set_learning_rate(lr);
            opt.step_mlp(critic);
            result
        };
        let ([k0, k1], [c0, c1], [o0, o1]) = (
            &mut self.critics,
            &mut s.critic_caches,
            &mut self.critic_opts,
        );
        let [d0, d1] = &mut s.q_values;
        let ((loss0, q1_mean), (loss1, _)) = join(
            self.pool.is_some(),
            || update(k0, c0, o0, d0),
            || update(k1, c1, o1, d1),
        );
        let qf_loss = loss0 + loss1;
        self.collector.losses.add(4, q1_mean);
        self.collector
            .losses
            .add(0, finite("qf_loss", qf_loss, step)?);

        // Actor: mean(alpha log pi(a|s) - min_i Q_i(s, a)) through the updated critics.
        let actor_loss = sac_actor_backward(
            self.pool.is_some(),
            &mut self.actor,
            &self.critics,
            &mut s.actor_cache,
            &mut s.critic_caches,
            &s.pi,
            &batch.observations,
            alpha,
            ActorScratch {
                q_input: &mut s.q_input,
                min_q: &mut s.min_q,
                argmin: &mut s.argmin,
                rows: &mut s.rows,
                q_values: &mut s.q_values,
                d_q: &mut s.d_q,
                d_actions: &mut s.d_actions,
                d_log_prob: &mut s.d_log_prob,
                d_head: &mut s.d_head,
            },
            (d, a, b),
        );
        self.collector
            .losses
            .add(1, finite("actor_loss", actor_loss, step)?);

        // SAC2: V(s) regresses on min_i Q_i(s, a) - alpha log pi(a|s) at the sampled a.
        if let (Some([value, value_target]), Some(opt)) = (&mut self.value, &mut self.value_opt) {
            for i in 0..b {
                s.target_q[i] = s.min_q[i] - alpha * s.pi.log_prob[i];
            }
            let (vf_loss, _) = critic_mse_backward(
                value,
                &mut s.value_caches[0],
                &batch.observations,
                &s.target_q,
                &mut s.d_q,
                b,
                0.5,
            );
            self.collector
                .losses
                .add(5, finite("vf_loss", vf_loss, step)?);
            opt.set_learning_rate(lr);
            opt.step_mlp(value);
            if gradient_step.is_multiple_of(u64::from(c.target_update_interval)) {
                value_target.soft_update_from(value, c.tau as f32)?;
            }
        }
        // The actor's step and the target updates share nothing (the targets follow the
        // critics), so with a pool they run side by side: each is an optimiser or Polyak sweep
        // plus a repacking of the weights.
        let polyak = self.value.is_none()
            && gradient_step.is_multiple_of(u64::from(c.target_update_interval));
        let tau = c.tau as f32;
        let (actor, actor_opt) = (&mut self.actor, &mut self.actor_opt);
        let (targets, critics) = (&mut self.critic_targets, &self.critics);
        let ((), targets_updated) = join(
            self.pool.is_some(),
            || {
                actor_opt.set_learning_rate(lr);
                actor_opt.step_mlp(actor);
            },
            || {
                if polyak {
                    for (target, critic) in targets.iter_mut().zip(critics) {
                        target.soft_update_from(critic, tau)?;
                    }
                }
                Ok::<(), crate::nn::NnError>(())
            },
        );
        targets_updated?;
        Ok(())
    }

    /// Rebuilds a learner from a checkpoint written by [`Learner::save`].
    pub fn restore(spec: LearnerSpec, c: &Checkpoint) -> Result<Self, LearnError> {
        let config: SacConfig = c.meta("config")?;
        let mut learner = Self::with_config(spec, config)?;
        learner.load_networks(c)?;
        learner.ent_coef_opt = Adam::load(c, "ent_coef_opt")?;
        learner.log_ent_coef = c.meta("log_ent_coef")?;
        learner.collector.restore(c)?;
        Ok(learner)
    }

    /// Takes the networks, their optimiser states, the observation statistics and the step
    /// counts of checkpoint `c` (and with `replay_buffer` its replay buffer) into this fresh
    /// learner, for a job started from another's checkpoint ([`crate::algo::init_from`]
    /// checked that the shapes agree). The entropy coefficient comes along when both runs tune
    /// it; a fixed one, or a tuning that starts from its own initial value, is this spec's.
    pub fn inherit(&mut self, c: &Checkpoint, replay_buffer: bool) -> Result<(), LearnError> {
        self.load_networks(c)?;
        let source: SacConfig = c.meta("config")?;
        if let (EntCoef::Auto { .. }, EntCoef::Auto { .. }) =
            (source.ent_coef, self.config.ent_coef)
        {
            self.ent_coef_opt = Adam::load(c, "ent_coef_opt")?;
            self.log_ent_coef = c.meta("log_ent_coef")?;
        }
        self.collector.inherit(c, replay_buffer)
    }

    /// The trained networks (targets included) and their optimiser states.
    fn load_networks(&mut self, c: &Checkpoint) -> Result<(), LearnError> {
        c.f32_into("actor.params", &mut self.actor.params_mut())?;
        for (i, (critic, target)) in self
            .critics
            .iter_mut()
            .zip(&mut self.critic_targets)
            .enumerate()
        {
            c.f32_into(&format!("critic{}.params", i + 1), &mut critic.params_mut())?;
            c.f32_into(
                &format!("critic{}_target.params", i + 1),
                &mut target.params_mut(),
            )?;
        }
        if let Some([v, vt]) = &mut self.value {
            c.f32_into("value.params", &mut v.params_mut())?;
            c.f32_into("value_target.params", &mut vt.params_mut())?;
            self.value_opt = Some(Adam::load(c, "value_opt")?);
        }
        self.actor_opt = Adam::load(c, "actor_opt")?;
        self.critic_opts = Adam::load_all(c, "critic_opts", 2)?
            .try_into()
            .map_err(|_| LearnError::bad_checkpoint("critic_opts: expected 2 states"))?;
        Ok(())
    }
}

/// The temperature loss `-log_alpha * mean(log pi + target_entropy)` and its gradient in
/// `log_alpha` (the log-probabilities are constants here, as `.detach()` makes them in SB3).
pub fn temperature_loss(log_alpha: f32, log_prob: &[f32], target_entropy: f32) -> (f64, f32) {
    let mean = log_prob
        .iter()
        .map(|&l| f64::from(l + target_entropy))
        .sum::<f64>()
        / log_prob.len() as f64;
    (-f64::from(log_alpha) * mean, -mean as f32)
}

/// Runs `a` and `b` side by side on the current rayon pool (the learner's, inside
/// `train_step`), or one after the other. Both orders compute the same values: the twin
/// critics share nothing.
fn join<A: Send, B: Send>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if parallel {
        rayon::join(a, b)
    } else {
        (a(), b())
    }
}

/// The pool for `threads` >= 2 (the twin critics in parallel), none for one thread.
fn learner_pool(threads: usize) -> Result<Option<std::sync::Arc<rayon::ThreadPool>>, LearnError> {
    if threads < 2 {
        return Ok(None);
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.min(2))
        .thread_name(|i| format!("sac-worker-{i}"))
        .build()
        .map(|pool| Some(std::sync::Arc::new(pool)))
        .map_err(|e| LearnError::Incompatible {
            algo: "sac",
            env: String::new(),
            reason: format!("cannot start {threads} worker threads: {e}"),
        })
}

/// `out[i] = min_k Q_k(x_i)`, and which critic attained it (the first on ties).
fn min_q(
    parallel: bool,
    critics: &[Mlp; 2],
    caches: &mut [MlpCache; 2],
    q_input: &[f32],
    b: usize,
    out: &mut [f32],
    argmin: &mut [u8],
) {
    let [c0, c1] = caches;
    let (q0, q1) = join(
        parallel,
        || critics[0].forward(c0, q_input, b),
        || critics[1].forward(c1, q_input, b),
    );
    for i in 0..b {
        let second = q1[i] < q0[i];
        out[i] = if second { q1[i] } else { q0[i] };
        argmin[i] = u8::from(second);
    }
}

/// Work buffers of the actor loss.
pub struct ActorScratch<'a> {
    /// `[b, d + a]` critic input.
    pub q_input: &'a mut [f32],
    /// `[b]` min over critics.
    pub min_q: &'a mut [f32],
    /// `[b]` which critic is the minimum.
    pub argmin: &'a mut [u8],
    /// `[b]` the rows grouped by the critic that is their minimum.
    pub rows: &'a mut [usize],
    /// `[b]` each critic's Q values.
    pub q_values: &'a mut [Vec<f32>; 2],
    /// `[b]` dL/dQ for one critic.
    pub d_q: &'a mut [f32],
    /// `[b, a]` dL/da.
    pub d_actions: &'a mut [f32],
    /// `[b]` dL/d(log pi).
    pub d_log_prob: &'a mut [f32],
    /// `[b, 2a]` dL/d(actor output).
    pub d_head: &'a mut [f32],
}

/// SAC's policy loss `mean(alpha log pi(a|s) - min_i Q_i(s, a))` for the sample `pi` already
/// drawn from the actor's last forward pass on `obs`; writes the actor's gradient (zeroed
/// first) without touching the critics' gradients. Returns the loss.
///
/// Each row's gradient with respect to the action comes only from the critic that is the
/// minimum on that row (the first on ties, as `torch.min` over the critics). Back-propagation
/// keeps rows apart, so each critic's cache is cut down to the rows it wins and each row goes
/// back through one critic: one batch of input-gradient products instead of two, with the
/// same result as running both critics on every row and keeping the minimum's gradient.
#[allow(clippy::too_many_arguments)]
pub fn sac_actor_backward(
    parallel: bool,
    actor: &mut Mlp,
    critics: &[Mlp; 2],
    actor_cache: &mut MlpCache,
    critic_caches: &mut [MlpCache; 2],
    pi: &SquashedSample,
    obs: &[f32],
    alpha: f32,
    s: ActorScratch<'_>,
    (d, a, b): (usize, usize, usize),
) -> f64 {
    concat_rows(obs, d, &pi.actions, a, b, s.q_input);
    let q_input = &*s.q_input;
    let [c0, c1] = critic_caches;
    let [q0, q1] = s.q_values;
    join(
        parallel,
        || q0[..b].copy_from_slice(critics[0].forward(c0, q_input, b)),
        || q1[..b].copy_from_slice(critics[1].forward(c1, q_input, b)),
    );
    // `rows` lists the rows critic 0 wins, then those critic 1 wins, each ascending.
    let mut loss = 0.0f64;
    let mut n0 = 0;
    for i in 0..b {
        let second = q1[i] < q0[i];
        s.argmin[i] = u8::from(second);
        s.min_q[i] = if second { q1[i] } else { q0[i] };
        loss += f64::from(alpha * pi.log_prob[i] - s.min_q[i]);
        if !second {
            s.rows[n0] = i;
            n0 += 1;
        }
    }
    let mut n1 = n0;
    for i in 0..b {
        if s.argmin[i] == 1 {
            s.rows[n1] = i;
            n1 += 1;
        }
    }
    loss /= b as f64;
    s.d_q[..b].fill(-1.0 / b as f32);
    let d_q = &s.d_q[..b];
    let (rows0, rows1) = s.rows[..b].split_at(n0);
    let through = |critic: &Mlp, cache: &mut MlpCache, rows: &[usize]| {
        if !rows.is_empty() {
            cache.retain_rows(rows);
            critic.input_grad(cache, &d_q[..rows.len()]);
        }
    };
    join(
        parallel,
        || through(&critics[0], c0, rows0),
        || through(&critics[1], c1, rows1),
    );
    for (cache, rows) in [(&*c0, rows0), (&*c1, rows1)] {
        if rows.is_empty() {
            continue;
        }
        let d_input = cache.input_gradient();
        for (j, &i) in rows.iter().enumerate() {
            s.d_actions[i * a..(i + 1) * a]
                .copy_from_slice(&d_input[j * (d + a) + d..(j + 1) * (d + a)]);
        }
    }
    s.d_log_prob[..b].fill(alpha / b as f32);
    pi.head_grad(s.d_actions, s.d_log_prob, a, b, s.d_head);
    actor.backward_fresh(actor_cache, &s.d_head[..b * 2 * a]);
    loss
}

impl Learner for Sac {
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
        let a = action.len();
        if self.collector.warming_up() {
            self.collector.random_action(&mut action);
        } else {
            let s = &mut self.scratch;
            let head = self
                .actor
                .forward(&mut s.next_actor_cache, self.collector.policy_obs(), 1);
            s.next_pi.fill_noise(&mut self.collector.rng, a);
            s.next_pi.squash(head, a, 1);
            action.copy_from_slice(&s.next_pi.actions[..a]);
        }
        let finished = self.collector.step(&action);
        self.scratch.action = action;
        let finished = finished?;
        if self.collector.should_train() {
            for g in 0..self.collector.gradient_steps() {
                interrupt.check()?;
                self.train_step(u64::from(g))?;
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
        // The policy that leaves training computes in f32 (see `Mlp::f32_copy`).
        let actor = self.actor.f32_copy();
        let mut cache = MlpCache::new(&actor, 1);
        let a = self.collector.act_dim();
        off_policy::evaluate(
            &self.spec,
            self.total_steps(),
            episodes,
            seed,
            self.collector.normalizer(),
            interrupt,
            |obs, out| {
                let head = actor.forward(&mut cache, obs, 1);
                for j in 0..a {
                    out[j] = head[j].tanh();
                }
            },
        )
    }

    fn act(&self, observation: &[f32], deterministic: bool) -> Result<Vec<f32>, LearnError> {
        let mut rng = LearnRng::seed_from_u64(rand::random());
        self.policy().act(observation, deterministic, &mut rng)
    }

    fn policy(&self) -> Policy {
        self.collector
            .policy(&self.spec, PolicyHead::SquashedGaussian, &self.actor)
    }

    fn save(&self) -> Result<Vec<u8>, LearnError> {
        let mut w = CheckpointWriter::new();
        w.meta("spec", &self.spec)?;
        w.meta("config", &self.config)?;
        w.f32("actor.params", self.actor.params());
        for (i, (c, t)) in self.critics.iter().zip(&self.critic_targets).enumerate() {
            w.f32(&format!("critic{}.params", i + 1), c.params());
            w.f32(&format!("critic{}_target.params", i + 1), t.params());
        }
        if let (Some([v, vt]), Some(opt)) = (&self.value, &self.value_opt) {
            w.f32("value.params", v.params());
            w.f32("value_target.params", vt.params());
            opt.save(&mut w, "value_opt")?;
        }
        self.actor_opt.save(&mut w, "actor_opt")?;
        Adam::save_all(&self.critic_opts, &mut w, "critic_opts")?;
        self.ent_coef_opt.save(&mut w, "ent_coef_opt")?;
        w.meta("log_ent_coef", &self.log_ent_coef)?;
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
        // The step size and tau are read from the config at every gradient step; alpha and
        // the entropy target are kept in the learner's own form.
        if let EntCoef::Fixed(alpha) = r.config.ent_coef
            && r.config.ent_coef != self.config.ent_coef
        {
            self.log_ent_coef = (alpha as f32).ln();
        }
        if r.config.target_entropy != self.config.target_entropy {
            self.target_entropy = r.config.target_entropy.value(self.collector.act_dim());
        }
        self.config = r.config;
        self.spec.hyperparams = r.overrides;
        Ok(r.changes)
    }

    fn set_total_steps(&mut self, total_steps: u64) {
        self.spec.total_steps = total_steps;
    }
}

// --- serde for the "auto" / number hyperparameters -------------------------------------------

impl Serialize for EntCoef {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            EntCoef::Auto { initial: 1.0 } => s.serialize_str("auto"),
            EntCoef::Auto { initial } => s.serialize_str(&format!("auto_{initial}")),
            EntCoef::Fixed(x) => s.serialize_f64(x),
        }
    }
}

impl<'de> Deserialize<'de> for EntCoef {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        number_or_word(
            d,
            "\"auto\", \"auto_<initial>\" or a number",
            EntCoef::Fixed,
            |t| match t {
                "auto" => Some(EntCoef::Auto { initial: 1.0 }),
                _ => t
                    .strip_prefix("auto_")
                    .and_then(|x| x.parse().ok())
                    .map(|initial| EntCoef::Auto { initial }),
            },
        )
    }
}

impl Serialize for TargetEntropy {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            TargetEntropy::Auto => s.serialize_str("auto"),
            TargetEntropy::Value(x) => s.serialize_f64(x),
        }
    }
}

impl<'de> Deserialize<'de> for TargetEntropy {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        number_or_word(d, "\"auto\" or a number", TargetEntropy::Value, |t| {
            (t == "auto").then_some(TargetEntropy::Auto)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::VecSink;
    use serde_json::json;

    /// A tiny SAC Pendulum learner that trains from step 50 on.
    fn learner(ent_coef: serde_json::Value) -> Sac {
        Sac::new(LearnerSpec {
            algo: super::super::Algo::Sac,
            env_id: "Pendulum-v1".into(),
            env_params: Default::default(),
            hyperparams: hyper::params([
                ("net_arch", json!([16, 16])),
                ("batch_size", json!(16)),
                ("buffer_size", json!(1000)),
                ("learning_starts", json!(50)),
                ("ent_coef", ent_coef),
            ]),
            seed: 3,
            total_steps: 1000,
        })
        .expect("build")
    }

    fn run(learner: &mut Sac, steps: usize) {
        let mut sink = VecSink::default();
        for _ in 0..steps {
            learner.step(&mut sink).expect("step");
        }
    }

    #[test]
    fn a_changed_learning_rate_reaches_every_optimiser() {
        let mut l = learner(json!("auto"));
        run(&mut l, 55);
        let rates = |l: &Sac| {
            let opts = [
                &l.actor_opt,
                &l.critic_opts[0],
                &l.critic_opts[1],
                &l.ent_coef_opt,
            ];
            opts.map(|o| o.config.learning_rate)
        };
        assert_eq!(rates(&l), [1e-3; 4], "the Pendulum preset's 1e-3");
        l.update_hyperparams(&hyper::params([("learning_rate", json!(2e-4))]))
            .expect("update");
        run(&mut l, 1);
        assert_eq!(rates(&l), [2e-4; 4]);
    }

    #[test]
    fn a_changed_tau_is_the_targets_polyak_coefficient() {
        let mut l = learner(json!("auto"));
        run(&mut l, 55);
        assert_ne!(l.critic_targets[0].params(), l.critics[0].params());
        l.update_hyperparams(&hyper::params([("tau", json!(1.0))]))
            .expect("update");
        run(&mut l, 1);
        for (target, critic) in l.critic_targets.iter().zip(&l.critics) {
            assert_eq!(target.params(), critic.params());
        }
    }

    #[test]
    fn a_fixed_ent_coef_and_the_entropy_target_change() {
        let mut l = learner(json!(0.1));
        run(&mut l, 55);
        assert_eq!(l.ent_coef(), 0.1f32.ln().exp());
        let changed = l
            .update_hyperparams(&hyper::params([
                ("ent_coef", json!(0.05)),
                ("target_entropy", json!(-2.0)),
            ]))
            .expect("update");
        let names: Vec<_> = changed.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["ent_coef", "target_entropy"]);
        run(&mut l, 5);
        // A fixed coefficient is not trained: it stays where the change put it.
        assert_eq!(l.ent_coef(), 0.05f32.ln().exp());
        assert_eq!(l.target_entropy, -2.0);
    }

    #[test]
    fn a_tuned_ent_coef_cannot_change_nor_become_fixed() {
        for (start, to) in [
            (json!("auto"), json!(0.2)),
            (json!("auto"), json!("auto_0.5")),
            (json!(0.1), json!("auto")),
        ] {
            let mut l = learner(start.clone());
            let before = l.config.clone();
            let e = l
                .update_hyperparams(&hyper::params([("ent_coef", to.clone())]))
                .expect_err("refused")
                .to_string();
            assert!(
                e.contains("a tuned one cannot change"),
                "{start} -> {to}: {e}"
            );
            assert_eq!(l.config, before);
        }
        // Setting a tuned one to what it is changes nothing, and is no error.
        let mut l = learner(json!("auto"));
        let same = hyper::params([("ent_coef", json!("auto"))]);
        assert_eq!(l.update_hyperparams(&same).expect("same"), []);
        let e = l
            .update_hyperparams(&hyper::params([("batch_size", json!(8))]))
            .expect_err("fixed")
            .to_string();
        assert!(
            e.ends_with("those that can: learning_rate, tau, ent_coef, target_entropy"),
            "{e}"
        );
    }
}

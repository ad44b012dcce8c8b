//! The learners: one file per algorithm, on a shared off-policy core.
//!
//! - [`td3`]: TD3 (Fujimoto et al. 2018), twin critics, delayed policy, target smoothing.
//! - [`ddpg`]: DDPG (Lillicrap et al. 2016) as a TD3 configuration: one critic, no delay, no
//!   target smoothing, Gaussian or Ornstein-Uhlenbeck exploration noise.
//! - [`sac`]: SAC (Haarnoja et al. 2018), twin critics, tanh-squashed Gaussian policy,
//!   automatic entropy tuning, and optionally the separate value network of the original paper
//!   (the handbook's "SAC2").
//! - [`ppo`]: PPO (Schulman et al. 2017), clipped objective or adaptive KL penalty, GAE, on
//!   vectorised environments.
//! - [`a2c`]: A2C (Mnih et al. 2016) for discrete actions, RMSprop or Adam, n-step returns on
//!   vectorised environments; A3C as `workers = N` threads sharing the global weights.
//! - [`reinforce`]: Monte-Carlo policy gradient (Williams 1992) for discrete actions, with an
//!   optional learned baseline.
//! - [`dqn`]: DQN (Mnih et al. 2015) on discrete actions, with Double DQN, the dueling
//!   network and prioritised replay as options.
//!
//! A learner advances in small units ([`Learner::step`]: one environment step plus the gradient
//! updates due after it), so the job runner can stop, checkpoint and report between units.
//! Metrics go out through a [`MetricsSink`]; learners know nothing about jobs or gRPC.

pub mod a2c;
pub mod categorical;
pub mod ddpg;
pub mod dqn;
mod error;
pub mod hyper;
mod interrupt;
mod metrics;
pub mod noise;
pub mod normalize;
mod off_policy;
mod on_policy;
mod onnx_export;
pub mod policy;
pub mod ppo;
pub mod reinforce;
pub mod sac;
pub mod td3;

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

pub use error::LearnError;
pub use hyper::{Change, HyperParams, Schedule};
pub use interrupt::Interrupt;
pub use metrics::{EpisodeMetrics, EvalMetrics, MetricsSink, VecSink};

use dojo_envs::Params;

/// The algorithms dojo runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// Deep Deterministic Policy Gradient.
    Ddpg,
    /// Twin Delayed DDPG.
    Td3,
    /// Soft Actor-Critic.
    Sac,
    /// Proximal Policy Optimization.
    Ppo,
    /// Advantage Actor-Critic (A3C with `workers` > 1), discrete actions.
    A2c,
    /// Monte-Carlo policy gradient, discrete actions.
    Reinforce,
    /// Deep Q-Network (discrete actions).
    Dqn,
}

impl Algo {
    /// Every algorithm, in the order listings show them.
    pub const ALL: [Algo; 7] = [
        Algo::Ddpg,
        Algo::Td3,
        Algo::Sac,
        Algo::Ppo,
        Algo::Dqn,
        Algo::A2c,
        Algo::Reinforce,
    ];

    /// The kinds of action space it runs on, as ListAlgorithms names them.
    pub fn action_spaces(self) -> &'static [&'static str] {
        match self {
            Algo::Ddpg | Algo::Td3 | Algo::Sac | Algo::Ppo => &["box"],
            Algo::Dqn | Algo::A2c | Algo::Reinforce => &["discrete"],
        }
    }

    /// The lowercase name used on the command line and in the API.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Ddpg => "ddpg",
            Algo::Td3 => "td3",
            Algo::Sac => "sac",
            Algo::Ppo => "ppo",
            Algo::A2c => "a2c",
            Algo::Reinforce => "reinforce",
            Algo::Dqn => "dqn",
        }
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Algo {
    type Err = LearnError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Algo::ALL
            .into_iter()
            .find(|a| a.name() == s.to_ascii_lowercase())
            .ok_or_else(|| LearnError::UnknownAlgo {
                name: s.to_owned(),
                available: Algo::ALL.map(Algo::name).join(", "),
            })
    }
}

/// Everything needed to build a learner: what to learn on and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerSpec {
    /// Algorithm.
    pub algo: Algo,
    /// Environment id (`dojo_envs::make`).
    pub env_id: String,
    /// Environment parameters.
    pub env_params: Params,
    /// Hyperparameter overrides on top of the algorithm's defaults and the environment preset.
    pub hyperparams: HyperParams,
    /// Seed of every random choice the learner makes (networks, sampling, episodes).
    pub seed: u64,
    /// Environment steps the run will take; linear schedules decay over it.
    pub total_steps: u64,
}

/// A learner that trains in small units and can be checkpointed between them.
pub trait Learner: Send {
    /// The spec it was built from, with hyperparameters fully resolved.
    fn spec(&self) -> &LearnerSpec;

    /// The resolved configuration as JSON (every hyperparameter, with its value).
    fn config_json(&self) -> serde_json::Value;

    /// Environment steps taken so far.
    fn total_steps(&self) -> u64;

    /// Episodes finished so far.
    fn episodes(&self) -> u64;

    /// One unit of training: for the off-policy learners one environment step and the updates
    /// due after it, for PPO one rollout and its epochs. Finished episodes are reported to
    /// `sink`. A non-finite loss is [`LearnError::Diverged`].
    fn step(&mut self, sink: &mut dyn MetricsSink) -> Result<(), LearnError> {
        self.step_interruptible(sink, &Interrupt::new())
    }

    /// [`Learner::step`], abandoned with [`LearnError::Interrupted`] between two of its
    /// indivisible pieces (an environment step, a gradient or minibatch step) once `interrupt`
    /// is due. An interrupted learner is partway through the unit and must not be saved.
    fn step_interruptible(
        &mut self,
        sink: &mut dyn MetricsSink,
        interrupt: &Interrupt,
    ) -> Result<(), LearnError>;

    /// Runs `episodes` deterministic episodes on a separate environment instance seeded from
    /// `seed`, leaving training state untouched.
    fn evaluate(&self, episodes: u32, seed: u64) -> Result<EvalMetrics, LearnError> {
        self.evaluate_interruptible(episodes, seed, &Interrupt::new())
    }

    /// [`Learner::evaluate`], abandoned with [`LearnError::Interrupted`] between two
    /// environment steps once `interrupt` is due (the training state is untouched either way).
    fn evaluate_interruptible(
        &self,
        episodes: u32,
        seed: u64,
        interrupt: &Interrupt,
    ) -> Result<EvalMetrics, LearnError>;

    /// The policy's action for one observation, in the environment's action units.
    fn act(&self, observation: &[f32], deterministic: bool) -> Result<Vec<f32>, LearnError>;

    /// A copy of the current policy, to serve or export independently of training.
    fn policy(&self) -> policy::Policy;

    /// The whole training state (networks, optimisers, replay buffer, counters, RNG) as bytes.
    fn save(&self) -> Result<Vec<u8>, LearnError>;

    /// Changes hyperparameters between two units (UpdateJob): only those of the algorithm's
    /// `CHANGEABLE` list, each checked as at the start of a run ([`hyper::retune`]). The new
    /// values are in the spec and config from then on, so [`Learner::save`] carries them.
    /// Returns what differs; on an error nothing has changed.
    fn update_hyperparams(&mut self, changes: &HyperParams) -> Result<Vec<Change>, LearnError>;

    /// Changes the run's budget. Schedules (`"lin_<start>"`) are a function of the progress
    /// `steps / total_steps` with the budget of the moment, as SB3's `progress_remaining`: a
    /// changed budget moves the value to where a run started with that budget would be.
    fn set_total_steps(&mut self, total_steps: u64);
}

/// The box of `env`'s actions, for an algorithm that acts with real numbers; the continuous
/// learners call this before building anything, so a discrete environment is refused by name.
pub fn box_actions(
    algo: Algo,
    env: &dojo_envs::EnvSpec,
) -> Result<dojo_envs::BoxSpace, LearnError> {
    match &env.action_space {
        dojo_envs::ActionSpace::Box(b) => Ok(b.clone()),
        other => Err(LearnError::Incompatible {
            algo: algo.name(),
            env: env.id.clone(),
            reason: format!(
                "its actions are {}, and {algo} needs continuous actions (a Box)",
                other.describe()
            ),
        }),
    }
}

/// The number of `env`'s discrete actions, for an algorithm that chooses among them; the
/// discrete learners call this before building anything, so a box is refused by name.
pub fn discrete_actions(algo: Algo, env: &dojo_envs::EnvSpec) -> Result<usize, LearnError> {
    match &env.action_space {
        dojo_envs::ActionSpace::Discrete(d) if d.n >= 1 => Ok(d.n),
        other => Err(LearnError::Incompatible {
            algo: algo.name(),
            env: env.id.clone(),
            reason: format!(
                "its actions are {}, and {algo} needs discrete actions (a Discrete(n)); a \
                 continuous environment may have a discrete form (CartPole-v1 with continuous = \
                 false, LunarLander-v3)",
                other.describe()
            ),
        }),
    }
}

/// Refuses an environment whose kind of action space `algo` does not run on
/// ([`Algo::action_spaces`]).
fn check_action_space(algo: Algo, env: &dojo_envs::EnvSpec) -> Result<(), LearnError> {
    if algo.action_spaces().contains(&"discrete") {
        discrete_actions(algo, env).map(drop)
    } else {
        box_actions(algo, env).map(drop)
    }
}

/// The hyperparameters a running job of `algo` may change (UpdateJob).
pub fn changeable_hyperparameters(algo: Algo) -> &'static [&'static str] {
    use hyper::Config;
    match algo {
        Algo::Ddpg => ddpg::DdpgConfig::CHANGEABLE,
        Algo::Td3 => td3::Td3Config::CHANGEABLE,
        Algo::Sac => sac::SacConfig::CHANGEABLE,
        Algo::Ppo => ppo::PpoConfig::CHANGEABLE,
        Algo::A2c => a2c::A2cConfig::CHANGEABLE,
        Algo::Reinforce => reinforce::ReinforceConfig::CHANGEABLE,
        Algo::Dqn => dqn::DqnConfig::CHANGEABLE,
    }
}

/// What `changes` would make of a run of `spec`, checked as a running learner checks them
/// ([`Learner::update_hyperparams`]), without one: the full configuration after the change
/// (for `resolved_hyperparams`) and what differs. For accepting an UpdateJob before the
/// learner, maybe not in memory, takes it.
pub fn check_update(
    spec: &LearnerSpec,
    changes: &HyperParams,
) -> Result<(serde_json::Value, Vec<Change>), LearnError> {
    fn run<C: hyper::Config>(
        spec: &LearnerSpec,
        changes: &HyperParams,
    ) -> Result<(serde_json::Value, Vec<Change>), LearnError> {
        let current: C = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
        let r = hyper::retune(&spec.env_id, &spec.hyperparams, &current, changes)?;
        Ok((
            serde_json::to_value(r.config).unwrap_or_default(),
            r.changes,
        ))
    }
    match spec.algo {
        Algo::Ddpg => run::<ddpg::DdpgConfig>(spec, changes),
        Algo::Td3 => run::<td3::Td3Config>(spec, changes),
        Algo::Sac => run::<sac::SacConfig>(spec, changes),
        Algo::Ppo => run::<ppo::PpoConfig>(spec, changes),
        Algo::A2c => run::<a2c::A2cConfig>(spec, changes),
        Algo::Reinforce => run::<reinforce::ReinforceConfig>(spec, changes),
        Algo::Dqn => run::<dqn::DqnConfig>(spec, changes),
    }
}

/// Builds a fresh learner.
pub fn build(spec: LearnerSpec) -> Result<Box<dyn Learner>, LearnError> {
    Ok(match spec.algo {
        Algo::Ddpg => Box::new(ddpg::build(spec)?),
        Algo::Td3 => Box::new(td3::Td3::new(spec)?),
        Algo::Sac => Box::new(sac::Sac::new(spec)?),
        Algo::Ppo => Box::new(ppo::Ppo::new(spec)?),
        Algo::A2c => Box::new(a2c::A2c::new(spec)?),
        Algo::Reinforce => Box::new(reinforce::Reinforce::new(spec)?),
        Algo::Dqn => Box::new(dqn::Dqn::new(spec)?),
    })
}

/// Rebuilds a learner from [`Learner::save`] bytes, exactly where it was.
pub fn restore(bytes: &[u8]) -> Result<Box<dyn Learner>, LearnError> {
    let state = crate::checkpoint::Checkpoint::from_bytes(bytes)?;
    let spec: LearnerSpec = state.meta("spec")?;
    Ok(match spec.algo {
        Algo::Ddpg | Algo::Td3 => Box::new(td3::Td3::restore(spec, &state)?),
        Algo::Sac => Box::new(sac::Sac::restore(spec, &state)?),
        Algo::Ppo => Box::new(ppo::Ppo::restore(spec, &state)?),
        Algo::A2c => Box::new(a2c::A2c::restore(spec, &state)?),
        Algo::Reinforce => Box::new(reinforce::Reinforce::restore(spec, &state)?),
        Algo::Dqn => Box::new(dqn::Dqn::restore(spec, &state)?),
    })
}

/// What a job started from a checkpoint of a run of `algo` (StartJob's `init_from`) must
/// share with that run: what shapes its networks and statistics, and with `replay_buffer`
/// what shapes the buffer. Every other hyperparameter is the new job's own.
pub fn shaping_hyperparameters(algo: Algo, replay_buffer: bool) -> Vec<&'static str> {
    use hyper::Config;
    let mut names = match algo {
        Algo::Ddpg => ddpg::DdpgConfig::SHAPING,
        Algo::Td3 => td3::Td3Config::SHAPING,
        Algo::Sac => sac::SacConfig::SHAPING,
        Algo::Ppo => ppo::PpoConfig::SHAPING,
        Algo::A2c => a2c::A2cConfig::SHAPING,
        Algo::Reinforce => reinforce::ReinforceConfig::SHAPING,
        Algo::Dqn => dqn::DqnConfig::SHAPING,
    }
    .to_vec();
    if replay_buffer {
        names.extend_from_slice(off_policy::BUFFER_SHAPING);
    }
    names
}

/// Checks that a run of `spec` (resolved to `config`) can start from a checkpoint of a run
/// of `source` (resolved to `source_config`): the same algorithm, observation and action
/// sizes and goal structure, and the same [`shaping_hyperparameters`]. For refusing an
/// `init_from` at submission, before the checkpoint is read; [`init_from`] checks the same.
pub fn check_init_from(
    source: &LearnerSpec,
    source_config: &serde_json::Value,
    spec: &LearnerSpec,
    config: &serde_json::Value,
    replay_buffer: bool,
) -> Result<(), LearnError> {
    let refuse = |reason: String| Err(LearnError::CannotInherit { reason });
    if source.algo != spec.algo {
        return refuse(format!(
            "it was written by {}, and this spec's algorithm is {}",
            source.algo, spec.algo
        ));
    }
    if replay_buffer && matches!(spec.algo, Algo::Ppo | Algo::A2c | Algo::Reinforce) {
        return refuse(format!(
            "{} has no replay buffer to take; leave replay_buffer unset",
            spec.algo
        ));
    }
    let (from, to) = (
        dojo_envs::spec(&source.env_id, &source.env_params)?,
        dojo_envs::spec(&spec.env_id, &spec.env_params)?,
    );
    let sizes = |e: &dojo_envs::EnvSpec| {
        (
            e.observation_space.dim(),
            e.action_space.dim(),
            e.goal.is_some(),
        )
    };
    if sizes(&from) != sizes(&to) {
        let show = |(d, a, goal): (usize, usize, bool)| {
            let goal = if goal { ", goal-conditioned" } else { "" };
            format!("{d} observation and {a} action values{goal}")
        };
        return refuse(format!(
            "its environment {} has {}, this spec's {} has {}",
            source.env_id,
            show(sizes(&from)),
            spec.env_id,
            show(sizes(&to))
        ));
    }
    let shaping = shaping_hyperparameters(spec.algo, replay_buffer);
    for name in &shaping {
        let (was, is) = (&source_config[name], &config[name]);
        if was != is {
            return refuse(format!(
                "its {name} is {was}, this spec's {is}; a job started from a checkpoint keeps \
                 the source's {}",
                shaping.join(", ")
            ));
        }
    }
    Ok(())
}

/// Builds a learner of `spec` that starts from another run's checkpoint `bytes` (StartJob's
/// `init_from`): it takes the networks, optimiser states, observation statistics and step
/// counts, and with `replay_buffer` the replay buffer, and is otherwise new (its spec's
/// hyperparameters, environment and generators). [`LearnError::CannotInherit`] when the two
/// runs differ in what that state depends on.
pub fn init_from(
    spec: LearnerSpec,
    bytes: &[u8],
    replay_buffer: bool,
) -> Result<Box<dyn Learner>, LearnError> {
    let state = crate::checkpoint::Checkpoint::from_bytes(bytes)?;
    let source: LearnerSpec = state.meta("spec")?;
    let source_config: serde_json::Value = state.meta("config")?;
    let config = resolve(&spec)?.config;
    check_init_from(&source, &source_config, &spec, &config, replay_buffer)?;
    Ok(match spec.algo {
        Algo::Ddpg => {
            let mut learner = ddpg::build(spec)?;
            learner.inherit(&state, replay_buffer)?;
            Box::new(learner)
        }
        Algo::Td3 => {
            let mut learner = td3::Td3::new(spec)?;
            learner.inherit(&state, replay_buffer)?;
            Box::new(learner)
        }
        Algo::Sac => {
            let mut learner = sac::Sac::new(spec)?;
            learner.inherit(&state, replay_buffer)?;
            Box::new(learner)
        }
        Algo::Ppo => {
            let mut learner = ppo::Ppo::new(spec)?;
            learner.inherit(&state)?;
            Box::new(learner)
        }
        Algo::A2c => {
            let mut learner = a2c::A2c::new(spec)?;
            learner.inherit(&state)?;
            Box::new(learner)
        }
        Algo::Reinforce => {
            let mut learner = reinforce::Reinforce::new(spec)?;
            learner.inherit(&state)?;
            Box::new(learner)
        }
        Algo::Dqn => {
            let mut learner = dqn::Dqn::new(spec)?;
            learner.inherit(&state, replay_buffer)?;
            Box::new(learner)
        }
    })
}

/// An algorithm's defaults (Stable-Baselines3's) as a JSON object of hyperparameters.
pub fn default_hyperparams(algo: Algo) -> serde_json::Value {
    let value = match algo {
        Algo::Ddpg => serde_json::to_value(ddpg::DdpgConfig::default()),
        Algo::Td3 => serde_json::to_value(td3::Td3Config::default()),
        Algo::Sac => serde_json::to_value(sac::SacConfig::default()),
        Algo::Ppo => serde_json::to_value(ppo::PpoConfig::default()),
        Algo::A2c => serde_json::to_value(a2c::A2cConfig::default()),
        Algo::Reinforce => serde_json::to_value(reinforce::ReinforceConfig::default()),
        Algo::Dqn => serde_json::to_value(dqn::DqnConfig::default()),
    };
    value.unwrap_or_default()
}

/// Checks that every name is a hyperparameter of `algo`. Resolving checks the same, but this
/// needs no values, so an unknown name can be reported before a value that could not be read.
pub fn check_hyperparameter_names<'n>(
    algo: Algo,
    names: impl IntoIterator<Item = &'n str>,
) -> Result<(), LearnError> {
    match algo {
        Algo::Ddpg => hyper::check_names::<ddpg::DdpgConfig>(names),
        Algo::Td3 => hyper::check_names::<td3::Td3Config>(names),
        Algo::Sac => hyper::check_names::<sac::SacConfig>(names),
        Algo::Ppo => hyper::check_names::<ppo::PpoConfig>(names),
        Algo::A2c => hyper::check_names::<a2c::A2cConfig>(names),
        Algo::Reinforce => hyper::check_names::<reinforce::ReinforceConfig>(names),
        Algo::Dqn => hyper::check_names::<dqn::DqnConfig>(names),
    }
}

/// The rl-baselines3-zoo preset of `algo` for `env_id` (empty where the zoo has none).
pub fn preset(algo: Algo, env_id: &str) -> HyperParams {
    use hyper::Config;
    match algo {
        Algo::Ddpg => ddpg::DdpgConfig::preset(env_id),
        Algo::Td3 => td3::Td3Config::preset(env_id),
        Algo::Sac => sac::SacConfig::preset(env_id),
        Algo::Ppo => ppo::PpoConfig::preset(env_id),
        Algo::A2c => a2c::A2cConfig::preset(env_id),
        Algo::Reinforce => reinforce::ReinforceConfig::preset(env_id),
        Algo::Dqn => dqn::DqnConfig::preset(env_id),
    }
}

/// What a spec resolves to before anything is built: the full configuration and the memory
/// the learner will take. For validating a job at submission.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Resolved {
    /// Every hyperparameter with its value (defaults, preset, overrides).
    pub config: serde_json::Value,
    /// Bytes the replay buffer with its hindsight index (PPO: the rollout buffer) allocates.
    pub buffer_bytes: u64,
    /// Bytes the networks, their optimiser states and the learner's work buffers allocate.
    pub model_bytes: u64,
    /// Multiply-add FLOPs of the largest piece of work between two [`Interrupt`] checks (a
    /// gradient step, a PPO minibatch step), which bounds how long a stop can take.
    pub update_flops: f64,
}

/// Checks a spec (environment, parameters, hyperparameters) without allocating the learner.
pub fn resolve(spec: &LearnerSpec) -> Result<Resolved, LearnError> {
    let env = dojo_envs::spec(&spec.env_id, &spec.env_params)?;
    check_action_space(spec.algo, &env)?;
    let (d, a) = (env.observation_space.dim(), env.action_space.dim());
    // The replay buffer, and the hindsight index beside it on goal environments.
    let replay = |n: usize, n_sampled_goal: u32| {
        let her = match env.goal {
            Some(_) if n_sampled_goal > 0 => crate::buffer::Her::bytes_for(n),
            _ => 0,
        };
        (crate::buffer::ReplayBuffer::bytes_for(n, d, a) + her) as u64
    };
    let (config, buffer_bytes, model_bytes, update_flops) = match spec.algo {
        Algo::Ddpg => {
            let c: ddpg::DdpgConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
            let buffer = replay(c.0.buffer_size, c.0.n_sampled_goal);
            let model = td3::Td3::model_bytes(&c.0, d, a);
            let flops = td3::Td3::update_flops(&c.0, d, a);
            (serde_json::to_value(c), buffer, model, flops)
        }
        Algo::Td3 => {
            let c: td3::Td3Config = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
            let buffer = replay(c.buffer_size, c.n_sampled_goal);
            let model = td3::Td3::model_bytes(&c, d, a);
            let flops = td3::Td3::update_flops(&c, d, a);
            (serde_json::to_value(c), buffer, model, flops)
        }
        Algo::Sac => {
            let c: sac::SacConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
            let buffer = replay(c.buffer_size, c.n_sampled_goal);
            let model = sac::Sac::model_bytes(&c, d, a);
            let flops = sac::Sac::update_flops(&c, d, a);
            (serde_json::to_value(c), buffer, model, flops)
        }
        Algo::Ppo => {
            // On-policy: the memory is one rollout, not a replay buffer.
            let c: ppo::PpoConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
            let buffer = crate::buffer::RolloutBuffer::bytes_for(c.n_steps, c.n_envs, d, a);
            let model = ppo::Ppo::model_bytes(&c, d, a);
            let flops = ppo::Ppo::update_flops(&c, d, a);
            (serde_json::to_value(c), buffer as u64, model, flops)
        }
        Algo::A2c => {
            let c: a2c::A2cConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
            let n = discrete_actions(Algo::A2c, &env)?;
            let one = crate::buffer::RolloutBuffer::bytes_for(c.n_steps, c.n_envs, d, 1);
            let buffer = c.workers as u64 * one as u64;
            let model = a2c::A2c::model_bytes(&c, d, n);
            let flops = a2c::A2c::update_flops(&c, d, n);
            (serde_json::to_value(c), buffer, model, flops)
        }
        Algo::Reinforce => {
            let c: reinforce::ReinforceConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
            let n = discrete_actions(Algo::Reinforce, &env)?;
            let limit = reinforce::Reinforce::episode_limit(&env)?;
            let buffer = reinforce::Reinforce::buffer_bytes(&c, d, limit);
            let model = reinforce::Reinforce::model_bytes(&c, d, n, limit);
            let flops = reinforce::Reinforce::update_flops(&c, d, n, limit);
            (serde_json::to_value(c), buffer, model, flops)
        }
        Algo::Dqn => {
            // One f32 per action: its index.
            let c: dqn::DqnConfig = hyper::resolve(&spec.env_id, &spec.hyperparams)?;
            let n = discrete_actions(Algo::Dqn, &env)?;
            let buffer = replay(c.buffer_size, 0) + dqn::Dqn::priority_bytes(&c);
            let model = dqn::Dqn::model_bytes(&c, d, n);
            let flops = dqn::Dqn::update_flops(&c, d, n);
            (serde_json::to_value(c), buffer, model, flops)
        }
    };
    Ok(Resolved {
        config: config.unwrap_or_default(),
        buffer_bytes,
        model_bytes,
        update_flops,
    })
}

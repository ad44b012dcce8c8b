//! The Gymnasium-shaped environment interface.

use crate::error::Result;
use crate::render::Frame;
use crate::spec::{EnvSpec, GoalSpec};

/// The random number generator every environment draws from (seeded per episode or per copy).
pub type EnvRng = rand_pcg::Pcg64Mcg;

/// What `step` returns, borrowing the observation from the environment so stepping allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<'a> {
    /// Observation after the step.
    pub observation: &'a [f32],
    /// Reward for the transition.
    pub reward: f64,
    /// The episode reached a terminal state of the task (do not bootstrap from `observation`).
    pub terminated: bool,
    /// The episode was cut by the time limit (do bootstrap). As in Gymnasium's `TimeLimit`, this
    /// can be true together with `terminated` on the last allowed step; `terminated` wins.
    pub truncated: bool,
}

impl Step<'_> {
    /// Whether the episode is over for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Options for `reset` beyond the seed, like Gymnasium's `options` dict.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResetOptions {
    /// Start from this physical state instead of a random one. Pendulum takes `[theta, theta_dot]`
    /// (theta = 0 upright), CartPole `[x, x_dot, theta, theta_dot]`, MountainCar `[position,
    /// velocity]`, Acrobot `[theta1, theta2, dtheta1, dtheta2]`; the others reject it.
    pub state: Option<Vec<f64>>,
}

impl ResetOptions {
    /// Options that start the episode from an explicit state.
    pub fn with_state(state: impl Into<Vec<f64>>) -> Self {
        Self {
            state: Some(state.into()),
        }
    }
}

/// A single environment: `reset` then `step` until the episode is done, as in Gymnasium.
pub trait Env: Send {
    /// The spaces, limits and goal layout.
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode and returns its first observation.
    ///
    /// `Some(seed)` reseeds the environment's generator, so the same seed gives the same episode;
    /// `None` continues the current stream (drawing a seed from the OS on the very first reset).
    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<&[f32]>;

    /// Applies `action` for one step. Errors (never panics) before the first reset, after the
    /// episode ended, on a wrong-length action and on a non-finite action value. Finite values
    /// outside the action space are clipped, as the Gymnasium environments do.
    fn step(&mut self, action: &[f32]) -> Result<Step<'_>>;

    /// The complete state (physics, episode counters, generator) as bytes, so that after
    /// [`Env::load_state`] into an identically made environment every later step is bit-identical.
    fn save_state(&self) -> Result<Vec<u8>>;

    /// Restores a state from [`Env::save_state`] of an environment made with the same id and
    /// parameters.
    fn load_state(&mut self, state: &[u8]) -> Result<()>;

    /// The current observation (after the last reset or step).
    fn observation(&self) -> &[f32];

    /// A picture of the current state. Built only when called, so stepping without it costs
    /// nothing; calling it changes nothing (the trajectory stays bit-identical).
    fn frame(&self) -> Frame;

    /// The goal-environment view of this environment, if it has goals.
    fn as_goal_env(&self) -> Option<&dyn GoalEnv> {
        None
    }
}

/// The goal-conditioned extension (Gymnasium-Robotics' `GoalEnv`), used for hindsight relabeling.
pub trait GoalEnv {
    /// Layout of the flat observation and the reward rule.
    fn goal_spec(&self) -> &GoalSpec;

    /// The goal the current state achieves (for FetchReach, the gripper position).
    fn achieved_goal(&self) -> &[f32];

    /// The goal of the current episode.
    fn desired_goal(&self) -> &[f32];

    /// The reward for `achieved` under goal `desired`, exactly as `step` computes it.
    fn compute_reward(&self, achieved: &[f32], desired: &[f32]) -> f64 {
        self.goal_spec().compute_reward(achieved, desired)
    }
}

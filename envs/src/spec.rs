//! What an environment is, as data: spaces, time limit, threshold, goal layout.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::space::{ActionSpace, BoxSpace};

/// The static description of an environment, as Gymnasium's `EnvSpec` plus its spaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Registry id, e.g. `Pendulum-v1`.
    pub id: String,
    /// Observation space (for goal environments: observation, achieved goal and desired goal
    /// concatenated, see [`GoalSpec`]).
    pub observation_space: BoxSpace,
    /// Action space: a box of reals or `Discrete(n)`.
    pub action_space: ActionSpace,
    /// Steps after which an episode is truncated; `None` for no limit.
    pub max_episode_steps: Option<u32>,
    /// Mean return over 100 episodes at which the task counts as solved.
    pub reward_threshold: Option<f64>,
    /// Present for goal-conditioned environments.
    pub goal: Option<GoalSpec>,
}

/// Where the parts of a goal environment's observation lie, and how its reward is computed.
///
/// Gymnasium-Robotics returns a dict `{observation, achieved_goal, desired_goal}`; dojo returns
/// the three concatenated in that order, so every learner and buffer sees one flat vector and
/// hindsight relabeling only needs these ranges and [`GoalSpec::compute_reward`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalSpec {
    /// The `observation` part of the flat vector.
    pub observation: Range<usize>,
    /// The `achieved_goal` part.
    pub achieved_goal: Range<usize>,
    /// The `desired_goal` part.
    pub desired_goal: Range<usize>,
    /// Success when the goal distance is below this (metres).
    pub distance_threshold: f32,
    /// Sparse (`-1` / `0`) or dense (`-distance`) reward.
    pub reward_type: RewardType,
}

/// The reward of a goal environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RewardType {
    /// `-(distance > threshold)`: -1 until the goal is reached, then 0.
    Sparse,
    /// `-distance`.
    Dense,
}

impl GoalSpec {
    /// Euclidean distance between an achieved and a desired goal.
    pub fn distance(achieved: &[f32], desired: &[f32]) -> f32 {
        achieved
            .iter()
            .zip(desired)
            .map(|(a, d)| (a - d) * (a - d))
            .sum::<f32>()
            .sqrt()
    }

    /// The reward for reaching `achieved` when `desired` was asked: Gymnasium-Robotics'
    /// `compute_reward`, a pure function so that hindsight relabeling needs no environment.
    pub fn compute_reward(&self, achieved: &[f32], desired: &[f32]) -> f64 {
        let d = Self::distance(achieved, desired);
        match self.reward_type {
            RewardType::Sparse => -f64::from(u8::from(d > self.distance_threshold)),
            RewardType::Dense => -f64::from(d),
        }
    }

    /// Whether `achieved` is within the distance threshold of `desired` (Gymnasium's `is_success`).
    pub fn is_success(&self, achieved: &[f32], desired: &[f32]) -> bool {
        Self::distance(achieved, desired) < self.distance_threshold
    }
}

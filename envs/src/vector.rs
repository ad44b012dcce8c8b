//! The vectorised form: N copies of one environment stepped together.

use crate::error::Result;
use crate::render::Frame;
use crate::spec::EnvSpec;

/// What one vectorised step returns; every slice has one row per copy.
///
/// A copy whose episode ended in this step has already been reset (Stable-Baselines3's
/// convention): its row of `observations` is the first observation of the next episode and the
/// observation the episode really ended on is in `final_observations`, which a learner needs to
/// bootstrap a truncated episode correctly.
#[derive(Debug, Clone, Copy)]
pub struct VecStep<'a> {
    /// `[num_envs * obs_dim]`, after automatic resets.
    pub observations: &'a [f32],
    /// Reward of each copy's transition.
    pub rewards: &'a [f64],
    /// Copy reached a terminal state.
    pub terminated: &'a [bool],
    /// Copy hit the time limit.
    pub truncated: &'a [bool],
    /// `[num_envs * obs_dim]`; row `i` is the last observation of the episode that ended, valid
    /// where `terminated[i] || truncated[i]`.
    pub final_observations: &'a [f32],
    /// Undiscounted return of the episode that ended, valid where it ended.
    pub episode_returns: &'a [f64],
    /// Length of the episode that ended, valid where it ended.
    pub episode_lengths: &'a [u32],
}

impl VecStep<'_> {
    /// Whether copy `i`'s episode ended in this step.
    pub fn done(&self, i: usize) -> bool {
        self.terminated[i] || self.truncated[i]
    }
}

/// N copies of one environment with per-copy automatic reset.
pub trait VecEnv: Send {
    /// The spec every copy shares.
    fn spec(&self) -> &EnvSpec;

    /// Number of copies.
    fn num_envs(&self) -> usize;

    /// Resets every copy; with `Some(seed)` copy `i` is seeded with `seed + i`, as in
    /// Stable-Baselines3. Returns `[num_envs * obs_dim]` observations.
    fn reset(&mut self, seed: Option<u64>) -> Result<&[f32]>;

    /// Steps every copy with its row of `actions` (`[num_envs * act_dim]`).
    fn step(&mut self, actions: &[f32]) -> Result<VecStep<'_>>;

    /// The state of every copy as bytes; see [`crate::Env::save_state`].
    fn save_state(&self) -> Result<Vec<u8>>;

    /// Restores a state from [`VecEnv::save_state`] of an identically made vectorised env.
    fn load_state(&mut self, state: &[u8]) -> Result<()>;

    /// The current observations, `[num_envs * obs_dim]`.
    fn observations(&self) -> &[f32];

    /// A picture of copy `i`'s current state; an error when `i` is not a copy.
    fn frame(&self, i: usize) -> Result<Frame>;
}

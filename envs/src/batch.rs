//! One implementation of episode bookkeeping for single and vectorised environments.
//!
//! An environment implements [`Physics`]: how `n` copies start, advance and are observed. It may
//! put all copies in one physics world (Pendulum and CartPole do, so a rapier step is paid once
//! for the whole batch, which is what makes the vectorised form fast) or keep them apart.
//! [`Batched`] adds everything that is the same for every environment: seeding, input checks,
//! the time limit, reset-before-step, episode returns and the automatic reset of the vectorised
//! form. A single environment is a batch of one.

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::env::{Env, EnvRng, GoalEnv, ResetOptions, Step};
use crate::error::{EnvError, Result};
use crate::render::Frame;
use crate::space::ActionSpace;
use crate::spec::{EnvSpec, GoalSpec};
use crate::vector::{VecEnv, VecStep};

/// The physics and task rules of one environment, for `n` copies advanced together.
pub trait Physics: Send {
    /// The spec the copies share (spaces, time limit, goal layout).
    fn spec(&self) -> &EnvSpec;

    /// Number of copies.
    fn num_envs(&self) -> usize;

    /// Puts copy `i` in its initial state, drawn from `rng` or given explicitly.
    fn reset(&mut self, i: usize, rng: &mut EnvRng, state: Option<&[f64]>) -> Result<()>;

    /// Advances every copy by one step. `actions` has been checked (length, finite values) but not
    /// clipped. Writes each copy's reward and whether it reached a terminal state.
    fn step(
        &mut self,
        actions: &[f32],
        rngs: &mut [EnvRng],
        rewards: &mut [f64],
        terminated: &mut [bool],
    );

    /// Writes copy `i`'s observation into `out` (`obs_dim` values).
    fn observe(&self, i: usize, out: &mut [f32]);

    /// Copy `i`'s complete state (physics and task), exactly: after `load_copy` of it into an
    /// identically built environment, every later step is bit-identical.
    fn save_copy(&self, i: usize) -> serde_json::Value;

    /// Puts copy `i` back into a state from [`Physics::save_copy`].
    fn load_copy(&mut self, i: usize, state: &serde_json::Value) -> Result<()>;

    /// A picture of copy `i` (`i < num_envs`, checked by the caller), read from its bodies.
    fn frame(&self, i: usize) -> Frame;
}

/// Parses a saved copy state, naming the environment on failure.
pub(crate) fn parse_copy<T: serde::de::DeserializeOwned>(
    id: &str,
    state: &serde_json::Value,
) -> Result<T> {
    T::deserialize(state).map_err(|e| EnvError::InvalidState {
        reason: format!("not a saved {id} state: {e}"),
    })
}

/// Where a copy is in its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
enum Phase {
    NeverReset,
    Running,
    Ended,
}

/// Everything `Batched` keeps between steps, for `save_state` / `load_state`.
#[derive(Serialize, Deserialize)]
struct BatchedState {
    env: String,
    rngs: Vec<EnvRng>,
    phase: Vec<Phase>,
    elapsed: Vec<u32>,
    running_return: Vec<f64>,
    copies: Vec<serde_json::Value>,
}

/// `n` copies of an environment with Gymnasium's episode rules: the [`Env`] (n = 1) and
/// [`VecEnv`] forms of every dojo environment.
pub struct Batched<P: Physics> {
    physics: P,
    obs_dim: usize,
    act_dim: usize,
    max_episode_steps: Option<u32>,
    rngs: Vec<EnvRng>,
    phase: Vec<Phase>,
    elapsed: Vec<u32>,
    running_return: Vec<f64>,
    observations: Vec<f32>,
    final_observations: Vec<f32>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    episode_returns: Vec<f64>,
    episode_lengths: Vec<u32>,
}

impl<P: Physics> Batched<P> {
    /// Wraps `physics`; no copy is ready until the first `reset`.
    pub fn new(physics: P) -> Self {
        let n = physics.num_envs();
        let obs_dim = physics.spec().observation_space.dim();
        let act_dim = physics.spec().action_space.dim();
        let max_episode_steps = physics.spec().max_episode_steps;
        Self {
            physics,
            obs_dim,
            act_dim,
            max_episode_steps,
            rngs: (0..n).map(|i| EnvRng::seed_from_u64(i as u64)).collect(),
            phase: vec![Phase::NeverReset; n],
            elapsed: vec![0; n],
            running_return: vec![0.0; n],
            observations: vec![0.0; n * obs_dim],
            final_observations: vec![0.0; n * obs_dim],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            episode_returns: vec![0.0; n],
            episode_lengths: vec![0; n],
        }
    }

    /// The wrapped physics, for tests and diagnostics.
    pub fn physics(&self) -> &P {
        &self.physics
    }

    fn reset_copy(&mut self, i: usize, state: Option<&[f64]>) -> Result<()> {
        self.physics.reset(i, &mut self.rngs[i], state)?;
        self.phase[i] = Phase::Running;
        self.elapsed[i] = 0;
        self.running_return[i] = 0.0;
        let d = self.obs_dim;
        self.physics
            .observe(i, &mut self.observations[i * d..(i + 1) * d]);
        Ok(())
    }

    /// The whole state of every copy as bytes (JSON; floats round-trip exactly).
    fn save_all(&self) -> Result<Vec<u8>> {
        let state = BatchedState {
            env: self.physics.spec().id.clone(),
            rngs: self.rngs.clone(),
            phase: self.phase.clone(),
            elapsed: self.elapsed.clone(),
            running_return: self.running_return.clone(),
            copies: (0..self.phase.len())
                .map(|i| self.physics.save_copy(i))
                .collect(),
        };
        serde_json::to_vec(&state).map_err(|e| EnvError::InvalidState {
            reason: format!("saving state: {e}"),
        })
    }

    /// Restores [`Batched::save_all`] bytes into an environment built with the same id,
    /// parameters and number of copies.
    fn load_all(&mut self, bytes: &[u8]) -> Result<()> {
        let state: BatchedState =
            serde_json::from_slice(bytes).map_err(|e| EnvError::InvalidState {
                reason: format!("not a saved environment state: {e}"),
            })?;
        let n = self.phase.len();
        let id = &self.physics.spec().id;
        if state.env != *id
            || [
                state.rngs.len(),
                state.phase.len(),
                state.elapsed.len(),
                state.running_return.len(),
                state.copies.len(),
            ] != [n; 5]
        {
            return Err(EnvError::InvalidState {
                reason: format!(
                    "saved state is for {} copies of {}, this is {n} of {id}",
                    state.copies.len(),
                    state.env
                ),
            });
        }
        for (i, copy) in state.copies.iter().enumerate() {
            if state.phase[i] != Phase::NeverReset {
                self.physics.load_copy(i, copy)?;
            }
        }
        self.rngs = state.rngs;
        self.phase = state.phase;
        self.elapsed = state.elapsed;
        self.running_return = state.running_return;
        let d = self.obs_dim;
        for i in 0..n {
            if self.phase[i] != Phase::NeverReset {
                self.physics
                    .observe(i, &mut self.observations[i * d..(i + 1) * d]);
            }
        }
        Ok(())
    }

    fn check_actions(&self, actions: &[f32]) -> Result<()> {
        let expected = self.act_dim * self.phase.len();
        if actions.len() != expected {
            return Err(EnvError::ActionLength {
                got: actions.len(),
                expected,
            });
        }
        if let Some(index) = actions.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction {
                index,
                value: actions[index],
            });
        }
        // Box actions outside the bounds are clipped by the physics, as Gymnasium's are; a
        // discrete action outside the space has no nearest meaning, so it is refused, as
        // Gymnasium's `assert self.action_space.contains(action)` does.
        if let ActionSpace::Discrete(space) = &self.physics.spec().action_space
            && let Some(index) = actions.iter().position(|&a| !space.contains(a))
        {
            return Err(EnvError::InvalidAction {
                index,
                value: actions[index],
                n: space.n,
            });
        }
        Ok(())
    }

    /// Steps every copy and applies the time limit; returns nothing, results stay in the buffers.
    fn advance(&mut self, actions: &[f32]) {
        self.physics.step(
            actions,
            &mut self.rngs,
            &mut self.rewards,
            &mut self.terminated,
        );
        let d = self.obs_dim;
        for i in 0..self.phase.len() {
            self.elapsed[i] += 1;
            self.running_return[i] += self.rewards[i];
            self.truncated[i] = self.max_episode_steps.is_some_and(|m| self.elapsed[i] >= m);
            self.physics
                .observe(i, &mut self.observations[i * d..(i + 1) * d]);
            if self.terminated[i] || self.truncated[i] {
                self.phase[i] = Phase::Ended;
                self.episode_returns[i] = self.running_return[i];
                self.episode_lengths[i] = self.elapsed[i];
            }
        }
    }
}

impl<P: Physics> Env for Batched<P> {
    fn spec(&self) -> &EnvSpec {
        self.physics.spec()
    }

    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<&[f32]> {
        match seed {
            Some(s) => self.rngs[0] = EnvRng::seed_from_u64(s),
            None if self.phase[0] == Phase::NeverReset => {
                self.rngs[0] = EnvRng::seed_from_u64(rand::rng().next_u64());
            }
            None => {}
        }
        self.reset_copy(0, options.state.as_deref())?;
        Ok(&self.observations[..self.obs_dim])
    }

    fn step(&mut self, action: &[f32]) -> Result<Step<'_>> {
        match self.phase[0] {
            Phase::NeverReset => {
                return Err(EnvError::NeedsReset {
                    when: "before reset",
                });
            }
            Phase::Ended => {
                return Err(EnvError::NeedsReset {
                    when: "after the episode ended",
                });
            }
            Phase::Running => {}
        }
        self.check_actions(action)?;
        self.advance(action);
        Ok(Step {
            observation: &self.observations[..self.obs_dim],
            reward: self.rewards[0],
            terminated: self.terminated[0],
            truncated: self.truncated[0],
        })
    }

    fn as_goal_env(&self) -> Option<&dyn GoalEnv> {
        self.physics
            .spec()
            .goal
            .is_some()
            .then_some(self as &dyn GoalEnv)
    }

    fn save_state(&self) -> Result<Vec<u8>> {
        self.save_all()
    }

    fn load_state(&mut self, state: &[u8]) -> Result<()> {
        self.load_all(state)
    }

    fn observation(&self) -> &[f32] {
        &self.observations[..self.obs_dim]
    }

    fn frame(&self) -> Frame {
        self.physics.frame(0)
    }
}

impl<P: Physics> GoalEnv for Batched<P> {
    fn goal_spec(&self) -> &GoalSpec {
        self.physics
            .spec()
            .goal
            .as_ref()
            .expect("as_goal_env hands out this view only for goal environments")
    }

    fn achieved_goal(&self) -> &[f32] {
        &self.observations[self.goal_spec().achieved_goal.clone()]
    }

    fn desired_goal(&self) -> &[f32] {
        &self.observations[self.goal_spec().desired_goal.clone()]
    }
}

impl<P: Physics> VecEnv for Batched<P> {
    fn spec(&self) -> &EnvSpec {
        self.physics.spec()
    }

    fn num_envs(&self) -> usize {
        self.phase.len()
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f32]> {
        let base = seed.unwrap_or_else(|| rand::rng().next_u64());
        for i in 0..self.phase.len() {
            if seed.is_some() || self.phase[i] == Phase::NeverReset {
                self.rngs[i] = EnvRng::seed_from_u64(base.wrapping_add(i as u64));
            }
            self.reset_copy(i, None)?;
        }
        Ok(&self.observations)
    }

    fn step(&mut self, actions: &[f32]) -> Result<VecStep<'_>> {
        if self.phase.contains(&Phase::NeverReset) {
            return Err(EnvError::NeedsReset {
                when: "before reset",
            });
        }
        self.check_actions(actions)?;
        self.advance(actions);
        let d = self.obs_dim;
        for i in 0..self.phase.len() {
            if self.phase[i] == Phase::Ended {
                self.final_observations[i * d..(i + 1) * d]
                    .copy_from_slice(&self.observations[i * d..(i + 1) * d]);
                self.reset_copy(i, None)?;
            }
        }
        Ok(VecStep {
            observations: &self.observations,
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            final_observations: &self.final_observations,
            episode_returns: &self.episode_returns,
            episode_lengths: &self.episode_lengths,
        })
    }

    fn save_state(&self) -> Result<Vec<u8>> {
        self.save_all()
    }

    fn load_state(&mut self, state: &[u8]) -> Result<()> {
        self.load_all(state)
    }

    fn observations(&self) -> &[f32] {
        &self.observations
    }

    fn frame(&self, i: usize) -> Result<Frame> {
        let n = self.phase.len();
        if i >= n {
            return Err(EnvError::Vector {
                reason: format!("no copy {i} to draw: there are {n}"),
            });
        }
        Ok(self.physics.frame(i))
    }
}

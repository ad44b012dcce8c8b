//! One episode of a job's policy, played in a fresh copy of its environment and drawn.
//!
//! This runs on the caller's thread (the server's blocking pool), never on a job's runner: it
//! reads the policy snapshot the runner publishes, so it costs training only its CPU time.

use rand::{RngExt, SeedableRng};

use dojo_envs::{Frame, ResetOptions};

use super::{JobError, Manager, Which, public_id};
use crate::algo::noise::LearnRng;

/// The most steps one rendered episode may have: a cap on the work and the response size.
pub const MAX_RENDER_STEPS: u32 = 10_000;

/// Who acts in a rendered episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Actor {
    /// The job's policy, deterministic; a random policy while the job has none yet.
    Policy(Which),
    /// Uniform random actions over the action box.
    Random,
}

/// What one rendered episode did.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Environment id.
    pub env_id: String,
    /// `steps + 1` pictures: the state after the reset, then after each step.
    pub frames: Vec<Frame>,
    /// The actions taken, `action_dim` per step, in environment units.
    pub actions: Vec<f32>,
    /// Values per action.
    pub action_dim: usize,
    /// The reward of each step.
    pub rewards: Vec<f64>,
    /// The sum of `rewards`.
    pub episode_return: f64,
    /// The episode reached a terminal state.
    pub terminated: bool,
    /// The time limit or `max_steps` cut it.
    pub truncated: bool,
    /// Training step of the policy that acted (0 for a random one).
    pub policy_step: u64,
    /// A random policy acted.
    pub random_policy: bool,
    /// Simulated seconds per step.
    pub dt: f32,
}

impl Manager {
    /// Plays one episode of job `id` from `seed` for at most `max_steps` steps (0: the
    /// environment's time limit; both capped at [`MAX_RENDER_STEPS`]) and draws every state.
    /// A job without a policy yet is played by a random policy. Blocking: it steps a simulation.
    pub fn render_episode(
        &self,
        id: u64,
        actor: Actor,
        seed: u64,
        max_steps: u32,
    ) -> Result<Episode, JobError> {
        if max_steps > MAX_RENDER_STEPS {
            return Err(JobError::invalid(
                "max_steps",
                format!(
                    "{max_steps} is more than the {MAX_RENDER_STEPS} steps one rendered episode may have"
                ),
            ));
        }
        let spec = self.shared.job(id)?.spec();
        let snapshot = match actor {
            Actor::Random => None,
            Actor::Policy(which) => match self.policy(id, which) {
                Ok(s) => Some(s),
                // No policy yet (the learner is not built): random actions show the task.
                Err(JobError::FailedPrecondition(_)) => None,
                Err(e) => return Err(e),
            },
        };
        let mut env = dojo_envs::make(&spec.env_id, &spec.env_params).map_err(|e| {
            JobError::Internal(format!(
                "{}: rebuilding its environment {}: {e}",
                public_id(id),
                spec.env_id
            ))
        })?;
        let action_space = env.spec().action_space.clone();
        let action_dim = action_space.dim();
        let limit = env.spec().max_episode_steps.unwrap_or(u32::MAX);
        let steps = match max_steps {
            0 => limit.min(MAX_RENDER_STEPS),
            m => m.min(limit),
        };
        let failed = |what: &str, e: &dyn std::fmt::Display| {
            JobError::FailedPrecondition(format!(
                "{}: rendering an episode, {what}: {e}",
                public_id(id)
            ))
        };
        let mut observation = env
            .reset(Some(seed), &ResetOptions::default())
            .map_err(|e| failed("reset", &e))?
            .to_vec();
        let mut episode = Episode {
            env_id: spec.env_id.clone(),
            frames: Vec::with_capacity(steps as usize + 1),
            actions: Vec::with_capacity(steps as usize * action_dim),
            action_dim,
            rewards: Vec::with_capacity(steps as usize),
            episode_return: 0.0,
            terminated: false,
            truncated: false,
            policy_step: snapshot.as_ref().map_or(0, |s| s.step),
            random_policy: snapshot.is_none(),
            dt: 0.0,
        };
        let first = env.frame();
        episode.dt = first.dt;
        episode.frames.push(first);
        // The policy is deterministic, so its generator is never drawn from; the random policy's
        // is seeded apart from the environment's so the two streams do not coincide.
        let mut rng = LearnRng::seed_from_u64(seed ^ 0x5EED_0FA1_1AC7);
        for _ in 0..steps {
            let action = match &snapshot {
                Some(s) => s
                    .policy
                    .act(&observation, true, &mut rng)
                    .map_err(|e| failed("the policy", &e))?,
                None => (0..action_dim)
                    .map(|k| {
                        let (lo, hi) = (action_space.low[k], action_space.high[k]);
                        if lo.is_finite() && hi.is_finite() && lo < hi {
                            rng.random_range(lo..hi)
                        } else {
                            rng.random_range(-1.0f32..1.0)
                        }
                    })
                    .collect(),
            };
            let step = env.step(&action).map_err(|e| failed("a step", &e))?;
            episode.rewards.push(step.reward);
            episode.episode_return += step.reward;
            episode.terminated = step.terminated;
            episode.truncated = step.truncated && !step.terminated;
            let done = step.done();
            observation.copy_from_slice(step.observation);
            episode.actions.extend_from_slice(&action);
            episode.frames.push(env.frame());
            if done {
                break;
            }
        }
        if !episode.terminated && episode.rewards.len() == steps as usize {
            episode.truncated = true;
        }
        Ok(episode)
    }
}

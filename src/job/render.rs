//! One episode of a job's policy, played in a fresh copy of its environment and drawn.
//!
//! This runs on the caller's thread (the server's blocking pool), never on a job's runner: it
//! reads the policy snapshot the runner publishes, so it costs training only its CPU time. At
//! most [`MAX_RENDERS`] run at once (a [`RenderSlot`] each, held through the GIF encoding), so
//! a burst of calls cannot take every core and the memory of thousands of frames from the jobs.

use std::sync::Arc;

use rand::SeedableRng;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use dojo_envs::{Frame, ResetOptions};

use super::{JobError, Manager, Which, public_id};
use crate::algo::noise::LearnRng;

/// The most steps one rendered episode may have: a cap on the work and the response size.
pub const MAX_RENDER_STEPS: u32 = 10_000;

/// RenderEpisode calls a server runs at once; one more is RESOURCE_EXHAUSTED. Each takes a
/// core for up to a few seconds (a GIF of 10,000 frames), so two per core of this 2-core
/// machine's class keeps the jobs' runners in front.
pub const MAX_RENDERS: usize = 4;

/// The renders in progress, at most a ceiling of them.
#[derive(Debug)]
pub(crate) struct RenderSlots {
    permits: Arc<Semaphore>,
    max: usize,
}

/// One render's place among [`RenderSlots`]; freed when dropped.
#[derive(Debug)]
pub struct RenderSlot {
    _permit: OwnedSemaphorePermit,
}

impl RenderSlots {
    /// Room for `max` renders at once.
    pub(crate) fn new(max: usize) -> Self {
        Self {
            permits: Arc::new(Semaphore::new(max)),
            max,
        }
    }

    /// A slot, or RESOURCE_EXHAUSTED when `max` are taken.
    pub(crate) fn acquire(&self) -> Result<RenderSlot, JobError> {
        let permit = Arc::clone(&self.permits).try_acquire_owned().map_err(|_| {
            JobError::ResourceExhausted(format!(
                "{} episodes are being rendered, the most this server renders at once; try \
                 again when one has finished",
                self.max
            ))
        })?;
        Ok(RenderSlot { _permit: permit })
    }
}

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
    /// A place for one render ([`MAX_RENDERS`] at once); hold it until the response is made.
    ///
    /// # Errors
    ///
    /// RESOURCE_EXHAUSTED when every place is taken.
    pub fn render_slot(&self) -> Result<RenderSlot, JobError> {
        self.shared.renders.acquire()
    }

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
                None => {
                    let mut action = vec![0.0; action_dim];
                    action_space.sample(&mut rng, &mut action);
                    action
                }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_are_refused_past_the_ceiling_and_freed_when_dropped() {
        let slots = RenderSlots::new(2);
        let (a, b) = (
            slots.acquire().expect("first"),
            slots.acquire().expect("second"),
        );
        let refused = slots.acquire().expect_err("third");
        assert!(
            matches!(refused, JobError::ResourceExhausted(_)),
            "{refused:?}"
        );
        assert!(
            refused
                .to_string()
                .contains("2 episodes are being rendered")
        );
        drop(a);
        let c = slots.acquire().expect("a freed slot");
        drop((b, c));
        assert_eq!(slots.permits.available_permits(), 2);
    }
}

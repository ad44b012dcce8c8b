//! Hindsight experience replay (Andrychowicz et al., 2017) over a [`ReplayBuffer`], as
//! Stable-Baselines3's `HerReplayBuffer`.
//!
//! The buffer stores real transitions; this index remembers which episode each row belongs to.
//! At sampling time a fraction `1 - 1 / (n_sampled_goal + 1)` of the batch is relabeled: its
//! desired goal is replaced by a goal the same episode actually achieved (the "future" strategy
//! takes one achieved at or after the transition), and its reward is recomputed with the
//! environment's own `compute_reward`. Only rows of finished episodes are sampled, so every
//! relabeled goal comes from a complete episode; an episode whose first row is overwritten by the
//! ring is dropped whole.

use dojo_envs::GoalSpec;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::replay::{ReplayBatch, ReplayBuffer};
use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter};

/// Where relabeled goals come from (SB3's `goal_selection_strategy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GoalStrategy {
    /// A goal achieved at or after the transition, in the same episode.
    Future,
    /// The goal achieved at the end of the episode.
    Final,
    /// Any goal achieved during the episode.
    Episode,
}

/// Episode bookkeeping and relabeling for one replay buffer.
#[derive(Debug, Clone)]
pub struct Her {
    goal: GoalSpec,
    strategy: GoalStrategy,
    /// Fraction of each batch that is relabeled.
    her_ratio: f64,
    /// Row where each row's episode starts.
    episode_start: Vec<u32>,
    /// Length of each row's episode once it has ended; 0 while it runs or after it was dropped.
    episode_len: Vec<u32>,
    /// Start row of the episode being collected.
    current_start: u32,
    /// Rows of finished, intact episodes (to know whether sampling can relabel at all).
    valid_rows: usize,
}

impl Her {
    /// Bytes the index for a buffer of `capacity` rows allocates.
    pub fn bytes_for(capacity: usize) -> usize {
        capacity * 2 * std::mem::size_of::<u32>()
    }

    /// An index for a buffer of `capacity` rows.
    pub fn new(
        goal: GoalSpec,
        strategy: GoalStrategy,
        n_sampled_goal: u32,
        capacity: usize,
    ) -> Self {
        Self {
            goal,
            strategy,
            her_ratio: 1.0 - 1.0 / (f64::from(n_sampled_goal) + 1.0),
            episode_start: vec![0; capacity],
            episode_len: vec![0; capacity],
            current_start: 0,
            valid_rows: 0,
        }
    }

    fn capacity(&self) -> usize {
        self.episode_start.len()
    }

    /// Call before the buffer writes row `row`: drops the old episode it overwrites.
    pub fn before_add(&mut self, row: usize) {
        let len = self.episode_len[row] as usize;
        if len > 0 {
            let (start, cap) = (self.episode_start[row] as usize, self.capacity());
            for k in 0..len {
                self.episode_len[(start + k) % cap] = 0;
            }
            self.valid_rows -= len;
        }
        self.episode_start[row] = self.current_start;
    }

    /// Call after row `row` was written; `done` when it ended its episode.
    pub fn after_add(&mut self, row: usize, done: bool) {
        if !done {
            return;
        }
        let cap = self.capacity();
        let start = self.current_start as usize;
        let len = (row + cap - start) % cap + 1;
        for k in 0..len {
            self.episode_len[(start + k) % cap] = len as u32;
        }
        self.valid_rows += len;
        self.current_start = ((row + 1) % cap) as u32;
    }

    /// Samples a batch of rows from finished episodes and relabels `her_ratio` of it.
    pub fn sample<R: Rng>(
        &self,
        buffer: &ReplayBuffer,
        batch_size: usize,
        rng: &mut R,
        out: &mut ReplayBatch,
    ) {
        if self.valid_rows == 0 {
            // No episode has finished yet: nothing to relabel from.
            buffer.sample(batch_size, rng, out);
            return;
        }
        let n = buffer.len();
        out.indices.clear();
        while out.indices.len() < batch_size {
            let i = rng.random_range(0..n);
            if self.episode_len[i] > 0 {
                out.indices.push(i);
            }
        }
        buffer.gather(out);
        let virtual_rows = (self.her_ratio * batch_size as f64) as usize;
        let (d, g) = (buffer.obs_dim(), &self.goal);
        let cap = self.capacity();
        for row in batch_size - virtual_rows..batch_size {
            let i = out.indices[row];
            let (start, len) = (self.episode_start[i] as usize, self.episode_len[i] as usize);
            let t = (i + cap - start) % cap;
            let k = match self.strategy {
                GoalStrategy::Future => rng.random_range(t..len),
                GoalStrategy::Final => len - 1,
                GoalStrategy::Episode => rng.random_range(0..len),
            };
            let achieved = &buffer.next_observation((start + k) % cap)[g.achieved_goal.clone()];
            let obs = &mut out.observations[row * d..(row + 1) * d];
            obs[g.desired_goal.clone()].copy_from_slice(achieved);
            let next = &mut out.next_observations[row * d..(row + 1) * d];
            next[g.desired_goal.clone()].copy_from_slice(achieved);
            out.rewards[row] = g.compute_reward(&next[g.achieved_goal.clone()], achieved) as f32;
        }
    }

    /// Writes the episode index under `prefix`.
    pub fn save(&self, prefix: &str, w: &mut CheckpointWriter) -> Result<(), CheckpointError> {
        w.u32s(&format!("{prefix}.episode_start"), &self.episode_start);
        w.u32s(&format!("{prefix}.episode_len"), &self.episode_len);
        w.meta(&format!("{prefix}.current_start"), &self.current_start)?;
        w.meta(&format!("{prefix}.valid_rows"), &self.valid_rows)
    }

    /// Restores what [`Her::save`] wrote.
    pub fn load(&mut self, prefix: &str, c: &Checkpoint) -> Result<(), CheckpointError> {
        let start = c.u32s(&format!("{prefix}.episode_start"))?;
        let len = c.u32s(&format!("{prefix}.episode_len"))?;
        if start.len() != self.capacity() || len.len() != self.capacity() {
            return Err(CheckpointError::Invalid(format!(
                "{prefix}: episode index of the wrong size"
            )));
        }
        self.episode_start = start;
        self.episode_len = len;
        self.current_start = c.meta(&format!("{prefix}.current_start"))?;
        self.valid_rows = c.meta(&format!("{prefix}.valid_rows"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dojo_envs::RewardType;
    use rand::SeedableRng;

    /// obs = [x, achieved, desired], one-dimensional goals; reward sparse at threshold 0.5.
    fn goal() -> GoalSpec {
        GoalSpec {
            observation: 0..1,
            achieved_goal: 1..2,
            desired_goal: 2..3,
            distance_threshold: 0.5,
            reward_type: RewardType::Sparse,
        }
    }

    fn fill(buf: &mut ReplayBuffer, her: &mut Her, episodes: &[usize]) {
        let mut t = 0.0;
        for &len in episodes {
            for k in 0..len {
                let row = buf.position();
                her.before_add(row);
                // achieved goal = step counter, desired goal = 100 (never reached)
                buf.add(
                    &[t, t, 100.0],
                    &[0.0],
                    -1.0,
                    &[t + 1.0, t + 1.0, 100.0],
                    false,
                    k + 1 == len,
                );
                her.after_add(row, k + 1 == len);
                t += 1.0;
            }
        }
    }

    #[test]
    fn relabels_with_future_goals_of_the_same_episode() {
        let mut buf = ReplayBuffer::new(100, 3, 1);
        let mut her = Her::new(goal(), GoalStrategy::Future, 4, 100);
        fill(&mut buf, &mut her, &[5, 7, 3]);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
        let mut batch = ReplayBatch::default();
        let mut relabeled = 0;
        for _ in 0..200 {
            her.sample(&buf, 10, &mut rng, &mut batch);
            for row in 0..10 {
                let (x, desired) = (batch.observations[3 * row], batch.observations[3 * row + 2]);
                let next_desired = batch.next_observations[3 * row + 2];
                assert_eq!(desired, next_desired);
                if desired == 100.0 {
                    assert_eq!(batch.rewards[row], -1.0);
                    continue;
                }
                relabeled += 1;
                // A future achieved goal: after this step, within the same episode.
                let i = batch.indices[row];
                let end = match i {
                    0..5 => 5.0,
                    5..12 => 12.0,
                    _ => 15.0,
                };
                assert!(
                    desired > x && desired <= end,
                    "goal {desired} for step {x} (episode ends {end})"
                );
                let reached = (batch.next_observations[3 * row + 1] - desired).abs() <= 0.5;
                assert_eq!(batch.rewards[row], if reached { 0.0 } else { -1.0 });
            }
        }
        // 1 - 1/(4 + 1) = 0.8 of each batch.
        assert_eq!(relabeled, 200 * 8);
    }

    #[test]
    fn ongoing_and_overwritten_episodes_are_not_sampled() {
        let mut buf = ReplayBuffer::new(10, 3, 1);
        let mut her = Her::new(goal(), GoalStrategy::Final, 4, 10);
        // Episode A: rows 0..6, episode B: rows 6..10 then 0..2 (overwrites A's start), then an
        // unfinished episode C at rows 2..4.
        fill(&mut buf, &mut her, &[6, 6]);
        for _ in 0..2 {
            let row = buf.position();
            her.before_add(row);
            buf.add(
                &[50.0, 50.0, 100.0],
                &[0.0],
                -1.0,
                &[51.0, 51.0, 100.0],
                false,
                false,
            );
            her.after_add(row, false);
        }
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
        let mut batch = ReplayBatch::default();
        for _ in 0..100 {
            her.sample(&buf, 8, &mut rng, &mut batch);
            for &i in &batch.indices {
                assert!(
                    (6..10).contains(&i) || i < 2,
                    "row {i} is not in the one intact episode"
                );
            }
        }
        assert_eq!(her.valid_rows, 6);
    }
}

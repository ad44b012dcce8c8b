//! A replay ring buffer stored as a struct of arrays, as Stable-Baselines3's `ReplayBuffer`.
//!
//! Each field is one flat array so that a sampled batch is a handful of row copies into
//! preallocated matrices that go straight into the networks. `terminated` and `truncated` are
//! kept apart: the TD target bootstraps through a time-limit truncation (the episode could have
//! gone on) and not through a termination (there is no future), which is why the batch carries
//! only `terminated` as the "done" mask. `truncated` stays stored for episode boundaries.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter};

/// A sampled minibatch, row-major `[batch, dim]`, reused between samples.
#[derive(Debug, Clone, Default)]
pub struct ReplayBatch {
    /// Observations `s`.
    pub observations: Vec<f32>,
    /// Actions `a`, in the policy's scaled space `[-1, 1]`.
    pub actions: Vec<f32>,
    /// Rewards `r`.
    pub rewards: Vec<f32>,
    /// Next observations `s'` (the real final observation where an episode ended).
    pub next_observations: Vec<f32>,
    /// 1 where `s'` is terminal, so the target is `r + gamma * (1 - terminated) * V(s')`.
    pub terminated: Vec<f32>,
    /// Buffer indices of the rows, for relabeling and tests.
    pub indices: Vec<usize>,
}

impl ReplayBatch {
    /// Rows in the batch.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the batch has no rows.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}

/// The shape and fill state of a buffer, stored beside its arrays in a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayHeader {
    /// Capacity in transitions.
    pub capacity: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Next row to write.
    pub pos: usize,
    /// Whether every row holds a transition.
    pub full: bool,
}

/// Fixed-capacity FIFO of transitions; the oldest is overwritten once full.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    /// Next row to write.
    pos: usize,
    /// Whether every row holds a transition.
    full: bool,
    observations: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_observations: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions (`buffer_size` in SB3); allocates it all now.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        assert!(
            capacity > 0,
            "a replay buffer needs room for one transition"
        );
        Self {
            capacity,
            obs_dim,
            act_dim,
            pos: 0,
            full: false,
            observations: vec![0.0; capacity * obs_dim],
            actions: vec![0.0; capacity * act_dim],
            rewards: vec![0.0; capacity],
            next_observations: vec![0.0; capacity * obs_dim],
            terminated: vec![false; capacity],
            truncated: vec![false; capacity],
        }
    }

    /// Bytes a buffer of this shape holds, for memory limits before allocating it.
    pub fn bytes_for(capacity: usize, obs_dim: usize, act_dim: usize) -> usize {
        capacity * ((2 * obs_dim + act_dim + 1) * 4 + 2)
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        if self.full { self.capacity } else { self.pos }
    }

    /// Whether nothing is stored yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Maximum transitions stored.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Row that the next `add` writes.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Stores one transition, overwriting the oldest when full.
    pub fn add(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminated: bool,
        truncated: bool,
    ) {
        let (i, d, a) = (self.pos, self.obs_dim, self.act_dim);
        self.observations[i * d..(i + 1) * d].copy_from_slice(obs);
        self.actions[i * a..(i + 1) * a].copy_from_slice(action);
        self.rewards[i] = reward;
        self.next_observations[i * d..(i + 1) * d].copy_from_slice(next_obs);
        self.terminated[i] = terminated;
        self.truncated[i] = truncated;
        self.pos += 1;
        if self.pos == self.capacity {
            self.pos = 0;
            self.full = true;
        }
    }

    /// Shape and fill state, for checkpoints.
    pub fn header(&self) -> ReplayHeader {
        ReplayHeader {
            capacity: self.capacity,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            pos: self.pos,
            full: self.full,
        }
    }

    /// Writes the stored rows (only those, so a young buffer makes a small checkpoint).
    pub fn save_arrays(&self, prefix: &str, w: &mut CheckpointWriter) {
        let n = self.len();
        let (d, a) = (self.obs_dim, self.act_dim);
        w.f32(
            &format!("{prefix}.observations"),
            &self.observations[..n * d],
        );
        w.f32(&format!("{prefix}.actions"), &self.actions[..n * a]);
        w.f32(&format!("{prefix}.rewards"), &self.rewards[..n]);
        w.f32(
            &format!("{prefix}.next_observations"),
            &self.next_observations[..n * d],
        );
        w.flags(&format!("{prefix}.terminated"), &self.terminated[..n]);
        w.flags(&format!("{prefix}.truncated"), &self.truncated[..n]);
    }

    /// Restores rows written by [`ReplayBuffer::save_arrays`] into this buffer of the same shape.
    pub fn load(
        &mut self,
        header: &ReplayHeader,
        prefix: &str,
        c: &Checkpoint,
    ) -> Result<(), CheckpointError> {
        let mine = self.header();
        if (header.capacity, header.obs_dim, header.act_dim)
            != (mine.capacity, mine.obs_dim, mine.act_dim)
            || header.pos >= header.capacity
        {
            return Err(CheckpointError::Invalid(format!(
                "replay buffer shape {header:?} does not fit {mine:?}"
            )));
        }
        let n = if header.full {
            header.capacity
        } else {
            header.pos
        };
        let (d, a) = (self.obs_dim, self.act_dim);
        let f32s = [
            ("observations", &mut self.observations[..n * d]),
            ("actions", &mut self.actions[..n * a]),
            ("rewards", &mut self.rewards[..n]),
            ("next_observations", &mut self.next_observations[..n * d]),
        ];
        for (name, out) in f32s {
            c.f32_into(&format!("{prefix}.{name}"), out)?;
        }
        for (name, out) in [
            ("terminated", &mut self.terminated),
            ("truncated", &mut self.truncated),
        ] {
            let flags = c.flags(&format!("{prefix}.{name}"))?;
            if flags.len() != n {
                return Err(CheckpointError::Invalid(format!(
                    "{prefix}.{name} has {} rows, expected {n}",
                    flags.len()
                )));
            }
            out[..n].copy_from_slice(&flags);
        }
        self.pos = header.pos;
        self.full = header.full;
        Ok(())
    }

    /// Observation of row `i`.
    pub fn observation(&self, i: usize) -> &[f32] {
        &self.observations[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Next observation of row `i`.
    pub fn next_observation(&self, i: usize) -> &[f32] {
        &self.next_observations[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Whether row `i` ended its episode by termination / by truncation.
    pub fn ended(&self, i: usize) -> (bool, bool) {
        (self.terminated[i], self.truncated[i])
    }

    /// Samples `batch_size` rows uniformly with replacement into `out` (no allocation once `out`
    /// has been used at this size).
    pub fn sample<R: rand::Rng>(&self, batch_size: usize, rng: &mut R, out: &mut ReplayBatch) {
        assert!(!self.is_empty(), "sampling from an empty replay buffer");
        let n = self.len();
        out.indices.clear();
        out.indices
            .extend((0..batch_size).map(|_| rng.random_range(0..n)));
        self.gather(out);
    }

    /// Fills `out` with the rows listed in `out.indices`.
    pub fn gather(&self, out: &mut ReplayBatch) {
        let (d, a, b) = (self.obs_dim, self.act_dim, out.indices.len());
        out.observations.resize(b * d, 0.0);
        out.next_observations.resize(b * d, 0.0);
        out.actions.resize(b * a, 0.0);
        out.rewards.resize(b, 0.0);
        out.terminated.resize(b, 0.0);
        for (row, &i) in out.indices.iter().enumerate() {
            out.observations[row * d..(row + 1) * d].copy_from_slice(self.observation(i));
            out.next_observations[row * d..(row + 1) * d].copy_from_slice(self.next_observation(i));
            out.actions[row * a..(row + 1) * a].copy_from_slice(&self.actions[i * a..(i + 1) * a]);
            out.rewards[row] = self.rewards[i];
            out.terminated[row] = f32::from(u8::from(self.terminated[i]));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn push(buf: &mut ReplayBuffer, k: usize, terminated: bool, truncated: bool) {
        let x = k as f32;
        buf.add(
            &[x, -x],
            &[x / 10.0],
            x,
            &[x + 1.0, -x - 1.0],
            terminated,
            truncated,
        );
    }

    #[test]
    fn wraps_around_overwriting_the_oldest() {
        let mut buf = ReplayBuffer::new(4, 2, 1);
        for k in 0..6 {
            push(&mut buf, k, false, false);
        }
        assert_eq!(buf.len(), 4);
        assert_eq!(buf.position(), 2);
        // Rows 0 and 1 were overwritten by transitions 4 and 5.
        assert_eq!(buf.observation(0), [4.0, -4.0]);
        assert_eq!(buf.observation(1), [5.0, -5.0]);
        assert_eq!(buf.observation(2), [2.0, -2.0]);
        assert_eq!(buf.next_observation(3), [4.0, -4.0]);
    }

    #[test]
    fn samples_only_stored_rows_and_keeps_rows_consistent() {
        let mut buf = ReplayBuffer::new(100, 2, 1);
        for k in 0..7 {
            push(&mut buf, k, false, false);
        }
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
        let mut batch = ReplayBatch::default();
        let mut seen = [false; 7];
        for _ in 0..50 {
            buf.sample(16, &mut rng, &mut batch);
            assert_eq!(batch.len(), 16);
            for row in 0..16 {
                let i = batch.indices[row];
                assert!(i < 7, "sampled unwritten row {i}");
                seen[i] = true;
                let x = batch.observations[2 * row];
                assert_eq!(batch.rewards[row], x);
                assert_eq!(batch.actions[row], x / 10.0);
                assert_eq!(batch.next_observations[2 * row], x + 1.0);
            }
        }
        assert!(
            seen.iter().all(|&s| s),
            "uniform sampling missed a row: {seen:?}"
        );
    }

    #[test]
    fn only_termination_stops_bootstrapping() {
        let mut buf = ReplayBuffer::new(3, 2, 1);
        push(&mut buf, 0, false, false);
        push(&mut buf, 1, true, false);
        push(&mut buf, 2, false, true);
        let mut batch = ReplayBatch {
            indices: vec![0, 1, 2],
            ..ReplayBatch::default()
        };
        buf.gather(&mut batch);
        assert_eq!(
            batch.terminated,
            [0.0, 1.0, 0.0],
            "truncation must bootstrap"
        );
        assert_eq!(buf.ended(2), (false, true));
    }
}

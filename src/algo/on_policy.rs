//! What the on-policy learners share around their losses: the episode statistics a checkpoint
//! carries (REINFORCE, A2C), and the hex form of environment state in checkpoint metadata
//! (also PPO's). Evaluation is the off-policy learners' `off_policy::evaluate`.

use std::collections::{BTreeMap, VecDeque};

use serde::{Deserialize, Serialize};

use super::LearnError;
use super::metrics::EpisodeMetrics;

/// Episode counters and the running statistics reported with each finished episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog {
    /// Episodes finished so far.
    pub episodes: u64,
    /// Returns of the last 100 episodes.
    pub recent_returns: VecDeque<f64>,
    /// Best episode return so far; `None` before the first episode (JSON has no -inf).
    pub best_return: Option<f64>,
}

impl EpisodeLog {
    /// Counts a finished episode and returns its metrics (throughput and losses left empty for
    /// the caller, who knows them only after the unit's update).
    pub fn finish(
        &mut self,
        total_steps: u64,
        episode_return: f64,
        length: u32,
        success: Option<bool>,
    ) -> EpisodeMetrics {
        self.episodes += 1;
        if self.recent_returns.len() == 100 {
            self.recent_returns.pop_front();
        }
        self.recent_returns.push_back(episode_return);
        let best = self
            .best_return
            .map_or(episode_return, |b| b.max(episode_return));
        self.best_return = Some(best);
        EpisodeMetrics {
            episode: self.episodes,
            total_steps,
            episode_return,
            length,
            mean_100: self.recent_returns.iter().sum::<f64>() / self.recent_returns.len() as f64,
            best_return: best,
            success,
            steps_per_sec: 0.0,
            losses: BTreeMap::new(),
        }
    }
}

/// Bytes as lowercase hex, for environment state in a checkpoint's JSON metadata.
pub fn hex_encode(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(2 * bytes.len());
    for &b in bytes {
        s.push(char::from(DIGITS[usize::from(b >> 4)]));
        s.push(char::from(DIGITS[usize::from(b & 15)]));
    }
    s
}

/// The inverse of [`hex_encode`]; malformed text is a checkpoint error.
pub fn hex_decode(text: &str) -> Result<Vec<u8>, LearnError> {
    let bad = || LearnError::bad_checkpoint("env_state is not hex");
    if !text.len().is_multiple_of(2) {
        return Err(bad());
    }
    text.as_bytes()
        .chunks_exact(2)
        .map(|pair| {
            let digit = |c: u8| char::from(c).to_digit(16).ok_or_else(bad);
            Ok((digit(pair[0])? * 16 + digit(pair[1])?) as u8)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trips_and_refuses_junk() {
        let bytes = [0u8, 1, 0xab, 0xff];
        assert_eq!(hex_encode(&bytes), "0001abff");
        assert_eq!(hex_decode("0001abff").expect("hex"), bytes);
        assert!(hex_decode("abc").is_err() && hex_decode("zz").is_err());
    }

    #[test]
    fn the_log_keeps_a_hundred_returns_and_the_best() {
        let mut log = EpisodeLog::default();
        for r in 0..150 {
            log.finish(r, f64::from(r as u32), 1, None);
        }
        let last = log.finish(151, -5.0, 1, None);
        assert_eq!((last.episode, log.recent_returns.len()), (151, 100));
        assert_eq!(last.best_return, 149.0);
    }
}

//! What learners report: per-episode metrics and evaluation results.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// One finished training episode, with the learner's running statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// 1-based episode number.
    pub episode: u64,
    /// Environment steps taken so far, this episode included.
    pub total_steps: u64,
    /// Undiscounted return (`charts/episodic_return`).
    pub episode_return: f64,
    /// Steps in the episode (`charts/episodic_length`).
    pub length: u32,
    /// Mean return of the last 100 episodes, this one included.
    pub mean_100: f64,
    /// Best episode return so far.
    pub best_return: f64,
    /// Whether a goal environment's episode ended within the success threshold.
    pub success: Option<bool>,
    /// Training throughput over the episode, env steps per second (`charts/SPS`).
    pub steps_per_sec: f64,
    /// Means over the episode's gradient steps, keyed as CleanRL does (`losses/qf1_loss`, ...).
    pub losses: BTreeMap<String, f64>,
}

/// The result of a deterministic evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalMetrics {
    /// Environment steps of training at evaluation time.
    pub total_steps: u64,
    /// Episodes run.
    pub episodes: u32,
    /// Mean return.
    pub mean_return: f64,
    /// Standard deviation of the returns.
    pub std_return: f64,
    /// Mean episode length in steps (a lander that hovers runs to the time limit); 0 in
    /// events recorded before dojo measured it.
    #[serde(default)]
    pub mean_length: f64,
    /// Fraction of episodes ending within the goal threshold (goal environments only).
    pub success_rate: Option<f64>,
}

impl EvalMetrics {
    /// The statistics of `returns.len()` evaluation episodes that took `steps` steps in all;
    /// `successes` is `Some` on goal environments.
    pub fn from_episodes(
        total_steps: u64,
        returns: &[f64],
        steps: u64,
        successes: Option<u32>,
    ) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
        Self {
            total_steps,
            episodes: returns.len() as u32,
            mean_return: mean,
            std_return: var.sqrt(),
            mean_length: steps as f64 / n,
            success_rate: successes.map(|k| f64::from(k) / n),
        }
    }
}

/// Where a learner sends its metrics.
pub trait MetricsSink {
    /// Called once per finished training episode.
    fn episode(&mut self, metrics: &EpisodeMetrics);
}

/// A sink that keeps every episode, for tests and the CLI.
#[derive(Debug, Default)]
pub struct VecSink(pub Vec<EpisodeMetrics>);

impl MetricsSink for VecSink {
    fn episode(&mut self, metrics: &EpisodeMetrics) {
        self.0.push(metrics.clone());
    }
}

impl<F: FnMut(&EpisodeMetrics)> MetricsSink for F {
    fn episode(&mut self, metrics: &EpisodeMetrics) {
        self(metrics)
    }
}

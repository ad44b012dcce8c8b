//! Jobs' states and the events of their history.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::algo::{Change, EpisodeMetrics, EvalMetrics};

/// Where a job is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum JobState {
    /// Waiting for a free slot or memory.
    Pending,
    /// Training on its own thread.
    Running,
    /// Checkpointed and out of its slot by request, until ResumeJob queues it again.
    Paused,
    /// Budget spent or stop score reached.
    Succeeded,
    /// Stopped by request.
    Stopped,
    /// Ended by an error.
    Failed,
}

impl JobState {
    /// Every state.
    pub const ALL: [JobState; 6] = [
        JobState::Pending,
        JobState::Running,
        JobState::Paused,
        JobState::Succeeded,
        JobState::Stopped,
        JobState::Failed,
    ];

    /// The name stored in SQLite and shown to users.
    pub fn name(self) -> &'static str {
        match self {
            JobState::Pending => "PENDING",
            JobState::Running => "RUNNING",
            JobState::Paused => "PAUSED",
            JobState::Succeeded => "SUCCEEDED",
            JobState::Stopped => "STOPPED",
            JobState::Failed => "FAILED",
        }
    }

    /// Parses [`JobState::name`].
    pub fn from_name(name: &str) -> Option<JobState> {
        JobState::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Whether the job has ended (no further change is possible).
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            JobState::Succeeded | JobState::Stopped | JobState::Failed
        )
    }
}

impl fmt::Display for JobState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum EventKind {
    /// A training episode finished.
    Episode(EpisodeMetrics),
    /// A deterministic evaluation finished.
    Evaluation(EvalMetrics),
    /// A checkpoint was written.
    Checkpoint {
        /// Environment step it holds.
        total_steps: u64,
        /// Episodes finished at that step.
        episodes: u64,
        /// File size.
        bytes: u64,
    },
    /// The job changed state.
    State {
        /// The new state.
        state: JobState,
        /// Why.
        reason: String,
    },
    /// Settings changed by UpdateJob took effect: the units from `total_steps` on run with them.
    Update {
        /// Environment step from which the new settings are in force.
        total_steps: u64,
        /// What changed, job settings and hyperparameters, each from its old value to its new.
        changes: Vec<Change>,
    },
}

/// The one-line account of an update: "hyperparameters changed at step 4000: learning_rate
/// 0.001 -> 0.0003, total_steps 6000 -> 10000".
pub fn update_summary(total_steps: u64, changes: &[Change]) -> String {
    let list: Vec<String> = changes.iter().map(Change::to_string).collect();
    format!(
        "hyperparameters changed at step {total_steps}: {}",
        list.join(", ")
    )
}

impl EventKind {
    /// The short name stored in the `kind` column.
    pub fn name(&self) -> &'static str {
        match self {
            EventKind::Episode(_) => "episode",
            EventKind::Evaluation(_) => "evaluation",
            EventKind::Checkpoint { .. } => "checkpoint",
            EventKind::State { .. } => "state",
            EventKind::Update { .. } => "update",
        }
    }
}

/// One entry of a job's history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Position in the job's history, 1, 2, 3, ... without gaps.
    pub seq: u64,
    /// When it was recorded, milliseconds since the Unix epoch.
    pub time_ms: i64,
    /// What happened.
    pub kind: EventKind,
}

impl Event {
    /// Whether this event ends the job's history.
    pub fn is_terminal(&self) -> bool {
        matches!(&self.kind, EventKind::State { state, .. } if state.is_terminal())
    }
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

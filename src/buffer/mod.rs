//! Experience storage: the replay ring buffer of the off-policy learners and its hindsight
//! relabeling, prioritised replay's priorities over its slots (a sum tree), and the rollout
//! buffer (with GAE) of PPO.

mod her;
mod prioritized;
mod replay;
mod rollout;
mod sum_tree;

pub use her::{GoalStrategy, Her};
pub use prioritized::{Prioritized, annealed_beta};
pub use sum_tree::SumTree;

pub use replay::{ReplayBatch, ReplayBuffer, ReplayHeader};
pub use rollout::{RolloutBatch, RolloutBuffer, RolloutStep};

//! Benchmarks that are part of the product: `dojo bench envs|learn` print speed figures as
//! JSON, `dojo bench zoo` the learning results against rl-baselines3-zoo's as a table.

pub mod envs;
pub mod learn;
pub mod zoo;

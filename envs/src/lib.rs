//! Gymnasium-shaped continuous-control environments for dojo.
//!
//! Design choices, in brief:
//!
//! - **Gymnasium's shape.** [`Env::reset`] and [`Env::step`] return what Gymnasium returns
//!   (observation, reward, terminated, truncated); [`EnvSpec`] carries Box spaces, the time limit
//!   and the reward threshold; [`make`] takes Gymnasium ids. Observations, rewards and
//!   termination rules follow the Gymnasium definitions, so returns and tuned hyperparameters
//!   carry over.
//! - **Physics engines, not formulas.** Pendulum, CartPole and LunarLander are rapier2d worlds;
//!   FetchReach is a kinematic 7-joint arm with inverse kinematics. Tests check them against
//!   transitions recorded from Gymnasium within the error an integrator is allowed.
//! - **No allocation per step.** `step` borrows its observation from buffers the environment
//!   owns.
//! - **One batch abstraction.** An environment implements [`Physics`] for `n` copies; [`Batched`]
//!   adds seeding, checks, time limits and auto-reset, and is both the single [`Env`] (n = 1) and
//!   the [`VecEnv`]. Copies that share a rapier world share its fixed per-step cost.
//! - **Errors, not panics.** Anything a caller passes (ids, parameters, actions, states, calling
//!   order) is checked and reported as an [`EnvError`] naming what is wrong and what is allowed.
//! - **Deterministic.** The same seed gives a bit-identical trajectory in the same build.
//!
//! This crate knows nothing about learning.
#![warn(missing_docs)]

pub mod acrobot;
mod articulation;
mod batch;
pub mod cartpole;
mod env;
mod error;
pub mod fetch_reach;
pub mod lunar_lander;
pub mod mountain_car;
mod params;
pub mod pendulum;
mod registry;
pub mod render;
mod space;
mod spec;
mod vector;

pub use batch::{Batched, Physics};
pub use env::{Env, EnvRng, GoalEnv, ResetOptions, Step};
pub use error::{EnvError, QUOTE_LIMIT, Result, shorten};
pub use params::{ParamKind, ParamReader, ParamSpec, ParamValue, Params, check_names, parse_value};
pub use registry::{ENVS, EnvEntry, entry, make, make_vec, spec};
pub use render::{Frame, Geometry, Rgba, Shape, View};
pub use space::{ActionSpace, BoxSpace, Discrete};
pub use spec::{EnvSpec, GoalSpec, RewardType};
pub use vector::{VecEnv, VecStep};

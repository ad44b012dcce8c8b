//! `make(id, params)`: every environment dojo hosts, by Gymnasium id.

use crate::batch::{Batched, Physics};
use crate::env::Env;
use crate::error::{EnvError, Result};
use crate::params::{ParamSpec, Params};
use crate::spec::EnvSpec;
use crate::vector::VecEnv;
use crate::{acrobot, cartpole, fetch_reach, lunar_lander, mountain_car, pendulum};

/// One registered environment: its id, what it is, and its parameters.
pub struct EnvEntry {
    /// Gymnasium id.
    pub id: &'static str,
    /// One line on what the task is.
    pub summary: &'static str,
    /// Declared parameters with defaults and ranges.
    pub params: &'static [ParamSpec],
    build_single: fn(&Params) -> Result<Box<dyn Env>>,
    build_vec: fn(&Params, usize) -> Result<Box<dyn VecEnv>>,
}

fn single<P: Physics + 'static>(physics: Result<P>) -> Result<Box<dyn Env>> {
    Ok(Box::new(Batched::new(physics?)))
}

fn vector<P: Physics + 'static>(physics: Result<P>) -> Result<Box<dyn VecEnv>> {
    Ok(Box::new(Batched::new(physics?)))
}

/// Every environment, in the order `ListEnvironments` shows them.
pub static ENVS: &[EnvEntry] = &[
    EnvEntry {
        id: pendulum::ID,
        summary: "swing a rod up and keep it upright with a limited torque (rapier2d multibody)",
        params: pendulum::PARAMS,
        build_single: |p| single(pendulum::Pendulum::new(p, 1)),
        build_vec: |p, n| vector(pendulum::Pendulum::new(p, n)),
    },
    EnvEntry {
        id: cartpole::ID,
        summary: "balance a pole on a cart: a continuous force (Box(1), the default) or, with \
                  continuous=false, Gymnasium's push left/right (Discrete(2)) (rapier2d multibody)",
        params: cartpole::PARAMS,
        build_single: |p| single(cartpole::CartPole::new(p, 1)),
        build_vec: |p, n| vector(cartpole::CartPole::new(p, n)),
    },
    EnvEntry {
        id: lunar_lander::ID,
        summary: "land a rocket on a helipad with main and side engine throttles (Box(2)) \
                  (rapier2d multibody)",
        params: lunar_lander::PARAMS,
        build_single: |p| single(lunar_lander::LunarLander::new(p, 1)),
        build_vec: |p, n| vector(lunar_lander::LunarLander::new(p, n)),
    },
    EnvEntry {
        id: lunar_lander::ID_DISCRETE,
        summary: "land a rocket on a helipad firing nothing, the left, main or right engine \
                  (Discrete(4)) (rapier2d multibody)",
        params: lunar_lander::PARAMS,
        build_single: |p| single(lunar_lander::LunarLander::new_discrete(p, 1)),
        build_vec: |p, n| vector(lunar_lander::LunarLander::new_discrete(p, n)),
    },
    EnvEntry {
        id: mountain_car::ID,
        summary: "rock an under-powered car out of a valley: push left, coast or push right \
                  (Discrete(3)) (Gymnasium's equations)",
        params: mountain_car::PARAMS,
        build_single: |p| single(mountain_car::MountainCar::new(p, 1)),
        build_vec: |p, n| vector(mountain_car::MountainCar::new(p, n)),
    },
    EnvEntry {
        id: acrobot::ID,
        summary: "swing a two-link chain's tip above a line with a torque of -1, 0 or +1 at its \
                  middle joint (Discrete(3)) (Gymnasium's equations, RK4)",
        params: acrobot::PARAMS,
        build_single: |p| single(acrobot::Acrobot::new(p, 1)),
        build_vec: |p, n| vector(acrobot::Acrobot::new(p, n)),
    },
    EnvEntry {
        id: fetch_reach::ID,
        summary: "move a kinematic 7-joint Fetch arm's gripper to a goal; sparse reward (goal env)",
        params: fetch_reach::PARAMS,
        build_single: |p| single(fetch_reach::FetchReach::new(p, 1)),
        build_vec: |p, n| vector(fetch_reach::FetchReach::new(p, n)),
    },
    EnvEntry {
        id: fetch_reach::ID_DENSE,
        summary: "move a kinematic 7-joint Fetch arm's gripper to a goal; dense reward (goal env)",
        params: fetch_reach::PARAMS_DENSE,
        build_single: |p| single(fetch_reach::FetchReach::new_dense(p, 1)),
        build_vec: |p, n| vector(fetch_reach::FetchReach::new_dense(p, n)),
    },
];

/// The registry entry for `id`.
pub fn entry(id: &str) -> Result<&'static EnvEntry> {
    ENVS.iter()
        .find(|e| e.id == id)
        .ok_or_else(|| EnvError::UnknownEnv {
            id: id.to_owned(),
            available: ENVS.iter().map(|e| e.id).collect::<Vec<_>>().join(", "),
        })
}

/// Makes one environment, with its time limit, from validated parameters.
pub fn make(id: &str, params: &Params) -> Result<Box<dyn Env>> {
    (entry(id)?.build_single)(params)
}

/// Makes `n` copies stepped together with automatic reset (`n` >= 1).
pub fn make_vec(id: &str, params: &Params, n: usize) -> Result<Box<dyn VecEnv>> {
    if n == 0 {
        return Err(EnvError::Vector {
            reason: "num_envs must be at least 1".to_owned(),
        });
    }
    (entry(id)?.build_vec)(params, n)
}

/// The spec `make(id, params)` would have, without keeping the environment.
pub fn spec(id: &str, params: &Params) -> Result<EnvSpec> {
    Ok(make(id, params)?.spec().clone())
}

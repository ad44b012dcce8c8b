//! `Pendulum-v1`: swing a rod up and hold it upright with a limited torque.
//!
//! The rod is a rapier2d body on a revolute multibody joint at its end, so rapier computes the
//! dynamics `thdot' = thdot + (3g/(2l) sin th + 3u/(m l^2)) dt` from the rod's mass and inertia
//! rather than from that formula. theta = 0 is upright and counter-clockwise is positive, which is
//! also rapier's angle convention, so the joint coordinate is Gymnasium's theta.

use std::f64::consts::PI;

use rand::RngExt;
use rapier2d::prelude::{RevoluteJointBuilder, Vector};

use crate::articulation::{ArticulatedWorld, Dof};
use crate::batch::{Physics, parse_copy};
use crate::env::EnvRng;
use crate::error::{EnvError, Result};
use crate::params::{ParamReader, ParamSpec, Params};
use crate::render::{Frame, Rgba, View};
use crate::space::BoxSpace;
use crate::spec::EnvSpec;

/// Registry id.
pub const ID: &str = "Pendulum-v1";

/// Time step (s).
pub const DT: f32 = 0.05;
/// Largest torque (N m); actions are clipped to `[-MAX_TORQUE, MAX_TORQUE]`.
pub const MAX_TORQUE: f32 = 2.0;
/// Angular speed limit (rad/s) applied after each step.
pub const MAX_SPEED: f32 = 8.0;

/// Parameters of `Pendulum-v1`.
pub static PARAMS: &[ParamSpec] = &[
    ParamSpec::float(
        "g",
        "gravitational acceleration, m/s^2 (the handbook uses 9.81)",
        10.0,
        0.0,
        50.0,
    ),
    ParamSpec::float("m", "rod mass, kg", 1.0, 0.05, 20.0),
    ParamSpec::float("l", "rod length, m", 1.0, 0.05, 20.0),
    ParamSpec::int("max_episode_steps", "time limit, steps", 200, 1, 1_000_000),
];

/// `n` pendulums in one rapier world.
pub struct Pendulum {
    spec: EnvSpec,
    world: ArticulatedWorld,
    joints: Vec<Dof>,
    /// Rod length (m), for drawing.
    l: f32,
}

impl Pendulum {
    /// Builds `n` copies from validated parameters.
    pub fn new(params: &Params, n: usize) -> Result<Self> {
        let p = ParamReader::new(ID, PARAMS, params)?;
        let (g, m, l) = (
            p.float("g")? as f32,
            p.float("m")? as f32,
            p.float("l")? as f32,
        );
        let spec = EnvSpec {
            id: ID.to_owned(),
            observation_space: BoxSpace::symmetric(&[1.0, 1.0, MAX_SPEED]),
            action_space: BoxSpace::symmetric(&[MAX_TORQUE]).into(),
            max_episode_steps: Some(p.int("max_episode_steps")? as u32),
            reward_threshold: None,
            goal: None,
        };
        let mut world = ArticulatedWorld::new(g, DT);
        let joints = (0..n)
            .map(|_| {
                // The pivot is at the origin and the rod's centre of mass half a length above it;
                // a uniform rod has inertia m l^2 / 12 about its centre.
                let pivot = world.fixed_root(Vector::ZERO);
                let rod = world.body(Vector::new(0.0, 0.5 * l), m, m * l * l / 12.0);
                let hinge = RevoluteJointBuilder::new()
                    .local_anchor1(Vector::ZERO)
                    .local_anchor2(Vector::new(0.0, -0.5 * l));
                let dof = world.join(pivot, rod, hinge, 2);
                world.remove_damping(dof);
                dof
            })
            .collect();
        Ok(Self {
            spec,
            world,
            joints,
            l,
        })
    }
}

/// Gymnasium's `angle_normalize`: the angle in `[-pi, pi)`.
fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Physics for Pendulum {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.joints.len()
    }

    fn reset(&mut self, i: usize, rng: &mut EnvRng, state: Option<&[f64]>) -> Result<()> {
        let (th, thdot) = match state {
            None => (rng.random_range(-PI..PI), rng.random_range(-1.0..1.0)),
            Some(&[th, thdot]) if th.is_finite() && thdot.is_finite() => (th, thdot),
            Some(s) => {
                return Err(EnvError::InvalidState {
                    reason: format!(
                        "{ID} takes [theta, theta_dot], finite; got {}",
                        crate::shorten(&format!("{s:?}"))
                    ),
                });
            }
        };
        self.world.set(self.joints[i], th as f32, thdot as f32);
        Ok(())
    }

    fn step(
        &mut self,
        actions: &[f32],
        _: &mut [EnvRng],
        rewards: &mut [f64],
        terminated: &mut [bool],
    ) {
        for (i, &dof) in self.joints.iter().enumerate() {
            let (th, thdot) = self.world.get(dof);
            let u = actions[i].clamp(-MAX_TORQUE, MAX_TORQUE);
            let (th, thdot, u) = (f64::from(th), f64::from(thdot), f64::from(u));
            rewards[i] = -(angle_normalize(th).powi(2) + 0.1 * thdot * thdot + 0.001 * u * u);
            terminated[i] = false;
            self.world.set_torque(dof, u as f32);
        }
        self.world.step();
        for &dof in &self.joints {
            // The speed limit is a rule of the task, not physics: Gymnasium clips the new speed and
            // then moves by the clipped speed, so the position is corrected by the clipped amount.
            let (th, thdot) = self.world.get(dof);
            let clipped = thdot.clamp(-MAX_SPEED, MAX_SPEED);
            if clipped != thdot {
                self.world.set(dof, th + (clipped - thdot) * DT, clipped);
            }
        }
    }

    fn save_copy(&self, i: usize) -> serde_json::Value {
        let (th, thdot) = self.world.get(self.joints[i]);
        serde_json::json!([th, thdot])
    }

    fn load_copy(&mut self, i: usize, state: &serde_json::Value) -> Result<()> {
        let [th, thdot]: [f32; 2] = parse_copy(ID, state)?;
        self.world.set(self.joints[i], th, thdot);
        Ok(())
    }

    fn observe(&self, i: usize, out: &mut [f32]) {
        let (th, thdot) = self.world.get(self.joints[i]);
        out[0] = th.cos();
        out[1] = th.sin();
        out[2] = thdot;
    }

    fn frame(&self, i: usize) -> Frame {
        // Gymnasium's picture: a red rod of width 0.2 l on white, a black axle at the pivot.
        let l = self.l;
        let rod = self.joints[i].body();
        // Both ends are read from the rod's pose (its origin is its centre of mass).
        let pivot = self.world.point_on(rod, Vector::new(0.0, -0.5 * l));
        let end = self.world.point_on(rod, Vector::new(0.0, 0.5 * l));
        let r = 1.1 * l;
        let view = View {
            x_min: -r,
            y_min: -r,
            x_max: r,
            y_max: r,
        };
        let mut frame = Frame::new(view, Rgba::rgb(255, 255, 255), DT);
        let red = Rgba::rgb(204, 77, 77);
        frame.line("rod", red, [pivot.x, pivot.y], [end.x, end.y], 0.2 * l);
        frame.circle("pivot", Rgba::rgb(0, 0, 0), [pivot.x, pivot.y], 0.05 * l);
        frame
    }
}

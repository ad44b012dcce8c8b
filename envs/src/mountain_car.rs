//! `MountainCar-v0`'s dynamics: drive an under-powered car up a valley's right slope by
//! rocking it, as Gymnasium's `classic_control/mountain_car.py` computes them (float64, the
//! same operations in the same order, so a state and action give Gymnasium's next state bit
//! for bit; `tests/classic_reference.rs` checks it against recorded transitions).
//!
//! Gymnasium has no physics engine here, and neither does dojo. [`MountainCar`] is the
//! registered environment: `n` cars stepped with [`step`], Gymnasium's `Discrete(3)` actions,
//! its reset distribution and its picture.

use rand::RngExt;

use crate::batch::{Physics, parse_copy};
use crate::env::EnvRng;
use crate::error::{EnvError, Result};
use crate::params::{ParamReader, ParamSpec, Params};
use crate::render::{Frame, Rgba, View};
use crate::space::{ActionSpace, BoxSpace, Discrete};
use crate::spec::EnvSpec;

/// Registry id.
pub const ID: &str = "MountainCar-v0";
/// Leftmost position (m); the car stops dead against the wall there.
pub const MIN_POSITION: f64 = -1.2;
/// Rightmost position (m).
pub const MAX_POSITION: f64 = 0.6;
/// Speed limit (m/step).
pub const MAX_SPEED: f64 = 0.07;
/// The flag's position: reaching it ends the episode.
pub const GOAL_POSITION: f64 = 0.5;
/// Push of actions 0 and 2 (1 is coasting).
pub const FORCE: f64 = 0.001;
/// Gravity along the slope's profile `sin(3 x)`.
pub const GRAVITY: f64 = 0.0025;
/// Number of actions: push left, coast, push right.
pub const ACTIONS: usize = 3;
/// Gymnasium's time limit.
pub const MAX_EPISODE_STEPS: u32 = 200;

/// The car: position and velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Position on the track (m).
    pub position: f64,
    /// Velocity (m/step).
    pub velocity: f64,
}

/// One step from `state` with `action` (0, 1 or 2) and goal velocity `goal_velocity`
/// (Gymnasium's parameter, 0 by default): the next state, the reward (-1 every step) and
/// whether the car reached the goal.
///
/// # Panics
///
/// If `action` is not one of the three (the caller checks actions against the space).
pub fn step(state: State, action: usize, goal_velocity: f64) -> (State, f64, bool) {
    assert!(action < ACTIONS, "MountainCar action {action}");
    let State {
        mut position,
        mut velocity,
    } = state;
    velocity += (action as f64 - 1.0) * FORCE + (3.0 * position).cos() * (-GRAVITY);
    velocity = velocity.clamp(-MAX_SPEED, MAX_SPEED);
    position += velocity;
    position = position.clamp(MIN_POSITION, MAX_POSITION);
    if position == MIN_POSITION && velocity < 0.0 {
        velocity = 0.0;
    }
    let terminated = position >= GOAL_POSITION && velocity >= goal_velocity;
    (State { position, velocity }, -1.0, terminated)
}

/// The observation of `state`, float32 as Gymnasium returns it.
pub fn observe(state: State) -> [f32; 2] {
    [state.position as f32, state.velocity as f32]
}

/// Parameters of `MountainCar-v0`, named as Gymnasium's.
pub static PARAMS: &[ParamSpec] = &[
    ParamSpec::float(
        "goal_velocity",
        "speed the car must have at the flag for the episode to end, m/step",
        0.0,
        -MAX_SPEED,
        MAX_SPEED,
    ),
    ParamSpec::int(
        "max_episode_steps",
        "time limit, steps",
        MAX_EPISODE_STEPS as i64,
        1,
        1_000_000,
    ),
];

/// Height of the track at `position` (m), the curve Gymnasium draws: `0.45 sin(3 x) + 0.55`.
pub fn height(position: f64) -> f64 {
    (3.0 * position).sin() * 0.45 + 0.55
}

/// `n` mountain cars.
pub struct MountainCar {
    spec: EnvSpec,
    goal_velocity: f64,
    cars: Vec<State>,
}

impl MountainCar {
    /// Builds `n` copies from validated parameters.
    pub fn new(params: &Params, n: usize) -> Result<Self> {
        let p = ParamReader::new(ID, PARAMS, params)?;
        let spec = EnvSpec {
            id: ID.to_owned(),
            observation_space: BoxSpace::new(
                vec![MIN_POSITION as f32, -MAX_SPEED as f32],
                vec![MAX_POSITION as f32, MAX_SPEED as f32],
            ),
            action_space: ActionSpace::Discrete(Discrete { n: ACTIONS }),
            max_episode_steps: Some(p.int("max_episode_steps")? as u32),
            reward_threshold: Some(-110.0),
            goal: None,
        };
        Ok(Self {
            spec,
            goal_velocity: p.float("goal_velocity")?,
            cars: vec![
                State {
                    position: -0.5,
                    velocity: 0.0,
                };
                n
            ],
        })
    }
}

impl Physics for MountainCar {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.cars.len()
    }

    fn reset(&mut self, i: usize, rng: &mut EnvRng, state: Option<&[f64]>) -> Result<()> {
        self.cars[i] = match state {
            // Gymnasium: position uniform in [-0.6, -0.4), at rest.
            None => State {
                position: rng.random_range(-0.6..-0.4),
                velocity: 0.0,
            },
            Some(&[position, velocity])
                if (MIN_POSITION..=MAX_POSITION).contains(&position)
                    && (-MAX_SPEED..=MAX_SPEED).contains(&velocity) =>
            {
                State { position, velocity }
            }
            Some(s) => {
                return Err(EnvError::InvalidState {
                    reason: format!(
                        "{ID} takes [position, velocity] with position in [{MIN_POSITION}, \
                         {MAX_POSITION}] and velocity in [-{MAX_SPEED}, {MAX_SPEED}]; got {}",
                        crate::shorten(&format!("{s:?}"))
                    ),
                });
            }
        };
        Ok(())
    }

    fn step(
        &mut self,
        actions: &[f32],
        _: &mut [EnvRng],
        rewards: &mut [f64],
        terminated: &mut [bool],
    ) {
        for (i, car) in self.cars.iter_mut().enumerate() {
            // Checked by the caller: 0.0, 1.0 or 2.0.
            let (next, reward, done) = step(*car, actions[i] as usize, self.goal_velocity);
            *car = next;
            rewards[i] = reward;
            terminated[i] = done;
        }
    }

    fn observe(&self, i: usize, out: &mut [f32]) {
        out.copy_from_slice(&observe(self.cars[i]));
    }

    fn save_copy(&self, i: usize) -> serde_json::Value {
        let State { position, velocity } = self.cars[i];
        serde_json::json!([position, velocity])
    }

    fn load_copy(&mut self, i: usize, state: &serde_json::Value) -> Result<()> {
        let [position, velocity]: [f64; 2] = parse_copy(ID, state)?;
        self.cars[i] = State { position, velocity };
        Ok(())
    }

    fn frame(&self, i: usize) -> Frame {
        // Gymnasium's picture in its world units: the track curve, the flag at the goal, and
        // a 0.12 x 0.06 car with two wheels riding 0.03 above the track, tilted with the slope.
        let x = self.cars[i].position as f32;
        let h = |x: f32| height(f64::from(x)) as f32;
        let view = View {
            x_min: MIN_POSITION as f32,
            y_min: 0.0,
            x_max: MAX_POSITION as f32,
            y_max: 1.2,
        };
        let mut frame = Frame::new(view, Rgba::rgb(255, 255, 255), 1.0 / 30.0);
        let black = Rgba::rgb(0, 0, 0);
        let span = (MAX_POSITION - MIN_POSITION) as f32;
        let segments = 60;
        for k in 0..segments {
            let x0 = MIN_POSITION as f32 + span * k as f32 / segments as f32;
            let x1 = MIN_POSITION as f32 + span * (k + 1) as f32 / segments as f32;
            frame.line("track", black, [x0, h(x0)], [x1, h(x1)], 0.006);
        }
        let flag_x = GOAL_POSITION as f32;
        let flag_y = h(flag_x);
        frame.line(
            "flagpole",
            black,
            [flag_x, flag_y],
            [flag_x, flag_y + 0.15],
            0.004,
        );
        frame.polygon(
            "flag",
            Rgba::rgb(204, 204, 0),
            vec![
                [flag_x, flag_y + 0.15],
                [flag_x, flag_y + 0.12],
                [flag_x + 0.075, flag_y + 0.135],
            ],
        );
        // Gymnasium tilts the car by cos(3 x) radians (the slope is 1.35 cos(3 x)).
        let (sin, cos) = (3.0 * x).cos().sin_cos();
        let to_world = |(u, v): (f32, f32)| [x + u * cos - v * sin, h(x) + u * sin + v * cos];
        let (clearance, half_w, height) = (0.03, 0.06, 0.06);
        let body = [
            (-half_w, clearance),
            (half_w, clearance),
            (half_w, clearance + height),
            (-half_w, clearance + height),
        ];
        frame.polygon("car", black, body.into_iter().map(to_world).collect());
        let wheel = Rgba::rgb(128, 128, 128);
        for u in [-0.6 * half_w, 0.6 * half_w] {
            frame.circle("wheel", wheel, to_world((u, clearance)), 0.015);
        }
        frame
    }
}

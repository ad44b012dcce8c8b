//! `MountainCar-v0`'s dynamics: drive an under-powered car up a valley's right slope by
//! rocking it, as Gymnasium's `classic_control/mountain_car.py` computes them (float64, the
//! same operations in the same order, so a state and action give Gymnasium's next state bit
//! for bit; `tests/classic_reference.rs` checks it against recorded transitions).
//!
//! Gymnasium has no physics engine here, and neither does dojo. The environment is not in the
//! registry yet: its three actions are discrete, and dojo's spaces are boxes until discrete
//! action spaces go through the stack (issue 17).

/// Registry id it will have.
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

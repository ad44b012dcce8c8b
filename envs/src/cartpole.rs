//! `CartPole-v1`: keep a pole upright by pushing its cart.
//!
//! One physics with two action interfaces, chosen by the parameter `continuous`: dojo's
//! continuous force (the default, and what this id always meant in dojo), one value in `[-1, 1]`
//! scaled by `force_mag`; or Gymnasium's `Discrete(2)` (`continuous = false`), action 0 pushing
//! left and 1 right with the full `force_mag`, which is exactly the continuous form at -1 and +1.
//!
//! The cart slides on a prismatic multibody joint and the pole hangs from it on a revolute joint,
//! in one rapier2d chain, so rapier solves the coupled cart-pole dynamics from the two masses and
//! the pole's inertia. Gymnasium's equations are those of a uniform pole of half-length `l`
//! (inertia `m l^2 / 3` about its centre), which is the body built here. Gymnasium measures theta
//! clockwise (positive leans toward +x); rapier's angles are counter-clockwise, hence the sign
//! flips in `reset` and `observe`.

use rand::RngExt;
use rapier2d::prelude::{PrismaticJointBuilder, RevoluteJointBuilder, Vector};

use crate::articulation::{ArticulatedWorld, Dof};
use crate::batch::{Physics, parse_copy};
use crate::env::EnvRng;
use crate::error::{EnvError, Result};
use crate::params::{ParamReader, ParamSpec, Params};
use crate::render::{Frame, Rgba, View};
use crate::space::{ActionSpace, BoxSpace, Discrete};
use crate::spec::EnvSpec;

/// Registry id.
pub const ID: &str = "CartPole-v1";

/// Time step (Gymnasium's `tau`, s).
pub const TAU: f32 = 0.02;
/// The episode terminates when |x| exceeds this (m).
pub const X_THRESHOLD: f32 = 2.4;
/// The episode terminates when |theta| exceeds 12 degrees (rad).
pub const THETA_THRESHOLD: f32 = 12.0 * 2.0 * std::f32::consts::PI / 360.0;

/// Parameters of `CartPole-v1`, named as Gymnasium's attributes.
pub static PARAMS: &[ParamSpec] = &[
    ParamSpec::float(
        "gravity",
        "gravitational acceleration, m/s^2",
        9.8,
        0.0,
        50.0,
    ),
    ParamSpec::float("masscart", "cart mass, kg", 1.0, 0.01, 100.0),
    ParamSpec::float("masspole", "pole mass, kg", 0.1, 0.001, 10.0),
    ParamSpec::float("length", "half the pole's length, m", 0.5, 0.05, 10.0),
    ParamSpec::float("force_mag", "force at action +-1, N", 10.0, 0.1, 1000.0),
    ParamSpec::int("max_episode_steps", "time limit, steps", 500, 1, 1_000_000),
    ParamSpec::flag(
        "continuous",
        "true: one force in [-1, 1] times force_mag (dojo's form); false: Gymnasium's \
         Discrete(2), 0 pushes left and 1 right",
        true,
    ),
];

/// The two coordinates of one cart-pole.
#[derive(Clone, Copy)]
struct Chain {
    cart: Dof,
    pole: Dof,
}

/// `n` cart-poles in one rapier world.
pub struct CartPole {
    spec: EnvSpec,
    world: ArticulatedWorld,
    chains: Vec<Chain>,
    force_mag: f32,
    /// Gymnasium's two actions instead of a continuous force.
    discrete: bool,
    /// Half the pole's length (m), for drawing.
    half_length: f32,
}

impl CartPole {
    /// Builds `n` copies from validated parameters.
    pub fn new(params: &Params, n: usize) -> Result<Self> {
        let p = ParamReader::new(ID, PARAMS, params)?;
        let gravity = p.float("gravity")? as f32;
        let masscart = p.float("masscart")? as f32;
        let masspole = p.float("masspole")? as f32;
        let l = p.float("length")? as f32;
        let discrete = !p.flag("continuous")?;
        let action_space = if discrete {
            ActionSpace::Discrete(Discrete { n: 2 })
        } else {
            BoxSpace::symmetric(&[1.0]).into()
        };
        let spec = EnvSpec {
            id: ID.to_owned(),
            observation_space: BoxSpace::symmetric(&[
                2.0 * X_THRESHOLD,
                f32::INFINITY,
                2.0 * THETA_THRESHOLD,
                f32::INFINITY,
            ]),
            action_space,
            max_episode_steps: Some(p.int("max_episode_steps")? as u32),
            reward_threshold: Some(475.0),
            goal: None,
        };
        let mut world = ArticulatedWorld::new(gravity, TAU);
        let chains = (0..n)
            .map(|_| {
                let ground = world.fixed_root(Vector::ZERO);
                // The cart cannot rotate on its rail, so its own inertia never enters the dynamics.
                let cart = world.body(Vector::ZERO, masscart, 1.0);
                let pole = world.body(Vector::new(0.0, l), masspole, masspole * l * l / 3.0);
                let rail = PrismaticJointBuilder::new(Vector::X);
                let hinge = RevoluteJointBuilder::new()
                    .local_anchor1(Vector::ZERO)
                    .local_anchor2(Vector::new(0.0, -l));
                let cart = world.join(ground, cart, rail, 0);
                let pole = world.join(cart.body(), pole, hinge, 2);
                world.remove_damping(pole);
                Chain { cart, pole }
            })
            .collect();
        Ok(Self {
            spec,
            world,
            chains,
            force_mag: p.float("force_mag")? as f32,
            discrete,
            half_length: l,
        })
    }

    /// `[x, x_dot, theta, theta_dot]` of copy `i` in Gymnasium's sign convention.
    fn state(&self, i: usize) -> [f32; 4] {
        let Chain { cart, pole } = self.chains[i];
        let (x, x_dot) = self.world.get(cart);
        let (angle, angvel) = self.world.get(pole);
        [x, x_dot, -angle, -angvel]
    }
}

impl Physics for CartPole {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.chains.len()
    }

    fn reset(&mut self, i: usize, rng: &mut EnvRng, state: Option<&[f64]>) -> Result<()> {
        let s: [f64; 4] = match state {
            None => std::array::from_fn(|_| rng.random_range(-0.05..0.05)),
            Some(s) if s.len() == 4 && s.iter().all(|v| v.is_finite()) => [s[0], s[1], s[2], s[3]],
            Some(s) => {
                return Err(EnvError::InvalidState {
                    reason: format!(
                        "{ID} takes [x, x_dot, theta, theta_dot], finite; got {}",
                        crate::shorten(&format!("{s:?}"))
                    ),
                });
            }
        };
        let Chain { cart, pole } = self.chains[i];
        self.world.set(cart, s[0] as f32, s[1] as f32);
        self.world.set(pole, -s[2] as f32, -s[3] as f32);
        Ok(())
    }

    fn step(
        &mut self,
        actions: &[f32],
        _: &mut [EnvRng],
        rewards: &mut [f64],
        terminated: &mut [bool],
    ) {
        for (i, chain) in self.chains.iter().enumerate() {
            // Discrete actions arrive checked: 0.0 or 1.0, pushing with -1 or +1.
            let push = if self.discrete {
                2.0 * actions[i] - 1.0
            } else {
                actions[i].clamp(-1.0, 1.0)
            };
            let force = self.force_mag * push;
            self.world.set_force(chain.cart, Vector::new(force, 0.0));
        }
        self.world.step();
        for i in 0..self.chains.len() {
            let [x, _, theta, _] = self.state(i);
            terminated[i] = x.abs() > X_THRESHOLD || theta.abs() > THETA_THRESHOLD;
            rewards[i] = 1.0;
        }
    }

    fn observe(&self, i: usize, out: &mut [f32]) {
        out.copy_from_slice(&self.state(i));
    }

    fn save_copy(&self, i: usize) -> serde_json::Value {
        // rapier's own coordinates, so the round trip involves no sign flips.
        let Chain { cart, pole } = self.chains[i];
        let ((x, v), (angle, angvel)) = (self.world.get(cart), self.world.get(pole));
        serde_json::json!([x, v, angle, angvel])
    }

    fn load_copy(&mut self, i: usize, state: &serde_json::Value) -> Result<()> {
        let [x, v, angle, angvel]: [f32; 4] = parse_copy(ID, state)?;
        let Chain { cart, pole } = self.chains[i];
        self.world.set(cart, x, v);
        self.world.set(pole, angle, angvel);
        Ok(())
    }

    fn frame(&self, i: usize) -> Frame {
        // Gymnasium's picture at its scale of 125 px/m: a 0.4 x 0.24 m cart on a track line, a
        // pole 0.08 m wide hinged at the cart's centre, the frame 4.8 m wide (the x limits).
        let Chain { cart, pole } = self.chains[i];
        let l = self.half_length;
        let c = self.world.point_on(cart.body(), Vector::ZERO);
        let base = self.world.point_on(pole.body(), Vector::new(0.0, -l));
        let end = self.world.point_on(pole.body(), Vector::new(0.0, l));
        let (half_w, half_h) = (0.2, 0.12);
        let view = View {
            x_min: -X_THRESHOLD,
            y_min: -0.8,
            x_max: X_THRESHOLD,
            y_max: 2.4f32.max(2.4 * l + 0.4),
        };
        let mut frame = Frame::new(view, Rgba::rgb(255, 255, 255), TAU);
        let black = Rgba::rgb(0, 0, 0);
        let track_y = c.y - half_h;
        frame.line(
            "track",
            black,
            [-X_THRESHOLD, track_y],
            [X_THRESHOLD, track_y],
            0.01,
        );
        let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
        let cart_points = corners
            .iter()
            .map(|&(sx, sy)| [c.x + sx * half_w, c.y + sy * half_h])
            .collect();
        frame.polygon("cart", black, cart_points);
        let pole_color = Rgba::rgb(202, 152, 101);
        frame.line("pole", pole_color, [base.x, base.y], [end.x, end.y], 0.08);
        frame.circle("axle", Rgba::rgb(129, 132, 203), [base.x, base.y], 0.04);
        frame
    }
}

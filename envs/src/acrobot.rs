//! `Acrobot-v1`'s dynamics: swing a two-link chain, actuated at the joint between the links,
//! until its tip rises a link's length above the base, as Gymnasium's
//! `classic_control/acrobot.py` computes them: the "book" equations of motion (Sutton and
//! Barto), one RK4 step of 0.2 s, the joint angles wrapped to [-pi, pi] and the velocities
//! bounded to 4 pi and 9 pi. The operations are Gymnasium's in its order, in float64
//! (`tests/classic_reference.rs` checks them against recorded transitions).
//!
//! [`Acrobot`] is the registered environment: `n` chains stepped with [`step`], Gymnasium's
//! `Discrete(3)` torques, its reset distribution and its picture.

use std::f64::consts::PI;

use rand::RngExt;

use crate::batch::{Physics, parse_copy};
use crate::env::EnvRng;
use crate::error::{EnvError, Result};
use crate::params::{ParamReader, ParamSpec, Params};
use crate::render::{Frame, Rgba, View};
use crate::space::{ActionSpace, BoxSpace, Discrete};
use crate::spec::EnvSpec;

/// Registry id.
pub const ID: &str = "Acrobot-v1";
/// Integration step (s).
pub const DT: f64 = 0.2;
/// Torque of each action: -1, 0 and +1 N m.
pub const TORQUES: [f64; 3] = [-1.0, 0.0, 1.0];
/// Speed limit of the first joint (rad/s).
pub const MAX_VEL_1: f64 = 4.0 * PI;
/// Speed limit of the second joint (rad/s).
pub const MAX_VEL_2: f64 = 9.0 * PI;
/// Gymnasium's time limit.
pub const MAX_EPISODE_STEPS: u32 = 500;

const LINK_LENGTH_1: f64 = 1.0;
const LINK_MASS_1: f64 = 1.0;
const LINK_MASS_2: f64 = 1.0;
const LINK_COM_POS_1: f64 = 0.5;
const LINK_COM_POS_2: f64 = 0.5;
const LINK_MOI: f64 = 1.0;
const G: f64 = 9.8;

/// The joint angles and velocities `[theta1, theta2, dtheta1, dtheta2]`; `theta1 = 0` hangs
/// down, `theta2` is relative to the first link.
pub type State = [f64; 4];

/// One step from `state` with `action` (0, 1 or 2): the next state, the reward (-1, or 0 on
/// the step that reaches the goal height) and whether it did.
///
/// # Panics
///
/// If `action` is not one of the three (the caller checks actions against the space).
pub fn step(state: State, action: usize) -> (State, f64, bool) {
    let torque = TORQUES[action];
    let mut ns = rk4(state, torque);
    ns[0] = wrap(ns[0], -PI, PI);
    ns[1] = wrap(ns[1], -PI, PI);
    ns[2] = ns[2].clamp(-MAX_VEL_1, MAX_VEL_1);
    ns[3] = ns[3].clamp(-MAX_VEL_2, MAX_VEL_2);
    let terminated = terminal(&ns);
    (ns, if terminated { 0.0 } else { -1.0 }, terminated)
}

/// Whether the tip is above the goal line: `-cos(theta1) - cos(theta1 + theta2) > 1`.
pub fn terminal(s: &State) -> bool {
    -s[0].cos() - (s[1] + s[0]).cos() > 1.0
}

/// The observation `[cos th1, sin th1, cos th2, sin th2, dth1, dth2]`, float32.
pub fn observe(s: &State) -> [f32; 6] {
    [
        s[0].cos() as f32,
        s[0].sin() as f32,
        s[1].cos() as f32,
        s[1].sin() as f32,
        s[2] as f32,
        s[3] as f32,
    ]
}

/// The state's time derivative under `torque` at the second joint (Gymnasium's `_dsdt`,
/// "book" form).
fn dsdt(s: &State, a: f64) -> State {
    let (m1, m2, l1) = (LINK_MASS_1, LINK_MASS_2, LINK_LENGTH_1);
    let (lc1, lc2) = (LINK_COM_POS_1, LINK_COM_POS_2);
    let (i1, i2) = (LINK_MOI, LINK_MOI);
    let [theta1, theta2, dtheta1, dtheta2] = *s;
    let d1 =
        m1 * (lc1 * lc1) + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * theta2.cos()) + i1 + i2;
    let d2 = m2 * (lc2 * lc2 + l1 * lc2 * theta2.cos()) + i2;
    let phi2 = m2 * lc2 * G * (theta1 + theta2 - PI / 2.0).cos();
    let phi1 = -m2 * l1 * lc2 * (dtheta2 * dtheta2) * theta2.sin()
        - 2.0 * m2 * l1 * lc2 * dtheta2 * dtheta1 * theta2.sin()
        + (m1 * lc1 + m2 * l1) * G * (theta1 - PI / 2.0).cos()
        + phi2;
    let ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * (dtheta1 * dtheta1) * theta2.sin() - phi2)
        / (m2 * (lc2 * lc2) + i2 - (d2 * d2) / d1);
    let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
    [dtheta1, dtheta2, ddtheta1, ddtheta2]
}

/// One classical Runge-Kutta step of [`DT`] (Gymnasium's `rk4` over `t = [0, dt]`).
fn rk4(y0: State, torque: f64) -> State {
    let (dt, dt2) = (DT, DT / 2.0);
    let add = |y: &State, h: f64, k: &State| std::array::from_fn(|j| y[j] + h * k[j]);
    let k1 = dsdt(&y0, torque);
    let k2 = dsdt(&add(&y0, dt2, &k1), torque);
    let k3 = dsdt(&add(&y0, dt2, &k2), torque);
    let k4 = dsdt(&add(&y0, dt, &k3), torque);
    std::array::from_fn(|j| y0[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]))
}

/// `x` moved by whole turns into `[m, M]`, as Gymnasium's `wrap`.
fn wrap(mut x: f64, m: f64, big_m: f64) -> f64 {
    let diff = big_m - m;
    while x > big_m {
        x -= diff;
    }
    while x < m {
        x += diff;
    }
    x
}

/// Parameters of `Acrobot-v1`. Gymnasium's acrobot takes no physical parameters (its links
/// are class constants), so neither does this one.
pub static PARAMS: &[ParamSpec] = &[ParamSpec::int(
    "max_episode_steps",
    "time limit, steps",
    MAX_EPISODE_STEPS as i64,
    1,
    1_000_000,
)];

/// `n` acrobots.
pub struct Acrobot {
    spec: EnvSpec,
    chains: Vec<State>,
}

impl Acrobot {
    /// Builds `n` copies from validated parameters.
    pub fn new(params: &Params, n: usize) -> Result<Self> {
        let p = ParamReader::new(ID, PARAMS, params)?;
        let (v1, v2) = (MAX_VEL_1 as f32, MAX_VEL_2 as f32);
        let spec = EnvSpec {
            id: ID.to_owned(),
            observation_space: BoxSpace::symmetric(&[1.0, 1.0, 1.0, 1.0, v1, v2]),
            action_space: ActionSpace::Discrete(Discrete { n: TORQUES.len() }),
            max_episode_steps: Some(p.int("max_episode_steps")? as u32),
            reward_threshold: Some(-100.0),
            goal: None,
        };
        Ok(Self {
            spec,
            chains: vec![[0.0; 4]; n],
        })
    }
}

impl Physics for Acrobot {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.chains.len()
    }

    fn reset(&mut self, i: usize, rng: &mut EnvRng, state: Option<&[f64]>) -> Result<()> {
        self.chains[i] = match state {
            // Gymnasium: every angle and speed uniform in [-0.1, 0.1).
            None => std::array::from_fn(|_| rng.random_range(-0.1..0.1)),
            Some(&[t1, t2, v1, v2])
                if [t1, t2].iter().all(|t| (-PI..=PI).contains(t))
                    && (-MAX_VEL_1..=MAX_VEL_1).contains(&v1)
                    && (-MAX_VEL_2..=MAX_VEL_2).contains(&v2) =>
            {
                [t1, t2, v1, v2]
            }
            Some(s) => {
                return Err(EnvError::InvalidState {
                    reason: format!(
                        "{ID} takes [theta1, theta2, dtheta1, dtheta2] with angles in [-pi, pi] \
                         and speeds within 4 pi and 9 pi; got {}",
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
        for (i, chain) in self.chains.iter_mut().enumerate() {
            // Checked by the caller: 0.0, 1.0 or 2.0.
            let (next, reward, done) = step(*chain, actions[i] as usize);
            *chain = next;
            rewards[i] = reward;
            terminated[i] = done;
        }
    }

    fn observe(&self, i: usize, out: &mut [f32]) {
        out.copy_from_slice(&observe(&self.chains[i]));
    }

    fn save_copy(&self, i: usize) -> serde_json::Value {
        serde_json::json!(self.chains[i])
    }

    fn load_copy(&mut self, i: usize, state: &serde_json::Value) -> Result<()> {
        self.chains[i] = parse_copy(ID, state)?;
        Ok(())
    }

    fn frame(&self, i: usize) -> Frame {
        // Gymnasium's picture: the two links as 0.2 m wide bars from the fixed pivot, a joint
        // at each end, and the goal line one link's length above the pivot.
        let [t1, t2, _, _] = self.chains[i];
        let l1 = LINK_LENGTH_1;
        let p1 = [l1 * t1.sin(), -l1 * t1.cos()];
        let p2 = [p1[0] + (t1 + t2).sin(), p1[1] - (t1 + t2).cos()];
        let pt = |p: [f64; 2]| [p[0] as f32, p[1] as f32];
        let bound = 2.2;
        let view = View {
            x_min: -bound,
            y_min: -bound,
            x_max: bound,
            y_max: bound,
        };
        let mut frame = Frame::new(view, Rgba::rgb(255, 255, 255), DT as f32);
        let black = Rgba::rgb(0, 0, 0);
        frame.line("goal", black, [-bound, 1.0], [bound, 1.0], 0.01);
        let link = Rgba::rgb(0, 204, 204);
        frame.line("link1", link, [0.0, 0.0], pt(p1), 0.2);
        frame.line("link2", link, pt(p1), pt(p2), 0.2);
        let joint = Rgba::rgb(204, 204, 0);
        for p in [[0.0, 0.0], p1] {
            frame.circle("joint", joint, pt(p), 0.1);
        }
        frame
    }
}

//! `LunarLanderContinuous-v3` and `LunarLander-v3`: land a rocket with a main and two side
//! engines on a helipad, with Gymnasium's continuous throttles or its four discrete actions.
//!
//! The discrete form is the continuous one at four points, as in Gymnasium's code: 0 fires
//! nothing, 1 the left orientation engine at full power, 2 the main engine at full power, 3 the
//! right orientation engine ([`DISCRETE_ACTIONS`]).
//!
//! A port of Gymnasium's `box2d/lunar_lander.py` (continuous actions) from Box2D to rapier2d:
//! the same terrain, bodies, densities, frictions, joint anchors and limits, leg motors, engine
//! impulses (points, signs and dispersion), wind, observation, shaping reward and termination.
//!
//! Where the engines differ, the task rule is reproduced explicitly rather than borrowed from
//! the engine:
//!
//! - **Rest.** Gymnasium ends an episode with +100 when Box2D puts the lander to sleep. Box2D's
//!   rule (every body of the island below 0.01 m/s and 2 deg/s for 0.5 s) is kept here as a
//!   per-copy timer; rapier's own sleeping is off.
//! - **Contact.** Box2D polygons carry a 0.01 m skin, so two of its shapes touch when their cores
//!   are within 0.02 m; rapier makes solver contacts within its prediction distance, also
//!   0.02 m, so a pair with an active contact is a Box2D touching contact. As in Box2D, contacts
//!   are found at the start of the step, from the poses before it.
//! - **Angle.** The hull's angle is its free-joint coordinate, which accumulates full turns as
//!   Box2D's body angle does (a rotation alone would wrap at pi).
//! - **Legs at the start.** Gymnasium creates the legs 0.6 m above where their joints want them
//!   and lets Box2D's position solver pull them in during the reset step; here they start where
//!   the joint and the motor put them, on the inner limit.
//! - **Observation bounds.** The observation is clipped to the declared space (Gymnasium's
//!   can leave it when the lander spins more than a turn); the reward uses the raw state.
//! - **Engine impulses** are given to rapier as forces over the step (impulse / dt): the hull is
//!   part of a multibody, whose velocities rapier derives from joint velocities, so a velocity
//!   kick on the body would be overwritten. Under rapier's symplectic Euler step this gives the
//!   same velocity change as Box2D's impulse before its step; at `n` substeps the position lags
//!   by `(n - 1) / (2 n)` of the kick times dt (3/8 in flight at 4 substeps: about 2.6 mm for a
//!   full-throttle main engine). Gravity lags the same way: a body falls `a dt^2 (n + 1) / (2 n)`
//!   per step, Box2D's `a dt^2`.
//!
//! Design decisions, each measured (release build, one core of a shared 2-core machine; the
//! heuristic is Gymnasium's, over seeds 0..100):
//!
//! - **Multibody joints for the legs, not impulse joints.** A leg is light (0.07 kg) and hangs
//!   0.9 m from its joint, so its inertia about the joint is 30 times its inertia about its own
//!   centre. With impulse joints rapier's projected Gauss-Seidel solves the motor row against
//!   the joint's point constraint and, at the default iterations, does not converge: a leg
//!   loaded with 5 N m folds at 2 rad/s through a 40 N m motor, so the legs fold on touchdown,
//!   the hull hits the ground and none of the 100 heuristic episodes ends at rest; even 50 inner
//!   iterations reach only 0.25 of the 0.3 rad/s motor speed. In reduced coordinates the motor
//!   acts on the joint angle with its exact effective mass and holds at once (0.300 rad/s under
//!   the same load). Contacts, motors and limits all work on multibodies, and the free-floating
//!   hull is the multibody's root.
//! - **The hull body's origin is its centre of mass**, (0, 0.1013) m above Gymnasium's hull
//!   origin. rapier integrates a multibody root's free-joint coordinates (the body origin) with
//!   the root's velocity, which its dynamics treat as the centre of mass's, so with Box2D's
//!   origin a turning hull translated about the origin: a full side engine kicked it 0.0597
//!   m/s sideways (Box2D 0.0483, and 0.0503 the other way; now 0.0496, spin -0.0995 rad/s vs
//!   Box2D -0.0973). The observation, the shaping and the engines' points use Gymnasium's
//!   origin ([`Lander::origin`]); the observed velocity is the centre of mass's, Box2D's
//!   `linearVelocity`, which Gymnasium observes.
//! - **The inner stop is a servo.** Box2D's motor drives each leg into its inner limit at
//!   0.3 rad/s. rapier's limit constraint only acts once the limit is crossed and its motor aims
//!   at the limit within one substep; so the motor's target speed is set every step to
//!   0.3 rad/s towards the inner limit, slowed to close only [`STOP_GAIN`] of the remaining gap
//!   per step, still capped at 40 N m; rapier's own limit stays as a hard backstop [`BACKSTOP`]
//!   rad behind it, and at the outer limit. With the gain 1 a leg folded by a touchdown returns
//!   at Box2D's 0.3 rad/s and stops on the stop; a gain of 0.1 (the earlier setting, needed at
//!   3 substeps) returned it exponentially over some 30 steps, so the hull kept rising above
//!   Box2D's 0.01 m/s sleep tolerance.
//! - **16 substeps near the ground** (`num_solver_iterations`; rapier's default is 4) and one
//!   inner iteration.
//!   The light legs (0.07 kg, 0.9 m from their joints) between the 4.8 kg hull and the ground
//!   make the contact and motor solve converge slowly; unconverged, a landed lander rang on its
//!   legs (about 5 Hz) and every engine firing kept it above the sleep tolerances for 9-34
//!   steps (Box2D: 1-6). Measured with `examples/lunar_probe.rs` against Gymnasium 1.4 (40
//!   heuristic landings, then SAC-like noise a0 ~ N(-0.5, 0.3), a1 ~ N(0, 0.3) for up to 500
//!   steps): +100 in 5% at 3 substeps (gain 0.1), 55-62% at 8 (gain 1), 45% at 10, 92.5% at
//!   12 (median 173 steps), 100% at 14 (median 110) and 100% at 16 (median 96; Box2D 97.5%,
//!   97). Inner iterations help much less than substeps (3 substeps x 8 iterations: 30%), and
//!   the gain 1 at fewer than 8 substeps does not rest at all. At 16: zero-action rest after
//!   landing median 47 steps (Box2D 46), main-only noise 100% / 76 (100% / 65), side-only 100%
//!   / 71 (100% / 68), a pulse 22 steps after landing ends the episode after 29-35 steps
//!   (Box2D 22-32), rest height -0.027 m and tilt -0.0001 rad (Box2D -0.005, -0.0003), the
//!   heuristic 50/50 landed, return 282.9 (Box2D 284.5). The cost: about 3.5x the CPU of 3
//!   substeps (17,000 against 55,000 steps/s on this shared machine), so only steps that need
//!   them get them.
//! - **4 substeps in free flight.** Contacts are only found at the start of a step, so a step
//!   that starts with no contact solves only the leg motors, which hold at any substep count.
//!   A step gets 16 while a leg touches, while any part of the lander could come within 0.1 m
//!   of the terrain during the step (the bottom of the lander's bounding box against the
//!   highest terrain under its width, less the fastest fall of any point over the step), and
//!   for the reset step, whose 1000 N push bent the legs at 4 substeps (the servo's return
//!   then turned the hull by up to 5.5e-3 rad/s; 1.4e-3 at 16). The choice is a function of
//!   the state, so saved states replay exactly. Over 0.8 s of full main engine with the side
//!   engines alternating, the flight stays within 1.3 cm and 0.9 cm/s of the 16-substep one,
//!   six times 16's own distance from 32: the integration's first-order error in `1 / n`, not
//!   the legs, which stay within 2.3e-4 rad of their stops at either count. In 40 heuristic
//!   landings and 40 random crashes no step with an active contact was solved at 4. Measured
//!   against 16 substeps everywhere (probe, 40 landings): SAC-like noise +100 100% / median
//!   102 (16: 100% / 96), zero action 47 (47), pulse none / main 0.5 / main 1 29 / 33 / 35 (the
//!   same), rest height -0.027 m (the same), the heuristic 50/50 landed, return 282.9 (282.9);
//!   steps/s (medians of 7 alternated runs under `taskset -c 1` on this shared machine):
//!   random policy 19,500 to 46,000 (2.4x; x16 batch 18,800 to 47,300), whole heuristic
//!   episodes 18,400 to 37,900 (2.1x), whose last quarter, on the ground, still runs at 16.
//!   Dropping to 8 or 4 substeps on the ground once every body is below the sleep tolerances
//!   (and no engine fires) does not work: the switch itself jolts the hull above 0.01 m/s, and
//!   no landing ends +100.
//! - **One world per copy.** At 3 substeps a lander stepped at about 110,000 steps/s (random
//!   policy with its resets, or whole heuristic episodes) alone and the same per copy in a
//!   batch of 16 or 64, above EnvPool's 71,000 per core; 16 substeps everywhere cost about
//!   3.5x, 16 near the ground and 4 in flight about 1.4x for a random policy and 1.8x for
//!   heuristic episodes (paired runs against 3 substeps everywhere). An empty
//!   rapier world steps in 0.17 us, so sharing one
//!   would save little of the 9 us a lander costs, while apart worlds keep coordinates small
//!   (a shared world's f32 offsets would blur the 0.1 mm steps the sleep rule measures), keep
//!   copies independent, and make Gymnasium's reset (a no-op step of the reset copy alone)
//!   exact. Each reset builds the copy's world afresh, as Gymnasium recreates its bodies:
//!   rapier keeps pooled contact data across a teleport, and a reused world made an episode
//!   differ (from its 68th step) after a crash in the one before; rebuilding costs no
//!   measurable time.
//! - **No CCD, no contact recycling.** The lander moves far less than its size per step, so
//!   continuous collision detection has nothing to catch. rapier's contact recycling skips the
//!   narrow phase while a pair moves less than 0.05 m and leaves its contact data stale by up
//!   to that much, which would blur the leg-contact flags; it would save about 15%.

use std::f64::consts::PI;

use rand::RngExt;
use rapier2d::prelude::*;

use crate::batch::{Physics, parse_copy};
use crate::env::EnvRng;
use crate::error::{EnvError, Result};
use crate::params::{ParamReader, ParamSpec, Params};
use crate::render::{Frame, Point, Rgba, View};
use crate::space::{ActionSpace, BoxSpace, Discrete};
use crate::spec::EnvSpec;

/// Registry id of the continuous form.
pub const ID: &str = "LunarLanderContinuous-v3";
/// Registry id of the discrete form.
pub const ID_DISCRETE: &str = "LunarLander-v3";

/// The continuous action each discrete action is: Gymnasium's discrete lander sets
/// `m_power = 1` for action 2 and `direction = action - 2`, `s_power = 1` for actions 1 and 3,
/// which is what the continuous rules give at these points.
pub const DISCRETE_ACTIONS: [[f32; 2]; 4] = [[0.0, 0.0], [0.0, -1.0], [1.0, 0.0], [0.0, 1.0]];

/// Simulation steps per second.
pub const FPS: f32 = 50.0;
/// Pixels per metre: Gymnasium gives every length in pixels and divides by this.
pub const SCALE: f32 = 30.0;
/// Width of the world (m): the 600 px viewport.
pub const W: f32 = 600.0 / SCALE;
/// Height of the world (m): the 400 px viewport.
pub const H: f32 = 400.0 / SCALE;

/// Largest component of the random push on the hull during the first step (N).
const INITIAL_RANDOM: f32 = 1000.0;
/// Hull outline (px), counter-clockwise.
const LANDER_POLY: [(f32, f32); 6] = [
    (-14.0, 17.0),
    (-17.0, 0.0),
    (-17.0, -10.0),
    (17.0, -10.0),
    (17.0, 0.0),
    (14.0, 17.0),
];
const LEG_AWAY: f32 = 20.0;
const LEG_DOWN: f32 = 18.0;
const LEG_W: f32 = 2.0;
const LEG_H: f32 = 8.0;
/// Largest torque of a leg motor (N m): the legs' spring.
const LEG_SPRING_TORQUE: f32 = 40.0;
/// Speed at which a leg motor drives its leg back to the inner limit (rad/s).
const LEG_MOTOR_SPEED: f32 = 0.3;
const SIDE_ENGINE_HEIGHT: f32 = 14.0;
const SIDE_ENGINE_AWAY: f32 = 12.0;
const CHUNKS: usize = 11;
/// Box2D's default fixture friction, which Gymnasium's legs keep.
const LEG_FRICTION: f32 = 0.2;

/// Box2D's `b2_linearSleepTolerance` (m/s).
const LINEAR_SLEEP_TOLERANCE: f32 = 0.01;
/// Box2D's `b2_angularSleepTolerance` (2 degrees per second, in rad/s).
const ANGULAR_SLEEP_TOLERANCE: f32 = 2.0 / 180.0 * std::f32::consts::PI;
/// Box2D's `b2_timeToSleep` (s).
const TIME_TO_SLEEP: f32 = 0.5;

/// rapier substeps per 1/50 s step while the lander is on or near the ground (see the module
/// doc for the measurements).
const CONTACT_SUBSTEPS: usize = 16;
/// rapier substeps per step in free flight, where only the leg motors are solved.
const FLIGHT_SUBSTEPS: usize = 4;
/// Ground clearance (m) below which a step is solved with [`CONTACT_SUBSTEPS`], on top of the
/// distance the lander can fall in the step: five times rapier's 0.02 m prediction distance,
/// within which contacts become solver contacts.
const NEAR_GROUND: f32 = 0.1;
/// Bound on how far any point of a lander body is from that body's centre of mass (m): the
/// hull's corners are at most 0.60 m from its centre, a leg's at most 0.28 m.
const BODY_RADIUS: f32 = 0.7;
/// Fraction of a leg's remaining gap to its inner limit that the motor closes per step.
pub const STOP_GAIN: f32 = 1.0;
/// How far behind the inner limit rapier's hard limit sits (rad).
pub const BACKSTOP: f32 = 0.1;
/// Velocity-motor gain: large enough that rapier's motor is, like Box2D's, a hard velocity
/// constraint whose only bound is the maximum torque.
const MOTOR_GAIN: f32 = 1.0e6;

/// Parameters of `LunarLanderContinuous-v3` and `LunarLander-v3`.
pub static PARAMS: &[ParamSpec] = &[
    ParamSpec::float(
        "gravity",
        "vertical gravitational acceleration, m/s^2 (negative is down)",
        -10.0,
        -12.0,
        0.0,
    ),
    ParamSpec::flag(
        "enable_wind",
        "push the flying lander with wind and turbulence",
        false,
    ),
    ParamSpec::float(
        "wind_power",
        "largest horizontal wind force, N (used with enable_wind)",
        15.0,
        0.0,
        20.0,
    ),
    ParamSpec::float(
        "turbulence_power",
        "largest turbulence torque, N m (used with enable_wind)",
        1.5,
        0.0,
        2.0,
    ),
    ParamSpec::float(
        "main_engine_power",
        "main engine impulse per unit offset at full throttle, N s/m",
        13.0,
        0.0,
        40.0,
    ),
    ParamSpec::float(
        "side_engine_power",
        "side engine impulse per unit offset at full throttle, N s/m",
        0.6,
        0.0,
        3.0,
    ),
    ParamSpec::int("max_episode_steps", "time limit, steps", 1000, 1, 1_000_000),
];

/// Values of the parameters, read once at `make` time.
#[derive(Debug, Clone, Copy)]
struct Config {
    gravity: f32,
    enable_wind: bool,
    wind_power: f64,
    turbulence_power: f64,
    main_engine_power: f32,
    side_engine_power: f32,
    /// [`FLIGHT_SUBSTEPS`]; a field so tests can compare with [`CONTACT_SUBSTEPS`] everywhere.
    flight_substeps: usize,
}

/// Collision groups: the terrain, and the lander's bodies, which touch only the terrain.
const TERRAIN: Group = Group::GROUP_1;
const LANDER: Group = Group::GROUP_2;

/// Leg `k` (0 = Gymnasium's `legs[0]`) has `i = -1` or `+1` in Gymnasium's formulas.
const LEG_SIGNS: [f32; 2] = [-1.0, 1.0];
/// Frame shape names of the legs, in the order of `LEG_SIGNS`: Gymnasium places leg `i` at
/// `-i * LEG_AWAY` from the hull, so `legs[0]` (i = -1) is the right one.
const LEG_NAMES: [&str; 2] = ["right_leg", "left_leg"];

/// Box2D's joint reference angle for leg `i`: pybox2d's `revoluteJointDef` takes it from the
/// bodies' angles at creation, hull 0 and leg `0.05 i`, so Box2D's joint angle is the leg's
/// angle relative to the hull minus `0.05 i` (measured: `GetReferenceAngle()` is -0.05 for
/// `legs[0]` and +0.05 for `legs[1]`; the landed legs rest at relative angles -+0.347).
const LEG_REFERENCE_ANGLE: f32 = 0.05;

/// The angle of leg `i` relative to the hull at which its motor holds it: Box2D's limit 0.4
/// (the `i = -1` leg is limited to [0.4, 0.9], the other to [-0.9, -0.4]) plus the reference
/// angle, so 0.35 and -0.35. rapier's revolute coordinate is the plain relative angle.
fn inner_limit(i: f32) -> f32 {
    -(0.4 - LEG_REFERENCE_ANGLE) * i
}

/// The hull outline's centre of mass relative to Gymnasium's hull body origin, (0, 0.1013) m
/// as Box2D computes it. dojo's hull body has its origin there (see the module doc).
fn hull_com() -> Vector {
    let points: Vec<Vector> = LANDER_POLY
        .iter()
        .map(|&(x, y)| Vector::new(x / SCALE, y / SCALE))
        .collect();
    SharedShape::convex_hull(&points)
        .expect("the lander outline is a fixed convex hexagon")
        .mass_properties(1.0)
        .local_com
}

/// One lander in its own rapier world, with the task state Gymnasium keeps on the env.
struct Lander {
    world: PhysicsWorld,
    hull: RigidBodyHandle,
    legs: [RigidBodyHandle; 2],
    /// A joint of the lander's multibody (hull as root, two legs), to reach the multibody.
    joint: MultibodyJointHandle,
    /// Each leg's link index in the multibody.
    leg_links: [usize; 2],
    /// [`hull_com`], the offset from Gymnasium's hull origin to dojo's.
    com: Vector,
    hull_collider: ColliderHandle,
    leg_colliders: [ColliderHandle; 2],
    terrain: [ColliderHandle; CHUNKS - 1],
    /// The terrain's chunk edges, left to right (the segments' end points).
    ground: [Vector; CHUNKS],
    /// How long every body of the lander has been below the sleep tolerances (s).
    still_for: f32,
    /// The hull has touched the ground this episode (Gymnasium's `game_over`).
    game_over: bool,
    leg_contact: [bool; 2],
    prev_shaping: Option<f64>,
    /// The random push of the episode's first step, not yet applied.
    initial_force: Option<Vector>,
    wind_idx: i64,
    torque_idx: i64,
    /// The state after the last step, as Gymnasium computes it (in f64).
    state: [f64; 8],
}

/// How to rebuild a lander's episode exactly: rapier's contact state cannot be set from
/// outside, but an episode is a deterministic function of the generator at its reset and the
/// actions since, so a saved copy is those, and loading replays them.
#[derive(Debug, Clone, Default)]
struct EpisodeLog {
    rng_at_reset: Option<EnvRng>,
    actions: Vec<f32>,
}

/// A saved [`EpisodeLog`]: the generator as JSON text, because its 128-bit state does not fit a
/// JSON number value.
#[derive(serde::Serialize, serde::Deserialize)]
struct SavedLog {
    rng_at_reset: String,
    actions: Vec<f32>,
}

/// `n` lunar landers, each in its own rapier world.
pub struct LunarLander {
    spec: EnvSpec,
    config: Config,
    landers: Vec<Lander>,
    logs: Vec<EpisodeLog>,
    /// Gymnasium's four actions instead of two throttles.
    discrete: bool,
}

impl LunarLander {
    /// Builds `n` copies of the continuous form from validated parameters.
    pub fn new(params: &Params, n: usize) -> Result<Self> {
        Self::build(params, n, false)
    }

    /// Builds `n` copies of the discrete form (`LunarLander-v3`).
    pub fn new_discrete(params: &Params, n: usize) -> Result<Self> {
        Self::build(params, n, true)
    }

    fn build(params: &Params, n: usize, discrete: bool) -> Result<Self> {
        let id = if discrete { ID_DISCRETE } else { ID };
        let p = ParamReader::new(id, PARAMS, params)?;
        let config = Config {
            gravity: p.float("gravity")? as f32,
            enable_wind: p.flag("enable_wind")?,
            wind_power: p.float("wind_power")?,
            turbulence_power: p.float("turbulence_power")?,
            main_engine_power: p.float("main_engine_power")? as f32,
            side_engine_power: p.float("side_engine_power")? as f32,
            flight_substeps: FLIGHT_SUBSTEPS,
        };
        let tau = 2.0 * std::f32::consts::PI;
        let action_space = if discrete {
            ActionSpace::Discrete(Discrete {
                n: DISCRETE_ACTIONS.len(),
            })
        } else {
            BoxSpace::uniform(2, -1.0, 1.0).into()
        };
        let spec = EnvSpec {
            id: id.to_owned(),
            observation_space: BoxSpace::new(
                vec![-2.5, -2.5, -10.0, -10.0, -tau, -10.0, 0.0, 0.0],
                vec![2.5, 2.5, 10.0, 10.0, tau, 10.0, 1.0, 1.0],
            ),
            action_space,
            max_episode_steps: Some(p.int("max_episode_steps")? as u32),
            reward_threshold: Some(200.0),
            goal: None,
        };
        let landers = (0..n).map(|_| Lander::new(&config)).collect();
        Ok(Self {
            spec,
            config,
            landers,
            logs: vec![EpisodeLog::default(); n],
            discrete,
        })
    }
}

/// Gymnasium's wind and turbulence profile, `tanh(sin(2 k t) + sin(pi k t))` with k = 0.01.
fn gust(idx: i64) -> f64 {
    let t = idx as f64;
    ((0.02 * t).sin() + (PI * 0.01 * t).sin()).tanh()
}

impl Lander {
    fn new(config: &Config) -> Self {
        let mut world = PhysicsWorld {
            gravity: Vector::new(0.0, config.gravity),
            ..PhysicsWorld::default()
        };
        let ip = &mut world.integration_parameters;
        ip.dt = 1.0 / FPS;
        ip.num_solver_iterations = CONTACT_SUBSTEPS;
        ip.max_ccd_substeps = 0;
        ip.contact_recycling = false;

        let lander_groups = InteractionGroups::new(LANDER, TERRAIN, InteractionTestMode::And);
        let terrain_groups = InteractionGroups::new(TERRAIN, LANDER, InteractionTestMode::And);
        // Box2D mixes frictions as the geometric mean: 0.1 hull on ground, 0.14 leg on ground.
        let mix = CoefficientCombineRule::GeometricMean;

        let terrain = std::array::from_fn(|i| {
            // Placeholder segments, replaced by every reset.
            let a = Vector::new(i as f32, 0.0);
            world.colliders.insert(
                ColliderBuilder::segment(a, a + Vector::X)
                    .friction(0.1)
                    .friction_combine_rule(mix)
                    .restitution(0.0)
                    .collision_groups(terrain_groups),
            )
        });

        // The hull body's origin is its centre of mass (see `hull_com`): the outline and the
        // leg joints' hull anchors are given relative to it.
        let com = hull_com();
        let hull_points: Vec<Vector> = LANDER_POLY
            .iter()
            .map(|&(x, y)| Vector::new(x / SCALE, y / SCALE) - com)
            .collect();
        let hull_shape = ColliderBuilder::convex_hull(&hull_points)
            .expect("the lander outline is a fixed convex hexagon");
        // The multibody's root pose is this insertion pose; `place` moves it for each episode.
        let (hull, hull_collider) = world.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(W / 2.0, H) + com)
                .can_sleep(false),
            hull_shape
                .density(5.0)
                .friction(0.1)
                .friction_combine_rule(mix)
                .restitution(0.0)
                .collision_groups(lander_groups),
        );
        let mut legs = [hull; 2];
        let mut leg_colliders = [hull_collider; 2];
        let mut joints = [None; 2];
        for (k, i) in LEG_SIGNS.into_iter().enumerate() {
            let (leg, collider) = world.insert(
                RigidBodyBuilder::dynamic()
                    .translation(Vector::new(W / 2.0, H))
                    .can_sleep(false),
                ColliderBuilder::cuboid(LEG_W / SCALE, LEG_H / SCALE)
                    .density(1.0)
                    .friction(LEG_FRICTION)
                    .friction_combine_rule(mix)
                    .restitution(0.0)
                    .collision_groups(lander_groups),
            );
            let inner = inner_limit(i);
            let outer = inner - 0.5 * i;
            let [lo, hi] = if i < 0.0 {
                [inner - BACKSTOP, outer]
            } else {
                [outer, inner + BACKSTOP]
            };
            let joint = RevoluteJointBuilder::new()
                .local_anchor1(-com)
                .local_anchor2(Vector::new(i * LEG_AWAY / SCALE, LEG_DOWN / SCALE))
                .motor_velocity(LEG_MOTOR_SPEED * i, MOTOR_GAIN)
                .motor_max_force(LEG_SPRING_TORQUE)
                .limits([lo, hi])
                .contacts_enabled(false);
            joints[k] = world.multibody_joints.insert(hull, leg, joint, true);
            legs[k] = leg;
            leg_colliders[k] = collider;
        }
        let joint = joints[0].expect("a new leg can always be joined to the hull");
        let (mb, _) = world
            .multibody_joints
            .get_mut(joint)
            .expect("the joint was just inserted");
        // Box2D joints have no damping; rapier's multibody joints default to a little.
        mb.damping_mut().fill(0.0);
        let leg_links = std::array::from_fn(|k| {
            (0..mb.num_links())
                .find(|&l| mb.link(l).is_some_and(|l| l.rigid_body_handle() == legs[k]))
                .expect("each leg is a link of the multibody")
        });
        Self {
            world,
            hull,
            legs,
            joint,
            leg_links,
            com,
            hull_collider,
            leg_colliders,
            terrain,
            ground: [Vector::ZERO; CHUNKS],
            still_for: 0.0,
            game_over: false,
            leg_contact: [false; 2],
            prev_shaping: None,
            initial_force: None,
            wind_idx: 0,
            torque_idx: 0,
            state: [0.0; 8],
        }
    }

    /// The lander's multibody.
    fn multibody(&self) -> &Multibody {
        self.world
            .multibody_joints
            .get(self.joint)
            .expect("the lander's joints live in its world")
            .0
    }

    /// Gymnasium's `reset` up to (not including) its no-op step, drawing in Gymnasium's order:
    /// 12 terrain heights, the initial push, then the wind offsets if wind is on.
    fn reset(&mut self, config: &Config, rng: &mut EnvRng) {
        // A fresh world for every episode, as Gymnasium's reset destroys and recreates its
        // bodies: rapier keeps pooled contact data (warm-start impulses, manifolds) across
        // teleports, so a reused world would make an episode depend on the one before it.
        *self = Self::new(config);
        // Terrain: 11 chunk edges with random heights, flattened to the helipad height around
        // the middle, each smoothed with its neighbours (Python's height[-1] is the last one).
        let mut height = [0.0f32; CHUNKS + 1];
        for h in &mut height {
            *h = rng.random_range(0.0..H / 2.0);
        }
        for h in &mut height[CHUNKS / 2 - 2..=CHUNKS / 2 + 2] {
            *h = H / 4.0;
        }
        let chunk_x = |i: usize| W / (CHUNKS - 1) as f32 * i as f32;
        let smooth_y =
            |i: usize| 0.33 * (height[(i + CHUNKS) % (CHUNKS + 1)] + height[i] + height[i + 1]);
        for (i, edge) in self.ground.iter_mut().enumerate() {
            *edge = Vector::new(chunk_x(i), smooth_y(i));
        }
        for (i, &segment) in self.terrain.iter().enumerate() {
            let a = Vector::new(chunk_x(i), smooth_y(i));
            let b = Vector::new(chunk_x(i + 1), smooth_y(i + 1));
            self.world.colliders[segment].set_shape(SharedShape::segment(a, b));
        }

        let fx = rng.random_range(-INITIAL_RANDOM..INITIAL_RANDOM);
        let fy = rng.random_range(-INITIAL_RANDOM..INITIAL_RANDOM);
        // Box2D clears forces after every step, so this push acts during the reset step only.
        self.initial_force = Some(Vector::new(fx, fy));
        if config.enable_wind {
            self.wind_idx = rng.random_range(-9999..9999);
            self.torque_idx = rng.random_range(-9999..9999);
        }
        self.place();
    }

    /// Puts the lander at its start: hull (Gymnasium's body origin) at (W/2, H), level and still, each leg on its inner
    /// limit, where its motor holds it.
    fn place(&mut self) {
        let (mb, _) = self
            .world
            .multibody_joints
            .get_mut(self.joint)
            .expect("the lander's joints live in its world");
        // The hull's free-joint coordinates are its world x, y and accumulated angle.
        let root = mb.root().joint().coords();
        let com = self.com;
        let mut disp = [
            W / 2.0 + com.x - root[0],
            H + com.y - root[1],
            -root[2],
            0.0,
            0.0,
        ];
        for (k, i) in LEG_SIGNS.into_iter().enumerate() {
            let link = mb.link(self.leg_links[k]).expect("each leg has a link");
            disp[link.assembly_id()] = inner_limit(i) - link.joint().coords()[2];
        }
        mb.apply_displacements(&disp[..mb.ndofs()]);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&self.world.bodies, false);
        // Move the bodies through `set_position`, which tells the next step's collision
        // detection that they moved (the multibody's own update does not, so the colliders
        // would stay where the bodies were inserted).
        let mut poses = [(self.hull, Pose::IDENTITY); 3];
        for (slot, link) in poses.iter_mut().zip(mb.links()) {
            *slot = (link.rigid_body_handle(), *link.local_to_world());
        }
        for (handle, pose) in poses {
            let body = &mut self.world.bodies[handle];
            body.set_position(pose, false);
            body.set_linvel(Vector::ZERO, false);
            body.set_angvel(0.0, false);
        }
    }

    /// Sets each leg motor's target speed for the coming step: Box2D's 0.3 rad/s towards the
    /// inner limit, slowed near it so the motor closes [`STOP_GAIN`] of the gap per step.
    fn drive_legs(&mut self) {
        let (mb, _) = self
            .world
            .multibody_joints
            .get_mut(self.joint)
            .expect("the lander's joints live in its world");
        for (k, i) in LEG_SIGNS.into_iter().enumerate() {
            let Some(link) = mb.link_mut(self.leg_links[k]) else {
                continue;
            };
            let q = link.joint.coords()[2];
            let servo = (inner_limit(i) - q) * STOP_GAIN * FPS;
            // i = -1 closes towards its lower limit (negative speed), i = +1 towards its upper.
            let speed = if i < 0.0 {
                (LEG_MOTOR_SPEED * i).max(servo)
            } else {
                (LEG_MOTOR_SPEED * i).min(servo)
            };
            link.joint
                .data
                .set_motor_velocity(JointAxis::AngX, speed, MOTOR_GAIN);
        }
    }

    /// The hull angle, accumulated over full turns like Box2D's.
    fn angle(&self) -> f32 {
        self.multibody().root().joint().coords()[2]
    }

    /// Gymnasium's hull position: the Box2D body origin, [`hull_com`] below dojo's hull origin
    /// (the centre of mass) in the hull's frame.
    fn origin(&self) -> Vector {
        *self.world.bodies[self.hull].position() * -self.com
    }

    /// Velocity of the centre of mass and angular velocity of the hull and of each leg, from
    /// the multibody's generalized velocities (rapier writes a multibody's velocities back to
    /// its bodies before the last substep's solve, so `RigidBody::linvel` lags a substep).
    ///
    /// The root's generalized velocity is the velocity of the hull's origin, which is its
    /// centre of mass: Box2D's `linearVelocity`, which Gymnasium observes.
    fn velocities(&self) -> [(Vector, f32); 3] {
        let mb = self.multibody();
        let gv = mb.generalized_velocity();
        let (v, w) = (Vector::new(gv[0], gv[1]), gv[2]);
        let bodies = &self.world.bodies;
        let hull = bodies[self.hull].translation();
        // The legs' joints sit on Gymnasium's hull origin.
        let joint = self.origin();
        // The velocity change across `r` on a body turning at `omega`.
        let cross = |omega: f32, r: Vector| Vector::new(-omega * r.y, omega * r.x);
        let at_joint = v + cross(w, joint - hull);
        let mut out = [(v, w); 3];
        for (k, slot) in out[1..].iter_mut().enumerate() {
            let dof = mb
                .link(self.leg_links[k])
                .map_or(0, |link| link.assembly_id());
            let omega = w + gv[dof];
            let r = bodies[self.legs[k]].center_of_mass() - joint;
            *slot = (at_joint + cross(omega, r), omega);
        }
        out
    }

    /// Applies the legs' motors, wind and the engines for `action` (Gymnasium's `step` before
    /// `world.Step`) and returns the throttles `(m_power, s_power)`.
    fn push(&mut self, config: &Config, action: &[f32], rng: &mut EnvRng) -> (f32, f32) {
        self.drive_legs();
        let (sin, cos) = self.angle().sin_cos();
        // The engines' points are given from Gymnasium's hull position.
        let pos = self.origin();
        let hull = &mut self.world.bodies[self.hull];
        // rapier keeps user forces until they are reset; Box2D clears them after each step.
        hull.reset_forces(false);
        hull.reset_torques(false);
        if let Some(force) = self.initial_force.take() {
            hull.add_force(force, false);
        }
        if config.enable_wind && !(self.leg_contact[0] || self.leg_contact[1]) {
            let wind = gust(self.wind_idx) * config.wind_power;
            self.wind_idx += 1;
            hull.add_force(Vector::new(wind as f32, 0.0), false);
            let torque = gust(self.torque_idx) * config.turbulence_power;
            self.torque_idx += 1;
            hull.add_torque(torque as f32, false);
        }

        let a0 = action[0].clamp(-1.0, 1.0);
        let a1 = action[1].clamp(-1.0, 1.0);
        let tip = Vector::new(sin, cos);
        let side = Vector::new(-tip.y, tip.x);
        // Drawn every step, whether an engine fires or not, as Gymnasium does.
        let d0 = rng.random_range(-1.0f32..1.0) / SCALE;
        let d1 = rng.random_range(-1.0f32..1.0) / SCALE;

        let mut m_power = 0.0;
        if a0 > 0.0 {
            m_power = (a0.clamp(0.0, 1.0) + 1.0) * 0.5;
            // 4 px below the centre, with 2 px of dispersion along the axis and 1 px across
            // (the signs are Gymnasium's).
            let ox = tip.x * (4.0 / SCALE + 2.0 * d0) + side.x * d1;
            let oy = -tip.y * (4.0 / SCALE + 2.0 * d0) - side.y * d1;
            let at = pos + Vector::new(ox, oy);
            let impulse = Vector::new(-ox, -oy) * (config.main_engine_power * m_power);
            hull.add_force_at_point(impulse * FPS, at, false);
        }

        let mut s_power = 0.0;
        if a1.abs() > 0.5 {
            let direction = a1.signum();
            s_power = a1.abs().clamp(0.5, 1.0);
            let lateral = 3.0 * d1 + direction * SIDE_ENGINE_AWAY / SCALE;
            let ox = tip.x * d0 + side.x * lateral;
            let oy = -tip.y * d0 - side.y * lateral;
            let at = pos
                + Vector::new(
                    ox - tip.x * 17.0 / SCALE,
                    oy + tip.y * SIDE_ENGINE_HEIGHT / SCALE,
                );
            let impulse = Vector::new(-ox, -oy) * (config.side_engine_power * s_power);
            hull.add_force_at_point(impulse * FPS, at, false);
        }
        (m_power, s_power)
    }

    /// Gymnasium's picture of the lander (its colours, in world units): black sky, white terrain
    /// filled down to y = 0, the helipad's flags, the hull and legs where their bodies are, and a
    /// flame at each engine that `last_action` (the step's action, if any) fired.
    fn frame(&self, last_action: Option<&[f32]>) -> Frame {
        let view = View {
            x_min: 0.0,
            y_min: 0.0,
            x_max: W,
            y_max: H,
        };
        let mut frame = Frame::new(view, Rgba::rgb(0, 0, 0), 1.0 / FPS);
        let mut terrain: Vec<Point> = vec![[0.0, 0.0]];
        terrain.extend(self.ground.iter().map(|p| [p.x, p.y]));
        terrain.push([W, 0.0]);
        frame.polygon("terrain", Rgba::rgb(255, 255, 255), terrain);
        // Gymnasium's helipad spans the chunk edges either side of the middle one.
        let helipad_y = H / 4.0;
        for x in [self.ground[CHUNKS / 2 - 1].x, self.ground[CHUNKS / 2 + 1].x] {
            let top = helipad_y + 50.0 / SCALE;
            frame.line(
                "flagpole",
                Rgba::rgb(255, 255, 255),
                [x, helipad_y],
                [x, top],
                1.0 / SCALE,
            );
            let flag = vec![
                [x, top],
                [x, top - 10.0 / SCALE],
                [x + 25.0 / SCALE, top - 5.0 / SCALE],
            ];
            frame.polygon("flag", Rgba::rgb(204, 204, 0), flag);
        }
        let color = Rgba::rgb(128, 102, 230);
        let hull = self.world.bodies[self.hull].position();
        // The outline as the collider has it: relative to the body origin, the centre of mass.
        let on_hull = |x: f32, y: f32| {
            let p = *hull * (Vector::new(x / SCALE, y / SCALE) - self.com);
            [p.x, p.y]
        };
        for (k, leg) in self.legs.iter().enumerate() {
            let pose = self.world.bodies[*leg].position();
            let (w, h) = (LEG_W / SCALE, LEG_H / SCALE);
            let corners = [(-w, -h), (w, -h), (w, h), (-w, h)]
                .iter()
                .map(|&(x, y)| {
                    let p = *pose * Vector::new(x, y);
                    [p.x, p.y]
                })
                .collect();
            frame.polygon(LEG_NAMES[k], color, corners);
        }
        let outline = LANDER_POLY.iter().map(|&(x, y)| on_hull(x, y)).collect();
        frame.polygon("hull", color, outline);
        let flame = Rgba::rgb(255, 140, 0);
        if let Some(&[a0, a1]) = last_action {
            if a0 > 0.0 {
                // The throttle as the engine applied it: half power at 0, full at 1 and over.
                let power = (a0.min(1.0) + 1.0) * 0.5;
                let points = [(-4.0, -10.0), (4.0, -10.0), (0.0, -10.0 - 16.0 * power)];
                let points = points.iter().map(|&(x, y)| on_hull(x, y)).collect();
                frame.polygon("main_flame", flame, points);
            }
            if a1.abs() > 0.5 {
                // The right-hand engine pushes the lander left (a1 < -0.5) and the left-hand
                // one right; each blows outward from its side near the top of the hull.
                let side = -a1.signum();
                let power = a1.abs().min(1.0);
                let points = [(15.0, 10.0), (14.0, 16.0), (15.0 + 12.0 * power, 13.0)];
                let points = points.iter().map(|&(x, y)| on_hull(side * x, y)).collect();
                frame.polygon("side_flame", flame, points);
            }
        }
        frame
    }

    /// Whether `collider` touches the terrain (the lander's colliders meet nothing else).
    fn touching(&self, collider: ColliderHandle) -> bool {
        self.world
            .narrow_phase
            .contact_pairs_with(collider)
            .any(|pair| pair.has_any_active_contact())
    }

    /// Reads the world after its step: contacts, the sleep timer, the state; returns
    /// Gymnasium's reward and termination for throttles `(m_power, s_power)`.
    fn settle(&mut self, m_power: f32, s_power: f32) -> (f64, bool) {
        if self.touching(self.hull_collider) {
            self.game_over = true;
        }
        self.leg_contact = [
            self.touching(self.leg_colliders[0]),
            self.touching(self.leg_colliders[1]),
        ];

        let [(vel, omega), legs @ ..] = self.velocities();
        let moving = [(vel, omega), legs[0], legs[1]].iter().any(|&(v, w)| {
            v.length_squared() > LINEAR_SLEEP_TOLERANCE * LINEAR_SLEEP_TOLERANCE
                || w * w > ANGULAR_SLEEP_TOLERANCE * ANGULAR_SLEEP_TOLERANCE
        });
        // Box2D keeps a timer per body and sleeps the island when the smallest reaches
        // b2_timeToSleep; that smallest timer is the time since any body last moved.
        self.still_for = if moving {
            0.0
        } else {
            self.still_for + 1.0 / FPS
        };
        let asleep = self.still_for >= TIME_TO_SLEEP;

        let pos = self.origin();
        let (w2, h2, fps) = (f64::from(W / 2.0), f64::from(H / 2.0), f64::from(FPS));
        let helipad_y = f64::from(H / 4.0);
        let s = [
            (f64::from(pos.x) - w2) / w2,
            (f64::from(pos.y) - (helipad_y + f64::from(LEG_DOWN / SCALE))) / h2,
            f64::from(vel.x) * w2 / fps,
            f64::from(vel.y) * h2 / fps,
            f64::from(self.angle()),
            20.0 * f64::from(omega) / fps,
            f64::from(u8::from(self.leg_contact[0])),
            f64::from(u8::from(self.leg_contact[1])),
        ];
        self.state = s;

        let shaping = -100.0 * (s[0] * s[0] + s[1] * s[1]).sqrt()
            - 100.0 * (s[2] * s[2] + s[3] * s[3]).sqrt()
            - 100.0 * s[4].abs()
            + 10.0 * s[6]
            + 10.0 * s[7];
        let mut reward = self.prev_shaping.map_or(0.0, |prev| shaping - prev);
        self.prev_shaping = Some(shaping);
        reward -= f64::from(m_power) * 0.30;
        reward -= f64::from(s_power) * 0.03;

        let mut terminated = false;
        if self.game_over || s[0].abs() >= 1.0 {
            terminated = true;
            reward = -100.0;
        }
        if asleep {
            terminated = true;
            reward = 100.0;
        }
        (reward, terminated)
    }

    /// The highest terrain point over `x0..=x1` (m).
    fn ground_top(&self, x0: f32, x1: f32) -> f32 {
        let height = |x: f32| {
            let i = ((x / (W / (CHUNKS - 1) as f32)) as usize).min(CHUNKS - 2);
            let (a, b) = (self.ground[i], self.ground[i + 1]);
            let t = ((x - a.x) / (b.x - a.x)).clamp(0.0, 1.0);
            a.y + t * (b.y - a.y)
        };
        let (x0, x1) = (x0.clamp(0.0, W), x1.clamp(0.0, W));
        self.ground
            .iter()
            .filter(|p| p.x > x0 && p.x < x1)
            .map(|p| p.y)
            .fold(height(x0).max(height(x1)), f32::max)
    }

    /// Substeps for the coming step: [`CONTACT_SUBSTEPS`] while a leg touches the ground or
    /// any part of the lander could come within [`NEAR_GROUND`] of it during the step, and for
    /// the reset step, whose 1000 N push loads the legs 10 times harder than a full main
    /// engine (at 4 substeps they gave under it, and the servo's return turned the hull by up
    /// to 5.5e-3 rad/s over the next two steps; 1.4e-3 at 16); else `config.flight_substeps`.
    /// A function of the state alone, so replays are exact.
    ///
    /// The clearance is the gap between the bottom of the lander's bounding box and the highest
    /// terrain under the box's width, which never overestimates it; the fall is bounded by the
    /// fastest downward speed of any point (each body's centre plus its spin times
    /// [`BODY_RADIUS`]) over one step, plus gravity's.
    fn substeps(&self, config: &Config) -> usize {
        if self.leg_contact[0] || self.leg_contact[1] || self.initial_force.is_some() {
            return CONTACT_SUBSTEPS;
        }
        let colliders = &self.world.colliders;
        let mut aabb = colliders[self.hull_collider].compute_aabb();
        for &leg in &self.leg_colliders {
            aabb.merge(&colliders[leg].compute_aabb());
        }
        let clearance = aabb.mins.y - self.ground_top(aabb.mins.x, aabb.maxs.x);
        let fall_speed = self
            .velocities()
            .iter()
            .map(|&(v, w)| -v.y + w.abs() * BODY_RADIUS)
            .fold(0.0, f32::max);
        let dt = 1.0 / FPS;
        let fall = fall_speed * dt + config.gravity.abs() * dt * dt;
        if clearance < NEAR_GROUND + fall {
            CONTACT_SUBSTEPS
        } else {
            config.flight_substeps
        }
    }

    /// One Gymnasium step of this copy.
    fn step(&mut self, config: &Config, action: &[f32], rng: &mut EnvRng) -> (f64, bool) {
        self.world.integration_parameters.num_solver_iterations = self.substeps(config);
        let (m_power, s_power) = self.push(config, action, rng);
        self.world.step();
        self.settle(m_power, s_power)
    }
}

impl Physics for LunarLander {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.landers.len()
    }

    fn reset(&mut self, i: usize, rng: &mut EnvRng, state: Option<&[f64]>) -> Result<()> {
        if let Some(s) = state {
            return Err(EnvError::InvalidState {
                reason: format!(
                    "{} starts from a random state and takes none; got {}",
                    self.spec.id,
                    crate::shorten(&format!("{s:?}"))
                ),
            });
        }
        self.logs[i].rng_at_reset = Some(rng.clone());
        self.logs[i].actions.clear();
        let lander = &mut self.landers[i];
        lander.reset(&self.config, rng);
        // Gymnasium's reset ends with `step(no-op)` and returns that step's observation.
        lander.step(&self.config, &[0.0, 0.0], rng);
        Ok(())
    }

    fn step(
        &mut self,
        actions: &[f32],
        rngs: &mut [EnvRng],
        rewards: &mut [f64],
        terminated: &mut [bool],
    ) {
        for (i, lander) in self.landers.iter_mut().enumerate() {
            // A discrete action arrives checked (0 to 3) and runs, and is logged, as the
            // continuous action it stands for.
            let action = if self.discrete {
                &DISCRETE_ACTIONS[actions[i] as usize]
            } else {
                &actions[2 * i..2 * i + 2]
            };
            self.logs[i].actions.extend_from_slice(action);
            let (r, t) = lander.step(&self.config, action, &mut rngs[i]);
            rewards[i] = r;
            terminated[i] = t;
        }
    }

    fn save_copy(&self, i: usize) -> serde_json::Value {
        let log = &self.logs[i];
        let rng = log
            .rng_at_reset
            .as_ref()
            .and_then(|r| serde_json::to_string(r).ok());
        serde_json::json!({ "rng_at_reset": rng, "actions": log.actions })
    }

    fn load_copy(&mut self, i: usize, state: &serde_json::Value) -> Result<()> {
        let id = &self.spec.id;
        let saved: SavedLog = parse_copy(id, state)?;
        let rng: EnvRng =
            serde_json::from_str(&saved.rng_at_reset).map_err(|e| EnvError::InvalidState {
                reason: format!("saved {id} generator: {e}"),
            })?;
        let log = EpisodeLog {
            rng_at_reset: Some(rng.clone()),
            actions: saved.actions,
        };
        let mut rng = rng;
        if !log.actions.len().is_multiple_of(2) || log.actions.iter().any(|a| !a.is_finite()) {
            return Err(EnvError::InvalidState {
                reason: format!("saved {id} state has a malformed action log"),
            });
        }
        let lander = &mut self.landers[i];
        lander.reset(&self.config, &mut rng);
        lander.step(&self.config, &[0.0, 0.0], &mut rng);
        for action in log.actions.chunks_exact(2) {
            lander.step(&self.config, action, &mut rng);
        }
        self.logs[i] = log;
        Ok(())
    }

    fn observe(&self, i: usize, out: &mut [f32]) {
        for (o, s) in out.iter_mut().zip(&self.landers[i].state) {
            *o = *s as f32;
        }
        // Gymnasium returns the raw state, which a lander spun through more than a full turn
        // (or flung faster than 50 m/s) leaves outside its own observation space; dojo
        // promises observations inside the declared bounds, so those rare values are clipped
        // here. The reward is computed from the raw state, as Gymnasium's.
        self.spec.observation_space.clip(out);
    }

    fn frame(&self, i: usize) -> Frame {
        let log = &self.logs[i];
        let last = log.actions.len().checked_sub(2).map(|k| &log.actions[k..]);
        self.landers[i].frame(last)
    }
}

/// Gymnasium's hand-written controller (`heuristic` in `box2d/lunar_lander.py`, continuous
/// form): the action for observation `s`. Tests, probes and benchmarks fly with it.
pub fn heuristic(s: &[f32]) -> [f32; 2] {
    let angle_targ = (s[0] * 0.5 + s[2]).clamp(-0.4, 0.4);
    let hover_targ = 0.55 * s[0].abs();
    let mut angle_todo = (angle_targ - s[4]) * 0.5 - s[5];
    let mut hover_todo = (hover_targ - s[1]) * 0.5 - s[3] * 0.5;
    if s[6] != 0.0 || s[7] != 0.0 {
        angle_todo = 0.0;
        hover_todo = -s[3] * 0.5;
    }
    [
        (hover_todo * 20.0 - 1.0).clamp(-1.0, 1.0),
        (-angle_todo * 20.0).clamp(-1.0, 1.0),
    ]
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    /// Gymnasium's `heuristic` from `box2d/lunar_lander.py`, continuous form.
    fn heuristic(s: &[f64; 8]) -> [f32; 2] {
        super::heuristic(&s.map(|x| x as f32))
    }

    fn config(flight_substeps: usize) -> Config {
        let mut env = LunarLander::new(&Params::new(), 1).unwrap();
        env.config.flight_substeps = flight_substeps;
        env.config
    }

    /// A lander after Gymnasium's reset (its no-op step) for `seed`.
    fn start(config: &Config, seed: u64) -> (Lander, EnvRng) {
        let mut rng = EnvRng::seed_from_u64(seed);
        let mut lander = Lander::new(config);
        lander.reset(config, &mut rng);
        lander.step(config, &[0.0, 0.0], &mut rng);
        (lander, rng)
    }

    /// Each leg's angle relative to the hull minus its inner limit (rad).
    fn leg_gaps(lander: &Lander) -> [f32; 2] {
        let mb = lander.multibody();
        std::array::from_fn(|k| {
            let link = mb.link(lander.leg_links[k]).unwrap();
            link.joint().coords()[2] - inner_limit(LEG_SIGNS[k])
        })
    }

    /// 40 steps of free flight at full main engine, side engines alternating, after Gymnasium's
    /// reset for `seed`, with every step solved at `substeps`: the position (m), angle, velocity
    /// (m/s) and spin after each step, and how far a leg strayed from its stop (rad).
    fn flight(substeps: usize, seed: u64) -> (Vec<[f64; 6]>, f32) {
        let config = config(substeps);
        let (mut lander, mut rng) = start(&config, seed);
        let (mut path, mut stray) = (Vec::new(), 0.0f32);
        for t in 0..40 {
            let action = [1.0, if t % 10 < 5 { 1.0 } else { -1.0 }];
            assert!(
                lander.substeps(&config) == substeps,
                "seed {seed} step {t} is not in flight"
            );
            lander.step(&config, &action, &mut rng);
            let s = lander.state;
            path.push([
                s[0] * 10.0,
                s[1] * 20.0 / 3.0,
                s[4],
                s[2] * 5.0,
                s[3] * 7.5,
                s[5] * 2.5,
            ]);
            stray = leg_gaps(&lander)
                .into_iter()
                .fold(stray, |m, g| m.max(g.abs()));
        }
        (path, stray)
    }

    /// Free flight at [`FLIGHT_SUBSTEPS`] follows the [`CONTACT_SUBSTEPS`] trajectory, and its
    /// difference is the substep integration's own first-order error, not the legs ringing.
    ///
    /// rapier's symplectic Euler moves a body under an acceleration `a` by `a dt^2 (n + 1) /
    /// (2 n)` per step of `n` substeps, so 4 substeps fall `3/32 a dt^2` further per step than
    /// 16 (0.4 mm under gravity; Box2D, one step, falls `a dt^2`, 1.9 mm further than 16), and
    /// that offset turns the thrust of a turning lander a little. An error proportional to
    /// `1 / n` makes 4 against 16 six times 16 against 32 in every coordinate (measured: 6.0),
    /// which the test allows up to 8 times; over 0.8 s (10 seeds, each a different initial
    /// push) positions stay within 2 cm and velocities within 2 cm/s of the 16-substep ones (measured:
    /// 1.3 cm, 0.9 cm/s), and
    /// the leg servo keeps both legs within 3e-4 rad of their stops at either count.
    #[test]
    fn free_flight_matches_the_contact_substeps() {
        let names = ["x", "y", "angle", "vx", "vy", "spin"];
        let mut worst = [[0.0f64; 6]; 2];
        let mut stray = 0.0f32;
        for seed in 0..10 {
            let (few, s4) = flight(FLIGHT_SUBSTEPS, seed);
            let (many, s16) = flight(CONTACT_SUBSTEPS, seed);
            let (finer, _) = flight(2 * CONTACT_SUBSTEPS, seed);
            stray = stray.max(s4).max(s16);
            for t in 0..few.len() {
                for c in 0..6 {
                    worst[0][c] = worst[0][c].max((few[t][c] - many[t][c]).abs());
                    worst[1][c] = worst[1][c].max((many[t][c] - finer[t][c]).abs());
                }
            }
        }
        for c in 0..6 {
            let (d4, d16) = (worst[0][c], worst[1][c]);
            println!(
                "{}: 4 vs 16 {d4:.2e}, 16 vs 32 {d16:.2e}, ratio {:.1}",
                names[c],
                d4 / d16
            );
            assert!(
                d4 <= 8.0 * d16 + 1e-5,
                "{}: 4 vs 16 {d4}, 16 vs 32 {d16}",
                names[c]
            );
            assert!(d4 < 0.02, "{}: 4 vs 16 {d4}", names[c]);
        }
        println!("legs off their stops by at most {stray:.1e} rad");
        assert!(stray < 3e-4, "a leg left its stop by {stray} rad");
    }

    /// No step with contacts is solved at [`FLIGHT_SUBSTEPS`]: after every step of 20
    /// heuristic landings (to rest) and 20 random-action crashes, if any lander collider has
    /// an active contact, the step was solved at [`CONTACT_SUBSTEPS`].
    #[test]
    fn contact_steps_get_the_contact_substeps() {
        let config = config(FLIGHT_SUBSTEPS);
        let mut actions = EnvRng::seed_from_u64(9);
        let (mut contact_steps, mut flight_steps) = (0, 0);
        for seed in 0..40 {
            let (mut lander, mut rng) = start(&config, seed);
            for t in 0..1000 {
                let action = if seed < 20 {
                    heuristic(&lander.state)
                } else {
                    [
                        actions.random_range(-1.0..1.0),
                        actions.random_range(-1.0..1.0),
                    ]
                };
                let substeps = lander.substeps(&config);
                let (_, done) = lander.step(&config, &action, &mut rng);
                let touching = [
                    lander.hull_collider,
                    lander.leg_colliders[0],
                    lander.leg_colliders[1],
                ]
                .into_iter()
                .any(|c| lander.touching(c));
                if touching {
                    contact_steps += 1;
                    assert_eq!(substeps, CONTACT_SUBSTEPS, "seed {seed} step {t}");
                } else if substeps == FLIGHT_SUBSTEPS {
                    flight_steps += 1;
                }
                if done {
                    break;
                }
            }
        }
        println!("{contact_steps} contact steps, {flight_steps} at flight substeps");
        assert!(contact_steps > 1000 && flight_steps > 3000);
    }
}

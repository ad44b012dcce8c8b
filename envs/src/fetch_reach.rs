//! `FetchReach-v4` and `FetchReachDense-v4`: move the Fetch arm's gripper to a goal in space.
//!
//! Gymnasium-Robotics simulates the arm in MuJoCo and drags the gripper with a mocap body welded
//! to it. Here the arm is kinematic: each step asks for the gripper at its current position plus
//! `0.05 * a[0..3]` metres, pointing down, and damped-least-squares inverse kinematics
//! ([`kinematics`]) moves the seven joints toward that pose within their limits. What the agent
//! sees matches Gymnasium: the same 16 numbers (observation 10, achieved goal 3, desired goal 3),
//! the same goal distribution, rewards, success rule and 50-step limit. What is not modelled:
//! dynamics (the gripper arrives within the step instead of lagging behind the mocap), the table
//! and other collisions, and the fingers (blocked at 0 in Reach, so always 0 here).

pub mod kinematics;

use nalgebra::{Matrix3, Vector3};
use rand::RngExt;

use crate::batch::{Physics, parse_copy};
use crate::env::EnvRng;
use crate::error::{EnvError, Result};
use crate::params::{ParamReader, ParamSpec, Params};
use crate::render::{Frame, Rgba, View};
use crate::space::BoxSpace;
use crate::spec::{EnvSpec, GoalSpec, RewardType};
use kinematics::{Ik, Joints};

/// Registry id of the sparse-reward task.
pub const ID: &str = "FetchReach-v4";
/// Registry id of the dense-reward task.
pub const ID_DENSE: &str = "FetchReachDense-v4";

/// Duration of one step (s): Gymnasium's 20 MuJoCo substeps of 0.002 s.
pub const DT: f64 = 0.04;
/// Gripper displacement asked for by an action component of 1 (m).
pub const ACTION_SCALE: f64 = 0.05;

/// Joint angles (rad) at the start of every episode: grip site at (1.3418, 0.7491, 0.5347),
/// Gymnasium's initial grip position, pointing down.
///
/// Gymnasium reaches its start by letting the mocap drag the arm from all-zero joints; dojo
/// solved it once with [`Ik::solve`] (up to 200 iterations) from the elbow-up seed
/// `[0.008, -0.76, 0, 1.46, 0, 0.87, 0]` (pan toward the target, upper arm raised, elbow and
/// wrist bent down), which lands within 1e-9 m. The tiny roll angles are where the solver's
/// minimum-norm steps settled in the arm's one redundant direction.
pub const INITIAL_JOINTS: [f64; kinematics::N_JOINTS] = [
    0.009270360756661296,
    -0.7608594530410892,
    -0.0022610315137038305,
    1.46331891689713,
    0.002145460262804065,
    0.8683392744862748,
    0.006325105919493387,
];

/// Length of the flat observation: observation (10), achieved goal (3), desired goal (3).
pub const OBS_DIM: usize = 16;

const REWARD_TYPES: &[&str] = &["sparse", "dense"];

/// Parameters of `FetchReach-v4` (sparse reward by default).
pub static PARAMS: &[ParamSpec] = &params_with_reward("sparse");

/// Parameters of `FetchReachDense-v4` (dense reward by default).
pub static PARAMS_DENSE: &[ParamSpec] = &params_with_reward("dense");

/// The parameter table; the two ids differ only in the default reward.
const fn params_with_reward(default_reward: &'static str) -> [ParamSpec; 4] {
    [
        ParamSpec::float(
            "distance_threshold",
            "success radius around the goal, m (Gymnasium: 0.05)",
            0.05,
            0.001,
            0.5,
        ),
        // 0.15 is Gymnasium's box; beyond it more and more of the box's far corners lie past the
        // arm's full extension (about 0.1% already do at 0.15), so the range stops there.
        ParamSpec::float(
            "target_range",
            "goal = start + U(-target_range, target_range) per axis, m",
            0.15,
            0.0,
            0.15,
        ),
        ParamSpec::choice(
            "reward_type",
            "sparse: -1 until within distance_threshold, then 0; dense: -distance",
            default_reward,
            REWARD_TYPES,
        ),
        ParamSpec::int("max_episode_steps", "time limit, steps", 50, 1, 1_000_000),
    ]
}

/// The state of one arm.
#[derive(Debug, Clone, Copy)]
struct Arm {
    joints: Joints,
    grip: Vector3<f64>,
    /// Grip displacement over the last step (m): Gymnasium's grip velocity times dt.
    displacement: Vector3<f64>,
    /// The goal as observed, so rewards are computed from exactly what the agent sees.
    goal: [f32; 3],
}

/// `n` kinematic Fetch arms, each reaching for its own goal.
pub struct FetchReach {
    spec: EnvSpec,
    target_range: f64,
    ik: Ik,
    down: Matrix3<f64>,
    initial: Arm,
    arms: Vec<Arm>,
}

impl FetchReach {
    /// Builds `n` copies of `FetchReach-v4` (sparse reward unless `reward_type` says otherwise).
    pub fn new(params: &Params, n: usize) -> Result<Self> {
        Self::build(ID, PARAMS, params, n)
    }

    /// Builds `n` copies of `FetchReachDense-v4` (dense reward unless `reward_type` says otherwise).
    pub fn new_dense(params: &Params, n: usize) -> Result<Self> {
        Self::build(ID_DENSE, PARAMS_DENSE, params, n)
    }

    fn build(id: &'static str, table: &[ParamSpec], params: &Params, n: usize) -> Result<Self> {
        let p = ParamReader::new(id, table, params)?;
        let reward_type = match p.choice("reward_type")? {
            "dense" => RewardType::Dense,
            _ => RewardType::Sparse,
        };
        let spec = EnvSpec {
            id: id.to_owned(),
            observation_space: BoxSpace::uniform(OBS_DIM, f32::NEG_INFINITY, f32::INFINITY),
            action_space: BoxSpace::uniform(4, -1.0, 1.0).into(),
            max_episode_steps: Some(p.int("max_episode_steps")? as u32),
            reward_threshold: None,
            goal: Some(GoalSpec {
                observation: 0..10,
                achieved_goal: 10..13,
                desired_goal: 13..16,
                distance_threshold: p.float("distance_threshold")? as f32,
                reward_type,
            }),
        };
        let joints = Joints::from(INITIAL_JOINTS);
        let grip = kinematics::forward(&joints).grip;
        let initial = Arm {
            joints,
            grip,
            displacement: Vector3::zeros(),
            goal: grip.map(|x| x as f32).into(),
        };
        Ok(Self {
            spec,
            target_range: p.float("target_range")?,
            ik: Ik::default(),
            down: kinematics::gripper_down(),
            initial,
            arms: vec![initial; n],
        })
    }

    /// Joint angles of copy `i` (rad, chain order of [`kinematics::JOINT_NAMES`]).
    pub fn joint_positions(&self, i: usize) -> [f64; kinematics::N_JOINTS] {
        self.arms[i].joints.into()
    }

    /// Grip site position of copy `i` (m, world frame), at full precision.
    pub fn grip_position(&self, i: usize) -> [f64; 3] {
        self.arms[i].grip.into()
    }

    /// Grip site position at the start of every episode (m), the centre of the goal box.
    pub fn initial_grip_position(&self) -> [f64; 3] {
        self.initial.grip.into()
    }

    /// Grip site velocity of copy `i` over the last step (m/s); the observation shows it times
    /// [`DT`], as Gymnasium does, which is the step's displacement.
    pub fn grip_velocity(&self, i: usize) -> [f64; 3] {
        (self.arms[i].displacement / DT).into()
    }
}

impl Physics for FetchReach {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.arms.len()
    }

    fn reset(&mut self, i: usize, rng: &mut EnvRng, state: Option<&[f64]>) -> Result<()> {
        if state.is_some() {
            return Err(EnvError::InvalidState {
                reason: format!(
                    "{} starts every episode from the same arm pose and does not take a reset state",
                    self.spec.id
                ),
            });
        }
        let mut arm = self.initial;
        // U(-1, 1) scaled rather than U(-r, r), so target_range = 0 is not an empty range.
        for k in 0..3 {
            let offset = rng.random_range(-1.0..1.0) * self.target_range;
            arm.goal[k] = (self.initial.grip[k] + offset) as f32;
        }
        self.arms[i] = arm;
        Ok(())
    }

    fn step(
        &mut self,
        actions: &[f32],
        _: &mut [EnvRng],
        rewards: &mut [f64],
        terminated: &mut [bool],
    ) {
        let goal_spec = self
            .spec
            .goal
            .as_ref()
            .expect("FetchReach always builds a goal spec");
        for (i, arm) in self.arms.iter_mut().enumerate() {
            let a = &actions[4 * i..4 * i + 4];
            // a[3] would drive the fingers, which Reach blocks.
            let delta = Vector3::new(
                f64::from(a[0].clamp(-1.0, 1.0)),
                f64::from(a[1].clamp(-1.0, 1.0)),
                f64::from(a[2].clamp(-1.0, 1.0)),
            ) * ACTION_SCALE;
            // The target is taken from where the gripper is, not where it was last sent, as
            // Gymnasium resets the mocap onto the gripper before adding the displacement: a
            // target out of reach does not wind up.
            let target = arm.grip + delta;
            let frames = self.ik.solve(&mut arm.joints, &target, &self.down);
            arm.displacement = frames.grip - arm.grip;
            arm.grip = frames.grip;
            // The reward of the new position, from the f32 values the observation shows, so
            // `GoalEnv::compute_reward` on the observed goals gives exactly this reward.
            let achieved = arm.grip.map(|x| x as f32);
            rewards[i] = goal_spec.compute_reward(achieved.as_slice(), &arm.goal);
            terminated[i] = false;
        }
    }

    fn save_copy(&self, i: usize) -> serde_json::Value {
        let arm = &self.arms[i];
        serde_json::json!({
            "joints": arm.joints.as_slice(),
            "grip": arm.grip.as_slice(),
            "displacement": arm.displacement.as_slice(),
            "goal": arm.goal,
        })
    }

    fn load_copy(&mut self, i: usize, state: &serde_json::Value) -> Result<()> {
        #[derive(serde::Deserialize)]
        struct Saved {
            joints: Vec<f64>,
            grip: [f64; 3],
            displacement: [f64; 3],
            goal: [f32; 3],
        }
        let saved: Saved = parse_copy(self.spec.id.as_str(), state)?;
        if saved.joints.len() != self.arms[i].joints.len() {
            return Err(EnvError::InvalidState {
                reason: format!(
                    "saved arm has {} joints, expected {}",
                    saved.joints.len(),
                    self.arms[i].joints.len()
                ),
            });
        }
        let arm = &mut self.arms[i];
        arm.joints = Joints::from_column_slice(&saved.joints);
        arm.grip = Vector3::from(saved.grip);
        arm.displacement = Vector3::from(saved.displacement);
        arm.goal = saved.goal;
        Ok(())
    }

    fn observe(&self, i: usize, out: &mut [f32]) {
        let arm = &self.arms[i];
        // observation: grip position, finger positions (blocked: 0), grip velocity * dt (which
        // is the displacement of the step), finger velocities * dt (0).
        for k in 0..3 {
            out[k] = arm.grip[k] as f32;
            out[5 + k] = arm.displacement[k] as f32;
            out[10 + k] = arm.grip[k] as f32;
            out[13 + k] = arm.goal[k];
        }
        out[3] = 0.0;
        out[4] = 0.0;
        out[8] = 0.0;
        out[9] = 0.0;
    }

    fn frame(&self, i: usize) -> Frame {
        let arm = &self.arms[i];
        let frames = kinematics::forward(&arm.joints);
        let mut frame = Frame::new(
            View {
                x_min: VIEW_X.0,
                y_min: VIEW_Z.0,
                x_max: VIEW_X.1 + TOP_VIEW_DX,
                y_max: VIEW_Z.1,
            },
            Rgba::rgb(240, 240, 240),
            DT as f32,
        );
        // Two projections of the 3-d arm side by side: the side view (x, z) on the left and the
        // top view (x, y) to its right, shifted so both fit one rectangle.
        let side = |p: &Vector3<f64>| [p.x as f32, p.z as f32];
        let top = |p: &Vector3<f64>| {
            [
                p.x as f32 + TOP_VIEW_DX,
                p.y as f32 - TOP_VIEW_Y0 + VIEW_Z.0,
            ]
        };
        let (x0, x1) = TABLE_X;
        let (y0, y1) = TABLE_Y;
        let table = Rgba::rgb(170, 130, 90);
        frame.polygon(
            "table_side",
            table,
            vec![
                [x0, VIEW_Z.0],
                [x1, VIEW_Z.0],
                [x1, TABLE_TOP],
                [x0, TABLE_TOP],
            ],
        );
        let table_top = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
            .iter()
            .map(|&[x, y]| top(&Vector3::new(f64::from(x), f64::from(y), 0.0)))
            .collect();
        frame.polygon("table_top", table, table_top);
        let divider = VIEW_X.1 + 0.5 * (TOP_VIEW_DX - (VIEW_X.1 - VIEW_X.0));
        frame.line(
            "divider",
            Rgba::rgb(120, 120, 120),
            [divider, VIEW_Z.0],
            [divider, VIEW_Z.1],
            0.005,
        );
        let joints = frames.joint_positions();
        let base = Vector3::new(joints[0].x, joints[0].y, f64::from(VIEW_Z.0));
        let link = Rgba::rgb(60, 60, 70);
        let grip = Rgba::rgb(30, 100, 220);
        let goal = Rgba::rgb(220, 40, 40);
        let goal_point = Vector3::from(arm.goal.map(f64::from));
        for (project, names) in [
            (&side as &dyn Fn(&Vector3<f64>) -> [f32; 2], SIDE_NAMES),
            (&top, TOP_NAMES),
        ] {
            frame.line(names[0], link, project(&base), project(&joints[0]), 0.04);
            for pair in joints.windows(2) {
                frame.line(names[1], link, project(&pair[0]), project(&pair[1]), 0.02);
            }
            frame.line(
                names[1],
                link,
                project(&joints[N - 1]),
                project(&arm.grip),
                0.02,
            );
            frame.circle(names[2], goal, project(&goal_point), 0.02);
            frame.circle(names[3], grip, project(&arm.grip), 0.015);
        }
        frame
    }
}

/// Number of arm joints, for indexing.
const N: usize = kinematics::N_JOINTS;
/// The side view's world x and z ranges (m): the robot's shoulder to past the goal box, the
/// table's legs to above the raised elbow.
const VIEW_X: (f32, f32) = (0.4, 1.7);
const VIEW_Z: (f32, f32) = (0.1, 1.3);
/// How far right the top view is drawn (m), a little more than the side view's width.
const TOP_VIEW_DX: f32 = 1.35;
/// The world y shown at the top view's bottom edge (m); it spans as much y as the side view z.
const TOP_VIEW_Y0: f32 = 0.15;
/// Gymnasium-Robotics' table: centre (1.3, 0.75), half extents (0.25, 0.35), top at 0.4 m.
const TABLE_X: (f32, f32) = (1.05, 1.55);
const TABLE_Y: (f32, f32) = (0.4, 1.1);
const TABLE_TOP: f32 = 0.4;
/// Shape names of the torso, links, goal and gripper in the side and in the top view.
const SIDE_NAMES: [&str; 4] = ["torso_side", "link_side", "goal_side", "gripper_side"];
const TOP_NAMES: [&str; 4] = ["torso_top", "link_top", "goal_top", "gripper_top"];

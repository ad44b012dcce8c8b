//! Forward kinematics, geometric Jacobian and damped-least-squares inverse kinematics of the
//! 7-joint Fetch arm, on fixed-size nalgebra types so that nothing allocates.
//!
//! The chain is Gymnasium-Robotics' `robot.xml`: every body is offset from its parent along the
//! parent's axes and none carries a rotation of its own, so a frame is the product of one
//! translation and one elementary rotation per joint. The torso lift is prismatic but held at a
//! fixed height (Reach never moves it), which makes everything up to the shoulder pan a constant.

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3, Vector6};

/// Number of arm joints (torso lift and fingers excluded).
pub const N_JOINTS: usize = 7;

/// Joint angles (rad) in chain order: shoulder_pan, shoulder_lift, upperarm_roll, elbow_flex,
/// forearm_roll, wrist_flex, wrist_roll.
pub type Joints = SVector<f64, N_JOINTS>;

/// A geometric Jacobian: grip linear velocity (3 rows) then angular velocity (3 rows) per joint
/// rate (7 columns).
pub type Jacobian = SMatrix<f64, 6, N_JOINTS>;

/// Joint names in chain order, for messages and diagnostics.
pub const JOINT_NAMES: [&str; N_JOINTS] = [
    "shoulder_pan",
    "shoulder_lift",
    "upperarm_roll",
    "elbow_flex",
    "forearm_roll",
    "wrist_flex",
    "wrist_roll",
];

/// Torso lift height (m), held fixed at the lower end of its range [0.0386, 0.3861].
///
/// Reach never commands the torso. A low torso keeps the shoulder near the middle of the goal
/// box's height: with the gripper pointing down, every goal in Gymnasium's box is then reachable
/// to within a micrometre except about 0.1% in the far upper corners, which lie past the arm's
/// full extension (measured over 2000 goals; 0.06 m does about as well, 0.15 m ten times worse).
pub const TORSO_LIFT: f64 = 0.0386;

/// World position of the torso-lift body at zero lift: robot base (0.405, 0.48, 0), plus the
/// base-link offset (0.2869, 0.2641, 0), plus the torso offset (-0.0869, 0, 0.3774).
const TORSO: [f64; 3] = [0.405 + 0.2869 - 0.0869, 0.48 + 0.2641, 0.3774];

/// Rotation axis of a revolute joint, in its own body frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Axis {
    X,
    Y,
    Z,
}

/// Offset of each joint's body from its parent (m) and the joint's axis.
const CHAIN: [([f64; 3], Axis); N_JOINTS] = [
    ([0.1195, 0.0, 0.3486], Axis::Z), // shoulder_pan, from the torso
    ([0.117, 0.0, 0.06], Axis::Y),    // shoulder_lift
    ([0.219, 0.0, 0.0], Axis::X),     // upperarm_roll
    ([0.133, 0.0, 0.0], Axis::Y),     // elbow_flex
    ([0.197, 0.0, 0.0], Axis::X),     // forearm_roll
    ([0.1245, 0.0, 0.0], Axis::Y),    // wrist_flex
    ([0.1385, 0.0, 0.0], Axis::X),    // wrist_roll
];

/// Wrist roll to grip site: gripper_link (0.1664, 0, 0) plus the grip site (0.02, 0, 0).
const TOOL: f64 = 0.1664 + 0.02;

/// Lower joint limits (rad); the roll joints are unlimited.
pub const LOWER: [f64; N_JOINTS] = [
    -1.6056,
    -1.221,
    f64::NEG_INFINITY,
    -2.251,
    f64::NEG_INFINITY,
    -2.16,
    f64::NEG_INFINITY,
];

/// Upper joint limits (rad); the roll joints are unlimited.
pub const UPPER: [f64; N_JOINTS] = [
    1.6056,
    1.518,
    f64::INFINITY,
    2.251,
    f64::INFINITY,
    2.16,
    f64::INFINITY,
];

/// The gripper orientation Gymnasium's mocap holds, quaternion (1, 0, 1, 0): a quarter turn about
/// world y, so the gripper's x axis (the direction it points) is world -z.
pub fn gripper_down() -> Matrix3<f64> {
    elementary(Axis::Y, std::f64::consts::FRAC_PI_2)
}

/// The rotation by `angle` about a body axis.
fn elementary(axis: Axis, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    match axis {
        Axis::X => Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c),
        Axis::Y => Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c),
        Axis::Z => Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
    }
}

/// Everything one pass down the chain yields: the grip site's pose and, for the Jacobian, each
/// joint's world position and axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frames {
    /// Grip site position in the world (m).
    pub grip: Vector3<f64>,
    /// Grip site orientation (columns are the gripper's axes in world coordinates).
    pub rotation: Matrix3<f64>,
    joint_pos: [Vector3<f64>; N_JOINTS],
    joint_axis: [Vector3<f64>; N_JOINTS],
}

impl Frames {
    /// Each joint's origin in the world (m), in chain order: the arm's links join consecutive
    /// ones, and the last joint's link ends at the grip site.
    pub fn joint_positions(&self) -> &[Vector3<f64>; N_JOINTS] {
        &self.joint_pos
    }
}

/// Forward kinematics: the grip site pose and joint frames for joint angles `q`.
pub fn forward(q: &Joints) -> Frames {
    let mut p = Vector3::new(TORSO[0], TORSO[1], TORSO[2] + TORSO_LIFT);
    let mut r = Matrix3::identity();
    let mut joint_pos = [Vector3::zeros(); N_JOINTS];
    let mut joint_axis = [Vector3::zeros(); N_JOINTS];
    for (i, &(offset, axis)) in CHAIN.iter().enumerate() {
        p += r * Vector3::from(offset);
        // A rotation about the joint's own axis leaves that axis fixed, so it can be read off
        // before the rotation is applied.
        joint_axis[i] = r.column(axis as usize).into_owned();
        joint_pos[i] = p;
        r *= elementary(axis, q[i]);
    }
    let grip = p + r.column(0) * TOOL;
    Frames {
        grip,
        rotation: r,
        joint_pos,
        joint_axis,
    }
}

/// The geometric Jacobian at `frames`: rows are grip linear velocity (3) then angular velocity
/// (3), columns are joint rates.
pub fn jacobian(frames: &Frames) -> Jacobian {
    let mut j = Jacobian::zeros();
    for i in 0..N_JOINTS {
        let a = frames.joint_axis[i];
        let v = a.cross(&(frames.grip - frames.joint_pos[i]));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&a);
    }
    j
}

/// The small rotation (axis times angle, world frame) taking `current` to `desired`.
///
/// This is the usual `1/2 sum_i current_i x desired_i` over the three axes: it needs no
/// trigonometry and equals the axis-angle vector to first order, which is all an iterative
/// solver needs while the error stays well below a quarter turn.
pub fn orientation_error(current: &Matrix3<f64>, desired: &Matrix3<f64>) -> Vector3<f64> {
    let mut e = Vector3::zeros();
    for k in 0..3 {
        e += current.column(k).cross(&desired.column(k));
    }
    0.5 * e
}

/// Clamps `q` into the joint limits.
pub fn clamp_to_limits(q: &mut Joints) {
    for i in 0..N_JOINTS {
        q[i] = q[i].clamp(LOWER[i], UPPER[i]);
    }
}

/// Whether `q` respects every joint limit.
pub fn within_limits(q: &Joints) -> bool {
    (0..N_JOINTS).all(|i| (LOWER[i]..=UPPER[i]).contains(&q[i]))
}

/// The damped-least-squares step `J^T (J J^T + lambda^2 I)^-1 e`, `damping` being `lambda^2 I`.
///
/// `J J^T + lambda^2 I` is symmetric positive definite for lambda > 0, so Cholesky only fails if
/// rounding breaks that; the caller then leaves the arm where it is.
fn damped_step(j: &Jacobian, damping: &Matrix6<f64>, e: &Vector6<f64>) -> Option<Joints> {
    let chol = (j * j.transpose() + damping).cholesky()?;
    Some(j.transpose() * chol.solve(e))
}

/// Settings of the damped-least-squares solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ik {
    /// Damping lambda: trades exactness for bounded joint steps near singularities (the elbow at
    /// full extension). Default 0.05. Each iteration then shrinks the pose error about tenfold;
    /// 0.02 or 0.01 converge faster but, measured on long random walks that press the arm
    /// against full extension, let the gripper jump 0.2 m in one step, where 0.05 keeps every
    /// step within the 0.087 m an action can ask for.
    pub damping: f64,
    /// Largest change of any joint in one iteration (rad), a guard against the large steps damped
    /// least squares still takes when a target is out of reach. Default 0.5.
    pub max_joint_step: f64,
    /// Iterations at most per call. Default 4: the largest step an action asks for (0.05 m on
    /// every axis) then ends about 1e-5 m short, and since each step's target is taken from
    /// where the gripper arrived, the shortfall does not accumulate.
    pub iterations: usize,
    /// Stop early when the pose error (m and rad combined) is below this. Default 1e-9.
    pub tolerance: f64,
}

impl Default for Ik {
    fn default() -> Self {
        Self {
            damping: 0.05,
            max_joint_step: 0.5,
            iterations: 4,
            tolerance: 1e-9,
        }
    }
}

impl Ik {
    /// Moves `q` toward putting the grip site at `target` with orientation `rotation`, within the
    /// joint limits, and returns the frames of the final `q`.
    ///
    /// Each iteration takes the damped-least-squares step `dq = J^T (J J^T + lambda^2 I)^-1 e` on
    /// the 6-d pose error `e` (position in m, orientation in rad, weighted equally), scales it
    /// down if a joint would move more than `max_joint_step`, and clamps the limited joints. When
    /// the target is out of reach the result is the damped least-squares compromise between
    /// position and orientation.
    pub fn solve(&self, q: &mut Joints, target: &Vector3<f64>, rotation: &Matrix3<f64>) -> Frames {
        let damping = Matrix6::identity() * (self.damping * self.damping);
        let mut frames = forward(q);
        for _ in 0..self.iterations {
            let e_p = target - frames.grip;
            let e_o = orientation_error(&frames.rotation, rotation);
            let e = Vector6::new(e_p.x, e_p.y, e_p.z, e_o.x, e_o.y, e_o.z);
            if e.norm() < self.tolerance {
                break;
            }
            let mut j = jacobian(&frames);
            let Some(mut dq) = damped_step(&j, &damping, &e) else {
                break;
            };
            // A joint resting on a limit that the step pushes further out would only be clamped
            // back, wasting its share of the step; solve again without it, so the other joints
            // (the rolls can swing the elbow out of plane) do its work.
            let mut locked = false;
            for i in 0..N_JOINTS {
                if (q[i] <= LOWER[i] && dq[i] < 0.0) || (q[i] >= UPPER[i] && dq[i] > 0.0) {
                    j.fixed_view_mut::<6, 1>(0, i).fill(0.0);
                    locked = true;
                }
            }
            if locked {
                match damped_step(&j, &damping, &e) {
                    Some(step) => dq = step,
                    None => break,
                }
            }
            let largest = dq.amax();
            if largest > self.max_joint_step {
                dq *= self.max_joint_step / largest;
            }
            *q += dq;
            clamp_to_limits(q);
            frames = forward(q);
        }
        frames
    }
}

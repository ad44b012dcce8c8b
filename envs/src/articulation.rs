//! A rapier2d world of independent articulated bodies (reduced-coordinate multibodies).
//!
//! Pendulum and CartPole are chains of rigid bodies on ideal joints. rapier's multibody joints
//! solve such chains in joint coordinates, so the joint constraints hold exactly (no drift, no
//! constraint softness), and the state *is* Gymnasium's state: joint positions and velocities.
//! Impulse joints would add an iterative constraint solve with its own error on top of the
//! integrator's. Every copy of a vectorised environment is one multibody in the same world, so
//! rapier's fixed per-step cost is paid once for the batch.

use rapier2d::prelude::*;

/// Gymnasium integrates with one explicit step per `dt`. One solver iteration makes rapier do the
/// same (one semi-implicit Euler step: velocities from accelerations at the start of the step,
/// then positions from the new velocities); more iterations would substep, which is more accurate
/// but further from the reference and several times slower.
const SOLVER_ITERATIONS: usize = 1;

/// One joint's degree of freedom inside a multibody: where its coordinate and velocity live.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dof {
    joint: MultibodyJointHandle,
    body: RigidBodyHandle,
    /// Index of the joint's coordinate in `MultibodyJoint::coords()` (x = 0, y = 1, angle = 2).
    axis: usize,
}

impl Dof {
    /// The body this coordinate moves.
    pub fn body(&self) -> RigidBodyHandle {
        self.body
    }
}

/// A rapier world holding only multibodies without colliders.
pub(crate) struct ArticulatedWorld {
    world: PhysicsWorld,
}

impl ArticulatedWorld {
    /// An empty world with gravity `-gravity` along y and time step `dt`.
    pub fn new(gravity: f32, dt: f32) -> Self {
        let mut world = PhysicsWorld {
            gravity: Vector::new(0.0, -gravity),
            ..PhysicsWorld::default()
        };
        world.integration_parameters.dt = dt;
        world.integration_parameters.num_solver_iterations = SOLVER_ITERATIONS;
        world
            .integration_parameters
            .num_internal_stabilization_iterations = 0;
        Self { world }
    }

    /// Adds a fixed body at `at`, the root of a new chain.
    pub fn fixed_root(&mut self, at: Vector) -> RigidBodyHandle {
        self.world
            .bodies
            .insert(RigidBodyBuilder::fixed().translation(at))
    }

    /// Adds a dynamic body with the given mass and angular inertia about its centre of mass
    /// (rapier's `MassProperties` takes the principal inertia itself, kg m^2, not its inverse).
    pub fn body(&mut self, at: Vector, mass: f32, inertia: f32) -> RigidBodyHandle {
        self.world.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(at)
                .can_sleep(false)
                .additional_mass_properties(MassProperties::new(Vector::ZERO, mass, inertia)),
        )
    }

    /// Joins `child` to `parent` with `joint` and returns the handle of its one free coordinate.
    pub fn join(
        &mut self,
        parent: RigidBodyHandle,
        child: RigidBodyHandle,
        joint: impl Into<GenericJoint>,
        axis: usize,
    ) -> Dof {
        let joint = self
            .world
            .multibody_joints
            .insert(parent, child, joint, true)
            .expect("a new body can always be joined to its parent");
        Dof {
            joint,
            body: child,
            axis,
        }
    }

    /// Removes rapier's default joint damping (0.1 on angular joints, for stability of long
    /// chains): the Gymnasium systems are frictionless. Call once the chain of `dof` is complete.
    pub fn remove_damping(&mut self, dof: Dof) {
        if let Some((mb, _)) = self.world.multibody_joints.get_mut(dof.joint) {
            mb.damping_mut().fill(0.0);
        }
    }

    /// Position and velocity of a coordinate.
    pub fn get(&self, dof: Dof) -> (f32, f32) {
        let (mb, link) = self
            .world
            .multibody_joints
            .get(dof.joint)
            .expect("dof handles come from this world");
        let link = mb.link(link).expect("dof link exists");
        let q = link.joint.coords()[dof.axis];
        let v = mb.generalized_velocity()[link.assembly_id()];
        (q, v)
    }

    /// Sets a coordinate's position and velocity, and moves the bodies to match.
    pub fn set(&mut self, dof: Dof, q: f32, v: f32) {
        let (mb, link_id) = self
            .world
            .multibody_joints
            .get_mut(dof.joint)
            .expect("dof handles come from this world");
        let link = mb.link(link_id).expect("dof link exists");
        let (dof_index, q0) = (link.assembly_id(), link.joint.coords()[dof.axis]);
        // rapier only moves joints by displacements. `q0 + (q - q0)` can miss `q` by an ulp, which
        // would make a reset depend on where the previous episode ended; `(q0 - q0) + q` cannot.
        let mut disp = [0.0; 8];
        for step in [-q0, q] {
            disp[dof_index] = step;
            mb.apply_displacements(&disp[..mb.ndofs()]);
        }
        mb.generalized_velocity_mut()[dof_index] = v;
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, false);
    }

    /// Replaces the external torque on a coordinate's body for the next step.
    pub fn set_torque(&mut self, dof: Dof, torque: f32) {
        let body = &mut self.world.bodies[dof.body];
        body.reset_torques(false);
        body.add_torque(torque, false);
    }

    /// Replaces the external force on a coordinate's body for the next step.
    pub fn set_force(&mut self, dof: Dof, force: Vector) {
        let body = &mut self.world.bodies[dof.body];
        body.reset_forces(false);
        body.add_force(force, false);
    }

    /// Where the point at `local` in `body`'s own frame is in the world now.
    pub fn point_on(&self, body: RigidBodyHandle, local: Vector) -> Vector {
        *self.world.bodies[body].position() * local
    }

    /// Advances the whole world by one `dt`.
    pub fn step(&mut self) {
        self.world.step();
    }
}

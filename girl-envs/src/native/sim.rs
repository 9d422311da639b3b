//! A thin layer over rapier's `PhysicsWorld` for the native tasks: planar bodies, hinges with
//! implicit springs and damping (rapier joint motors), and joint torques.
//!
//! Planar tasks live in the world's XY plane (hinge axes along Z, the camera looks along −Z);
//! hinges keep linked bodies in the plane and [`Sim::planar_root`] a free root. Every body is built with
//! `can_sleep(false)` and joints are impulse joints (DESIGN.md, decision 3).

use rapier3d::prelude::*;

/// The physics of one episode.
pub struct Sim {
    /// The rapier world.
    pub world: PhysicsWorld,
}

/// How a hinge behaves: angle limits (of the child relative to the parent, radians) and an
/// implicit spring towards the build-time relative angle (`stiffness`) with `damping`, both
/// solved by a rapier joint motor (stable at stiffnesses an explicit torque would not be).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Hinge {
    /// `[min, max]` relative angle, if limited.
    pub limits: Option<[f32; 2]>,
    /// Spring stiffness (N·m/rad).
    pub stiffness: f32,
    /// Damping (N·m·s/rad).
    pub damping: f32,
}

impl Hinge {
    /// An unlimited hinge with damping only.
    pub fn damped(damping: f32) -> Self {
        Self {
            limits: None,
            stiffness: 0.0,
            damping,
        }
    }

    /// This hinge with angle limits.
    pub fn limited(mut self, lo: f32, hi: f32) -> Self {
        self.limits = Some([lo, hi]);
        self
    }
}

/// A body's planar pose and velocity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Planar {
    /// Position x.
    pub x: f32,
    /// Position y.
    pub y: f32,
    /// Rotation about +Z.
    pub angle: f32,
    /// Linear velocity x.
    pub vx: f32,
    /// Linear velocity y.
    pub vy: f32,
    /// Angular velocity about +Z.
    pub w: f32,
}

/// Wraps an angle into `(−π, π]`.
pub fn wrap(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    let mut a = a % t;
    if a > std::f32::consts::PI {
        a -= t;
    } else if a <= -std::f32::consts::PI {
        a += t;
    }
    a
}

/// The rotation about +Z by `angle`.
pub fn rot_z(angle: f32) -> Rotation {
    Rotation::from_rotation_z(angle)
}

impl Sim {
    /// An empty world with the given gravity and physics time step.
    pub fn new(gravity: Vector, dt: f32) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = gravity;
        world.integration_parameters.dt = dt;
        Self { world }
    }

    /// A fixed body with colliders at `pose`.
    pub fn fixed(&mut self, pose: Pose, colliders: Vec<ColliderBuilder>) -> RigidBodyHandle {
        let h = self.world.insert_body(RigidBodyBuilder::fixed().pose(pose));
        for c in colliders {
            self.world
                .colliders
                .insert_with_parent(c, h, &mut self.world.bodies);
        }
        h
    }

    /// A dynamic body for a planar task at `(x, y)` rotated by `angle` about +Z. It stays in
    /// the XY plane when hinged (about Z) to something planar, or through [`Sim::planar_root`].
    pub fn planar_body(
        &mut self,
        x: f32,
        y: f32,
        angle: f32,
        colliders: Vec<ColliderBuilder>,
    ) -> RigidBodyHandle {
        // Give every planar body an isotropic inertia with the exact moment about Z (the
        // only one that matters in the plane): no gyroscopic torque can then tip a body out
        // of the plane. (Rapier's `LockedAxes` on rotations lock the axes of the principal
        // inertia frame, which for a tilted capsule may mix world Z in, and locked bodies in
        // a joint chain gained energy in our tests; bodies are kept planar by their Z hinges,
        // and a free root by [`Sim::planar_root`].)
        let mut mp = MassProperties::default();
        for c in &colliders {
            let built = c.build();
            mp += built.mass_properties().transform_by(built.position());
        }
        let izz = mp.reconstruct_inertia_matrix().z_axis.z;
        let planar = MassProperties::new(mp.local_com, mp.mass(), Vector::new(izz, izz, izz));
        let b = RigidBodyBuilder::dynamic()
            .pose(Pose::from_parts(Vector::new(x, y, 0.0), rot_z(angle)))
            .additional_mass_properties(planar)
            .can_sleep(false);
        self.body(b, colliders.into_iter().map(|c| c.density(0.0)).collect())
    }

    /// Inserts a body built by the caller (sleeping is switched off) with its colliders.
    pub fn body(
        &mut self,
        b: RigidBodyBuilder,
        colliders: Vec<ColliderBuilder>,
    ) -> RigidBodyHandle {
        let h = self.world.insert_body(b.can_sleep(false));
        for c in colliders {
            self.world
                .colliders
                .insert_with_parent(c, h, &mut self.world.bodies);
        }
        h
    }

    /// Keeps a free body in the XY plane (MuJoCo's slide-x, slide-z, hinge-y root): a joint to
    /// `ground` (a fixed body at the identity pose) that locks Z translation and rotation
    /// about X and Y.
    pub fn planar_root(
        &mut self,
        ground: RigidBodyHandle,
        body: RigidBodyHandle,
    ) -> ImpulseJointHandle {
        let p = self.world.bodies[body].translation();
        let j = GenericJointBuilder::new(
            JointAxesMask::LIN_Z | JointAxesMask::ANG_X | JointAxesMask::ANG_Y,
        )
        .local_anchor1(p)
        .local_anchor2(Vector::ZERO)
        .contacts_enabled(true);
        self.world.impulse_joints.insert(ground, body, j, true)
    }

    /// A hinge about +Z between `parent` and `child` at the world point `at`.
    pub fn hinge(
        &mut self,
        parent: RigidBodyHandle,
        child: RigidBodyHandle,
        at: (f32, f32),
        spec: Hinge,
    ) -> ImpulseJointHandle {
        let (x, y) = at;
        let Hinge {
            limits,
            stiffness,
            damping,
        } = spec;
        let p = Vector::new(x, y, 0.0);
        let a1 = self.world.bodies[parent]
            .position()
            .inverse_transform_point(p);
        let a2 = self.world.bodies[child]
            .position()
            .inverse_transform_point(p);
        let mut j = RevoluteJointBuilder::new(Vector::Z)
            .local_anchor1(a1)
            .local_anchor2(a2)
            .contacts_enabled(false);
        if let Some(l) = limits {
            j = j.limits(l);
        }
        if stiffness > 0.0 || damping > 0.0 {
            j = j
                .motor_model(MotorModel::ForceBased)
                .motor(0.0, 0.0, stiffness, damping);
        }
        self.world.impulse_joints.insert(parent, child, j, true)
    }

    /// The planar pose and velocity of a body.
    pub fn planar(&self, h: RigidBodyHandle) -> Planar {
        let b = &self.world.bodies[h];
        let t = b.translation();
        let q = b.rotation();
        let v = b.linvel();
        Planar {
            x: t.x,
            y: t.y,
            angle: 2.0 * q.z.atan2(q.w),
            vx: v.x,
            vy: v.y,
            w: b.angvel().z,
        }
    }

    /// A body's angle about +Z.
    pub fn angle(&self, h: RigidBodyHandle) -> f32 {
        let q = self.world.bodies[h].rotation();
        2.0 * q.z.atan2(q.w)
    }

    /// A body's angular velocity about +Z.
    pub fn angvel(&self, h: RigidBodyHandle) -> f32 {
        self.world.bodies[h].angvel().z
    }

    /// The world position of a point given in a body's frame.
    pub fn point(&self, h: RigidBodyHandle, local: Vector) -> Vector {
        self.world.bodies[h].position().transform_point(local)
    }

    /// Clears the torques and forces the tasks applied during the last step.
    pub fn clear_forces(&mut self) {
        for (_, b) in self.world.bodies.iter_mut() {
            b.reset_forces(false);
            b.reset_torques(false);
        }
    }

    /// Applies the torque `tau` about +Z at a hinge: `+tau` on the child, `−tau` on the parent.
    pub fn joint_torque(
        &mut self,
        parent: Option<RigidBodyHandle>,
        child: RigidBodyHandle,
        tau: f32,
    ) {
        self.world.bodies[child].add_torque(Vector::new(0.0, 0.0, tau), false);
        if let Some(p) = parent {
            let b = &mut self.world.bodies[p];
            if b.is_dynamic() {
                b.add_torque(Vector::new(0.0, 0.0, -tau), false);
            }
        }
    }

    /// One physics step.
    pub fn step(&mut self) {
        self.world.step();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_stays_in_range() {
        for a in [
            -10.0f32,
            -3.2,
            -1.0,
            0.0,
            1.0,
            3.2,
            10.0,
            std::f32::consts::PI,
        ] {
            let w = wrap(a);
            assert!(w > -std::f32::consts::PI - 1e-6 && w <= std::f32::consts::PI + 1e-6);
            assert!(
                ((w - a) / std::f32::consts::TAU).round() * std::f32::consts::TAU - (w - a) < 1e-4
            );
        }
    }

    #[test]
    fn a_pendulum_swings_and_its_angle_reads_back() {
        let mut sim = Sim::new(Vector::new(0.0, -9.81, 0.0), 0.01);
        let ground = sim.fixed(Pose::IDENTITY, vec![]);
        let link = sim.planar_body(
            0.5,
            0.0,
            std::f32::consts::FRAC_PI_2,
            vec![ColliderBuilder::capsule_y(0.5, 0.05)],
        );
        sim.hinge(ground, link, (0.0, 0.0), Hinge::default());
        assert!((sim.angle(link) - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        for _ in 0..50 {
            sim.step();
        }
        // Falling from horizontal: it has swung down (angle decreases towards 0) and the
        // anchor held (the body's centre stays 0.5 from the pivot).
        let p = sim.planar(link);
        assert!(p.angle < 1.2, "angle {}", p.angle);
        assert!(((p.x * p.x + p.y * p.y).sqrt() - 0.5).abs() < 0.02);
    }
}

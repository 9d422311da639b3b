//! `native/cheetah-run`: a planar half-cheetah after DMC's `cheetah.xml`, rewarded for speed.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::sim::{wrap, Hinge, Sim};
use super::{bounds, tolerance_linear, Camera, Outcome, Task, TaskSpec};
use crate::render::Material;

/// One limb segment of the cheetah, in MuJoCo's x–z coordinates (our x–y).
struct Segment {
    /// Body origin relative to the parent body's origin.
    pos: (f32, f32),
    /// Capsule centre relative to the body origin.
    geom: (f32, f32),
    /// MuJoCo `axisangle` about +y of the capsule.
    axisangle: f32,
    /// Capsule half length.
    half: f32,
    /// Joint range in MuJoCo's sign convention (rotation about +y).
    range: (f32, f32),
    stiffness: f32,
    damping: f32,
    gear: f32,
    /// Index of the parent segment (`None` for the torso).
    parent: Option<usize>,
}

const RADIUS: f32 = 0.046;
const DENSITY: f32 = 1000.0;

// bthigh, bshin, bfoot, fthigh, fshin, ffoot — as in DMC/gym half_cheetah.
const SEGMENTS: [Segment; 6] = [
    Segment {
        pos: (-0.5, 0.0),
        geom: (0.1, -0.13),
        axisangle: -3.8,
        half: 0.145,
        range: (-0.52, 1.05),
        stiffness: 240.0,
        damping: 6.0,
        gear: 120.0,
        parent: None,
    },
    Segment {
        pos: (0.16, -0.25),
        geom: (-0.14, -0.07),
        axisangle: -2.03,
        half: 0.15,
        range: (-0.785, 0.785),
        stiffness: 180.0,
        damping: 4.5,
        gear: 90.0,
        parent: Some(0),
    },
    Segment {
        pos: (-0.28, -0.14),
        geom: (0.03, -0.097),
        axisangle: -0.27,
        half: 0.094,
        range: (-0.4, 0.785),
        stiffness: 120.0,
        damping: 3.0,
        gear: 60.0,
        parent: Some(1),
    },
    Segment {
        pos: (0.5, 0.0),
        geom: (-0.07, -0.12),
        axisangle: 0.52,
        half: 0.133,
        range: (-1.0, 0.7),
        stiffness: 180.0,
        damping: 4.5,
        gear: 120.0,
        parent: None,
    },
    Segment {
        pos: (-0.14, -0.24),
        geom: (0.065, -0.09),
        axisangle: -0.6,
        half: 0.106,
        range: (-1.2, 0.87),
        stiffness: 120.0,
        damping: 3.0,
        gear: 60.0,
        parent: Some(3),
    },
    Segment {
        pos: (0.13, -0.18),
        geom: (0.045, -0.07),
        axisangle: -0.6,
        half: 0.07,
        range: (-0.5, 0.5),
        stiffness: 60.0,
        damping: 1.5,
        gear: 30.0,
        parent: Some(4),
    },
];

/// The cheetah: torso (with head) and two three-segment legs, six actuated hinges with
/// DMC's gears, springs and damping (springs and damping are solved implicitly as rapier
/// joint motors). Reward `min(v_x / 10, 1)` for the centre-of-mass speed `v_x ≥ 0`
/// (DMC's `tolerance(speed, (10, ∞), margin=10)`); 100 Hz, 1000 control steps.
#[derive(Default)]
pub struct Cheetah {
    torso: Option<RigidBodyHandle>,
    links: Vec<RigidBodyHandle>,
}

fn capsule(center: (f32, f32), axisangle: f32, half: f32) -> ColliderBuilder {
    let d = Vector::new(axisangle.sin(), axisangle.cos(), 0.0) * half;
    let c = Vector::new(center.0, center.1, 0.0);
    ColliderBuilder::capsule_from_endpoints(c - d, c + d, RADIUS)
        .density(DENSITY)
        .friction(0.7)
        .collision_groups(InteractionGroups::new(
            Group::GROUP_2,
            Group::GROUP_1,
            InteractionTestMode::And,
        ))
        .user_data(Material::rgb(190, 140, 90).pack())
}

/// The body frames (origin, angle about +Z) of torso and segments for MuJoCo joint angles `q`.
fn forward(root: (f32, f32, f32), q: &[f32; 6]) -> [(f32, f32, f32); 7] {
    let mut frames = [(0.0, 0.0, 0.0); 7];
    frames[0] = root;
    for (i, s) in SEGMENTS.iter().enumerate() {
        let p = frames[s.parent.map_or(0, |j| j + 1)];
        let (c, sn) = (p.2.cos(), p.2.sin());
        let x = p.0 + c * s.pos.0 - sn * s.pos.1;
        let y = p.1 + sn * s.pos.0 + c * s.pos.1;
        frames[i + 1] = (x, y, p.2 - q[i]);
    }
    frames
}

impl Cheetah {
    fn torso(&self) -> RigidBodyHandle {
        self.torso.expect("built")
    }

    /// Joint angles in MuJoCo's sign convention.
    fn joints(&self, sim: &Sim) -> [(f32, f32); 6] {
        let mut out = [(0.0, 0.0); 6];
        for (i, s) in SEGMENTS.iter().enumerate() {
            let p = s.parent.map_or(self.torso(), |j| self.links[j]);
            let c = self.links[i];
            out[i] = (
                -wrap(sim.angle(c) - sim.angle(p)),
                -(sim.angvel(c) - sim.angvel(p)),
            );
        }
        out
    }

    /// The centre-of-mass velocity along x.
    pub fn speed(&self, sim: &Sim) -> f32 {
        let (mut m, mut mv) = (0.0, 0.0);
        for h in std::iter::once(self.torso()).chain(self.links.iter().copied()) {
            let b = &sim.world.bodies[h];
            m += b.mass();
            mv += b.mass() * b.linvel().x;
        }
        mv / m
    }
}

impl Task for Cheetah {
    fn spec(&self) -> TaskSpec {
        let (state_low, state_high) = bounds(&[(17, f32::NEG_INFINITY, f32::INFINITY)]);
        TaskSpec {
            id: "native/cheetah-run",
            action_dim: 6,
            state_low,
            state_high,
            substeps: 1,
            episode_steps: 1000,
        }
    }

    fn build(&mut self, rng: &mut ChaCha8Rng) -> Sim {
        let mut q = [0.0f32; 6];
        for (qi, s) in q.iter_mut().zip(&SEGMENTS) {
            *qi = rng.random_range(s.range.0..s.range.1);
        }
        let mut frames = forward((0.0, 0.7, 0.0), &q);
        // Lift the cheetah so that no capsule starts below the floor.
        let mut lowest = f32::INFINITY;
        for (i, s) in SEGMENTS.iter().enumerate() {
            let (_, y, a) = frames[i + 1];
            let (c, sn) = (a.cos(), a.sin());
            let center_y = sn * s.geom.0 + c * s.geom.1;
            let dir_y = (sn * s.axisangle.sin() + c * s.axisangle.cos()) * s.half;
            lowest = lowest.min(y + center_y - dir_y.abs() - RADIUS);
        }
        if lowest < 0.02 {
            frames = forward((0.0, 0.7 + 0.02 - lowest, 0.0), &q);
        }

        let mut sim = Sim::new(Vector::new(0.0, -9.81, 0.0), 0.01);
        let floor = ColliderBuilder::cuboid(500.0, 0.1, 2.0)
            .translation(Vector::new(0.0, -0.1, 0.0))
            .friction(0.7)
            .collision_groups(InteractionGroups::new(
                Group::GROUP_1,
                Group::GROUP_2,
                InteractionTestMode::And,
            ))
            .user_data(Material::rgb(70, 100, 140).background().checker().pack());
        let ground = sim.fixed(Pose::IDENTITY, vec![floor]);
        let torso = sim.planar_body(
            frames[0].0,
            frames[0].1,
            frames[0].2,
            vec![
                capsule((0.0, 0.0), std::f32::consts::FRAC_PI_2, 0.5),
                capsule((0.6, 0.1), 0.87, 0.15),
            ],
        );
        sim.planar_root(ground, torso);
        self.torso = Some(torso);
        self.links.clear();
        for (i, s) in SEGMENTS.iter().enumerate() {
            let (x, y, a) = frames[i + 1];
            let h = sim.planar_body(x, y, a, vec![capsule(s.geom, s.axisangle, s.half)]);
            let parent = s.parent.map_or(torso, |j| self.links[j]);
            let limits = [-s.range.1, -s.range.0];
            sim.hinge(
                parent,
                h,
                (x, y),
                Hinge {
                    limits: Some(limits),
                    stiffness: s.stiffness,
                    damping: s.damping,
                },
            );
            self.links.push(h);
        }
        // DMC lets the model settle for 200 physics steps before the episode starts.
        for _ in 0..200 {
            sim.step();
        }
        sim
    }

    fn apply(&mut self, sim: &mut Sim, action: &[f32]) {
        for (i, s) in SEGMENTS.iter().enumerate() {
            let parent = s.parent.map_or(self.torso(), |j| self.links[j]);
            sim.joint_torque(Some(parent), self.links[i], -s.gear * action[i]);
        }
    }

    fn observe(&self, sim: &Sim, out: &mut Vec<f32>) {
        let t = sim.planar(self.torso());
        let j = self.joints(sim);
        out.push(t.y);
        out.push(-wrap(t.angle));
        out.extend(j.iter().map(|(q, _)| *q));
        out.extend_from_slice(&[t.vx, t.vy, -t.w]);
        out.extend(j.iter().map(|(_, v)| *v));
    }

    fn evaluate(&mut self, sim: &Sim) -> Outcome {
        let v = f64::from(self.speed(sim));
        Outcome {
            reward: tolerance_linear(v, 10.0, f64::INFINITY, 10.0),
            terminated: false,
            success: None,
            values: vec![
                ("speed", v),
                ("torso_x", f64::from(sim.planar(self.torso()).x)),
            ],
        }
    }

    fn camera(&self, sim: &Sim) -> Camera {
        let x = sim.planar(self.torso()).x;
        Camera {
            eye: Vector::new(x, 0.8, 3.2),
            target: Vector::new(x, 0.45, 0.0),
            up: Vector::Y,
            fovy_deg: 45.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_cheetah_settles_standing_and_stays_planar() {
        for seed in 0..3 {
            let mut c = Cheetah::default();
            let mut sim = c.build(&mut ChaCha8Rng::seed_from_u64(seed));
            for _ in 0..200 {
                sim.step();
            }
            let t = sim.planar(c.torso());
            assert!(t.y > 0.2 && t.y < 1.2, "seed {seed}: torso height {}", t.y);
            assert!(
                t.vx.abs() < 1.0 && t.vy.abs() < 1.0,
                "seed {seed}: still moving {t:?}"
            );
            for (_, b) in sim.world.bodies.iter() {
                assert!(b.is_enabled());
                assert!(
                    b.translation().z.abs() < 1e-3,
                    "left the plane: {:?}",
                    b.translation()
                );
            }
        }
    }
}

//! `native/acrobot-swingup-sparse`: DMC's acrobot with its sparse swing-up reward.

use std::f32::consts::PI;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::sim::{wrap, Hinge, Sim};
use super::{bounds, Camera, Outcome, Task, TaskSpec};
use crate::render::Material;

/// Two unit-length links hanging from a passive shoulder; only the elbow is actuated
/// (torque `2·a`). Reward 1 while the tip is within 0.2 of the point straight above the
/// shoulder at height 2, else 0. Physics at 100 Hz, 1000 control steps.
#[derive(Default)]
pub struct Acrobot {
    upper: Option<RigidBodyHandle>,
    lower: Option<RigidBodyHandle>,
}

const LEN: f32 = 1.0;
const RADIUS: f32 = 0.05;
const GEAR: f32 = 2.0;
const TARGET_RADIUS: f32 = 0.2;

fn dir(phi: f32) -> (f32, f32) {
    (phi.sin(), -phi.cos())
}

/// A visual-only collider: drawn by the camera, never touched by physics.
pub(crate) fn visual(c: ColliderBuilder, m: Material) -> ColliderBuilder {
    c.sensor(true)
        .collision_groups(InteractionGroups::none())
        .user_data(m.pack())
}

impl Acrobot {
    fn handles(&self) -> (RigidBodyHandle, RigidBodyHandle) {
        (self.upper.expect("built"), self.lower.expect("built"))
    }

    fn tip(&self, sim: &Sim) -> Vector {
        sim.point(self.handles().1, Vector::new(0.0, -LEN / 2.0, 0.0))
    }
}

impl Task for Acrobot {
    fn spec(&self) -> TaskSpec {
        let (state_low, state_high) =
            bounds(&[(4, -1.0, 1.0), (2, f32::NEG_INFINITY, f32::INFINITY)]);
        TaskSpec {
            id: "native/acrobot-swingup-sparse",
            action_dim: 1,
            state_low,
            state_high,
            substeps: 1,
            episode_steps: 1000,
        }
    }

    fn build(&mut self, rng: &mut ChaCha8Rng) -> Sim {
        let phi1: f32 = rng.random_range(-PI..PI);
        let phi2 = phi1 + rng.random_range(-PI..PI);
        let mut sim = Sim::new(Vector::new(0.0, -9.81, 0.0), 0.01);
        let ground = sim.fixed(
            Pose::IDENTITY,
            vec![
                visual(
                    ColliderBuilder::cuboid(20.0, 0.05, 3.0)
                        .translation(Vector::new(0.0, -2.3, 0.0)),
                    Material::rgb(60, 80, 110).background().checker(),
                ),
                visual(
                    ColliderBuilder::ball(TARGET_RADIUS).translation(Vector::new(
                        0.0,
                        2.0 * LEN,
                        -0.2,
                    )),
                    Material::rgb(200, 60, 60),
                ),
                visual(ColliderBuilder::ball(0.08), Material::rgb(90, 90, 90)),
            ],
        );
        let link = |m: Material| {
            ColliderBuilder::capsule_y(LEN / 2.0, RADIUS)
                .mass(1.0)
                .user_data(m.pack())
        };
        let (d1x, d1y) = dir(phi1);
        let (d2x, d2y) = dir(phi2);
        let upper = sim.planar_body(
            d1x * LEN / 2.0,
            d1y * LEN / 2.0,
            phi1,
            vec![link(Material::rgb(180, 130, 80))],
        );
        let (ex, ey) = (d1x * LEN, d1y * LEN);
        let lower = sim.planar_body(
            ex + d2x * LEN / 2.0,
            ey + d2y * LEN / 2.0,
            phi2,
            vec![link(Material::rgb(200, 150, 90))],
        );
        sim.hinge(ground, upper, (0.0, 0.0), Hinge::damped(0.05));
        sim.hinge(upper, lower, (ex, ey), Hinge::damped(0.05));
        self.upper = Some(upper);
        self.lower = Some(lower);
        sim
    }

    fn apply(&mut self, sim: &mut Sim, action: &[f32]) {
        let (upper, lower) = self.handles();
        sim.joint_torque(Some(upper), lower, GEAR * action[0]);
    }

    fn observe(&self, sim: &Sim, out: &mut Vec<f32>) {
        let (upper, lower) = self.handles();
        let (a1, a2) = (sim.angle(upper), sim.angle(lower));
        let (w1, w2) = (sim.angvel(upper), sim.angvel(lower));
        out.extend_from_slice(&[a1.sin(), a1.cos(), a2.sin(), a2.cos(), w1, w2 - w1]);
    }

    fn evaluate(&mut self, sim: &Sim) -> Outcome {
        let tip = self.tip(sim);
        let d = f64::from((tip - Vector::new(0.0, 2.0 * LEN, 0.0)).length());
        let (upper, lower) = self.handles();
        let elbow = wrap(sim.angle(lower) - sim.angle(upper));
        Outcome {
            reward: if d <= f64::from(TARGET_RADIUS) {
                1.0
            } else {
                0.0
            },
            terminated: false,
            success: None,
            values: vec![("tip_to_target", d), ("elbow_angle", f64::from(elbow))],
        }
    }

    fn camera(&self, _sim: &Sim) -> Camera {
        Camera {
            eye: Vector::new(0.0, 0.0, 6.5),
            target: Vector::ZERO,
            up: Vector::Y,
            fovy_deg: 45.0,
        }
    }
}

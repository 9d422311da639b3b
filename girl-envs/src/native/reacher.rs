//! `native/reacher`: a two-link arm in the horizontal plane reaching a random target, with a
//! dense reward (the task the agent's learning test uses).

use std::f32::consts::PI;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::acrobot::visual;
use super::sim::{Hinge, Sim};
use super::{bounds, Camera, Outcome, Task, TaskSpec};
use crate::render::Material;

/// Two 0.12 m links (0.05 kg each) on torque-driven hinges (±0.05 N·m, damping 0.01), no
/// gravity; the target is drawn in the annulus 0.05–0.2 m around the shoulder. Reward
/// `−‖tip − target‖ − 0.01·‖a‖²` per control step (25 Hz), 50 steps per episode; success when
/// the tip is within 0.02 m.
#[derive(Default)]
pub struct Reacher {
    links: Option<(RigidBodyHandle, RigidBodyHandle)>,
    target: (f32, f32),
    last_action: [f32; 2],
}

const LEN: f32 = 0.12;
const RADIUS: f32 = 0.01;
const TORQUE: f32 = 0.05;

impl Reacher {
    fn tip(&self, sim: &Sim) -> Vector {
        sim.point(
            self.links.expect("built").1,
            Vector::new(0.0, -LEN / 2.0, 0.0),
        )
    }

    fn distance(&self, sim: &Sim) -> f32 {
        let t = self.tip(sim);
        ((t.x - self.target.0).powi(2) + (t.y - self.target.1).powi(2)).sqrt()
    }
}

impl Task for Reacher {
    fn spec(&self) -> TaskSpec {
        let (state_low, state_high) = bounds(&[
            (4, -1.0, 1.0),
            (2, -0.2, 0.2),
            (2, f32::NEG_INFINITY, f32::INFINITY),
            (2, -0.5, 0.5),
        ]);
        TaskSpec {
            id: "native/reacher",
            action_dim: 2,
            state_low,
            state_high,
            substeps: 4,
            episode_steps: 50,
        }
    }

    fn build(&mut self, rng: &mut ChaCha8Rng) -> Sim {
        let phi1: f32 = rng.random_range(-PI..PI);
        let phi2 = phi1 + rng.random_range(-PI..PI);
        let r: f32 = rng.random_range(0.05..0.2);
        let a: f32 = rng.random_range(-PI..PI);
        self.target = (r * a.cos(), r * a.sin());
        self.last_action = [0.0; 2];
        let mut sim = Sim::new(Vector::ZERO, 0.01);
        let arena = sim.fixed(
            Pose::IDENTITY,
            vec![
                visual(
                    ColliderBuilder::cuboid(0.3, 0.3, 0.005)
                        .translation(Vector::new(0.0, 0.0, -0.04)),
                    Material::rgb(70, 90, 120).background().checker(),
                ),
                visual(
                    ColliderBuilder::ball(0.015).translation(Vector::new(
                        self.target.0,
                        self.target.1,
                        -0.02,
                    )),
                    Material::rgb(220, 50, 50),
                ),
            ],
        );
        let link = |m: Material| {
            ColliderBuilder::capsule_y(LEN / 2.0, RADIUS)
                .mass(0.05)
                .user_data(m.pack())
        };
        let (d1, d2) = ((phi1.sin(), -phi1.cos()), (phi2.sin(), -phi2.cos()));
        let l1 = sim.planar_body(
            d1.0 * LEN / 2.0,
            d1.1 * LEN / 2.0,
            phi1,
            vec![link(Material::rgb(200, 160, 90))],
        );
        let (ex, ey) = (d1.0 * LEN, d1.1 * LEN);
        let l2 = sim.planar_body(
            ex + d2.0 * LEN / 2.0,
            ey + d2.1 * LEN / 2.0,
            phi2,
            vec![link(Material::rgb(230, 190, 110))],
        );
        sim.hinge(arena, l1, (0.0, 0.0), Hinge::damped(0.01));
        sim.hinge(l1, l2, (ex, ey), Hinge::damped(0.01));
        self.links = Some((l1, l2));
        sim
    }

    fn apply(&mut self, sim: &mut Sim, action: &[f32]) {
        let (l1, l2) = self.links.expect("built");
        sim.joint_torque(None, l1, TORQUE * action[0]);
        sim.joint_torque(Some(l1), l2, TORQUE * action[1]);
        self.last_action = [action[0], action[1]];
    }

    fn observe(&self, sim: &Sim, out: &mut Vec<f32>) {
        let (l1, l2) = self.links.expect("built");
        let q1 = sim.angle(l1);
        let q2 = sim.angle(l2) - q1;
        let (w1, w2) = (sim.angvel(l1), sim.angvel(l2));
        let tip = self.tip(sim);
        out.extend_from_slice(&[
            q1.cos(),
            q1.sin(),
            q2.cos(),
            q2.sin(),
            self.target.0,
            self.target.1,
            w1,
            w2 - w1,
            tip.x - self.target.0,
            tip.y - self.target.1,
        ]);
    }

    fn evaluate(&mut self, sim: &Sim) -> Outcome {
        let d = f64::from(self.distance(sim));
        let ctrl = f64::from(self.last_action[0].powi(2) + self.last_action[1].powi(2));
        Outcome {
            reward: -d - 0.01 * ctrl,
            terminated: false,
            success: Some(d < 0.02),
            values: vec![("distance", d)],
        }
    }

    fn camera(&self, _sim: &Sim) -> Camera {
        Camera {
            eye: Vector::new(0.0, 0.0, 0.8),
            target: Vector::ZERO,
            up: Vector::Y,
            fovy_deg: 40.0,
        }
    }
}

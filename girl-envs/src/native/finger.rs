//! `native/finger-turn` and `native/finger-turn-hard`: a two-link finger turns a free spinner
//! until the spinner's tip reaches a target angle (after DMC's `finger-turn_easy/_hard`).

use std::f32::consts::PI;

use parry3d::query;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::acrobot::visual;
use super::sim::{Hinge, Sim};
use super::{bounds, Camera, Outcome, Task, TaskSpec};
use crate::render::Material;

const BASE: (f32, f32) = (-0.2, 0.4);
const HINGE: (f32, f32) = (0.0, 0.4);
const PROX: f32 = 0.17;
const DIST: f32 = 0.16;
const SPIN: f32 = 0.18;
const LIMIT: f32 = 1.92; // 110°
const TORQUE: f32 = 0.5;

/// The finger: proximal (0.17 m) and distal (0.16 m) capsules on torque-driven hinges
/// (±0.5 N·m, ±110°, damping 0.1) at (−0.2, 0.4); the spinner: a capsule on a passive,
/// lightly damped hinge at (0, 0.4) whose tip is 0.18 m from the hinge. No gravity (the task
/// is planar). Reward 1 while the spinner tip is within the target radius (0.07 m easy,
/// 0.03 m hard) of the target, else 0; 50 Hz control, 1000 steps.
pub struct Finger {
    hard: bool,
    proximal: Option<RigidBodyHandle>,
    distal: Option<RigidBodyHandle>,
    spinner: Option<RigidBodyHandle>,
    target_angle: f32,
}

impl Finger {
    /// `native/finger-turn` (easy target radius 0.07) or, with `hard`,
    /// `native/finger-turn-hard` (0.03).
    pub fn new(hard: bool) -> Self {
        Self {
            hard,
            proximal: None,
            distal: None,
            spinner: None,
            target_angle: 0.0,
        }
    }

    fn radius(&self) -> f32 {
        if self.hard {
            0.03
        } else {
            0.07
        }
    }

    fn target(&self) -> (f32, f32) {
        (
            HINGE.0 - SPIN * self.target_angle.sin(),
            HINGE.1 + SPIN * self.target_angle.cos(),
        )
    }

    fn tip(&self, sim: &Sim) -> Vector {
        sim.point(self.spinner.expect("built"), Vector::new(0.0, SPIN, 0.0))
    }

    fn tip_distance(&self, sim: &Sim) -> f32 {
        let t = self.tip(sim);
        let g = self.target();
        ((t.x - g.0).powi(2) + (t.y - g.1).powi(2)).sqrt()
    }
}

fn finger_capsule(len: f32, r: f32, m: Material) -> ColliderBuilder {
    ColliderBuilder::capsule_y(len / 2.0, r)
        .density(1000.0)
        .friction(1.0)
        .user_data(m.pack())
}

fn spinner_capsule() -> ColliderBuilder {
    // From 0.04 behind the hinge to the tip at SPIN, in the body frame (hinge at the origin).
    ColliderBuilder::capsule_from_endpoints(
        Vector::new(0.0, -0.04, 0.0),
        Vector::new(0.0, SPIN - 0.02, 0.0),
        0.02,
    )
    .density(300.0)
    .friction(1.0)
    .user_data(Material::rgb(90, 160, 200).pack())
}

/// Poses of proximal and distal link centres for joint angles (`q1` absolute, `q2` relative).
fn finger_poses(q1: f32, q2: f32) -> [(f32, f32, f32); 2] {
    let d1 = (q1.sin(), -q1.cos());
    let p = (BASE.0 + d1.0 * PROX / 2.0, BASE.1 + d1.1 * PROX / 2.0, q1);
    let e = (BASE.0 + d1.0 * PROX, BASE.1 + d1.1 * PROX);
    let a2 = q1 + q2;
    let d2 = (a2.sin(), -a2.cos());
    [p, (e.0 + d2.0 * DIST / 2.0, e.1 + d2.1 * DIST / 2.0, a2)]
}

impl Task for Finger {
    fn spec(&self) -> TaskSpec {
        let (state_low, state_high) = bounds(&[
            (6, -1.0, 1.0),
            (3, f32::NEG_INFINITY, f32::INFINITY),
            (2, -SPIN, SPIN),
            (1, -1.0, 1.0),
        ]);
        let id = if self.hard {
            "native/finger-turn-hard"
        } else {
            "native/finger-turn"
        };
        TaskSpec {
            id,
            action_dim: 2,
            state_low,
            state_high,
            substeps: 2,
            episode_steps: 1000,
        }
    }

    fn build(&mut self, rng: &mut ChaCha8Rng) -> Sim {
        // Draw finger and spinner angles until the finger does not touch the spinner.
        let spin_shape = spinner_capsule().build();
        let prox_shape = finger_capsule(PROX, 0.03, Material::rgb(0, 0, 0)).build();
        let dist_shape = finger_capsule(DIST, 0.028, Material::rgb(0, 0, 0)).build();
        let (mut q1, mut q2, mut qs) = (0.0, 0.0, 0.0);
        for _ in 0..1000 {
            q1 = rng.random_range(-LIMIT..LIMIT);
            q2 = rng.random_range(-LIMIT..LIMIT);
            qs = rng.random_range(-PI..PI);
            let poses = finger_poses(q1, q2);
            let sp = Pose::from_parts(Vector::new(HINGE.0, HINGE.1, 0.0), super::sim::rot_z(qs));
            let clear = poses
                .iter()
                .zip([prox_shape.shape(), dist_shape.shape()])
                .all(|(p, shape)| {
                    let fp = Pose::from_parts(Vector::new(p.0, p.1, 0.0), super::sim::rot_z(p.2));
                    query::distance(&fp, shape, &sp, spin_shape.shape())
                        .map(|d| d.distance > 0.005)
                        .unwrap_or(false)
                });
            if clear {
                break;
            }
        }
        self.target_angle = rng.random_range(-PI..PI);

        let mut sim = Sim::new(Vector::ZERO, 0.01);
        let (tx, ty) = self.target();
        let ground = sim.fixed(
            Pose::IDENTITY,
            vec![
                visual(
                    ColliderBuilder::cuboid(1.0, 1.0, 0.01)
                        .translation(Vector::new(0.0, 0.3, -0.1)),
                    Material::rgb(60, 80, 110).background().checker(),
                ),
                visual(
                    ColliderBuilder::ball(self.radius()).translation(Vector::new(tx, ty, -0.05)),
                    Material::rgb(220, 60, 60),
                ),
                visual(
                    ColliderBuilder::ball(0.035).translation(Vector::new(BASE.0, BASE.1, -0.04)),
                    Material::rgb(100, 100, 100),
                ),
            ],
        );
        let poses = finger_poses(q1, q2);
        let prox = sim.planar_body(
            poses[0].0,
            poses[0].1,
            poses[0].2,
            vec![finger_capsule(PROX, 0.03, Material::rgb(190, 140, 90))],
        );
        let dist = sim.planar_body(
            poses[1].0,
            poses[1].1,
            poses[1].2,
            vec![finger_capsule(DIST, 0.028, Material::rgb(210, 160, 100))],
        );
        let spinner = sim.planar_body(HINGE.0, HINGE.1, qs, vec![spinner_capsule()]);
        sim.hinge(
            ground,
            prox,
            BASE,
            Hinge::damped(0.1).limited(-LIMIT, LIMIT),
        );
        let e = (BASE.0 + q1.sin() * PROX, BASE.1 - q1.cos() * PROX);
        sim.hinge(prox, dist, e, Hinge::damped(0.1).limited(-LIMIT, LIMIT));
        sim.hinge(ground, spinner, HINGE, Hinge::damped(0.002));
        self.proximal = Some(prox);
        self.distal = Some(dist);
        self.spinner = Some(spinner);
        sim
    }

    fn apply(&mut self, sim: &mut Sim, action: &[f32]) {
        let (p, d) = (self.proximal.expect("built"), self.distal.expect("built"));
        sim.joint_torque(None, p, TORQUE * action[0]);
        sim.joint_torque(Some(p), d, TORQUE * action[1]);
    }

    fn observe(&self, sim: &Sim, out: &mut Vec<f32>) {
        let (p, d, s) = (
            self.proximal.expect("built"),
            self.distal.expect("built"),
            self.spinner.expect("built"),
        );
        let q1 = sim.angle(p);
        let q2 = sim.angle(d) - q1;
        let qs = sim.angle(s);
        let (w1, w2, ws) = (sim.angvel(p), sim.angvel(d) - sim.angvel(p), sim.angvel(s));
        let (tx, ty) = self.target();
        out.extend_from_slice(&[
            q1.sin(),
            q1.cos(),
            q2.sin(),
            q2.cos(),
            qs.sin(),
            qs.cos(),
            w1,
            w2,
            ws,
            tx - HINGE.0,
            ty - HINGE.1,
        ]);
        out.push((self.tip_distance(sim) - self.radius()).clamp(-1.0, 1.0));
    }

    fn evaluate(&mut self, sim: &Sim) -> Outcome {
        let d = self.tip_distance(sim);
        let hit = d <= self.radius();
        Outcome {
            reward: if hit { 1.0 } else { 0.0 },
            terminated: false,
            success: Some(hit),
            values: vec![("tip_to_target", f64::from(d))],
        }
    }

    fn camera(&self, _sim: &Sim) -> Camera {
        Camera {
            eye: Vector::new(-0.05, 0.36, 1.25),
            target: Vector::new(-0.05, 0.36, 0.0),
            up: Vector::Y,
            fovy_deg: 40.0,
        }
    }
}

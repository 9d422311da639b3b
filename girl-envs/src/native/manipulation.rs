//! The native manipulation suite: one table scene (a hand, a puck, a drawer) and four tasks
//! on it — reach, push, drawer-open, drawer-close — with one observation layout, so that a
//! multi-task agent can condition on the task index (like Meta-World's MT10).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::acrobot::visual;
use super::sim::Sim;
use super::{bounds, Camera, Outcome, Task, TaskSpec};
use crate::render::Material;

/// The tasks of the native manipulation suite, in task-index order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ManipulationTask {
    /// Move the hand to a goal point in the air (`native/reach`).
    Reach,
    /// Push the puck to a goal on the table (`native/push`).
    Push,
    /// Hook the handle and pull the drawer open (`native/drawer`).
    DrawerOpen,
    /// Push an open drawer shut (`native/drawer-close`).
    DrawerClose,
}

impl ManipulationTask {
    /// All tasks in task-index order.
    pub const ALL: [Self; 4] = [Self::Reach, Self::Push, Self::DrawerOpen, Self::DrawerClose];

    /// The registry id.
    pub fn id(self) -> &'static str {
        match self {
            Self::Reach => "native/reach",
            Self::Push => "native/push",
            Self::DrawerOpen => "native/drawer",
            Self::DrawerClose => "native/drawer-close",
        }
    }

    /// The task index within the suite.
    pub fn index(self) -> usize {
        Self::ALL.iter().position(|t| *t == self).expect("listed")
    }
}

const HAND_R: f32 = 0.02;
const HAND_SPEED: f32 = 0.5;
const WORK_LO: [f32; 3] = [-0.3, 0.02, -0.3];
const WORK_HI: [f32; 3] = [0.3, 0.3, 0.3];
const PUCK_R: f32 = 0.03;
const PUCK_H: f32 = 0.02;
const CAB_FRONT: f32 = -0.2;
const DRAWER_MAX: f32 = 0.2;
const OPEN_GOAL: f32 = 0.15;
const HANDLE_Y: f32 = 0.07;
const HANDLE_Z: f32 = 0.07; // handle bar in front of the drawer face

const G_TABLE: Group = Group::GROUP_1;
const G_CABINET: Group = Group::GROUP_2;
const G_DRAWER: Group = Group::GROUP_3;
const G_HAND: Group = Group::GROUP_4;
const G_PUCK: Group = Group::GROUP_5;

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

/// One of the four manipulation tasks. The hand is a kinematic ball (radius 0.02) moved by
/// the 3-D action as a velocity (`0.5·a` m/s) inside the workspace box; the puck is a
/// cylinder sliding on the table; the drawer slides on a prismatic joint (0–0.2 m) with a
/// handle bar the hand can hook. Control at 25 Hz (4 × 10 ms physics steps), 150 steps.
pub struct Manipulation {
    task: ManipulationTask,
    hand: Option<RigidBodyHandle>,
    puck: Option<RigidBodyHandle>,
    drawer: Option<RigidBodyHandle>,
    goal: Vector,
    drawer_start: f32,
}

impl Manipulation {
    /// The given task.
    pub fn new(task: ManipulationTask) -> Self {
        Self {
            task,
            hand: None,
            puck: None,
            drawer: None,
            goal: Vector::ZERO,
            drawer_start: 0.0,
        }
    }

    fn hand_pos(&self, sim: &Sim) -> Vector {
        sim.world.bodies[self.hand.expect("built")].translation()
    }

    fn puck_pos(&self, sim: &Sim) -> Vector {
        sim.world.bodies[self.puck.expect("built")].translation()
    }

    /// How far the drawer is open (m).
    fn opening(&self, sim: &Sim) -> f32 {
        sim.world.bodies[self.drawer.expect("built")]
            .translation()
            .z
            - CAB_FRONT
    }

    fn handle_pos(&self, sim: &Sim) -> Vector {
        Vector::new(0.0, HANDLE_Y, CAB_FRONT + self.opening(sim) + HANDLE_Z)
    }
}

impl Task for Manipulation {
    fn spec(&self) -> TaskSpec {
        // hand (3), puck (3), handle (3), opening (1), goal (3)
        let (state_low, state_high) =
            bounds(&[(9, -1.0, 1.0), (1, 0.0, DRAWER_MAX), (3, -1.0, 1.0)]);
        TaskSpec {
            id: self.task.id(),
            action_dim: 3,
            state_low,
            state_high,
            substeps: 4,
            episode_steps: 150,
        }
    }

    fn task_index(&self) -> Option<usize> {
        Some(self.task.index())
    }

    fn build(&mut self, rng: &mut ChaCha8Rng) -> Sim {
        let hand0 = Vector::new(
            rng.random_range(-0.15..0.15),
            rng.random_range(0.12..0.2),
            rng.random_range(0.1..0.2),
        );
        // The puck starts in front of the cabinet, or beside the drawer's path for the drawer tasks.
        let puck_x = match self.task {
            ManipulationTask::DrawerOpen | ManipulationTask::DrawerClose => {
                let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                side * rng.random_range(0.18..0.25)
            }
            _ => rng.random_range(-0.15..0.15),
        };
        let puck0 = Vector::new(puck_x, PUCK_H, rng.random_range(0.0..0.1));
        let opening0 = match self.task {
            ManipulationTask::DrawerClose => rng.random_range(0.1..DRAWER_MAX),
            _ => 0.0,
        };
        self.drawer_start = opening0;
        self.goal = match self.task {
            ManipulationTask::Reach => Vector::new(
                rng.random_range(-0.2..0.2),
                rng.random_range(0.05..0.25),
                rng.random_range(-0.05..0.25),
            ),
            ManipulationTask::Push => {
                let mut g;
                loop {
                    g = Vector::new(rng.random_range(-0.2..0.2), 0.0, rng.random_range(0.0..0.2));
                    if (g - Vector::new(puck0.x, 0.0, puck0.z)).length() > 0.08 {
                        break;
                    }
                }
                g
            }
            ManipulationTask::DrawerOpen => {
                Vector::new(0.0, HANDLE_Y, CAB_FRONT + OPEN_GOAL + HANDLE_Z)
            }
            ManipulationTask::DrawerClose => Vector::new(0.0, HANDLE_Y, CAB_FRONT + HANDLE_Z),
        };

        let mut sim = Sim::new(Vector::new(0.0, -9.81, 0.0), 0.01);
        let all = Group::ALL;
        // Table and cabinet (fixed).
        let mut fixed = vec![
            ColliderBuilder::cuboid(0.5, 0.02, 0.45)
                .translation(Vector::new(0.0, -0.02, 0.0))
                .friction(0.3)
                .collision_groups(groups(G_TABLE, all ^ G_DRAWER))
                .user_data(Material::rgb(150, 120, 90).background().pack()),
            ColliderBuilder::cuboid(0.14, 0.08, 0.1)
                .translation(Vector::new(0.0, 0.08, CAB_FRONT - 0.1))
                .collision_groups(groups(G_CABINET, all ^ G_DRAWER))
                .user_data(Material::rgb(110, 110, 120).pack()),
        ];
        match self.task {
            ManipulationTask::Push => fixed.push(visual(
                ColliderBuilder::cylinder(0.001, 0.04).translation(Vector::new(
                    self.goal.x,
                    0.001,
                    self.goal.z,
                )),
                Material::rgb(220, 60, 60),
            )),
            ManipulationTask::Reach => fixed.push(visual(
                ColliderBuilder::ball(0.02).translation(self.goal),
                Material::rgb(220, 60, 60),
            )),
            _ => {}
        }
        let cabinet = sim.fixed(Pose::IDENTITY, fixed);

        // Drawer: a front panel, a tray behind it, and a handle bar on two posts.
        let dz = CAB_FRONT + opening0;
        let dm = groups(G_DRAWER, G_HAND | G_PUCK);
        let drawer_cols = vec![
            ColliderBuilder::cuboid(0.12, 0.06, 0.01)
                .translation(Vector::new(0.0, 0.08, 0.01))
                .collision_groups(dm)
                .user_data(Material::rgb(170, 140, 200).pack()),
            ColliderBuilder::cuboid(0.11, 0.005, 0.09)
                .translation(Vector::new(0.0, 0.025, -0.09))
                .collision_groups(dm)
                .user_data(Material::rgb(150, 120, 180).pack()),
            ColliderBuilder::cuboid(0.07, 0.008, 0.008)
                .translation(Vector::new(0.0, HANDLE_Y, HANDLE_Z))
                .collision_groups(dm)
                .user_data(Material::rgb(230, 230, 230).pack()),
            ColliderBuilder::cuboid(0.008, 0.008, HANDLE_Z / 2.0)
                .translation(Vector::new(-0.065, HANDLE_Y, HANDLE_Z / 2.0 + 0.01))
                .collision_groups(dm)
                .user_data(Material::rgb(230, 230, 230).pack()),
            ColliderBuilder::cuboid(0.008, 0.008, HANDLE_Z / 2.0)
                .translation(Vector::new(0.065, HANDLE_Y, HANDLE_Z / 2.0 + 0.01))
                .collision_groups(dm)
                .user_data(Material::rgb(230, 230, 230).pack()),
        ];
        let drawer = sim.body(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(0.0, 0.0, dz))
                .gravity_scale(0.0)
                .linear_damping(2.0),
            drawer_cols.into_iter().map(|c| c.density(200.0)).collect(),
        );
        let slide = PrismaticJointBuilder::new(Vector::Z)
            .local_anchor1(Vector::new(0.0, 0.0, CAB_FRONT))
            .local_anchor2(Vector::ZERO)
            .limits([0.0, DRAWER_MAX])
            .contacts_enabled(false);
        sim.world
            .impulse_joints
            .insert(cabinet, drawer, slide, true);

        let puck = sim.body(
            RigidBodyBuilder::dynamic()
                .translation(puck0)
                .lock_rotations()
                .linear_damping(0.5),
            vec![ColliderBuilder::cylinder(PUCK_H, PUCK_R)
                .density(400.0)
                .friction(0.3)
                .collision_groups(groups(G_PUCK, all))
                .user_data(Material::rgb(60, 170, 90).pack())],
        );
        let hand = sim.body(
            RigidBodyBuilder::kinematic_velocity_based().translation(hand0),
            vec![ColliderBuilder::ball(HAND_R)
                .friction(0.5)
                .collision_groups(groups(G_HAND, all))
                .user_data(Material::rgb(230, 200, 60).pack())],
        );
        self.hand = Some(hand);
        self.puck = Some(puck);
        self.drawer = Some(drawer);
        sim
    }

    fn apply(&mut self, sim: &mut Sim, action: &[f32]) {
        let dt = sim.world.integration_parameters.dt;
        let h = self.hand.expect("built");
        let p = sim.world.bodies[h].translation();
        let pa = [p.x, p.y, p.z];
        let mut v = [0.0f32; 3];
        for i in 0..3 {
            let want = HAND_SPEED * action[i];
            v[i] = want.clamp((WORK_LO[i] - pa[i]) / dt, (WORK_HI[i] - pa[i]) / dt);
        }
        sim.world.bodies[h].set_linvel(Vector::new(v[0], v[1], v[2]), true);
    }

    fn observe(&self, sim: &Sim, out: &mut Vec<f32>) {
        let h = self.hand_pos(sim);
        let p = self.puck_pos(sim);
        let d = self.handle_pos(sim);
        out.extend_from_slice(&[
            h.x,
            h.y,
            h.z,
            p.x,
            p.y,
            p.z,
            d.x,
            d.y,
            d.z,
            self.opening(sim),
            self.goal.x,
            self.goal.y,
            self.goal.z,
        ]);
    }

    fn evaluate(&mut self, sim: &Sim) -> Outcome {
        let hand = self.hand_pos(sim);
        let near = |d: f32, s: f32| f64::from((-d / s).exp());
        let (reward, success, dist) = match self.task {
            ManipulationTask::Reach => {
                let d = (hand - self.goal).length();
                (near(d, 0.1), d < 0.03, d)
            }
            ManipulationTask::Push => {
                let puck = self.puck_pos(sim);
                let reach = (hand - puck).length();
                let d = (Vector::new(puck.x, 0.0, puck.z) - self.goal).length();
                (0.25 * near(reach, 0.05) + 0.75 * near(d, 0.1), d < 0.05, d)
            }
            ManipulationTask::DrawerOpen => {
                let reach = (hand - self.handle_pos(sim)).length();
                let o = self.opening(sim);
                (
                    0.25 * near(reach, 0.05) + 0.75 * f64::from((o / OPEN_GOAL).clamp(0.0, 1.0)),
                    o >= OPEN_GOAL - 0.02,
                    (OPEN_GOAL - o).max(0.0),
                )
            }
            ManipulationTask::DrawerClose => {
                let reach = (hand - self.handle_pos(sim)).length();
                let o = self.opening(sim);
                let progress = (1.0 - o / self.drawer_start.max(1e-3)).clamp(0.0, 1.0);
                (
                    0.25 * near(reach, 0.05) + 0.75 * f64::from(progress),
                    o < 0.02,
                    o,
                )
            }
        };
        Outcome {
            reward,
            terminated: false,
            success: Some(success),
            values: vec![("goal_distance", f64::from(dist))],
        }
    }

    fn camera(&self, _sim: &Sim) -> Camera {
        Camera {
            eye: Vector::new(0.0, 0.55, 0.55),
            target: Vector::new(0.0, 0.0, -0.05),
            up: Vector::Y,
            fovy_deg: 55.0,
        }
    }
}

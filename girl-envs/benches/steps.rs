//! Env steps per second: native tasks (state and 64×64 pixels) and, with the `gymnasium`
//! feature, their MuJoCo counterparts through the bridge, in one run.
//!
//! `cargo bench -p girl-envs` (native only) or
//! `VIRTUAL_ENV=$PWD/.venv cargo bench -p girl-envs --features gymnasium` (both).
//! Set `GIRL_BENCH_SECONDS` (default 1.5) to change the time per measurement.

use std::time::{Duration, Instant};

use girl_envs::{make, EnvOptions, ObsMode, NATIVE_IDS};
use girl_traits::Env;
use rand::SeedableRng;

/// Steps/second over about `budget` of stepping with random actions (resets excluded).
fn measure(env: &mut dyn Env, budget: Duration) -> girl_traits::Result<(f64, f64)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let actions: Vec<Vec<f32>> = (0..256)
        .map(|_| env.action_space().sample(&mut rng))
        .collect();
    let t_reset = Instant::now();
    env.reset(Some(0))?;
    let reset_ms = t_reset.elapsed().as_secs_f64() * 1e3;
    // Warm-up.
    for a in actions.iter().take(20) {
        if env.step(a)?.done() {
            env.reset(None)?;
        }
    }
    let mut steps = 0usize;
    let mut stepping = Duration::ZERO;
    while stepping < budget {
        let t = Instant::now();
        let mut done = false;
        for i in 0..64 {
            steps += 1;
            if env.step(&actions[(steps + i) % actions.len()])?.done() {
                done = true;
                break;
            }
        }
        stepping += t.elapsed();
        if done {
            env.reset(None)?;
        }
    }
    Ok((steps as f64 / stepping.as_secs_f64(), reset_ms))
}

/// µs per `PhysicsWorld::step` of `world`, over about `budget`.
fn time_world(world: &mut rapier3d::prelude::PhysicsWorld, budget: Duration) -> f64 {
    for _ in 0..50 {
        world.step();
    }
    let (mut steps, t) = (0usize, Instant::now());
    while t.elapsed() < budget {
        for _ in 0..256 {
            world.step();
        }
        steps += 256;
    }
    t.elapsed().as_secs_f64() * 1e6 / steps as f64
}

/// What one rapier step costs before any task logic: the floor under every native task's
/// step time (the cheetah runs one physics step per env step).
fn rapier_floor(budget: Duration) {
    use rapier3d::prelude::*;
    let world = || {
        let mut w = PhysicsWorld::new();
        w.gravity = Vector::new(0.0, -9.81, 0.0);
        w.integration_parameters.dt = 0.01;
        w
    };
    let ground = |w: &mut PhysicsWorld| {
        let g = w.insert_body(RigidBodyBuilder::fixed());
        w.colliders
            .insert_with_parent(ColliderBuilder::cuboid(50.0, 0.1, 1.0), g, &mut w.bodies);
        g
    };
    let mut empty = world();
    let us_empty = time_world(&mut empty, budget);
    // one dynamic ball resting on the ground: one contact pair
    let mut contact = world();
    ground(&mut contact);
    let b = contact.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(0.0, 0.3, 0.0))
            .can_sleep(false),
    );
    contact
        .colliders
        .insert_with_parent(ColliderBuilder::ball(0.2), b, &mut contact.bodies);
    let us_contact = time_world(&mut contact, budget);
    // the cheetah's skeleton: torso and six links on revolute joints, two of them touching
    // the ground
    let mut chain = world();
    let g = ground(&mut chain);
    let mut parent = chain.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(0.0, 0.7, 0.0))
            .can_sleep(false),
    );
    chain.colliders.insert_with_parent(
        ColliderBuilder::capsule_x(0.5, 0.046),
        parent,
        &mut chain.bodies,
    );
    let root = GenericJointBuilder::new(
        JointAxesMask::LIN_Z | JointAxesMask::ANG_X | JointAxesMask::ANG_Y,
    )
    .local_anchor1(Vector::new(0.0, 0.7, 0.0));
    chain.impulse_joints.insert(g, parent, root, true);
    let torso = parent;
    for (side, x) in [(-1.0f32, -0.5f32), (1.0, 0.5)] {
        parent = torso;
        for k in 0..3 {
            let y = 0.7 - 0.2 * (k as f32 + 1.0);
            let link = chain.insert_body(
                RigidBodyBuilder::dynamic()
                    .translation(Vector::new(x + side * 0.05 * k as f32, y, 0.0))
                    .can_sleep(false),
            );
            chain.colliders.insert_with_parent(
                ColliderBuilder::capsule_y(0.1, 0.046),
                link,
                &mut chain.bodies,
            );
            let j = RevoluteJointBuilder::new(Vector::Z)
                .local_anchor1(Vector::new(if k == 0 { x } else { 0.0 }, -0.1, 0.0))
                .local_anchor2(Vector::new(0.0, 0.1, 0.0))
                .contacts_enabled(false)
                .motor_model(MotorModel::ForceBased)
                .motor(0.0, 0.0, 10.0, 1.0);
            chain.impulse_joints.insert(parent, link, j, true);
            parent = link;
        }
    }
    let us_chain = time_world(&mut chain, budget);
    println!();
    println!("rapier3d's floor (PhysicsWorld::step, dt 0.01, no task logic):");
    println!("| world | µs/step |");
    println!("|---|---:|");
    println!("| empty | {us_empty:.2} |");
    println!("| one ball on the ground (one contact) | {us_contact:.2} |");
    println!("| 7 bodies, 6 motorised hinges, planar root, ground contacts | {us_chain:.2} |");
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn main() {
    // `cargo bench` passes `--bench`; ignore arguments.
    let budget = Duration::from_secs_f64(
        std::env::var("GIRL_BENCH_SECONDS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1.5),
    );
    println!("load average before: {}", load());
    println!("| env | obs | steps/s | µs/step | reset ms |");
    println!("|---|---|---:|---:|---:|");
    let mut cheetah_native = None;
    for id in NATIVE_IDS {
        for (name, opts) in [
            ("state", EnvOptions::default()),
            (
                "pixels 64×64",
                EnvOptions {
                    obs: ObsMode::Pixels,
                    ..EnvOptions::default()
                },
            ),
        ] {
            let mut env = make(id, &opts).expect("native env");
            let (sps, reset_ms) = measure(env.as_mut(), budget).expect("native step");
            if id == "native/cheetah-run" && name == "state" {
                cheetah_native = Some(sps);
            }
            println!(
                "| {id} | {name} | {sps:.0} | {:.1} | {reset_ms:.2} |",
                1e6 / sps
            );
        }
    }
    rapier_floor(budget);
    #[cfg(feature = "gymnasium")]
    bridge(budget, cheetah_native);
    #[cfg(not(feature = "gymnasium"))]
    {
        let _ = cheetah_native;
        println!("(bridge counterparts skipped: build with --features gymnasium)");
    }
    println!("load average after: {}", load());
}

#[cfg(feature = "gymnasium")]
fn bridge(budget: Duration, cheetah_native: Option<f64>) {
    let pairs = [
        ("dmc/cheetah-run", "native/cheetah-run"),
        (
            "dmc/acrobot-swingup_sparse",
            "native/acrobot-swingup-sparse",
        ),
        ("dmc/finger-turn_hard", "native/finger-turn-hard"),
        ("mt10/push-v3", "native/push"),
        ("mt10/drawer-open-v3", "native/drawer"),
    ];
    let mut dmc_cheetah = None;
    for (id, native) in pairs {
        for (name, opts) in [
            ("state", EnvOptions::default()),
            (
                "pixels 64×64",
                EnvOptions {
                    obs: ObsMode::Pixels,
                    ..EnvOptions::default()
                },
            ),
        ] {
            if id.starts_with("mt10") && name != "state" {
                continue;
            }
            match make(id, &opts) {
                Ok(mut env) => match measure(env.as_mut(), budget) {
                    Ok((sps, reset_ms)) => {
                        if id == "dmc/cheetah-run" && name == "state" {
                            dmc_cheetah = Some(sps);
                        }
                        println!("| {id} (bridge; counterpart of {native}) | {name} | {sps:.0} | {:.1} | {reset_ms:.2} |", 1e6 / sps);
                    }
                    Err(e) => println!("| {id} | {name} | failed: {e} | | |"),
                },
                Err(e) => println!("| {id} | {name} | unavailable: {e} | | |"),
            }
        }
    }
    if let (Some(n), Some(d)) = (cheetah_native, dmc_cheetah) {
        println!("native cheetah-run (state) is {:.1}× faster per step than dm_control cheetah-run through the bridge", n / d);
    }
}

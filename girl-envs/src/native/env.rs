//! [`NativeEnv`]: a [`Task`] behind the [`Env`] contract.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use girl_traits::{
    check_finite_step, BoxSpace, Env, Error, Image, Info, Observation, ObservationSpace,
    PixelSpace, Step,
};

use super::sim::Sim;
use super::{Outcome, Task, TaskSpec};
use crate::background::Background;
use crate::options::EnvOptions;
use crate::render::{render, Frame};
use crate::Result;

/// A native task as an [`Env`].
///
/// Actions outside `[−1, 1]` are clipped ([`BoxSpace::clip_action`]); a wrong length or a
/// NaN is an error. `reset(Some(seed))` rebuilds the world from the seed alone, so episodes
/// are bit-for-bit reproducible; the distractor background has its own stream derived from
/// the same seed, so it never changes the dynamics.
pub struct NativeEnv {
    id: String,
    task: Box<dyn Task>,
    spec: TaskSpec,
    opts: EnvOptions,
    obs_space: ObservationSpace,
    act_space: BoxSpace,
    limit: usize,
    sim: Option<Sim>,
    rng: ChaCha8Rng,
    background: Option<Background>,
    frame: Frame,
    state: Vec<f32>,
    t: usize,
    live: bool,
}

impl NativeEnv {
    /// Wraps a task with the given options (validated here).
    pub fn new(task: Box<dyn Task>, opts: &EnvOptions) -> Result<Self> {
        opts.validate()?;
        let spec = task.spec();
        let state = if opts.obs.has_state() {
            Some(BoxSpace::new(
                spec.state_low.clone(),
                spec.state_high.clone(),
            )?)
        } else {
            None
        };
        let pixels = opts.obs.has_pixels().then_some(PixelSpace {
            height: opts.height,
            width: opts.width,
            channels: 3,
        });
        let background = if opts.obs.has_pixels() {
            Background::new(&opts.distractor, opts.width, opts.height)?
        } else {
            None
        };
        let limit = opts
            .max_episode_steps
            .unwrap_or(spec.episode_steps.div_ceil(opts.action_repeat));
        Ok(Self {
            id: spec.id.to_string(),
            act_space: BoxSpace::uniform(spec.action_dim, -1.0, 1.0)?,
            obs_space: ObservationSpace { state, pixels },
            task,
            spec,
            opts: opts.clone(),
            limit,
            sim: None,
            rng: ChaCha8Rng::seed_from_u64(0),
            background,
            frame: Frame::default(),
            state: Vec::new(),
            t: 0,
            live: false,
        })
    }

    /// The task's declaration.
    pub fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    /// The options the env was built with.
    pub fn options(&self) -> &EnvOptions {
        &self.opts
    }

    /// The last rendered frame with its background mask (empty before the first pixel
    /// observation).
    pub fn last_frame(&self) -> &Frame {
        &self.frame
    }

    /// The physics of the current episode, if one has started.
    pub fn sim(&self) -> Option<&Sim> {
        self.sim.as_ref()
    }

    /// The full state vector of the task (also when observations are pixels only).
    pub fn task_state(&self) -> Option<Vec<f32>> {
        let sim = self.sim.as_ref()?;
        let mut out = Vec::new();
        self.task.observe(sim, &mut out);
        Some(out)
    }

    /// Renders the current state into [`Self::last_frame`] at the option's frame size, with
    /// the distractor painted in.
    pub fn render(&mut self) -> Option<&Frame> {
        let sim = self.sim.as_ref()?;
        let cam = self.task.camera(sim);
        render(
            &sim.world.colliders,
            &cam,
            self.opts.width,
            self.opts.height,
            &mut self.frame,
        );
        if let Some(bg) = &self.background {
            bg.paint(&mut self.frame);
        }
        Some(&self.frame)
    }

    fn observe(&mut self) -> Observation {
        let sim = self.sim.as_ref().expect("observe after build");
        self.state.clear();
        self.task.observe(sim, &mut self.state);
        let state = self.opts.obs.has_state().then(|| self.state.clone());
        let pixels = if let Some(space) = self.obs_space.pixels {
            self.render();
            Some(Image {
                space,
                data: self.frame.rgb.clone(),
            })
        } else {
            None
        };
        Observation { state, pixels }
    }

    fn info(&self, out: &Outcome) -> Info {
        let mut info = Info {
            success: out.success,
            ..Info::default()
        };
        for (k, v) in &out.values {
            info.values.insert((*k).to_string(), *v);
        }
        if let Some(i) = self.task.task_index() {
            info.values.insert("task_index".into(), i as f64);
        }
        info
    }
}

impl Env for NativeEnv {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_space(&self) -> &ObservationSpace {
        &self.obs_space
    }

    fn action_space(&self) -> &BoxSpace {
        &self.act_space
    }

    fn max_episode_steps(&self) -> Option<usize> {
        Some(self.limit)
    }

    fn reset(&mut self, seed: Option<u64>) -> girl_traits::Result<(Observation, Info)> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
            if let Some(bg) = &mut self.background {
                bg.reseed(seed);
            }
        }
        if let Some(bg) = &mut self.background {
            bg.new_episode();
        }
        self.sim = Some(self.task.build(&mut self.rng));
        self.t = 0;
        self.live = true;
        let obs = self.observe();
        check_finite_step(&self.id, 0, Some(&self.state), 0.0)?;
        let out = self.task.evaluate(self.sim.as_ref().expect("built"));
        Ok((obs, self.info(&Outcome { reward: 0.0, ..out })))
    }

    fn step(&mut self, action: &[f32]) -> girl_traits::Result<Step> {
        if !self.live {
            return Err(Error::NeedsReset {
                env: self.id.clone(),
            });
        }
        let a = self.act_space.clip_action(&self.id, action)?;
        let sim = self.sim.as_mut().expect("live env has a world");
        let mut reward = 0.0;
        let mut last = Outcome::default();
        for _ in 0..self.opts.action_repeat {
            for _ in 0..self.spec.substeps {
                sim.clear_forces();
                self.task.apply(sim, &a);
                sim.step();
                let q = sim.world.quarantine();
                if !q.is_empty() {
                    self.live = false;
                    return Err(Error::Env {
                        env: self.id.clone(),
                        step: self.t + 1,
                        message: format!(
                            "physics diverged: {} bodies became non-finite and were disabled",
                            q.bodies().len()
                        ),
                    });
                }
            }
            last = self.task.evaluate(sim);
            reward += last.reward;
            if last.terminated {
                break;
            }
        }
        self.t += 1;
        if let Some(bg) = &mut self.background {
            bg.advance();
        }
        let obs = self.observe();
        if let Err(e) = check_finite_step(&self.id, self.t, Some(&self.state), reward) {
            self.live = false;
            return Err(e);
        }
        let terminated = last.terminated;
        let truncated = !terminated && self.t >= self.limit;
        self.live = !(terminated || truncated);
        let info = self.info(&last);
        Ok(Step {
            obs,
            reward,
            terminated,
            truncated,
            info,
        })
    }
}

//! Options every env of this crate takes: what to observe, frame size, action repeat,
//! time limit, and distractor backgrounds.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::{EnvError, Result};

/// What an env observes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObsMode {
    /// The state vector only.
    #[default]
    State,
    /// RGB frames only.
    Pixels,
    /// Both the state vector and RGB frames.
    StatePixels,
}

impl ObsMode {
    /// Whether observations carry a state vector.
    pub fn has_state(self) -> bool {
        matches!(self, Self::State | Self::StatePixels)
    }

    /// Whether observations carry frames.
    pub fn has_pixels(self) -> bool {
        matches!(self, Self::Pixels | Self::StatePixels)
    }
}

/// Where distractor backgrounds come from.
///
/// The background is every pixel whose camera ray hits no body of the task (for native tasks:
/// nothing, or the floor / table; for DMC through the bridge: MuJoCo's segmentation says
/// "no geom" or the floor). A new background is drawn at each reset from the env's seed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Distractor {
    /// No distractor: the task's own sky, floor and table.
    #[default]
    None,
    /// Procedural backgrounds: random coloured blobs and stripes, a new pattern per episode;
    /// with `moving` the pattern drifts a little every step.
    Procedural {
        /// Whether the pattern moves during the episode.
        moving: bool,
    },
    /// Natural images read from files (PNG or JPEG). Each episode draws one image and a crop;
    /// with `moving` the crop window drifts every step (a stand-in for a video).
    Images {
        /// Image files, or folders whose `.png`/`.jpg`/`.jpeg` files are used (sorted by name).
        paths: Vec<PathBuf>,
        /// Whether the crop moves during the episode.
        moving: bool,
    },
}

/// Options for [`crate::make`]; `Default` is state observations, 64×64 frames when pixels are
/// asked for, action repeat 1, the task's own time limit, no distractor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EnvOptions {
    /// What to observe.
    pub obs: ObsMode,
    /// Frame width in pixels.
    pub width: usize,
    /// Frame height in pixels.
    pub height: usize,
    /// How many control steps one `step` call repeats the action for (rewards are summed).
    pub action_repeat: usize,
    /// The time limit in env steps (after action repeat); `None` keeps the task's own
    /// (its control-step limit divided by `action_repeat`, rounded up).
    pub max_episode_steps: Option<usize>,
    /// Distractor backgrounds for pixel observations.
    pub distractor: Distractor,
    /// The deadline, in seconds, of one call into the Python bridge (building the env, `reset`,
    /// `step`, `close`); `None` is [`default_bridge_timeout`] (`GIRL_BRIDGE_TIMEOUT_S`, else
    /// 300 s). A call past it is `Error::Env` naming the call; native envs ignore it.
    pub bridge_timeout_s: Option<f64>,
}

/// The variable that sets the bridge's default per-call deadline in seconds
/// ([`default_bridge_timeout`]).
pub const BRIDGE_TIMEOUT_VAR: &str = "GIRL_BRIDGE_TIMEOUT_S";

/// The bridge's per-call deadline when [`EnvOptions::bridge_timeout_s`] is `None`, and the
/// deadline of the bridge's own calls (loading the module, `with_python`, the GL probe in a
/// child process): `GIRL_BRIDGE_TIMEOUT_S` if it is a positive number of seconds, else 300 s.
pub fn default_bridge_timeout() -> std::time::Duration {
    std::env::var(BRIDGE_TIMEOUT_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map(std::time::Duration::from_secs_f64)
        .unwrap_or(std::time::Duration::from_secs(300))
}

impl Default for EnvOptions {
    fn default() -> Self {
        Self {
            obs: ObsMode::State,
            width: 64,
            height: 64,
            action_repeat: 1,
            max_episode_steps: None,
            distractor: Distractor::None,
            bridge_timeout_s: None,
        }
    }
}

impl EnvOptions {
    /// State observations (the default).
    pub fn state() -> Self {
        Self::default()
    }

    /// 64×64 RGB frames only.
    pub fn pixels() -> Self {
        Self {
            obs: ObsMode::Pixels,
            ..Self::default()
        }
    }

    /// The paper's pixel setting for DMC: 64×64 frames, action repeat 2.
    pub fn paper_pixels() -> Self {
        Self {
            obs: ObsMode::Pixels,
            action_repeat: 2,
            ..Self::default()
        }
    }

    /// The bridge's per-call deadline for envs built with these options.
    pub fn bridge_timeout(&self) -> std::time::Duration {
        self.bridge_timeout_s
            .filter(|s| s.is_finite() && *s > 0.0)
            .map(std::time::Duration::from_secs_f64)
            .unwrap_or_else(default_bridge_timeout)
    }

    /// Rejects nonsense before an env is built.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, reason: String| -> Result<()> {
            Err(EnvError::Traits(girl_traits::Error::invalid(
                format!("EnvOptions.{what}"),
                reason,
            )))
        };
        if self.obs.has_pixels() {
            if !(8..=1024).contains(&self.width) {
                return bad("width", format!("{} is outside 8..=1024", self.width));
            }
            if !(8..=1024).contains(&self.height) {
                return bad("height", format!("{} is outside 8..=1024", self.height));
            }
        }
        if !(1..=1000).contains(&self.action_repeat) {
            return bad(
                "action_repeat",
                format!("{} is outside 1..=1000", self.action_repeat),
            );
        }
        if let Some(t) = self.bridge_timeout_s {
            // 10⁶ s is beyond any real call and keeps Duration::from_secs_f64 far from overflow
            if !(t.is_finite() && t > 0.0 && t <= 1e6) {
                return bad(
                    "bridge_timeout_s",
                    format!("{t} is not in (0, 10⁶] seconds"),
                );
            }
        }
        if self.max_episode_steps == Some(0) {
            return bad("max_episode_steps", "must be at least 1".into());
        }
        if let Distractor::Images { paths, .. } = &self.distractor {
            if paths.is_empty() {
                return bad("distractor.paths", "no image files or folders given".into());
            }
        }
        if !self.obs.has_pixels() && self.distractor != Distractor::None {
            return bad("distractor", "a distractor needs pixel observations".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_round_trip_through_json() {
        for o in [
            EnvOptions::default(),
            EnvOptions::pixels(),
            EnvOptions::paper_pixels(),
        ] {
            o.validate().unwrap();
            let s = serde_json::to_string(&o).unwrap();
            assert_eq!(serde_json::from_str::<EnvOptions>(&s).unwrap(), o);
        }
    }

    #[test]
    fn nonsense_is_rejected() {
        let o = EnvOptions {
            action_repeat: 0,
            ..EnvOptions::default()
        };
        assert!(o.validate().is_err());
        let o = EnvOptions {
            width: 2,
            ..EnvOptions::pixels()
        };
        assert!(o.validate().is_err());
        let o = EnvOptions {
            distractor: Distractor::Procedural { moving: true },
            ..EnvOptions::default()
        };
        assert!(o.validate().is_err());
        let o = EnvOptions {
            distractor: Distractor::Images {
                paths: vec![],
                moving: false,
            },
            ..EnvOptions::pixels()
        };
        assert!(o.validate().is_err());
    }
}

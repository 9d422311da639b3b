//! # girl
//!
//! The agent package of GIRL. Today it holds the replay buffer ([`replay`]) and atomic file
//! writes ([`fsio`]); the agent, trainer and CLI build on them. The parts are re-exported:
//! [`traits`] (girl-traits) and [`trust`] (girl-trust).

pub mod actor_critic;
pub mod agent;
pub mod batch;
pub mod checkpoint;
mod error;
pub mod fsio;
pub mod presets;
pub mod replay;
pub mod returns;
pub mod trainer;

pub use error::{Error, Result};
pub use girl_traits as traits;
pub use girl_trust as trust;

//! # girl
//!
//! The agent package of GIRL: the actor–critic ([`actor_critic`]), the agent that composes it
//! with a world model, a grounder and a trust region ([`agent`]), the replay buffer
//! ([`replay`]), the state normaliser ([`normalise`]), presets ([`presets`]), the trainer with
//! checkpoints and exact resume ([`trainer`]) and atomic file writes ([`fsio`]). The parts are
//! re-exported: [`traits`] (girl-traits), [`nn`] (girl-nn) and [`trust`] (girl-trust).

pub mod actor_critic;
pub mod agent;
pub mod batch;
pub mod checkpoint;
mod checksum;
pub mod device;
pub mod episode;
mod error;
pub mod fsio;
pub mod grid;
pub mod lock;
pub mod normalise;
pub mod presets;
pub mod replay;
pub mod returns;
pub mod trainer;

pub use error::{Error, Result};
pub use girl_nn as nn;
pub use girl_traits as traits;
pub use girl_trust as trust;

/// The README's code sample, compiled and run as a doctest.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;

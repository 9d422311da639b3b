//! GIRL: the agent crate. The agent, replay and trainer land here; today it re-exports the parts.
pub use girl_traits as traits;
pub use girl_trust as trust;

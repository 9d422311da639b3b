//! Tabular-MDP tools and numeric checks of the paper's theory (sec:theory, sec:phase_transition,
//! sec:proof_detail and sec:phase_analysis).
//!
//! The module has three layers:
//!
//! * [`mdp`]: finite discounted MDPs ([`TabularMdp`]) and stationary policies ([`Policy`]) with exact
//!   policy evaluation by an LU solve in faer, Q-values, advantages, the discounted state-action
//!   occupancy of eq:occupancy, Bellman operators and exact policy iteration.
//! * [`metrics`]: distances between distributions: total variation, the IPM of the unit sup-norm
//!   ball (def:ipm), discrete KL, and closed forms for Gaussians (KL, TV, W1, W2).
//! * [`bounds`] and [`surrogate`]: each theory statement of the paper as a function that returns
//!   both sides of the (in)equality as a [`Comparison`], next to corrected forms that provably hold.
//!
//! `docs/theory.md` records what the property tests and the `theory_report` example found.
//!
//! ```
//! use girl_trust::theory::{TabularMdp, Policy};
//!
//! // Two states, two actions: action 1 moves to the rewarding absorbing state 1.
//! let p = |s: usize, a: usize, s2: usize| match (s, a) {
//!     (0, 0) => [1.0, 0.0][s2],
//!     (0, _) => [0.0, 1.0][s2],
//!     _ => [0.0, 1.0][s2],
//! };
//! let r = |s: usize, _a: usize| if s == 1 { 1.0 } else { 0.0 };
//! let mdp = TabularMdp::from_fn(2, 2, p, r, 0.9)?;
//! let best = mdp.optimal_policy()?;
//! assert_eq!(best.greedy_action(0), 1);
//! let v = mdp.value(&best)?;
//! assert!((v[1] - 10.0).abs() < 1e-12);
//! # Ok::<(), girl_trust::theory::TheoryError>(())
//! ```

pub mod bounds;
mod comparison;
pub mod mdp;
pub mod metrics;
pub mod surrogate;

pub use bounds::{
    bellman_ipm, corrected_regret_bound, expected_ipm, imagined_return_bound,
    imagined_return_slack, max_ipm, occupancy_only_claim, pdl_gap_as_stated,
    performance_difference, phase_threshold, regret, simulation_lemma,
};
pub use comparison::{Comparison, Relation};
pub use mdp::{Policy, TabularMdp};
pub use metrics::{
    gaussian_tv, gaussian_tv_1d, ipm_unit_ball, kl_diag_gaussian, kl_divergence, total_variation,
    w1_gaussian_1d, w2_diag_gaussian, DiagGaussian,
};
pub use surrogate::{
    pinsker, surrogate_as_stated, surrogate_pinsker, surrogate_talagrand, talagrand,
};

/// Shorthand for results of this module.
pub type Result<T> = std::result::Result<T, TheoryError>;

/// Everything that can go wrong when building or querying the objects of this module.
///
/// Bad input is reported, never a panic.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TheoryError {
    /// A matrix or vector has the wrong shape.
    #[error("{what}: expected shape {expected:?}, found {found:?}")]
    Shape {
        /// Which argument.
        what: &'static str,
        /// The shape that was required, as (rows, columns).
        expected: (usize, usize),
        /// The shape that was given.
        found: (usize, usize),
    },
    /// A value is NaN or infinite.
    #[error("{what}: non-finite value at index {index}")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Flat index of the offending entry.
        index: usize,
    },
    /// A probability is negative.
    #[error("{what}: negative probability {value} at index {index}")]
    NegativeProbability {
        /// Which argument.
        what: &'static str,
        /// Flat index of the offending entry.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A probability vector (or a row of a stochastic matrix) does not sum to one within 1e-9.
    #[error("{what}: row {row} sums to {sum}, not 1")]
    NotStochastic {
        /// Which argument.
        what: &'static str,
        /// Index of the row (0 for a single vector).
        row: usize,
        /// The sum that was found.
        sum: f64,
    },
    /// The discount factor is outside `[0, 1)` (or outside `(0, 1)` where zero is meaningless).
    #[error("discount factor {0} is outside the allowed range")]
    InvalidDiscount(f64),
    /// A scalar parameter is out of its range.
    #[error("{what} must be {requirement}, got {value}")]
    InvalidParameter {
        /// Which parameter.
        what: &'static str,
        /// The range it must lie in, in words.
        requirement: &'static str,
        /// The value that was given.
        value: f64,
    },
    /// The true and learned models do not share what the statement assumes they share.
    #[error("true and learned model differ in {0}")]
    ModelMismatch(&'static str),
    /// A premise of the statement does not hold for the given input.
    #[error("premise of {statement} violated: {reason}")]
    Premise {
        /// Paper label of the statement.
        statement: &'static str,
        /// What failed.
        reason: &'static str,
    },
    /// No closed form is implemented for this case.
    #[error("no closed form for {0}")]
    Unsupported(&'static str),
    /// Policy iteration did not reach a fixed point.
    #[error("policy iteration did not converge in {0} iterations")]
    NoConvergence(usize),
}

//! Both sides of a theory statement, evaluated on one instance.

use serde::{Deserialize, Serialize};

/// How the two sides of a statement are meant to relate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Relation {
    /// An identity: `lhs == rhs`.
    Equal,
    /// An upper bound: `lhs <= rhs`.
    AtMost,
}

/// The two sides of a statement evaluated on one instance (an MDP pair, a pair of Gaussians, ...).
///
/// ```
/// use girl_trust::theory::{Comparison, Relation};
///
/// let c = Comparison::new(0.5, 1.0, Relation::AtMost);
/// assert!(c.holds(0.0));
/// assert_eq!(c.tightness(), 0.5);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// Left-hand side of the statement.
    pub lhs: f64,
    /// Right-hand side of the statement.
    pub rhs: f64,
    /// Whether the statement is an identity or an upper bound.
    pub relation: Relation,
}

impl Comparison {
    /// Both sides and their relation.
    pub fn new(lhs: f64, rhs: f64, relation: Relation) -> Self {
        Self { lhs, rhs, relation }
    }

    /// An upper bound `lhs <= rhs`.
    pub fn at_most(lhs: f64, rhs: f64) -> Self {
        Self::new(lhs, rhs, Relation::AtMost)
    }

    /// An identity `lhs == rhs`.
    pub fn equal(lhs: f64, rhs: f64) -> Self {
        Self::new(lhs, rhs, Relation::Equal)
    }

    /// Whether the statement holds up to `tol`, scaled by `max(1, |lhs|, |rhs|)`.
    ///
    /// For [`Relation::Equal`] this is `|lhs - rhs| <= tol * scale`, for [`Relation::AtMost`] it is
    /// `lhs <= rhs + tol * scale`. NaN on either side never holds.
    pub fn holds(&self, tol: f64) -> bool {
        let scale = 1.0_f64.max(self.lhs.abs()).max(self.rhs.abs());
        match self.relation {
            Relation::Equal => (self.lhs - self.rhs).abs() <= tol * scale,
            Relation::AtMost => self.lhs <= self.rhs + tol * scale,
        }
    }

    /// `lhs / rhs`: at most 1 where a bound holds, and 1 where it is tight.
    ///
    /// Infinite or NaN when `rhs` is zero.
    pub fn tightness(&self) -> f64 {
        self.lhs / self.rhs
    }

    /// `lhs - rhs`: positive where a bound is violated.
    pub fn gap(&self) -> f64 {
        self.lhs - self.rhs
    }

    /// `|lhs - rhs| / max(|lhs|, |rhs|)`, and 0 where both sides are 0.
    pub fn relative_error(&self) -> f64 {
        let scale = self.lhs.abs().max(self.rhs.abs());
        if scale == 0.0 {
            0.0
        } else {
            (self.lhs - self.rhs).abs() / scale
        }
    }
}

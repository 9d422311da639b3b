//! Finite discounted MDPs and stationary policies, evaluated exactly with faer.
//!
//! Policy evaluation solves `(I - γ P_π) V = R_π` by an LU factorisation with partial pivoting;
//! the system is strictly diagonally dominant for `γ < 1`, so the solve is well conditioned
//! (condition number at most `(1 + γ)/(1 - γ)` in the ∞-norm).

use faer::prelude::*;
use faer::{Mat, MatRef};

use super::metrics::check_distribution;
use super::{Result, TheoryError};

/// Most improvement steps of [`TabularMdp::optimal_policy`] before it gives up.
const MAX_POLICY_ITERATIONS: usize = 10_000;

/// A finite discounted MDP `⟨S, A, P, R, γ⟩` (sec:theory, "Setup and Notation").
///
/// Transitions are a `(S·A) × S` row-stochastic matrix whose row `s·A + a` is `P(· | s, a)`;
/// rewards are an `S × A` matrix `R(s, a)`.
#[derive(Debug, Clone, PartialEq)]
pub struct TabularMdp {
    n_states: usize,
    n_actions: usize,
    /// `P(s' | s, a)` at `(s·A + a)·S + s'`.
    transitions: Vec<f64>,
    /// `R(s, a)` at `s·A + a`.
    rewards: Vec<f64>,
    gamma: f64,
}

impl TabularMdp {
    /// Validates and builds an MDP from a `(S·A) × S` transition matrix (row `s·A + a` is
    /// `P(· | s, a)`), an `S × A` reward matrix and a discount `γ ∈ [0, 1)`.
    ///
    /// Rows must be finite, non-negative and sum to one within 1e-9; rewards must be finite.
    pub fn new(transitions: MatRef<'_, f64>, rewards: MatRef<'_, f64>, gamma: f64) -> Result<Self> {
        let (n_states, n_actions) = (rewards.nrows(), rewards.ncols());
        if n_states == 0 || n_actions == 0 {
            return Err(TheoryError::Shape {
                what: "rewards",
                expected: (n_states.max(1), n_actions.max(1)),
                found: (n_states, n_actions),
            });
        }
        let expected = (n_states * n_actions, n_states);
        let found = (transitions.nrows(), transitions.ncols());
        if found != expected {
            return Err(TheoryError::Shape {
                what: "transitions",
                expected,
                found,
            });
        }
        if !(0.0..1.0).contains(&gamma) {
            return Err(TheoryError::InvalidDiscount(gamma));
        }
        let rewards: Vec<f64> = (0..n_states)
            .flat_map(|s| (0..n_actions).map(move |a| rewards[(s, a)]))
            .collect();
        if let Some(index) = rewards.iter().position(|r| !r.is_finite()) {
            return Err(TheoryError::NonFinite {
                what: "rewards",
                index,
            });
        }
        let transitions: Vec<f64> = (0..expected.0)
            .flat_map(|row| (0..n_states).map(move |s2| transitions[(row, s2)]))
            .collect();
        for (row, p) in transitions.chunks(n_states).enumerate() {
            check_distribution("transitions", row, p)?;
        }
        Ok(Self {
            n_states,
            n_actions,
            transitions,
            rewards,
            gamma,
        })
    }

    /// Builds an MDP from closures `p(s, a, s')` and `r(s, a)`, validated as in [`Self::new`].
    pub fn from_fn(
        n_states: usize,
        n_actions: usize,
        mut p: impl FnMut(usize, usize, usize) -> f64,
        r: impl FnMut(usize, usize) -> f64,
        gamma: f64,
    ) -> Result<Self> {
        let transitions = Mat::from_fn(n_states * n_actions, n_states, |row, s2| {
            p(row / n_actions.max(1), row % n_actions.max(1), s2)
        });
        let rewards = Mat::from_fn(n_states, n_actions, r);
        Self::new(transitions.as_ref(), rewards.as_ref(), gamma)
    }

    /// The same states, actions, rewards and discount with other transitions: the learned model
    /// `M̂ = ⟨S, A, P̂, R, γ⟩` of sec:theory.
    pub fn with_transitions(&self, transitions: MatRef<'_, f64>) -> Result<Self> {
        Self::new(transitions, self.rewards_matrix().as_ref(), self.gamma)
    }

    /// Number of states `S`.
    pub fn n_states(&self) -> usize {
        self.n_states
    }

    /// Number of actions `A`.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// Discount factor `γ`.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }

    /// `P(· | s, a)` as a slice of length `S`. Panics if `s` or `a` is out of range.
    pub fn transition_row(&self, s: usize, a: usize) -> &[f64] {
        let start = (s * self.n_actions + a) * self.n_states;
        &self.transitions[start..start + self.n_states]
    }

    /// `R(s, a)`. Panics if `s` or `a` is out of range.
    pub fn reward(&self, s: usize, a: usize) -> f64 {
        self.rewards[s * self.n_actions + a]
    }

    /// `R_max = max |R(s, a)|`.
    pub fn r_max(&self) -> f64 {
        self.rewards.iter().fold(0.0, |m, r| m.max(r.abs()))
    }

    /// The transition matrix, `(S·A) × S`, as given to [`Self::new`].
    pub fn transitions_matrix(&self) -> Mat<f64> {
        Mat::from_fn(self.n_states * self.n_actions, self.n_states, |row, s2| {
            self.transitions[row * self.n_states + s2]
        })
    }

    /// The reward matrix, `S × A`.
    pub fn rewards_matrix(&self) -> Mat<f64> {
        Mat::from_fn(self.n_states, self.n_actions, |s, a| self.reward(s, a))
    }

    /// Errors unless `pi` has this MDP's numbers of states and actions.
    pub fn check_policy(&self, pi: &Policy) -> Result<()> {
        let expected = (self.n_states, self.n_actions);
        let found = (pi.n_states(), pi.n_actions());
        if expected == found {
            Ok(())
        } else {
            Err(TheoryError::Shape {
                what: "policy",
                expected,
                found,
            })
        }
    }

    fn check_state_vector(&self, what: &'static str, v: &[f64]) -> Result<()> {
        if v.len() != self.n_states {
            return Err(TheoryError::Shape {
                what,
                expected: (self.n_states, 1),
                found: (v.len(), 1),
            });
        }
        match v.iter().position(|x| !x.is_finite()) {
            Some(index) => Err(TheoryError::NonFinite { what, index }),
            None => Ok(()),
        }
    }

    /// Errors unless `rho0` is a probability vector over the states.
    pub fn check_initial(&self, rho0: &[f64]) -> Result<()> {
        self.check_state_vector("rho0", rho0)?;
        check_distribution("rho0", 0, rho0)
    }

    /// The state-to-state matrix `P_π(s, s') = Σ_a π(a|s) P(s'|s, a)`.
    pub fn policy_transitions(&self, pi: &Policy) -> Result<Mat<f64>> {
        self.check_policy(pi)?;
        Ok(self.p_pi(pi))
    }

    fn p_pi(&self, pi: &Policy) -> Mat<f64> {
        Mat::from_fn(self.n_states, self.n_states, |s, s2| {
            (0..self.n_actions)
                .map(|a| pi.prob(s, a) * self.transition_row(s, a)[s2])
                .sum()
        })
    }

    /// The expected one-step reward `R_π(s) = Σ_a π(a|s) R(s, a)`.
    pub fn policy_rewards(&self, pi: &Policy) -> Result<Vec<f64>> {
        self.check_policy(pi)?;
        Ok(self.r_pi(pi))
    }

    fn r_pi(&self, pi: &Policy) -> Vec<f64> {
        (0..self.n_states)
            .map(|s| {
                (0..self.n_actions)
                    .map(|a| pi.prob(s, a) * self.reward(s, a))
                    .sum()
            })
            .collect()
    }

    /// `I - γ P_π`.
    fn evaluation_system(&self, pi: &Policy) -> Mat<f64> {
        let p = self.p_pi(pi);
        Mat::from_fn(self.n_states, self.n_states, |s, s2| {
            let identity = if s == s2 { 1.0 } else { 0.0 };
            identity - self.gamma * p[(s, s2)]
        })
    }

    /// Exact `V^π = (I - γ P_π)^{-1} R_π` by an LU solve.
    pub fn value(&self, pi: &Policy) -> Result<Vec<f64>> {
        self.check_policy(pi)?;
        let r = self.r_pi(pi);
        let rhs = Col::from_fn(self.n_states, |s| r[s]);
        let v = self.evaluation_system(pi).partial_piv_lu().solve(&rhs);
        Ok((0..self.n_states).map(|s| v[s]).collect())
    }

    /// `V^π(ρ0) = Σ_s ρ0(s) V^π(s)`.
    pub fn value_at(&self, pi: &Policy, rho0: &[f64]) -> Result<f64> {
        self.check_initial(rho0)?;
        let v = self.value(pi)?;
        Ok(dot(rho0, &v))
    }

    /// `R(s, a) + γ Σ_s' P(s'|s, a) V(s')` for every pair, as an `S × A` matrix.
    pub fn backup(&self, v: &[f64]) -> Result<Mat<f64>> {
        self.check_state_vector("v", v)?;
        Ok(self.backup_unchecked(v))
    }

    fn backup_unchecked(&self, v: &[f64]) -> Mat<f64> {
        Mat::from_fn(self.n_states, self.n_actions, |s, a| {
            self.reward(s, a) + self.gamma * dot(self.transition_row(s, a), v)
        })
    }

    /// `Q^π(s, a) = R(s, a) + γ Σ_s' P(s'|s, a) V^π(s')`, as an `S × A` matrix.
    pub fn q_values(&self, pi: &Policy) -> Result<Mat<f64>> {
        let v = self.value(pi)?;
        Ok(self.backup_unchecked(&v))
    }

    /// The advantage `A^π(s, a) = Q^π(s, a) - V^π(s)`, as an `S × A` matrix.
    pub fn advantage(&self, pi: &Policy) -> Result<Mat<f64>> {
        let v = self.value(pi)?;
        let q = self.backup_unchecked(&v);
        Ok(Mat::from_fn(self.n_states, self.n_actions, |s, a| {
            q[(s, a)] - v[s]
        }))
    }

    /// The Bellman operator `(T^π V)(s) = Σ_a π(a|s) [R(s, a) + γ Σ_s' P(s'|s, a) V(s')]`.
    pub fn bellman_operator(&self, pi: &Policy, v: &[f64]) -> Result<Vec<f64>> {
        self.check_policy(pi)?;
        let q = self.backup(v)?;
        Ok((0..self.n_states)
            .map(|s| (0..self.n_actions).map(|a| pi.prob(s, a) * q[(s, a)]).sum())
            .collect())
    }

    /// The Bellman optimality operator `(T V)(s) = max_a [R(s, a) + γ Σ_s' P(s'|s, a) V(s')]`.
    pub fn bellman_optimality_operator(&self, v: &[f64]) -> Result<Vec<f64>> {
        let q = self.backup(v)?;
        Ok((0..self.n_states)
            .map(|s| {
                (0..self.n_actions)
                    .map(|a| q[(s, a)])
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .collect())
    }

    /// The discounted state occupancy `d^π(s) = (1 - γ) Σ_t γ^t P(s_t = s)` from `ρ0`, solving
    /// `(I - γ P_π)ᵀ d = (1 - γ) ρ0`.
    pub fn state_occupancy(&self, pi: &Policy, rho0: &[f64]) -> Result<Vec<f64>> {
        self.check_policy(pi)?;
        self.check_initial(rho0)?;
        let rhs = Col::from_fn(self.n_states, |s| (1.0 - self.gamma) * rho0[s]);
        let d = self
            .evaluation_system(pi)
            .partial_piv_lu()
            .solve_transpose(&rhs);
        // Clip rounding noise so that the result is a distribution.
        Ok((0..self.n_states).map(|s| d[s].max(0.0)).collect())
    }

    /// The discounted state-action occupancy of eq:occupancy,
    /// `ρ^π(s, a) = (1 - γ) Σ_t γ^t P(s_t = s, a_t = a) = d^π(s) π(a|s)`, as an `S × A` matrix
    /// that sums to one.
    pub fn occupancy(&self, pi: &Policy, rho0: &[f64]) -> Result<Mat<f64>> {
        let d = self.state_occupancy(pi, rho0)?;
        Ok(Mat::from_fn(self.n_states, self.n_actions, |s, a| {
            d[s] * pi.prob(s, a)
        }))
    }

    /// An optimal deterministic policy, by policy iteration with exact evaluation.
    ///
    /// The current action is kept unless another improves its Q-value by more than a relative
    /// 1e-12, so that rounding cannot make the iteration cycle; ties go to the lowest action.
    pub fn optimal_policy(&self) -> Result<Policy> {
        let mut actions = vec![0; self.n_states];
        for _ in 0..MAX_POLICY_ITERATIONS {
            let pi = Policy::deterministic(self.n_actions, &actions)?;
            let q = self.q_values(&pi)?;
            let mut changed = false;
            for (s, current) in actions.iter_mut().enumerate() {
                let (best, best_q) = (0..self.n_actions).map(|a| (a, q[(s, a)])).fold(
                    (0, f64::NEG_INFINITY),
                    |acc, x| if x.1 > acc.1 { x } else { acc },
                );
                let tol = 1e-12 * (1.0 + best_q.abs());
                if best_q > q[(s, *current)] + tol {
                    *current = best;
                    changed = true;
                }
            }
            if !changed {
                return Ok(pi);
            }
        }
        Err(TheoryError::NoConvergence(MAX_POLICY_ITERATIONS))
    }

    /// `V^*` of an optimal policy (see [`Self::optimal_policy`]).
    pub fn optimal_value(&self) -> Result<Vec<f64>> {
        self.value(&self.optimal_policy()?)
    }
}

/// A stationary stochastic policy `π(a | s)`, an `S × A` row-stochastic matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    n_states: usize,
    n_actions: usize,
    /// `π(a | s)` at `s·A + a`.
    probs: Vec<f64>,
}

impl Policy {
    /// Validates an `S × A` matrix of action probabilities (rows finite, non-negative, summing to
    /// one within 1e-9).
    pub fn new(probs: MatRef<'_, f64>) -> Result<Self> {
        let (n_states, n_actions) = (probs.nrows(), probs.ncols());
        if n_states == 0 || n_actions == 0 {
            return Err(TheoryError::Shape {
                what: "policy",
                expected: (n_states.max(1), n_actions.max(1)),
                found: (n_states, n_actions),
            });
        }
        let flat: Vec<f64> = (0..n_states)
            .flat_map(|s| (0..n_actions).map(move |a| probs[(s, a)]))
            .collect();
        for (row, p) in flat.chunks(n_actions).enumerate() {
            check_distribution("policy", row, p)?;
        }
        Ok(Self {
            n_states,
            n_actions,
            probs: flat,
        })
    }

    /// A policy from a closure `f(s, a) = π(a | s)`, validated as in [`Self::new`].
    pub fn from_fn(
        n_states: usize,
        n_actions: usize,
        f: impl FnMut(usize, usize) -> f64,
    ) -> Result<Self> {
        Self::new(Mat::from_fn(n_states, n_actions, f).as_ref())
    }

    /// The deterministic policy taking `actions[s]` in state `s`.
    pub fn deterministic(n_actions: usize, actions: &[usize]) -> Result<Self> {
        if let Some(&a) = actions.iter().find(|&&a| a >= n_actions) {
            return Err(TheoryError::InvalidParameter {
                what: "action",
                requirement: "below the number of actions",
                value: a as f64,
            });
        }
        Self::from_fn(actions.len(), n_actions, |s, a| {
            if actions[s] == a {
                1.0
            } else {
                0.0
            }
        })
    }

    /// The uniform policy.
    pub fn uniform(n_states: usize, n_actions: usize) -> Result<Self> {
        Self::from_fn(n_states, n_actions, |_, _| 1.0 / n_actions as f64)
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.n_states
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// `π(a | s)`. Panics if `s` or `a` is out of range.
    pub fn prob(&self, s: usize, a: usize) -> f64 {
        self.probs[s * self.n_actions + a]
    }

    /// `π(· | s)` as a slice of length `A`. Panics if `s` is out of range.
    pub fn action_probs(&self, s: usize) -> &[f64] {
        &self.probs[s * self.n_actions..(s + 1) * self.n_actions]
    }

    /// The most probable action in state `s` (lowest index on ties). Panics if `s` is out of range.
    pub fn greedy_action(&self, s: usize) -> usize {
        self.action_probs(s)
            .iter()
            .enumerate()
            .fold(
                (0, f64::NEG_INFINITY),
                |acc, (a, &p)| if p > acc.1 { (a, p) } else { acc },
            )
            .0
    }

    /// The probabilities as an `S × A` matrix.
    pub fn to_mat(&self) -> Mat<f64> {
        Mat::from_fn(self.n_states, self.n_actions, |s, a| self.prob(s, a))
    }
}

/// `Σ_i x_i y_i`.
pub(crate) fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| a * b).sum()
}

//! The value-gap statements of sec:theory, sec:phase_transition and sec:phase_analysis, each
//! evaluated exactly on a pair of tabular MDPs: the true `M` and the learned `M̂`, which share
//! states, actions, rewards and discount and differ in their transitions.
//!
//! The IPM throughout is the one of def:ipm over `{f : ||f||∞ <= 1}`, which for discrete rows is
//! `Σ_s' |P(s'|s,a) - P̂(s'|s,a)|` (see [`super::ipm_unit_ball`]).
//!
//! | statement | function | verdict |
//! |---|---|---|
//! | eq:pdl | [`performance_difference`] | identity, holds |
//! | simulation lemma | [`simulation_lemma`] | identity, holds |
//! | lem:bellman_ipm | [`bellman_ipm`] | holds |
//! | thm:pdl_gap as stated | [`pdl_gap_as_stated`] | holds, through its `(1-γ)^{-2}` term |
//! | introduction's occupancy-only reading | [`occupancy_only_claim`] | false in general |
//! | corrected regret bound | [`corrected_regret_bound`] | holds (proved from the simulation lemma) |
//! | eq:imagined_return_bound | [`imagined_return_bound`] | holds (tabular analogue) |
//! | eq:phase_threshold | [`phase_threshold`] | `(1-γ)²R/(2γ) ≈ 1.26e-6`, not `2.5e-5` |

use faer::Mat;

use super::mdp::dot;
use super::metrics::l1_unchecked;
use super::{Comparison, Policy, Result, TabularMdp, TheoryError};

/// Errors unless `m` and `m_hat` share states, actions, discount and rewards.
fn check_models(m: &TabularMdp, m_hat: &TabularMdp) -> Result<()> {
    if (m.n_states(), m.n_actions()) != (m_hat.n_states(), m_hat.n_actions()) {
        return Err(TheoryError::ModelMismatch("numbers of states and actions"));
    }
    if m.gamma() != m_hat.gamma() {
        return Err(TheoryError::ModelMismatch("discount factor"));
    }
    if m.rewards_matrix() != m_hat.rewards_matrix() {
        return Err(TheoryError::ModelMismatch("rewards"));
    }
    Ok(())
}

/// `IPM(P(·|s,a), P̂(·|s,a))` for every pair, as an `S × A` matrix.
fn ipm_table(m: &TabularMdp, m_hat: &TabularMdp) -> Mat<f64> {
    Mat::from_fn(m.n_states(), m.n_actions(), |s, a| {
        l1_unchecked(m.transition_row(s, a), m_hat.transition_row(s, a))
    })
}

/// `ε_ipm = max_{s,a} IPM(P(·|s,a), P̂(·|s,a))`, the smallest constant of asm:ipm.
pub fn max_ipm(m: &TabularMdp, m_hat: &TabularMdp) -> Result<f64> {
    check_models(m, m_hat)?;
    let table = ipm_table(m, m_hat);
    Ok((0..m.n_states())
        .flat_map(|s| (0..m.n_actions()).map(move |a| (s, a)))
        .fold(0.0, |acc, (s, a)| acc.max(table[(s, a)])))
}

/// `E_{(s,a)∼ρ}[IPM(P(·|s,a), P̂(·|s,a))]` for an `S × A` weight matrix `rho` (an occupancy).
pub fn expected_ipm(m: &TabularMdp, m_hat: &TabularMdp, rho: &Mat<f64>) -> Result<f64> {
    check_models(m, m_hat)?;
    let expected = (m.n_states(), m.n_actions());
    if (rho.nrows(), rho.ncols()) != expected {
        return Err(TheoryError::Shape {
            what: "rho",
            expected,
            found: (rho.nrows(), rho.ncols()),
        });
    }
    let table = ipm_table(m, m_hat);
    Ok((0..expected.0)
        .flat_map(|s| (0..expected.1).map(move |a| (s, a)))
        .map(|(s, a)| rho[(s, a)] * table[(s, a)])
        .sum())
}

/// eq:pdl, the performance difference lemma (an identity):
/// `V^π(ρ0) - V^π'(ρ0) = 1/(1-γ) · E_{(s,a)∼ρ^π}[A^π'(s,a)]`.
pub fn performance_difference(
    m: &TabularMdp,
    pi: &Policy,
    pi_prime: &Policy,
    rho0: &[f64],
) -> Result<Comparison> {
    let lhs = m.value_at(pi, rho0)? - m.value_at(pi_prime, rho0)?;
    let rho = m.occupancy(pi, rho0)?;
    let adv = m.advantage(pi_prime)?;
    let expected_adv: f64 = (0..m.n_states())
        .flat_map(|s| (0..m.n_actions()).map(move |a| (s, a)))
        .map(|(s, a)| rho[(s, a)] * adv[(s, a)])
        .sum();
    Ok(Comparison::equal(lhs, expected_adv / (1.0 - m.gamma())))
}

/// The simulation lemma (an identity):
/// `V^π_M̂(ρ0) - V^π_M(ρ0) = γ/(1-γ) · E_{(s,a)∼ρ^π_M}[Σ_s' (P̂ - P)(s'|s,a) V^π_M̂(s')]`.
pub fn simulation_lemma(
    m: &TabularMdp,
    m_hat: &TabularMdp,
    pi: &Policy,
    rho0: &[f64],
) -> Result<Comparison> {
    check_models(m, m_hat)?;
    let lhs = m_hat.value_at(pi, rho0)? - m.value_at(pi, rho0)?;
    let v_hat = m_hat.value(pi)?;
    let rho = m.occupancy(pi, rho0)?;
    let mut expected = 0.0;
    for s in 0..m.n_states() {
        for a in 0..m.n_actions() {
            let diff =
                dot(m_hat.transition_row(s, a), &v_hat) - dot(m.transition_row(s, a), &v_hat);
            expected += rho[(s, a)] * diff;
        }
    }
    let gamma = m.gamma();
    Ok(Comparison::equal(lhs, gamma / (1.0 - gamma) * expected))
}

/// lem:bellman_ipm: for `||V||∞ <= R_max/(1-γ)`,
/// `||T^π V - T̂^π V||∞ <= γ · R_max/(1-γ) · ε_ipm`.
///
/// Returns [`TheoryError::Premise`] if `V` lies outside the ball the lemma assumes.
pub fn bellman_ipm(
    m: &TabularMdp,
    m_hat: &TabularMdp,
    pi: &Policy,
    v: &[f64],
) -> Result<Comparison> {
    check_models(m, m_hat)?;
    let gamma = m.gamma();
    let radius = m.r_max() / (1.0 - gamma);
    let t = m.bellman_operator(pi, v)?;
    let t_hat = m_hat.bellman_operator(pi, v)?;
    if v.iter().any(|x| x.abs() > radius * (1.0 + 1e-12)) {
        return Err(TheoryError::Premise {
            statement: "lem:bellman_ipm",
            reason: "||V||∞ exceeds R_max/(1-γ)",
        });
    }
    let lhs = t
        .iter()
        .zip(&t_hat)
        .fold(0.0_f64, |acc, (a, b)| acc.max((a - b).abs()));
    Ok(Comparison::at_most(
        lhs,
        gamma * radius * max_ipm(m, m_hat)?,
    ))
}

/// The pieces every regret statement needs, computed once.
struct Regret {
    regret: f64,
    rho_star: Mat<f64>,
    rho_hat: Mat<f64>,
}

/// `π*_M`, `π*_M̂`, the regret `V^{π*_M}_M(ρ0) - V^{π*_M̂}_M(ρ0)` and both policies' true occupancies.
fn regret_parts(m: &TabularMdp, m_hat: &TabularMdp, rho0: &[f64]) -> Result<Regret> {
    check_models(m, m_hat)?;
    let pi_star = m.optimal_policy()?;
    let pi_hat = m_hat.optimal_policy()?;
    let regret = m.value_at(&pi_star, rho0)? - m.value_at(&pi_hat, rho0)?;
    Ok(Regret {
        regret,
        rho_star: m.occupancy(&pi_star, rho0)?,
        rho_hat: m.occupancy(&pi_hat, rho0)?,
    })
}

/// The regret `V^{π*_M}_M(ρ0) - V^{π*_M̂}_M(ρ0)` of acting in `M` with a policy optimal in `M̂`.
pub fn regret(m: &TabularMdp, m_hat: &TabularMdp, rho0: &[f64]) -> Result<f64> {
    Ok(regret_parts(m, m_hat, rho0)?.regret)
}

/// thm:pdl_gap exactly as stated (IPM over `||f||∞ <= 1`):
/// `regret <= 2γR_max/(1-γ)² · ε_ipm + 2/(1-γ) · E_{ρ^{π*_M̂}_M}[IPM]`.
///
/// Its first term still carries `(1-γ)^{-2}`, contrary to the introduction; the second lacks the
/// `R_max/(1-γ)` its proof produces. It holds because its first term alone dominates
/// [`corrected_regret_bound`].
pub fn pdl_gap_as_stated(m: &TabularMdp, m_hat: &TabularMdp, rho0: &[f64]) -> Result<Comparison> {
    let parts = regret_parts(m, m_hat, rho0)?;
    let gamma = m.gamma();
    let first = 2.0 * gamma * m.r_max() / (1.0 - gamma).powi(2) * max_ipm(m, m_hat)?;
    let second = 2.0 / (1.0 - gamma) * expected_ipm(m, m_hat, &parts.rho_hat)?;
    Ok(Comparison::at_most(parts.regret, first + second))
}

/// The introduction's "occupancy-only" reading of thm:pdl_gap, a bound without `(1-γ)^{-2}`:
/// `regret <= 2/(1-γ) · E_{ρ^{π*_M̂}_M}[IPM]`. **False in general**: the learned model can be wrong
/// only where `π*_M̂` never goes (the right side is then 0), and even with both occupancies it
/// misses a factor `R_max/(1-γ)`.
pub fn occupancy_only_claim(
    m: &TabularMdp,
    m_hat: &TabularMdp,
    rho0: &[f64],
) -> Result<Comparison> {
    let parts = regret_parts(m, m_hat, rho0)?;
    let rhs = 2.0 / (1.0 - m.gamma()) * expected_ipm(m, m_hat, &parts.rho_hat)?;
    Ok(Comparison::at_most(parts.regret, rhs))
}

/// The corrected regret bound, which provably holds:
/// `regret <= γR_max/(1-γ)² · (E_{ρ^{π*_M}_M}[IPM] + E_{ρ^{π*_M̂}_M}[IPM])`.
///
/// Proof: split the regret as in sec:proof_detail into (I) `V^{π*_M}_M - V^{π*_M}_M̂`, a term
/// `<= 0` by optimality of `π*_M̂` in `M̂`, and (II) `V^{π*_M̂}_M̂ - V^{π*_M̂}_M`; by the simulation
/// lemma each of (I), (II) is `γ/(1-γ) · E_{ρ^π_M}[(P̂ - P) V^π_M̂]`, and
/// `|(P̂ - P) V| <= IPM · ||V||∞ <= IPM · R_max/(1-γ)`.
pub fn corrected_regret_bound(
    m: &TabularMdp,
    m_hat: &TabularMdp,
    rho0: &[f64],
) -> Result<Comparison> {
    let parts = regret_parts(m, m_hat, rho0)?;
    let gamma = m.gamma();
    let mismatch =
        expected_ipm(m, m_hat, &parts.rho_star)? + expected_ipm(m, m_hat, &parts.rho_hat)?;
    let rhs = gamma * m.r_max() / (1.0 - gamma).powi(2) * mismatch;
    Ok(Comparison::at_most(parts.regret, rhs))
}

/// The slack of eq:imagined_return_bound, `2γ/(1-γ)² · ε`.
pub fn imagined_return_slack(gamma: f64, eps: f64) -> Result<f64> {
    if !(0.0..1.0).contains(&gamma) {
        return Err(TheoryError::InvalidDiscount(gamma));
    }
    if !(eps.is_finite() && eps >= 0.0) {
        return Err(TheoryError::InvalidParameter {
            what: "eps",
            requirement: "finite and non-negative",
            value: eps,
        });
    }
    Ok(2.0 * gamma / (1.0 - gamma).powi(2) * eps)
}

/// eq:imagined_return_bound in its tabular, infinite-horizon form:
/// `V^π_M(ρ0) - V^π_M̂(ρ0) <= R_max · 2γ/(1-γ)² · ε_ipm` (for an indicator reward `R_max = 1`, the
/// paper's form `R̂ >= R* - 2γ/(1-γ)² ε`). It follows from the simulation lemma with a factor 2 to
/// spare.
pub fn imagined_return_bound(
    m: &TabularMdp,
    m_hat: &TabularMdp,
    pi: &Policy,
    rho0: &[f64],
) -> Result<Comparison> {
    check_models(m, m_hat)?;
    let lhs = m.value_at(pi, rho0)? - m_hat.value_at(pi, rho0)?;
    let rhs = m.r_max() * imagined_return_slack(m.gamma(), max_ipm(m, m_hat)?)?;
    Ok(Comparison::at_most(lhs, rhs))
}

/// eq:phase_threshold, `ε* = (1-γ)² · R_thresh / (2γ)`: the drift at which the slack of
/// eq:imagined_return_bound equals `R_thresh`.
///
/// ```
/// let eps = girl_trust::theory::phase_threshold(0.995, 0.1)?;
/// assert!((eps - 1.256e-6).abs() < 1e-9); // the paper prints 2.5e-5
/// # Ok::<(), girl_trust::theory::TheoryError>(())
/// ```
pub fn phase_threshold(gamma: f64, r_thresh: f64) -> Result<f64> {
    if !(gamma > 0.0 && gamma < 1.0) {
        return Err(TheoryError::InvalidDiscount(gamma));
    }
    if !(r_thresh.is_finite() && r_thresh >= 0.0) {
        return Err(TheoryError::InvalidParameter {
            what: "r_thresh",
            requirement: "finite and non-negative",
            value: r_thresh,
        });
    }
    Ok((1.0 - gamma).powi(2) * r_thresh / (2.0 * gamma))
}

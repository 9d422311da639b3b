//! Checks each theory statement of the paper on seeded random instances and prints Markdown
//! tables: how often it held, the spread of `lhs/rhs`, and the worst counterexample.
//!
//! ```text
//! cargo run --release -p girl-trust --example theory_report [-- SAMPLES SEED]
//! ```
//!
//! The defaults (2000 samples, seed 0) produce the numbers quoted in `docs/theory.md`.

use faer::Mat;
use girl_trust::theory::{
    bellman_ipm, corrected_regret_bound, imagined_return_bound, imagined_return_slack,
    occupancy_only_claim, pdl_gap_as_stated, performance_difference, phase_threshold,
    simulation_lemma, surrogate_as_stated, surrogate_pinsker, surrogate_talagrand, Comparison,
    DiagGaussian, Policy, Relation, TabularMdp,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type AnyResult<T> = Result<T, Box<dyn std::error::Error>>;

/// Tolerance of `Comparison::holds` (relative to `max(1, |lhs|, |rhs|)`).
const TOL: f64 = 1e-8;

// ---------------------------------------------------------------- sampling ----

/// A random probability vector; cubing the uniforms skews it towards sparse rows.
fn random_row(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    let w: Vec<f64> = (0..n).map(|_| rng.random::<f64>().powi(3) + 1e-6).collect();
    let total: f64 = w.iter().sum();
    w.into_iter().map(|x| x / total).collect()
}

/// The two families of random MDPs the report samples.
#[derive(Clone, Copy)]
enum Family {
    /// Dense rewards in [-1, 1], γ ∈ [0.5, 0.99], every row of the model perturbed.
    Dense,
    /// A rewarding goal state (reward 1), small action rewards in [0, 0.5] elsewhere,
    /// γ ∈ [0.9, 0.999], and each row of the model perturbed with probability 1/2, so that the
    /// model can be wrong where the policy it prefers does not go.
    SparseGoal,
}

/// One random instance: a true MDP, a learned model `P̂ = (1-λ)P + λQ`, `ρ0`, two policies and a
/// value vector inside the ball of lem:bellman_ipm.
struct MdpCase {
    m: TabularMdp,
    m_hat: TabularMdp,
    rho0: Vec<f64>,
    pi: Policy,
    pi_prime: Policy,
    v: Vec<f64>,
    lambda: f64,
}

fn random_mdp_case(rng: &mut ChaCha8Rng, family: Family) -> AnyResult<MdpCase> {
    let (s, a) = (rng.random_range(2..=6), rng.random_range(2..=4));
    let gamma = match family {
        Family::Dense => rng.random_range(0.5..=0.99),
        Family::SparseGoal => rng.random_range(0.9..=0.999),
    };
    let lambda = rng.random_range(0.0..0.5);
    let p: Vec<Vec<f64>> = (0..s * a).map(|_| random_row(rng, s)).collect();
    let q: Vec<Vec<f64>> = (0..s * a).map(|_| random_row(rng, s)).collect();
    let (r, perturbed): (Vec<f64>, Vec<bool>) = match family {
        Family::Dense => (
            (0..s * a).map(|_| rng.random_range(-1.0..=1.0)).collect(),
            vec![true; s * a],
        ),
        Family::SparseGoal => (
            (0..s * a)
                .map(|i| {
                    if i / a == s - 1 {
                        1.0
                    } else {
                        rng.random_range(0.0..=0.5)
                    }
                })
                .collect(),
            (0..s * a).map(|_| rng.random_bool(0.5)).collect(),
        ),
    };
    let m = TabularMdp::from_fn(
        s,
        a,
        |si, ai, s2| p[si * a + ai][s2],
        |si, ai| r[si * a + ai],
        gamma,
    )?;
    let p_hat = Mat::from_fn(s * a, s, |row, s2| {
        let l = if perturbed[row] { lambda } else { 0.0 };
        (1.0 - l) * p[row][s2] + l * q[row][s2]
    });
    let m_hat = m.with_transitions(p_hat.as_ref())?;
    let policy = |rng: &mut ChaCha8Rng| {
        let probs: Vec<Vec<f64>> = (0..s).map(|_| random_row(rng, a)).collect();
        Policy::from_fn(s, a, |si, ai| probs[si][ai])
    };
    let (pi, pi_prime) = (policy(rng)?, policy(rng)?);
    let radius = m.r_max() / (1.0 - gamma);
    let v = (0..s)
        .map(|_| radius * rng.random_range(-1.0..=1.0))
        .collect();
    let rho0 = random_row(rng, s);
    Ok(MdpCase {
        m,
        m_hat,
        rho0,
        pi,
        pi_prime,
        v,
        lambda,
    })
}

/// `K` Gaussian pairs `(P(·|s,a), P̂(·|s,a))` with weights `ρ`. With `shared` every Gaussian is
/// isotropic with one variance σ², as prop:surrogate assumes; otherwise pairs are 1-D with
/// unequal variances or d-dimensional with a shared diagonal covariance (where TV has a closed
/// form), plus arbitrary diagonal pairs when `any_cov`.
struct GaussianCase {
    weights: Vec<f64>,
    pairs: Vec<(DiagGaussian, DiagGaussian)>,
    sigma: f64,
}

fn log_uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + rng.random::<f64>() * (hi.ln() - lo.ln())).exp()
}

fn random_gaussian_case(
    rng: &mut ChaCha8Rng,
    shared: bool,
    any_cov: bool,
) -> AnyResult<GaussianCase> {
    let k = rng.random_range(1..=5);
    let dim = rng.random_range(1..=4);
    let sigma = log_uniform(rng, 0.05, 5.0);
    let mut pairs = Vec::with_capacity(k);
    for _ in 0..k {
        let mean = |rng: &mut ChaCha8Rng| {
            (0..dim)
                .map(|_| rng.random_range(-1.0..=1.0))
                .collect::<Vec<f64>>()
        };
        let var = |rng: &mut ChaCha8Rng| {
            (0..dim)
                .map(|_| log_uniform(rng, 0.05, 5.0).powi(2))
                .collect::<Vec<f64>>()
        };
        let pair = if shared {
            (
                DiagGaussian::isotropic(mean(rng), sigma * sigma)?,
                DiagGaussian::isotropic(mean(rng), sigma * sigma)?,
            )
        } else if any_cov || dim == 1 {
            (
                DiagGaussian::new(mean(rng), var(rng))?,
                DiagGaussian::new(mean(rng), var(rng))?,
            )
        } else {
            let v = var(rng);
            (
                DiagGaussian::new(mean(rng), v.clone())?,
                DiagGaussian::new(mean(rng), v)?,
            )
        };
        pairs.push(pair);
    }
    Ok(GaussianCase {
        weights: random_row(rng, k),
        pairs,
        sigma,
    })
}

// ---------------------------------------------------------------- reporting ----

/// The results of one statement over all samples, with a description of the worst one.
struct Tally {
    name: &'static str,
    results: Vec<Comparison>,
    worst: Option<(f64, String)>,
}

impl Tally {
    fn new(name: &'static str) -> Self {
        Self {
            name,
            results: Vec::new(),
            worst: None,
        }
    }

    /// Records one result; `describe` is called only for a new worst violation.
    fn push(&mut self, c: Comparison, describe: impl FnOnce() -> String) {
        if !c.holds(TOL) {
            let badness = match c.relation {
                Relation::Equal => c.relative_error(),
                Relation::AtMost => c.gap() / c.rhs.abs().max(1e-300),
            };
            if self.worst.as_ref().is_none_or(|(b, _)| badness > *b) {
                self.worst = Some((badness, describe()));
            }
        }
        self.results.push(c);
    }

    fn row(&self) -> String {
        let n = self.results.len();
        let held = self.results.iter().filter(|c| c.holds(TOL)).count();
        let mut t: Vec<f64> = self
            .results
            .iter()
            .map(Comparison::tightness)
            .filter(|x| x.is_finite())
            .collect();
        t.sort_by(f64::total_cmp);
        let stat = |q: f64| {
            t.get(((t.len().max(1) - 1) as f64 * q).round() as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        let max_rel = self
            .results
            .iter()
            .map(Comparison::relative_error)
            .fold(0.0, f64::max);
        let relation = match self.results.first().map(|c| c.relation) {
            Some(Relation::Equal) => format!("= (max rel. err {max_rel:.1e})"),
            _ => "≤".to_string(),
        };
        let worst = self
            .worst
            .as_ref()
            .map_or("none".to_string(), |(_, d)| d.clone());
        format!(
            "| {} | {relation} | {held}/{n} ({:.2}%) | {:.3e} | {:.3e} | {:.3e} | {worst} |",
            self.name,
            100.0 * held as f64 / n.max(1) as f64,
            stat(0.0),
            stat(0.5),
            stat(1.0),
        )
    }
}

fn print_table(title: &str, tallies: &[Tally]) {
    println!("### {title}\n");
    println!("| statement | relation | held | min lhs/rhs | median | max | worst counterexample |");
    println!("|---|---|---|---|---|---|---|");
    for t in tallies {
        println!("{}", t.row());
    }
    println!();
}

/// Samples `samples` MDP pairs of `family` and prints one table, plus the violations of the
/// occupancy-only reading by discount.
fn mdp_report(rng: &mut ChaCha8Rng, samples: usize, family: Family, title: &str) -> AnyResult<()> {
    let mut pdl = Tally::new("eq:pdl");
    let mut sim = Tally::new("simulation lemma");
    let mut bell = Tally::new("lem:bellman_ipm");
    let mut stated = Tally::new("thm:pdl_gap as stated");
    let mut occ = Tally::new("occupancy-only reading (introduction)");
    let mut corrected = Tally::new("corrected regret bound");
    let mut imagined = Tally::new("eq:imagined_return_bound (tabular)");
    let buckets = [(0.5, 0.9), (0.9, 0.99), (0.99, 1.0)];
    let mut by_gamma = [(0usize, 0usize, 0usize); 3];
    for _ in 0..samples {
        let c = random_mdp_case(rng, family)?;
        let shape = || {
            format!(
                "S={} A={} γ={:.3} λ={:.3}",
                c.m.n_states(),
                c.m.n_actions(),
                c.m.gamma(),
                c.lambda
            )
        };
        let with_sides =
            |r: Comparison| move || format!("{} (lhs {:.3e}, rhs {:.3e})", shape(), r.lhs, r.rhs);
        let r = performance_difference(&c.m, &c.pi, &c.pi_prime, &c.rho0)?;
        pdl.push(r, with_sides(r));
        let r = simulation_lemma(&c.m, &c.m_hat, &c.pi, &c.rho0)?;
        sim.push(r, with_sides(r));
        let r = bellman_ipm(&c.m, &c.m_hat, &c.pi, &c.v)?;
        bell.push(r, with_sides(r));
        let r = pdl_gap_as_stated(&c.m, &c.m_hat, &c.rho0)?;
        stated.push(r, with_sides(r));
        let r = occupancy_only_claim(&c.m, &c.m_hat, &c.rho0)?;
        occ.push(r, with_sides(r));
        if let Some(i) = buckets
            .iter()
            .position(|(lo, hi)| (*lo..*hi).contains(&c.m.gamma()))
        {
            by_gamma[i].0 += 1;
            by_gamma[i].1 += usize::from(r.lhs > 1e-9);
            by_gamma[i].2 += usize::from(!r.holds(TOL));
        }
        let r = corrected_regret_bound(&c.m, &c.m_hat, &c.rho0)?;
        corrected.push(r, with_sides(r));
        let r = imagined_return_bound(&c.m, &c.m_hat, &c.pi, &c.rho0)?;
        imagined.push(r, with_sides(r));
    }
    print_table(title, &[pdl, sim, bell, stated, occ, corrected, imagined]);
    println!("Occupancy-only reading by discount (regret > 0: the model's optimal policy is suboptimal):\n");
    println!("| γ range | samples | regret > 0 | violated |");
    println!("|---|---|---|---|");
    for ((lo, hi), (n, positive, bad)) in buckets.iter().zip(by_gamma) {
        if n > 0 {
            println!(
                "| [{lo}, {hi}) | {n} | {positive} | {bad} ({:.2}%) |",
                100.0 * bad as f64 / n as f64
            );
        }
    }
    println!();
    Ok(())
}

// ---------------------------------------------------------------- main ----

fn main() -> AnyResult<()> {
    let args: Vec<String> = std::env::args().collect();
    let samples: usize = args.get(1).map_or(Ok(2000), |s| s.parse())?;
    let seed: u64 = args.get(2).map_or(Ok(0), |s| s.parse())?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    println!("## Theory report ({samples} samples per table, seed {seed}, tolerance {TOL:e})\n");

    mdp_report(
        &mut rng,
        samples,
        Family::Dense,
        "Dense MDPs (S ∈ 2..=6, A ∈ 2..=4, γ ∈ [0.5, 0.99], R ∈ [-1, 1], P̂ = (1-λ)P + λQ, λ ∈ [0, 0.5))",
    )?;
    mdp_report(
        &mut rng,
        samples,
        Family::SparseGoal,
        "Goal MDPs (goal reward 1, other rewards in [0, 0.5], γ ∈ [0.9, 0.999], each row of P̂ perturbed w.p. 1/2)",
    )?;

    // Gaussians.
    let mut as_stated = Tally::new("prop:surrogate as stated, E[2TV] ≤ sqrt(σ²/2)·sqrt(E[KL])");
    let mut pinsker_shared = Tally::new("Pinsker, same pairs: E[2TV] ≤ sqrt(2·E[KL])");
    let mut pinsker_general = Tally::new("Pinsker, unequal variances (1-D) / shared diag cov");
    let mut talagrand = Tally::new("Talagrand: E[W2] ≤ sqrt(2σ²_max·E[KL])");
    for _ in 0..samples {
        let g = random_gaussian_case(&mut rng, true, false)?;
        let describe = |r: Comparison| {
            let shift = g.pairs.iter().map(|(p, q)| {
                p.mean()
                    .iter()
                    .zip(q.mean())
                    .map(|(a, b)| (a - b).powi(2))
                    .sum::<f64>()
                    .sqrt()
            });
            let shift = shift.fold(0.0, f64::max);
            let (k, d) = (g.pairs.len(), g.pairs[0].0.dim());
            move || {
                format!(
                    "σ={:.3}, max ‖Δμ‖={shift:.3}, K={k}, d={d} (lhs/rhs {:.2})",
                    g.sigma,
                    r.tightness()
                )
            }
        };
        let r = surrogate_as_stated(&g.weights, &g.pairs)?;
        as_stated.push(r, describe(r));
        let r = surrogate_pinsker(&g.weights, &g.pairs)?;
        pinsker_shared.push(r, describe(r));
        let g = random_gaussian_case(&mut rng, false, false)?;
        let r = surrogate_pinsker(&g.weights, &g.pairs)?;
        pinsker_general.push(r, || format!("lhs {:.3e}, rhs {:.3e}", r.lhs, r.rhs));
        let g = random_gaussian_case(&mut rng, false, true)?;
        let r = surrogate_talagrand(&g.weights, &g.pairs)?;
        talagrand.push(r, || format!("lhs {:.3e}, rhs {:.3e}", r.lhs, r.rhs));
    }
    print_table(
        "Gaussian transitions (K ∈ 1..=5 weighted pairs, d ∈ 1..=4, means in [-1, 1], σ log-uniform in [0.05, 5])",
        &[as_stated, pinsker_shared, pinsker_general, talagrand],
    );

    // eq:phase_threshold.
    let eps = phase_threshold(0.995, 0.1)?;
    println!("### eq:phase_threshold (γ = 0.995, R_thresh = 0.1)\n");
    println!("| quantity | value |");
    println!("|---|---|");
    println!("| (1-γ)²·R/(2γ) | {eps:.4e} |");
    println!(
        "| slack 2γ/(1-γ)²·ε at that ε | {:.4} |",
        imagined_return_slack(0.995, eps)?
    );
    println!("| paper's ε* | 2.5e-5 = (1-γ)² |");
    println!(
        "| slack at the paper's ε* | {:.4} |",
        imagined_return_slack(0.995, 2.5e-5)?
    );
    Ok(())
}

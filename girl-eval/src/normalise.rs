//! Score normalisation `r̃ = (r − r_rand) / (r_ref − r_rand)` (sec:stats) and the table of
//! random and reference scores for the paper's tasks, with where each number comes from.
//!
//! The paper says "18 tasks" but names 21: the five diagnostic DMC tasks and three distractor
//! variants of tab:tasks, three Adroit tasks (sec:adroit) and ten Meta-World tasks
//! (sec:metaworld). The table covers all 21. Task names are matched case-insensitively with
//! `_` and spaces read as `-`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::{EvalError, Result};
use crate::scores::{ScoreMatrix, ScoreSet};

/// Random and reference scores of one task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskReference {
    /// The suite (`dmc`, `adroit`, `metaworld`).
    pub suite: String,
    /// r_rand: the random policy's mean return, or the stated substitute.
    pub random: f64,
    /// r_expert: the reference ("human or oracle") return.
    pub reference: f64,
    /// Where `random` comes from, or that no published value exists.
    pub random_source: String,
    /// Where `reference` comes from.
    pub reference_source: String,
}

/// A table of [`TaskReference`]s by canonical task name.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NormalisationTable {
    /// Entries by canonical name (lower case, `-` separated).
    pub tasks: BTreeMap<String, TaskReference>,
}

const DMC_RANDOM: &str = "none published for these tasks; 0 is used, the lower bound of the \
    return (rewards in [0, 1] per step), as rliable's DMC normalisation score/1000 assumes";
const DMC_REFERENCE: &str = "1000, the maximum return: per-step rewards in [0, 1] over 1000-step \
    episodes (Tassa et al. 2018, arXiv:1801.00690, sec. 2); rliable normalises DMC by 1000";
const DOG_REFERENCE: &str = "1000, the maximum return: dog tasks use the same [0, 1] per-step \
    rewards over 1000 steps (Tassa et al. 2020, arXiv:2006.12983)";
const DISTRACTOR_NOTE: &str = " Distractor variants change only the pixels, so they share the \
    clean task's reward scale.";
const D4RL: &str = "D4RL (Fu et al. 2020, arXiv:2004.07219), d4rl/infos.py";
const MW_RANDOM: &str = "none published per task; 0 is used, the lower bound of the success rate";
const MW_REFERENCE: &str =
    "1, success on every evaluation episode (the MT10 success-rate protocol, \
    Yu et al. 2020, arXiv:1910.10897)";

/// The canonical form of a task name: lower case, `_` and spaces as `-`.
pub fn canonical_task(name: &str) -> String {
    name.trim().to_lowercase().replace(['_', ' '], "-")
}

impl NormalisationTable {
    /// An empty table.
    pub fn new() -> Self {
        Self::default()
    }

    /// The paper's tasks.
    ///
    /// * DMC (8): `cheetah-run`, `humanoid-walk`, `dog-run`, `acrobot-sparse`
    ///   (swingup_sparse), `finger-turn-hard`, and `cheetah-run-d`, `humanoid-walk-d`,
    ///   `dog-run-d`: random 0 (no published random-policy table; the return's lower bound),
    ///   reference 1000 (the maximum return).
    /// * Adroit (3): `door`, `hammer`, `pen`: D4RL's `REF_MIN_SCORE` (random policy) and
    ///   `REF_MAX_SCORE` (expert policy) for the `-v0` environments; they hold for those
    ///   environments' episode lengths and reward code, so re-measure for other versions.
    /// * Meta-World (10, the paper's list): success rates, random 0 (none published), reference 1.
    pub fn paper() -> Self {
        let mut t = Self::new();
        let dmc = |reference_source: &str, distractor: bool| TaskReference {
            suite: "dmc".into(),
            random: 0.0,
            reference: 1000.0,
            random_source: DMC_RANDOM.into(),
            reference_source: if distractor {
                format!("{reference_source}.{DISTRACTOR_NOTE}")
            } else {
                reference_source.into()
            },
        };
        for name in [
            "cheetah-run",
            "humanoid-walk",
            "acrobot-sparse",
            "finger-turn-hard",
        ] {
            t.insert(name, dmc(DMC_REFERENCE, false));
        }
        t.insert("dog-run", dmc(DOG_REFERENCE, false));
        t.insert("cheetah-run-d", dmc(DMC_REFERENCE, true));
        t.insert("humanoid-walk-d", dmc(DMC_REFERENCE, true));
        t.insert("dog-run-d", dmc(DOG_REFERENCE, true));
        for (name, random, reference) in [
            ("door", -56.512833, 2880.5693087298737),
            ("hammer", -274.856578, 12794.134825156867),
            ("pen", 96.262799, 3076.8331017826877),
        ] {
            t.insert(
                name,
                TaskReference {
                    suite: "adroit".into(),
                    random,
                    reference,
                    random_source: format!(
                        "{D4RL}: REF_MIN_SCORE['{name}-human-v0'], a random policy"
                    ),
                    reference_source: format!(
                        "{D4RL}: REF_MAX_SCORE['{name}-human-v0'], an expert (DAPG) policy"
                    ),
                },
            );
        }
        for name in [
            "reach",
            "push",
            "pick-place",
            "door-open",
            "drawer-close",
            "button-press",
            "peg-insert",
            "window-open",
            "sweep",
            "assembly",
        ] {
            t.insert(
                name,
                TaskReference {
                    suite: "metaworld".into(),
                    random: 0.0,
                    reference: 1.0,
                    random_source: MW_RANDOM.into(),
                    reference_source: MW_REFERENCE.into(),
                },
            );
        }
        t
    }

    /// Adds or replaces a task (the name is canonicalised).
    pub fn insert(&mut self, task: &str, reference: TaskReference) {
        self.tasks.insert(canonical_task(task), reference);
    }

    /// The entry of `task`.
    ///
    /// # Errors
    /// [`EvalError::UnknownTask`].
    pub fn get(&self, task: &str) -> Result<&TaskReference> {
        self.tasks
            .get(&canonical_task(task))
            .ok_or_else(|| EvalError::UnknownTask(task.to_string()))
    }

    /// `(r − r_rand) / (r_ref − r_rand)` for `task`.
    ///
    /// ```
    /// use girl_eval::normalise::NormalisationTable;
    /// let t = NormalisationTable::paper();
    /// assert_eq!(t.normalise("Cheetah_Run", 810.0).unwrap(), 0.81);
    /// assert!(t.normalise("pong", 1.0).is_err());
    /// ```
    ///
    /// # Errors
    /// [`EvalError::UnknownTask`]; [`EvalError::InvalidParameter`] when r_ref = r_rand.
    pub fn normalise(&self, task: &str, score: f64) -> Result<f64> {
        let r = self.get(task)?;
        let span = r.reference - r.random;
        if span == 0.0 || !span.is_finite() {
            return Err(EvalError::InvalidParameter(format!(
                "task `{task}`: reference and random scores give a span of {span}"
            )));
        }
        Ok((score - r.random) / span)
    }

    /// Normalises every score of a matrix.
    ///
    /// # Errors
    /// As [`NormalisationTable::normalise`].
    pub fn normalise_matrix(&self, scores: &ScoreMatrix) -> Result<ScoreMatrix> {
        scores.try_map(|task, v| self.normalise(task, v))
    }

    /// Normalises every method of a set.
    ///
    /// # Errors
    /// As [`NormalisationTable::normalise`], naming the method.
    pub fn normalise_set(&self, set: &ScoreSet) -> Result<ScoreSet> {
        set.try_map(|_, m| self.normalise_matrix(m))
    }

    /// The table as Markdown (task, suite, r_rand, r_ref, sources).
    pub fn to_markdown(&self) -> String {
        let mut s = String::from("| task | suite | r_rand | r_ref | source of r_rand | source of r_ref |\n|---|---|---|---|---|---|\n");
        for (name, r) in &self.tasks {
            s.push_str(&format!(
                "| {name} | {} | {} | {} | {} | {} |\n",
                r.suite, r.random, r.reference, r.random_source, r.reference_source
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_table_has_the_21_named_tasks() {
        let t = NormalisationTable::paper();
        assert_eq!(t.tasks.len(), 21);
        assert_eq!(t.tasks.values().filter(|r| r.suite == "dmc").count(), 8);
        assert_eq!(t.tasks.values().filter(|r| r.suite == "adroit").count(), 3);
        assert_eq!(
            t.tasks.values().filter(|r| r.suite == "metaworld").count(),
            10
        );
        let door = t.normalise("door", 2880.5693087298737).unwrap();
        assert!((door - 1.0).abs() < 1e-12);
        assert_eq!(t.normalise("door", -56.512833).unwrap(), 0.0);
    }
}

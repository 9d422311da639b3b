//! Score matrices (runs × tasks for one method) and score sets (several methods), with the
//! `SCORES.json` format of the CLI.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use crate::error::{EvalError, Result};

/// The scores of one method: `num_runs` runs on each of `num_tasks` tasks.
///
/// This is rliable's `(num_runs × num_tasks)` score matrix. It is stored task by task (the
/// runs of one task are contiguous), which is what the stratified bootstrap resamples. Every
/// score is finite, every task has at least one run, and all tasks have the same number of
/// runs (rliable's matrix cannot hold anything else; different methods may have different
/// run counts).
///
/// ```
/// use girl_eval::ScoreMatrix;
/// let m = ScoreMatrix::new([("cheetah", vec![0.1, 0.5]), ("walker", vec![0.9, 0.3])]).unwrap();
/// assert_eq!((m.num_runs(), m.num_tasks()), (2, 2));
/// assert_eq!(m.task(1), &[0.9, 0.3]);
/// assert_eq!(m.get(0, 1), 0.9);
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct ScoreMatrix {
    tasks: Vec<String>,
    runs: usize,
    /// `data[t * runs + r]` is run `r` of task `t`.
    data: Vec<f64>,
}

impl ScoreMatrix {
    /// Builds a matrix from `(task name, scores of its runs)` pairs, in the order given.
    ///
    /// # Errors
    /// [`EvalError::NoTasks`] for no tasks, [`EvalError::EmptyTask`] for a task without runs,
    /// [`EvalError::NonFinite`] for a NaN or infinite score, [`EvalError::RaggedRuns`] when the
    /// tasks have different run counts, [`EvalError::InvalidParameter`] for a repeated task.
    pub fn new<I, S>(tasks: I) -> Result<Self>
    where
        I: IntoIterator<Item = (S, Vec<f64>)>,
        S: Into<String>,
    {
        let mut names: Vec<String> = Vec::new();
        let mut data = Vec::new();
        let mut runs = 0;
        for (name, scores) in tasks {
            let name = name.into();
            if scores.is_empty() {
                return Err(EvalError::EmptyTask { task: name });
            }
            if let Some((run, &value)) = scores.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(EvalError::NonFinite {
                    task: name,
                    run,
                    value,
                });
            }
            if names.is_empty() {
                runs = scores.len();
            } else if scores.len() != runs {
                return Err(EvalError::RaggedRuns {
                    first_task: names[0].clone(),
                    expected: runs,
                    task: name,
                    found: scores.len(),
                });
            }
            if names.contains(&name) {
                return Err(EvalError::InvalidParameter(format!(
                    "task `{name}` appears twice"
                )));
            }
            names.push(name);
            data.extend_from_slice(&scores);
        }
        if names.is_empty() {
            return Err(EvalError::NoTasks {
                method: String::new(),
            });
        }
        Ok(Self {
            tasks: names,
            runs,
            data,
        })
    }

    /// Builds a matrix from rliable's layout: `rows[run][task]`. Tasks are named `task_0`, …
    ///
    /// # Errors
    /// As [`ScoreMatrix::new`]; rows of different lengths give [`EvalError::InvalidParameter`].
    pub fn from_rows(rows: &[Vec<f64>]) -> Result<Self> {
        let num_tasks = rows.first().map_or(0, Vec::len);
        if rows.iter().any(|r| r.len() != num_tasks) {
            return Err(EvalError::InvalidParameter(
                "rows of a runs × tasks matrix differ in length".into(),
            ));
        }
        Self::new(
            (0..num_tasks).map(|t| (format!("task_{t}"), rows.iter().map(|r| r[t]).collect())),
        )
    }

    /// Builds a matrix without checks; the caller keeps the invariants.
    pub(crate) fn from_parts(tasks: Vec<String>, runs: usize, data: Vec<f64>) -> Self {
        debug_assert_eq!(tasks.len() * runs, data.len());
        Self { tasks, runs, data }
    }

    /// Number of runs (seeds) per task.
    pub fn num_runs(&self) -> usize {
        self.runs
    }

    /// Number of tasks.
    pub fn num_tasks(&self) -> usize {
        self.tasks.len()
    }

    /// Task names, in column order.
    pub fn task_names(&self) -> &[String] {
        &self.tasks
    }

    /// The scores of all runs of task `t`.
    pub fn task(&self, t: usize) -> &[f64] {
        &self.data[t * self.runs..(t + 1) * self.runs]
    }

    /// The score of run `run` on task `task` (rliable's `scores[run][task]`).
    pub fn get(&self, run: usize, task: usize) -> f64 {
        self.data[task * self.runs + run]
    }

    /// All scores, task by task.
    pub fn values(&self) -> &[f64] {
        &self.data
    }

    pub(crate) fn values_mut(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// The mean score of each task over its runs.
    pub fn task_means(&self) -> Vec<f64> {
        (0..self.num_tasks())
            .map(|t| crate::metrics::mean_of(self.task(t)))
            .collect()
    }

    /// This matrix without run `run` on every task (the jackknife's leave-one-out sample,
    /// arch's `_loo_jackknife`, which drops row `run` of the runs × tasks matrix).
    pub fn without_run(&self, run: usize) -> ScoreMatrix {
        assert!(run < self.runs, "run {run} out of range");
        let mut data = Vec::with_capacity(self.data.len() - self.num_tasks());
        for t in 0..self.num_tasks() {
            let col = self.task(t);
            data.extend_from_slice(&col[..run]);
            data.extend_from_slice(&col[run + 1..]);
        }
        ScoreMatrix::from_parts(self.tasks.clone(), self.runs - 1, data)
    }

    /// Applies `f(task name, score)` to every score.
    ///
    /// # Errors
    /// Whatever `f` returns, or [`EvalError::NonFinite`] when it yields a non-finite score.
    pub fn try_map(&self, mut f: impl FnMut(&str, f64) -> Result<f64>) -> Result<ScoreMatrix> {
        let mut data = Vec::with_capacity(self.data.len());
        for (t, name) in self.tasks.iter().enumerate() {
            for (run, &v) in self.task(t).iter().enumerate() {
                let value = f(name, v)?;
                if !value.is_finite() {
                    return Err(EvalError::NonFinite {
                        task: name.clone(),
                        run,
                        value,
                    });
                }
                data.push(value);
            }
        }
        Ok(ScoreMatrix::from_parts(self.tasks.clone(), self.runs, data))
    }

    /// Checks that `other` has the same tasks in the same order.
    ///
    /// # Errors
    /// [`EvalError::TaskMismatch`] naming the difference.
    pub fn check_same_tasks(&self, other: &ScoreMatrix) -> Result<()> {
        if self.tasks == other.tasks {
            return Ok(());
        }
        let only_x: Vec<_> = self
            .tasks
            .iter()
            .filter(|t| !other.tasks.contains(t))
            .collect();
        let only_y: Vec<_> = other
            .tasks
            .iter()
            .filter(|t| !self.tasks.contains(t))
            .collect();
        Err(EvalError::TaskMismatch {
            detail: format!("only in the first: {only_x:?}; only in the second: {only_y:?}"),
        })
    }
}

/// Several methods' score matrices, by method name (sorted by name).
///
/// Its JSON form is the CLI's `SCORES.json`:
/// `{"METHOD": {"TASK": [score of run 1, run 2, ...], ...}, ...}`. Tasks are sorted by name
/// within each method.
///
/// ```
/// use girl_eval::ScoreSet;
/// let set = ScoreSet::from_json_str(r#"{"girl": {"a": [1, 2], "b": [3, 4]}}"#).unwrap();
/// assert_eq!(set.get("girl").unwrap().task(1), &[3.0, 4.0]);
/// assert!(set.get("dreamer").is_err());
/// assert!(ScoreSet::from_json_str(r#"{"girl": {"a": [1, NaN]}}"#).is_err());
/// ```
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ScoreSet {
    methods: BTreeMap<String, ScoreMatrix>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum RawScore {
    Num(f64),
    Text(String),
    Null(()),
}

/// A JSON object read in order, with a duplicate key an error (serde's maps keep the last
/// value silently, which would drop a method's or a task's scores without a word).
struct Unique<V>(Vec<(String, V)>);

impl<'de, V: Deserialize<'de>> Deserialize<'de> for Unique<V> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visit<V>(std::marker::PhantomData<V>);
        impl<'de, V: Deserialize<'de>> serde::de::Visitor<'de> for Visit<V> {
            type Value = Unique<V>;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<Unique<V>, A::Error> {
                let mut out: Vec<(String, V)> = Vec::new();
                let mut seen = std::collections::BTreeSet::new();
                while let Some((k, v)) = map.next_entry::<String, V>()? {
                    if !seen.insert(k.clone()) {
                        return Err(serde::de::Error::custom(format!(
                            "duplicate key `{k}` (each method and each task may appear once)"
                        )));
                    }
                    out.push((k, v));
                }
                Ok(Unique(out))
            }
        }
        d.deserialize_map(Visit(std::marker::PhantomData))
    }
}

/// A marker that stands in for the non-standard JSON tokens `NaN`, `Infinity`, `-Infinity`
/// (which Python's `json` writes) so that they reach validation as named errors.
const NONFINITE_MARK: &str = "\u{1}nonfinite:";

impl ScoreSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) a method.
    pub fn insert(&mut self, name: impl Into<String>, scores: ScoreMatrix) {
        self.methods.insert(name.into(), scores);
    }

    /// Parses `SCORES.json`.
    ///
    /// # Errors
    /// Malformed JSON, a method or a task that appears twice, no methods, a method without
    /// tasks, an empty task, a NaN/infinite score (also written as Python's `NaN`/`Infinity`
    /// tokens or `null`), ragged run counts.
    pub fn from_json_str(text: &str) -> Result<Self> {
        let text = mark_nonfinite_tokens(text);
        let raw: Unique<Unique<Vec<RawScore>>> = serde_json::from_str(&text)?;
        if raw.0.is_empty() {
            return Err(EvalError::NoMethods);
        }
        let mut set = ScoreSet::new();
        for (method, Unique(mut tasks)) in raw.0 {
            // tasks in name order, as every method's matrix lists them
            tasks.sort_by(|a, b| a.0.cmp(&b.0));
            if tasks.is_empty() {
                return Err(EvalError::NoTasks { method });
            }
            let mut columns = Vec::with_capacity(tasks.len());
            for (task, runs) in tasks {
                let mut values = Vec::with_capacity(runs.len());
                for (run, s) in runs.into_iter().enumerate() {
                    let v = match s {
                        RawScore::Num(v) => v,
                        RawScore::Null(()) => f64::NAN,
                        RawScore::Text(t) => {
                            let t = t.strip_prefix(NONFINITE_MARK).unwrap_or(&t).to_string();
                            match t.as_str() {
                                "Infinity" | "inf" => f64::INFINITY,
                                "-Infinity" | "-inf" => f64::NEG_INFINITY,
                                "NaN" | "nan" => f64::NAN,
                                _ => {
                                    return Err(EvalError::InvalidParameter(format!(
                                        "task `{task}`, run {run}: `{t}` is not a number"
                                    ))
                                    .in_method(&method))
                                }
                            }
                        }
                    };
                    values.push(v);
                }
                columns.push((task, values));
            }
            let m = ScoreMatrix::new(columns).map_err(|e| e.in_method(&method))?;
            set.methods.insert(method, m);
        }
        Ok(set)
    }

    /// Reads and parses a `SCORES.json` file.
    ///
    /// # Errors
    /// I/O errors and everything [`ScoreSet::from_json_str`] rejects.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| EvalError::io(path, e))?;
        Self::from_json_str(&text)
    }

    /// The JSON form (`SCORES.json`).
    pub fn to_json(&self) -> serde_json::Value {
        let mut out = serde_json::Map::new();
        for (name, m) in &self.methods {
            let mut tasks = serde_json::Map::new();
            for (t, task) in m.task_names().iter().enumerate() {
                tasks.insert(task.clone(), serde_json::json!(m.task(t)));
            }
            out.insert(name.clone(), serde_json::Value::Object(tasks));
        }
        serde_json::Value::Object(out)
    }

    /// The matrix of method `name`.
    ///
    /// # Errors
    /// [`EvalError::UnknownMethod`] listing the known names.
    pub fn get(&self, name: &str) -> Result<&ScoreMatrix> {
        self.methods
            .get(name)
            .ok_or_else(|| EvalError::UnknownMethod {
                name: name.to_string(),
                known: self.methods.keys().cloned().collect::<Vec<_>>().join(", "),
            })
    }

    /// Method names and matrices, sorted by name.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &ScoreMatrix)> {
        self.methods.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// Method names, sorted.
    pub fn method_names(&self) -> Vec<String> {
        self.methods.keys().cloned().collect()
    }

    /// Number of methods.
    pub fn len(&self) -> usize {
        self.methods.len()
    }

    /// Whether there are no methods.
    pub fn is_empty(&self) -> bool {
        self.methods.is_empty()
    }

    /// Applies `f(method, matrix)` to every method.
    ///
    /// # Errors
    /// The first error of `f`, wrapped with the method's name.
    pub fn try_map(
        &self,
        mut f: impl FnMut(&str, &ScoreMatrix) -> Result<ScoreMatrix>,
    ) -> Result<Self> {
        let mut out = ScoreSet::new();
        for (name, m) in &self.methods {
            out.insert(name.clone(), f(name, m).map_err(|e| e.in_method(name))?);
        }
        Ok(out)
    }
}

/// Replaces the bare tokens `NaN`, `Infinity`, `-Infinity` outside strings by marked strings.
fn mark_nonfinite_tokens(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.contains("NaN") && !text.contains("Infinity") {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 16);
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        let token = ["-Infinity", "Infinity", "NaN"]
            .into_iter()
            .find(|t| rest.starts_with(t));
        if let Some(t) = token {
            out.push('"');
            out.push_str(&NONFINITE_MARK.replace('\u{1}', "\\u0001"));
            out.push_str(t);
            out.push('"');
            rest = &rest[t.len()..];
            continue;
        }
        if c == '"' {
            in_string = true;
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    std::borrow::Cow::Owned(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_nan_token_is_a_named_error() {
        let err = ScoreSet::from_json_str(r#"{"m": {"t": [1.0, NaN]}}"#).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("method `m`") && msg.contains("run 1") && msg.contains("NaN"),
            "{msg}"
        );
        let err = ScoreSet::from_json_str(r#"{"m": {"t": [-Infinity]}}"#).unwrap_err();
        assert!(err.to_string().contains("-inf"), "{err}");
        let err = ScoreSet::from_json_str(r#"{"m": {"t": [null]}}"#).unwrap_err();
        assert!(matches!(err, EvalError::InMethod { .. }), "{err}");
    }

    #[test]
    fn strings_with_nan_inside_are_not_rewritten() {
        let set = ScoreSet::from_json_str(r#"{"NaN-method \"Infinity\"": {"t": [1.0]}}"#).unwrap();
        assert_eq!(
            set.method_names(),
            vec!["NaN-method \"Infinity\"".to_string()]
        );
    }

    #[test]
    fn duplicate_methods_and_tasks_are_errors() {
        let dup_method = r#"{"A": {"t": [1.0]}, "A": {"t": [2.0]}}"#;
        let e = ScoreSet::from_json_str(dup_method).unwrap_err().to_string();
        assert!(e.contains("duplicate key `A`"), "{e}");
        let dup_task = r#"{"A": {"t": [1.0], "u": [1.0], "t": [3.0]}}"#;
        let e = ScoreSet::from_json_str(dup_task).unwrap_err().to_string();
        assert!(e.contains("duplicate key `t`"), "{e}");
        let ok = ScoreSet::from_json_str(
            r#"{"B": {"u": [2.0], "t": [1.0]}, "A": {"t": [0.5], "u": [1.0]}}"#,
        )
        .unwrap();
        assert_eq!(ok.method_names(), vec!["A".to_string(), "B".to_string()]);
    }

    #[test]
    fn empty_task_and_ragged_runs_are_errors() {
        let err = ScoreSet::from_json_str(r#"{"m": {"t": []}}"#).unwrap_err();
        assert!(err.to_string().contains("no scores"), "{err}");
        let err = ScoreSet::from_json_str(r#"{"m": {"a": [1], "b": [1, 2]}}"#).unwrap_err();
        assert!(err.to_string().contains("same number of runs"), "{err}");
        assert!(matches!(
            ScoreSet::from_json_str("{}"),
            Err(EvalError::NoMethods)
        ));
        assert!(ScoreSet::from_json_str(r#"{"m": {}}"#).is_err());
    }

    #[test]
    fn without_run_drops_one_row() {
        let m = ScoreMatrix::new([("a", vec![1.0, 2.0, 3.0]), ("b", vec![4.0, 5.0, 6.0])]).unwrap();
        let j = m.without_run(1);
        assert_eq!(j.values(), &[1.0, 3.0, 4.0, 6.0]);
        assert_eq!(j.num_runs(), 2);
    }
}

//! `PerTask<T>`: independent (δ, β) per task for multi-task runs (sec:metaworld).

use girl_traits::{DriftStats, Error, Result, TrustRegion};
use serde::{Deserialize, Serialize};

/// One trust region per task; task `i`'s statistics only move task `i`'s δ and β.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerTask<T> {
    regions: Vec<T>,
}

impl<T: Clone> PerTask<T> {
    /// `tasks` copies of `region`.
    pub fn replicate(region: T, tasks: usize) -> Result<Self> {
        Self::new(vec![region; tasks])
    }
}

impl<T> PerTask<T> {
    /// One region per task, in task order.
    pub fn new(regions: Vec<T>) -> Result<Self> {
        if regions.is_empty() {
            return Err(Error::invalid("PerTask", "needs at least one task"));
        }
        Ok(Self { regions })
    }

    /// The number of tasks.
    pub fn tasks(&self) -> usize {
        self.regions.len()
    }

    /// Task `task`'s region.
    pub fn get(&self, task: usize) -> Result<&T> {
        self.regions.get(task).ok_or(Error::TaskOutOfRange {
            task,
            tasks: self.regions.len(),
        })
    }

    fn get_mut(&mut self, task: usize) -> Result<&mut T> {
        let tasks = self.regions.len();
        self.regions
            .get_mut(task)
            .ok_or(Error::TaskOutOfRange { task, tasks })
    }
}

impl<T: TrustRegion> TrustRegion for PerTask<T> {
    fn beta(&self, task: usize) -> Result<f64> {
        self.get(task)?.beta(task)
    }

    fn delta(&self, task: usize) -> Result<Option<f64>> {
        self.get(task)?.delta(task)
    }

    fn update(&mut self, task: usize, stats: &DriftStats) -> Result<()> {
        self.get_mut(task)?.update(task, stats)
    }
}

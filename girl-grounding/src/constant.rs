//! GIRL-NoGround: a learned constant embedding in place of `c_t`.

use candle_core::{DType, Device, Tensor, Var};
use girl_traits::{Grounder, GrounderInput, Noise, ObsBatch};
use serde::{Deserialize, Serialize};

use crate::{GroundingError, Result};

/// How to build a [`ConstantGrounder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ConstantConfig {
    /// `d_g`.
    pub d_g: usize,
    /// Std of the initial embedding (drawn from N(0, init_std²)).
    pub init_std: f64,
    /// Seed of the initial embedding.
    pub seed: u64,
}

impl Default for ConstantConfig {
    fn default() -> Self {
        Self {
            d_g: 128,
            init_std: 0.02,
            seed: 0,
        }
    }
}

impl ConstantConfig {
    /// The paper's (d_g = 128).
    pub fn paper() -> Self {
        Self::default()
    }

    /// Rejects nonsense.
    pub fn validate(&self) -> Result<()> {
        if self.d_g == 0 || !crate::nn::non_negative(self.init_std) {
            return Err(GroundingError::invalid(
                "ConstantConfig",
                "d_g must be positive and init_std ≥ 0",
            ));
        }
        Ok(())
    }

    /// Builds the grounder.
    pub fn build(&self, device: &Device) -> Result<ConstantGrounder> {
        self.validate()?;
        let c = (Noise::new(self.seed).randn(self.d_g, DType::F32, device)? * self.init_std)?;
        Ok(ConstantGrounder {
            c: Var::from_tensor(&c)?,
        })
    }
}

/// `c_t = c` for every observation, with `c ∈ R^{d_g}` learned by the world model.
#[derive(Clone, Debug)]
pub struct ConstantGrounder {
    c: Var,
}

impl ConstantGrounder {
    /// The embedding variable.
    pub fn embedding(&self) -> &Var {
        &self.c
    }
}

impl Grounder for ConstantGrounder {
    fn dim(&self) -> usize {
        self.c.elem_count()
    }

    fn input(&self) -> GrounderInput {
        GrounderInput::Nothing
    }

    fn ground(&self, obs: &ObsBatch) -> girl_traits::Result<Tensor> {
        let n = obs.len()?;
        Ok(self
            .c
            .as_tensor()
            .unsqueeze(0)?
            .broadcast_as((n, self.dim()))?
            .contiguous()?)
    }

    fn vars(&self) -> Vec<Var> {
        vec![self.c.clone()]
    }
}

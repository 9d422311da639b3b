//! The closed set of grounders as one serde enum.

use candle_core::Device;
use girl_traits::Grounder;
use serde::{Deserialize, Serialize};

use crate::{
    ConstantConfig, Dinov2GrounderConfig, DistillingConfig, MsaeConfig, Result, VaeConfig,
};

/// Which grounder a run uses, as saved in its config (`{"kind": "Dinov2", ...}`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind")]
pub enum GrounderConfig {
    /// Frozen DINOv2 + W_proj + LN (eq:ct) — GIRL.
    Dinov2(Dinov2GrounderConfig),
    /// Masked State Autoencoder (eq:msae) — ProprioGIRL.
    Msae(MsaeConfig),
    /// Task-trained VAE encoder — GIRL-VAE.
    Vae(VaeConfig),
    /// DINOv2 teacher distilled into a CNN (eq:distill) — GIRL-Distill.
    DistilledCnn(DistillingConfig),
    /// A learned constant — GIRL-NoGround.
    Constant(ConstantConfig),
}

impl Default for GrounderConfig {
    fn default() -> Self {
        Self::Dinov2(Dinov2GrounderConfig::paper())
    }
}

impl GrounderConfig {
    /// Checks the selected configuration.
    pub fn validate(&self) -> Result<()> {
        match self {
            Self::Dinov2(c) => c.validate(),
            Self::Msae(c) => c.validate(),
            Self::Vae(c) => c.validate(),
            Self::DistilledCnn(c) => c.validate(),
            Self::Constant(c) => c.validate(),
        }
    }

    /// `d_g` of the selected grounder.
    pub fn d_g(&self) -> usize {
        match self {
            Self::Dinov2(c) => c.d_g,
            Self::Msae(c) => c.d_g,
            Self::Vae(c) => c.d_g,
            Self::DistilledCnn(c) => c.teacher.d_g,
            Self::Constant(c) => c.d_g,
        }
    }

    /// Builds the grounder (loading weights where it has any).
    pub fn build(&self, device: &Device) -> Result<Box<dyn Grounder>> {
        Ok(match self {
            Self::Dinov2(c) => Box::new(c.build(device)?),
            Self::Msae(c) => Box::new(c.build(device)?),
            Self::Vae(c) => Box::new(c.build(device)?),
            Self::DistilledCnn(c) => Box::new(c.build(device)?),
            Self::Constant(c) => Box::new(c.build(device)?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_round_trip_with_kind_tags() {
        for c in [
            GrounderConfig::default(),
            GrounderConfig::Msae(MsaeConfig::paper(24)),
            GrounderConfig::Vae(VaeConfig::small()),
            GrounderConfig::DistilledCnn(DistillingConfig::default()),
            GrounderConfig::Constant(ConstantConfig::default()),
        ] {
            let s = serde_json::to_string(&c).unwrap();
            assert!(s.starts_with("{\"kind\":"), "{s}");
            assert_eq!(serde_json::from_str::<GrounderConfig>(&s).unwrap(), c);
            c.validate().unwrap();
        }
        let c: GrounderConfig = serde_json::from_str(r#"{"kind": "Constant", "d_g": 16}"#).unwrap();
        assert_eq!(c.d_g(), 16);
        assert!(serde_json::from_str::<GrounderConfig>(r#"{"kind": "Clip"}"#).is_err());
    }
}

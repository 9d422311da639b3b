//! # girl-grounding
//!
//! Every grounder of the GIRL paper behind [`girl_traits::Grounder`]:
//!
//! | grounder | paper | reads | trains |
//! |---|---|---|---|
//! | [`Dinov2Grounder`] | eq:ct | pixels | `W_proj`, `b_proj`, LN (Φ frozen) |
//! | [`MsaeGrounder`] | eq:msae (ProprioGIRL) | a window of W states | everything (pretrain, then jointly) |
//! | [`VaeGrounder`] | GIRL-VAE | pixels | everything, end to end |
//! | [`Distilling`] | eq:distill | pixels | teacher's projection; student by its own loss |
//! | [`ConstantGrounder`] | GIRL-NoGround | nothing | the constant |
//!
//! [`GrounderConfig`] is the closed set of them as a serde enum with `build()`:
//!
//! ```
//! use girl_grounding::GrounderConfig;
//! use girl_traits::{testing::check_grounder, ObsBatch};
//! let cfg: GrounderConfig = serde_json::from_str(r#"{"kind": "Constant", "d_g": 8}"#).unwrap();
//! let g = cfg.build(&candle_core::Device::Cpu)?;
//! let obs = ObsBatch { state: Some(candle_core::Tensor::zeros((3, 2), candle_core::DType::F32, &candle_core::Device::Cpu)?), ..ObsBatch::default() };
//! assert_eq!(g.ground(&obs)?.dims(), [3, 8]);
//! check_grounder(g.as_ref(), &obs)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//! The DINOv2 backbone ([`Dinov2Backbone`]) is this crate's own candle implementation of the
//! Hugging Face `Dinov2Model` (see the module docs of [`dinov2`]).

pub mod config;
pub mod constant;
pub mod dinov2;
mod dinov2_cpu;
pub mod dinov2_grounder;
pub mod distill;
mod error;
pub mod io;
pub mod msae;
pub mod nn;
pub mod proj;
pub mod resize;
pub mod student;
pub mod vae;

pub use config::GrounderConfig;
pub use constant::{ConstantConfig, ConstantGrounder};
pub use dinov2::{Dinov2Backbone, Dinov2Config, Preprocess};
pub use dinov2_grounder::{Dinov2Grounder, Dinov2GrounderConfig};
pub use distill::{DistillConfig, DistillCriterion, DistillStep, Distilling, DistillingConfig};
pub use msae::{MsaeConfig, MsaeGrounder, MsaeLoss, PretrainConfig, PretrainReport, WindowDataset};
pub use student::{StudentCnn, StudentConfig};
pub use vae::{VaeConfig, VaeGrounder, VaeLoss};

pub use error::{GroundingError, Result};

pub use proj::Projection;

//! # girl-rssm
//!
//! The grounded recurrent state-space world model of GIRL (sec:latent, sec:grounding) on candle.
//!
//! * [`Rssm`] — GRU (gates in one matmul) fed `[z_{t−1}, a_{t−1}]`; diagonal-Gaussian posterior
//!   `q_φ(z | h, o)` (eq:posterior) over a CNN and/or MLP embedding; K gated prior heads
//!   `μ_k = μ⁰_k(h) + W_g,k σ(W_c,k c + b_c,k)` (eq:prior, eq:gate) computed as one batched
//!   computation ([`EnsemblePrior`], a [`girl_traits::Prior`]); decoders, reward and continue
//!   heads; the semantic head `Ψ(h) → ĉ` and the projector `f_ψ(z)`.
//! * [`Rssm::loss`] — eq:full with β from a [`girl_traits::TrustRegion`]: every term, and the
//!   batch's Δ_t, EIG_t, RPL_t as [`girl_traits::DriftStats`] (Δ_t is the mean over members of
//!   `KL(q ‖ p_k)`, see `girl_traits::drift`). [`ModelTrainer`] does one Adam step.
//! * [`Rssm::observe`], [`Rssm::imagine`], [`Rssm::open_loop`], [`Rssm::dfm`] (eq:dfm).
//! * [`Rssm::save`] / [`Rssm::load`] — safetensors, atomic writes, strict loads.
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use girl_rssm::{ObsConfig, Rssm, RssmConfig, SequenceBatch, Observations, ModelTrainer, TrainConfig};
//! use girl_traits::Noise;
//! let cfg = RssmConfig::small(ObsConfig::state(3), 2);
//! let model = Rssm::new(cfg.clone(), &Device::Cpu, 0)?;
//! let (b, t) = (2, 5);
//! let dev = Device::Cpu;
//! let batch = SequenceBatch {
//!     obs: Observations { state: Some(Tensor::zeros((b, t, 3), candle_core::DType::F32, &dev)?), pixels: None },
//!     actions: Tensor::zeros((b, t, 2), candle_core::DType::F32, &dev)?,
//!     rewards: Tensor::zeros((b, t), candle_core::DType::F32, &dev)?,
//!     is_first: Tensor::zeros((b, t), candle_core::DType::F32, &dev)?,
//!     terminal: Tensor::zeros((b, t), candle_core::DType::F32, &dev)?,
//!     grounding: Tensor::zeros((b, t, cfg.d_g), candle_core::DType::F32, &dev)?,
//!     tasks: None,
//! };
//! let mut trainer = ModelTrainer::new(&model, TrainConfig::default())?;
//! let out = trainer.step(&model, &batch, &(), 0, &mut Noise::new(1))?;
//! assert!(out.metrics.total.is_finite() && out.stats.drift >= 0.0);
//! # Ok::<(), girl_rssm::Error>(())
//! ```

pub mod config;
mod error;
pub mod flops;
mod fused;
mod io;
mod loss;
mod model;
mod params;
mod prior;
mod rollout;
mod train;

pub use config::{LossConfig, MemberChoice, ObsConfig, PixelConfig, RssmConfig, TrainConfig};
pub use error::{Error, Result};
pub use loss::{Loss, LossMetrics};
pub use model::{LatentState, Observations, Posterior, Rssm, SequenceBatch};
pub use params::ParamGroup;
pub use prior::EnsemblePrior;
pub use rollout::{Dfm, Imagined, OpenLoop, RollGrounding};
pub use train::{ModelTrainer, StepOutput};

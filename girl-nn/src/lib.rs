//! # girl-nn
//!
//! What the learning crates of GIRL need and candle-nn lacks, in one place, each fused CPU op
//! beside the candle-op reference its unit tests compare it with (values and gradients):
//!
//! * [`optim`] — clipping by global norm and an [`Adam`] whose moments are checkpointed, with a
//!   fused single-pass `f32` update; [`state`] restores saved tensors into variables.
//! * [`layers`] — a LayerNorm that back-propagates.
//! * [`dense`] — `act(x·W + b)` as one fused op with its own backward pass ([`dense::dense`],
//!   reference [`dense::dense_ops`]); `act(x + b)` for the convolutions ([`dense::bias_act`]).
//! * [`conv`] — NHWC convolutions and transposed convolutions as im2col/col2im + one GEMM.
//! * [`gemm`](mod@gemm) — the one matrix product of the CPU kernels: [`gemm()`] over strided
//!   views or packed weights, with a [`Mode`] and a choice of [`Threads`].
//! * [`simd`] — the [`Kernel`] variant (AVX-512, AVX2 + FMA, baseline; `GIRL_CPU_KERNEL` forces
//!   one) and [`simd_fn!`], which compiles a loop for each; [`cpu`] — branch-free activations
//!   and the slice helpers of custom ops.
//! * [`runtime`] and [`alloc`] — process settings a program applies at the top of `main`.
//!
//! ```
//! use candle_core::{Device, Tensor, Var};
//! use girl_nn::{clip_grad_norm, Adam, AdamParams};
//! let x = Var::from_tensor(&Tensor::new(&[3.0f32, 4.0], &Device::Cpu)?)?;
//! let mut opt = Adam::new(vec![("x".into(), x.clone())], AdamParams::with_lr(0.1))?;
//! let mut grads = x.as_tensor().sqr()?.sum_all()?.backward()?;
//! assert!((clip_grad_norm(&mut grads, &opt.vars(), 1.0)? - 10.0).abs() < 1e-4);
//! opt.step(&grads)?;
//! assert_eq!(opt.steps(), 1);
//! # Ok::<(), girl_traits::Error>(())
//! ```

pub mod alloc;
pub mod attention;
pub mod conv;
pub mod cpu;
pub mod dense;
pub mod encoder;
pub mod gelu;
pub mod gemm;
pub mod layers;
pub mod norm;
pub mod optim;
pub mod runtime;
pub mod simd;
pub mod state;

pub use dense::DenseAct;
pub use gemm::{gemm, Dst, MatRef, Mode, Packed, Rhs, Threads};
pub use layers::{layer_norm, Linear};
pub use norm::softmax_last;
pub use optim::{clip_grad_norm, Adam, AdamParams};
pub use simd::Kernel;
pub use state::{restore_f64s, restore_tensor};

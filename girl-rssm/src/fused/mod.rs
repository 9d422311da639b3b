//! The world model's own fused CPU ops: the posterior roll ([`recur`]: GRU + posterior over
//! the sequence, with BPTT), one GRU step's gates ([`cell`]: imagination and open-loop rolls),
//! the prior members' second layers and gates ([`heads`]), and the
//! member KL that gives the drift ([`kl`]). Generic layers (dense, convolutions) and the GEMM
//! they share are girl-nn's.
//!
//! The contract every op here keeps:
//!
//! * **The same function as the candle-op path.** Each op computes exactly what the model's
//!   candle ops compute ([`crate::Rssm`]'s `gru_step` + `posterior_step` loop,
//!   [`crate::EnsemblePrior`]'s heads, `girl_traits::drift`); a unit test beside each compares
//!   values and every gradient with that path on every kernel variant the CPU has
//!   (`girl_nn::simd::Kernel`), with the margins recorded in docs/benchmarks.md.
//! * **CPU, `f32`, contiguous.** Other devices and dtypes take the candle-op path; inputs are
//!   checked (shape, contiguity) and a mismatch is an error, never an out-of-bounds access.
//! * **Deterministic.** No atomics or order-dependent reductions: a seeded run gives the same
//!   bits on the same machine, kernel variant and thread count.
//! * **Own backward.** Each op is a candle `CustomOp` whose `bwd` is written out, so autodiff
//!   sees one node per op.

pub(crate) mod cell;
pub(crate) mod heads;
pub(crate) mod kl;
pub(crate) mod recur;

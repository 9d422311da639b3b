//! Seeded noise for reparameterised sampling.
//!
//! candle's CPU device cannot be seeded, so every random draw in GIRL goes through [`Noise`]:
//! a ChaCha8 stream whose position can be saved in a checkpoint and restored exactly.

use candle_core::{DType, Device, Shape, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::Result;

/// A seeded source of standard-normal and uniform tensors.
#[derive(Clone, Debug)]
pub struct Noise {
    rng: ChaCha8Rng,
}

/// The saved position of a [`Noise`] stream, for checkpoints.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NoiseState {
    /// The 32-byte seed.
    pub seed: [u8; 32],
    /// The ChaCha stream id.
    pub stream: u64,
    /// The word position within the stream.
    pub word_pos: u128,
}

impl Noise {
    /// A stream seeded from a `u64`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The generator itself, for draws that are not tensors.
    pub fn rng(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    /// A tensor of i.i.d. N(0, 1) draws with the given shape, dtype and device.
    pub fn randn(
        &mut self,
        shape: impl Into<Shape>,
        dtype: DType,
        device: &Device,
    ) -> Result<Tensor> {
        self.fill(shape, dtype, device, |rng| rng.sample(StandardNormal))
    }

    /// A tensor of i.i.d. U[0, 1) draws.
    pub fn rand(
        &mut self,
        shape: impl Into<Shape>,
        dtype: DType,
        device: &Device,
    ) -> Result<Tensor> {
        self.fill(shape, dtype, device, |rng| rng.random::<f64>())
    }

    /// A tensor of draws `draw(rng)`, made in f64 and converted to `dtype`.
    fn fill(
        &mut self,
        shape: impl Into<Shape>,
        dtype: DType,
        device: &Device,
        mut draw: impl FnMut(&mut ChaCha8Rng) -> f64,
    ) -> Result<Tensor> {
        let shape = shape.into();
        let data: Vec<f64> = (0..shape.elem_count())
            .map(|_| draw(&mut self.rng))
            .collect();
        Ok(Tensor::from_vec(data, shape, device)?.to_dtype(dtype)?)
    }

    /// The stream's current position.
    pub fn state(&self) -> NoiseState {
        NoiseState {
            seed: self.rng.get_seed(),
            stream: self.rng.get_stream(),
            word_pos: self.rng.get_word_pos(),
        }
    }

    /// A stream positioned exactly where `state` was taken.
    pub fn from_state(state: &NoiseState) -> Self {
        let mut rng = ChaCha8Rng::from_seed(state.seed);
        rng.set_stream(state.stream);
        rng.set_word_pos(state.word_pos);
        Self { rng }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trip_continues_the_stream() {
        let mut a = Noise::new(7);
        let _ = a.randn(10, DType::F64, &Device::Cpu).unwrap();
        let state = a.state();
        let x = a
            .randn(5, DType::F64, &Device::Cpu)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let mut b = Noise::from_state(&state);
        let y = b
            .randn(5, DType::F64, &Device::Cpu)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        assert_eq!(x, y);
    }
}

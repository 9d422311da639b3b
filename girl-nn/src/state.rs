//! Restoring saved tensors into variables: present, of the variable's shape, on its dtype and
//! device, with errors that name the tensor. Adam's moments, the grounders' and the agent's
//! checkpointed state load through these.

use std::collections::HashMap;

use candle_core::{DType, Tensor, Var};
use girl_traits::{Error, Result};

/// The tensor `key` of a loaded state, checked against the variable it restores: present, of
/// the variable's shape, converted to its dtype and device. Errors name the tensor.
pub fn restore_tensor(tensors: &HashMap<String, Tensor>, key: &str, like: &Var) -> Result<Tensor> {
    let t = tensors
        .get(key)
        .ok_or_else(|| Error::invalid("saved state", format!("tensor `{key}` is missing")))?;
    if t.dims() != like.dims() {
        return Err(Error::shape(
            format!("saved tensor `{key}`"),
            like.dims(),
            t.dims(),
        ));
    }
    Ok(t.to_dtype(like.dtype())?.to_device(like.device())?)
}

/// The tensor `key` of a loaded state as f64 values (counters and flags saved as a small
/// tensor); a missing tensor is an error that names it.
pub fn restore_f64s(tensors: &HashMap<String, Tensor>, key: &str) -> Result<Vec<f64>> {
    let t = tensors
        .get(key)
        .ok_or_else(|| Error::invalid("saved state", format!("tensor `{key}` is missing")))?;
    Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?)
}

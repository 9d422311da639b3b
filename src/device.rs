//! Where a run's tensors live: `cpu` (the default), `cuda[:N]` or `metal[:N]`, as
//! `RunConfig::device` and `girl train --device` name it. A device this build lacks is a typed
//! error naming the cargo feature that adds it. On a non-CPU device every op runs its candle-op
//! reference path (the fused ops are CPU kernels), the path `GIRL_FUSED=0` forces on the CPU.

use std::fmt;
use std::str::FromStr;

use candle_core::Device;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// A device by name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DeviceSpec {
    /// The CPU.
    #[default]
    Cpu,
    /// CUDA GPU `N` (feature `cuda`).
    Cuda(usize),
    /// Metal GPU `N` (feature `metal`).
    Metal(usize),
}

impl DeviceSpec {
    /// The cargo feature that adds this device (`None` for the CPU).
    pub fn feature(self) -> Option<&'static str> {
        match self {
            DeviceSpec::Cpu => None,
            DeviceSpec::Cuda(_) => Some("cuda"),
            DeviceSpec::Metal(_) => Some("metal"),
        }
    }

    /// Whether this build has the feature the device needs.
    pub fn built(self) -> bool {
        match self {
            DeviceSpec::Cpu => true,
            DeviceSpec::Cuda(_) => cfg!(feature = "cuda"),
            DeviceSpec::Metal(_) => cfg!(feature = "metal"),
        }
    }

    /// The candle device. [`Error::DeviceUnavailable`] when the build lacks its feature; the
    /// driver's error when the device cannot be opened.
    pub fn device(self) -> Result<Device> {
        if !self.built() {
            return Err(Error::DeviceUnavailable {
                device: self.to_string(),
                feature: self.feature().unwrap_or("none"),
            });
        }
        Ok(match self {
            DeviceSpec::Cpu => Device::Cpu,
            DeviceSpec::Cuda(n) => Device::new_cuda(n)?,
            DeviceSpec::Metal(n) => Device::new_metal(n)?,
        })
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Cpu => f.write_str("cpu"),
            DeviceSpec::Cuda(n) => write!(f, "cuda:{n}"),
            DeviceSpec::Metal(n) => write!(f, "metal:{n}"),
        }
    }
}

impl FromStr for DeviceSpec {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        let v = s.trim().to_ascii_lowercase();
        let (kind, index) = match v.split_once(':') {
            Some((k, i)) => (k.to_string(), Some(i.to_string())),
            None => (v.clone(), None),
        };
        let index = match index {
            None => 0,
            Some(i) => i.parse().map_err(|_| bad(s))?,
        };
        match kind.as_str() {
            "cpu" if v == "cpu" => Ok(DeviceSpec::Cpu),
            "cuda" => Ok(DeviceSpec::Cuda(index)),
            "metal" => Ok(DeviceSpec::Metal(index)),
            _ => Err(bad(s)),
        }
    }
}

fn bad(s: &str) -> Error {
    girl_traits::Error::invalid(
        "device",
        format!("{s:?} is not one of cpu, cuda, cuda:N, metal, metal:N"),
    )
    .into()
}

impl TryFrom<String> for DeviceSpec {
    type Error = Error;

    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl From<DeviceSpec> for String {
    fn from(d: DeviceSpec) -> String {
        d.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_print_and_round_trip() {
        for (s, d) in [
            ("cpu", DeviceSpec::Cpu),
            ("cuda", DeviceSpec::Cuda(0)),
            ("CUDA:3", DeviceSpec::Cuda(3)),
            ("metal:1", DeviceSpec::Metal(1)),
        ] {
            assert_eq!(s.parse::<DeviceSpec>().unwrap(), d, "{s}");
            let json = serde_json::to_string(&d).unwrap();
            assert_eq!(serde_json::from_str::<DeviceSpec>(&json).unwrap(), d);
        }
        for bad in ["gpu", "cuda:x", "cpu:1", ""] {
            assert!(bad.parse::<DeviceSpec>().is_err(), "{bad}");
        }
        assert!(serde_json::from_str::<DeviceSpec>("\"tpu\"").is_err());
        assert!(DeviceSpec::Cpu.device().unwrap().is_cpu());
    }

    /// A device the build lacks names the feature to enable.
    #[test]
    fn a_missing_feature_is_named() {
        for d in [DeviceSpec::Cuda(0), DeviceSpec::Metal(0)] {
            if d.built() {
                continue;
            }
            let e = d.device().unwrap_err();
            let f = d.feature().unwrap();
            assert!(
                matches!(&e, Error::DeviceUnavailable { feature, .. } if *feature == f)
                    && e.to_string().contains(&format!("--features {f}")),
                "{e}"
            );
        }
    }
}

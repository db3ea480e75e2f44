//! Where a network runs: the `--device` option of `train`, `predict` and `bench`, and the
//! `device` key of the training configs.
//!
//! | spelling | backend | build |
//! |---|---|---|
//! | `auto` | burn's own choice: the first compiled of CUDA, wgpu, then `flex` (`BURN_DEVICE` overrides) | any |
//! | `cpu` (or `flex`) | burn's `flex` CPU backend | any |
//! | `wgpu` | burn's wgpu backend on the best adapter (Vulkan, Metal, DX12; Mesa's software Vulkan too) | `--features wgpu` |
//! | `cuda`, `cuda:N` | NVIDIA GPU `N` (0 by default) | `--features cuda` |
//!
//! A checkpoint holds plain tensors, so one saved on any device loads on any other.

use std::fmt;
use std::str::FromStr;

use burn::prelude::Device;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A device as the command line and the configs spell it (see the module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeviceSpec {
    /// burn's `Device::default()`.
    #[default]
    Auto,
    /// The `flex` CPU backend.
    Cpu,
    /// burn's wgpu backend, its default adapter.
    Wgpu,
    /// CUDA device `N`.
    Cuda(usize),
}

/// A device that this build cannot open, or a spelling that names none.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    /// Not one of the spellings of the module doc.
    #[error("unknown device {0:?}: expected auto, cpu, wgpu, cuda or cuda:N")]
    Unknown(String),
    /// The backend is not compiled in.
    #[error(
        "device {spec} needs bevgraph built with `--features {feature}` (cargo build --release --features {feature})"
    )]
    NotBuilt {
        /// The device asked for.
        spec: DeviceSpec,
        /// The cargo feature that brings its backend.
        feature: &'static str,
    },
    /// The backend is built in but the machine has no such device.
    #[error("device {spec} cannot be opened: {message}")]
    Unavailable {
        /// The device asked for.
        spec: DeviceSpec,
        /// Why, as the backend says.
        message: String,
    },
}

impl DeviceSpec {
    /// The burn device. wgpu's adapter is opened here (once per process); the other
    /// backends open at the first tensor made on them.
    ///
    /// # Errors
    /// [`DeviceError::NotBuilt`] when this build lacks the backend,
    /// [`DeviceError::Unavailable`] when wgpu finds no adapter.
    pub fn device(self) -> Result<Device, DeviceError> {
        match self {
            DeviceSpec::Auto => Ok(Device::default()),
            DeviceSpec::Cpu => Ok(Device::flex()),
            DeviceSpec::Wgpu => wgpu(),
            DeviceSpec::Cuda(index) => cuda(index),
        }
    }

    /// The `BURN_DEVICE` name of this device's backend (`None` for `auto`). burn makes some
    /// tensors on its default device (`Device::default()`, which `BURN_DEVICE` overrides)
    /// before moving them where they belong, a loaded optimizer state among them: a process
    /// that trains on another device than its build's default sets it (`bevgraph train
    /// --resume` does), so that a CUDA build resumes on the CPU of a machine without CUDA.
    pub fn burn_device_name(self) -> Option<&'static str> {
        match self {
            DeviceSpec::Auto => None,
            DeviceSpec::Cpu => Some("flex"),
            DeviceSpec::Wgpu => Some("wgpu"),
            DeviceSpec::Cuda(_) => Some("cuda"),
        }
    }
}

/// The default wgpu adapter, opened once per process (burn's runtime is registered at the
/// first use and cannot be opened twice): a machine without one gets an error here, not a
/// panic at the first tensor.
#[cfg(feature = "wgpu")]
fn wgpu() -> Result<Device, DeviceError> {
    use burn::tensor::wgpu::WgpuInitError;
    static OPENED: std::sync::OnceLock<Result<Device, String>> = std::sync::OnceLock::new();
    OPENED
        .get_or_init(|| match Device::wgpu_options().init() {
            Ok(device) => Ok(device),
            // Opened before, by a tensor made on `Device::wgpu` directly.
            Err(WgpuInitError::Registration { .. }) => {
                Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
            }
            Err(e) => Err(e.to_string()),
        })
        .clone()
        .map_err(|message| DeviceError::Unavailable {
            spec: DeviceSpec::Wgpu,
            message,
        })
}

#[cfg(not(feature = "wgpu"))]
fn wgpu() -> Result<Device, DeviceError> {
    Err(DeviceError::NotBuilt {
        spec: DeviceSpec::Wgpu,
        feature: "wgpu",
    })
}

#[cfg(feature = "cuda")]
fn cuda(index: usize) -> Result<Device, DeviceError> {
    Ok(Device::cuda(index))
}

#[cfg(not(feature = "cuda"))]
fn cuda(index: usize) -> Result<Device, DeviceError> {
    Err(DeviceError::NotBuilt {
        spec: DeviceSpec::Cuda(index),
        feature: "cuda",
    })
}

/// What `device` is, for `train.json` and the benchmarks' records: the backend as burn names
/// it and, for a cubecl device (wgpu, CUDA), the adapter or card (this opens the device).
#[must_use]
pub fn describe(device: &Device) -> String {
    let backend = format!("{device:?}");
    match identity(device) {
        Some(name) => format!("{backend} on {name}"),
        None => backend,
    }
}

#[cfg(any(feature = "wgpu", feature = "cuda"))]
fn identity(device: &Device) -> Option<String> {
    device.identity().map(|id| id.name)
}

#[cfg(not(any(feature = "wgpu", feature = "cuda")))]
fn identity(_: &Device) -> Option<String> {
    None
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Auto => f.write_str("auto"),
            DeviceSpec::Cpu => f.write_str("cpu"),
            DeviceSpec::Wgpu => f.write_str("wgpu"),
            DeviceSpec::Cuda(0) => f.write_str("cuda"),
            DeviceSpec::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

impl FromStr for DeviceSpec {
    type Err = DeviceError;

    fn from_str(s: &str) -> Result<Self, DeviceError> {
        let unknown = || DeviceError::Unknown(s.to_string());
        Ok(match s {
            "auto" => DeviceSpec::Auto,
            "cpu" | "flex" => DeviceSpec::Cpu,
            "wgpu" => DeviceSpec::Wgpu,
            "cuda" => DeviceSpec::Cuda(0),
            _ => match s.strip_prefix("cuda:") {
                Some(n) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => {
                    DeviceSpec::Cuda(n.parse().map_err(|_| unknown())?)
                }
                _ => return Err(unknown()),
            },
        })
    }
}

impl Serialize for DeviceSpec {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for DeviceSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spellings_round_trip() {
        for (text, spec) in [
            ("auto", DeviceSpec::Auto),
            ("cpu", DeviceSpec::Cpu),
            ("wgpu", DeviceSpec::Wgpu),
            ("cuda", DeviceSpec::Cuda(0)),
            ("cuda:3", DeviceSpec::Cuda(3)),
        ] {
            assert_eq!(text.parse::<DeviceSpec>(), Ok(spec));
            assert_eq!(spec.to_string(), text);
        }
        assert_eq!("flex".parse::<DeviceSpec>(), Ok(DeviceSpec::Cpu));
        assert_eq!("cuda:0".parse::<DeviceSpec>(), Ok(DeviceSpec::Cuda(0)));
    }

    #[test]
    fn bad_spellings_are_refused() {
        for bad in [
            "",
            "gpu",
            "cuda:",
            "cuda:-1",
            "cuda:x",
            "CUDA",
            "cuda:99999999999999999999",
        ] {
            let err = bad.parse::<DeviceSpec>().expect_err("refused");
            assert_eq!(err, DeviceError::Unknown(bad.to_string()), "{bad}");
            assert!(
                err.to_string()
                    .contains("expected auto, cpu, wgpu, cuda or cuda:N")
            );
        }
    }

    #[test]
    fn the_cpu_opens_and_a_missing_backend_says_its_feature() {
        assert_eq!(DeviceSpec::Cpu.device(), Ok(Device::flex()));
        assert!(describe(&Device::flex()).contains("Flex"));
        #[cfg(not(feature = "cuda"))]
        {
            let err = DeviceSpec::Cuda(1).device().expect_err("not built");
            assert_eq!(
                err.to_string(),
                "device cuda:1 needs bevgraph built with `--features cuda` (cargo build --release --features cuda)"
            );
        }
        #[cfg(not(feature = "wgpu"))]
        assert!(matches!(
            DeviceSpec::Wgpu.device(),
            Err(DeviceError::NotBuilt {
                feature: "wgpu",
                ..
            })
        ));
    }
}

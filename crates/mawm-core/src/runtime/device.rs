//! Device selection: CUDA when available, else CPU, overridable with `cpu`, `cuda`, `cuda:N`.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use tch::Device;

use crate::error::{MawmError, Result};

/// What the user asked for; [`DeviceSpec::resolve`] turns it into a `tch::Device`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DeviceSpec {
    /// The first CUDA device if one is usable, otherwise the CPU.
    #[default]
    Auto,
    /// The CPU.
    Cpu,
    /// A CUDA device by index (`cuda` means `cuda:0`).
    Cuda(usize),
}

impl DeviceSpec {
    /// The concrete device. Asking for CUDA where none is usable is an error, not a silent CPU run.
    pub fn resolve(self) -> Result<Device> {
        match self {
            DeviceSpec::Auto => Ok(Device::cuda_if_available()),
            DeviceSpec::Cpu => Ok(Device::Cpu),
            DeviceSpec::Cuda(i) => {
                let n = tch::Cuda::device_count();
                if !tch::Cuda::is_available() || n <= 0 {
                    Err(MawmError::Config(format!(
                        "device cuda:{i} requested but no CUDA device is usable here (use --device cpu or auto)"
                    )))
                } else if i as i64 >= n {
                    Err(MawmError::Config(format!(
                        "device cuda:{i} requested but only {n} CUDA device(s) exist"
                    )))
                } else {
                    Ok(Device::Cuda(i))
                }
            }
        }
    }
}

impl FromStr for DeviceSpec {
    type Err = MawmError;
    fn from_str(s: &str) -> Result<Self> {
        let t = s.trim().to_ascii_lowercase();
        match t.as_str() {
            "auto" | "" => Ok(DeviceSpec::Auto),
            "cpu" => Ok(DeviceSpec::Cpu),
            "cuda" | "gpu" => Ok(DeviceSpec::Cuda(0)),
            _ => match t.strip_prefix("cuda:") {
                Some(n) => n.parse().map(DeviceSpec::Cuda).map_err(|_| {
                    MawmError::Config(format!("device `{s}`: expected cuda:N with N a number"))
                }),
                None => Err(MawmError::Config(format!(
                    "device `{s}`: expected one of auto, cpu, cuda, cuda:N"
                ))),
            },
        }
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Auto => write!(f, "auto"),
            DeviceSpec::Cpu => write!(f, "cpu"),
            DeviceSpec::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl TryFrom<String> for DeviceSpec {
    type Error = MawmError;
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
    fn parses_every_form() {
        assert_eq!("auto".parse::<DeviceSpec>().unwrap(), DeviceSpec::Auto);
        assert_eq!("CPU".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cpu);
        assert_eq!("cuda".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(0));
        assert_eq!("cuda:3".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(3));
        assert!("cuda:x".parse::<DeviceSpec>().is_err());
        assert!("tpu".parse::<DeviceSpec>().is_err());
        for s in ["auto", "cpu", "cuda:1"] {
            assert_eq!(s.parse::<DeviceSpec>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn resolves_cpu_and_auto() {
        assert_eq!(DeviceSpec::Cpu.resolve().unwrap(), Device::Cpu);
        let auto = DeviceSpec::Auto.resolve().unwrap();
        assert_eq!(auto.is_cuda(), tch::Cuda::is_available());
        if !tch::Cuda::is_available() {
            let err = DeviceSpec::Cuda(0).resolve().unwrap_err().to_string();
            assert!(err.contains("no CUDA device"), "{err}");
        }
    }

    #[test]
    fn serde_round_trip() {
        let j = serde_json::to_string(&DeviceSpec::Cuda(2)).unwrap();
        assert_eq!(j, "\"cuda:2\"");
        let d: DeviceSpec = serde_json::from_str(&j).unwrap();
        assert_eq!(d, DeviceSpec::Cuda(2));
        assert!(serde_json::from_str::<DeviceSpec>("\"vulkan\"").is_err());
    }
}

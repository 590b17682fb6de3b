//! Device selection: the binary picks the device (`--device`), libraries take
//! it from their `nn::Path`.

use crate::{Error, Result};
use tch::Device;

/// Parses `cpu`, `cuda`, `cuda:N` or `auto` (CUDA 0 when present, else CPU).
///
/// Asking for CUDA where libtorch sees none is an error, not a silent CPU.
pub fn parse_device(s: &str) -> Result<Device> {
    let s = s.trim().to_ascii_lowercase();
    match s.as_str() {
        "cpu" => Ok(Device::Cpu),
        "auto" => Ok(Device::cuda_if_available()),
        "cuda" | "gpu" => cuda(0, &s),
        _ => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(i)) => cuda(i, &s),
            _ => Err(Error::BadDevice(s)),
        },
    }
}

fn cuda(i: usize, name: &str) -> Result<Device> {
    if tch::Cuda::is_available() && i < tch::Cuda::device_count() as usize {
        Ok(Device::Cuda(i))
    } else {
        Err(Error::NoCuda(name.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names() {
        assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
        assert_eq!(parse_device(" CPU ").unwrap(), Device::Cpu);
        assert!(matches!(parse_device("tpu"), Err(Error::BadDevice(_))));
        assert!(matches!(parse_device("cuda:x"), Err(Error::BadDevice(_))));
        if !tch::Cuda::is_available() {
            assert!(matches!(parse_device("cuda"), Err(Error::NoCuda(_))));
            assert_eq!(parse_device("auto").unwrap(), Device::Cpu);
        }
    }
}

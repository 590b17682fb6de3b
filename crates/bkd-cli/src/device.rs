//! Device selection: the binary picks the device (`--device`) and hands
//! libraries a `tch::Device` (or an `nn::Path` on it); no library parses
//! device names.

use anyhow::{Result, bail};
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
            _ => bail!("unknown device '{s}' (cpu, cuda, cuda:N or auto)"),
        },
    }
}

fn cuda(i: usize, name: &str) -> Result<Device> {
    if tch::Cuda::is_available() && i < tch::Cuda::device_count() as usize {
        Ok(Device::Cuda(i))
    } else {
        bail!("device '{name}' asked for, but libtorch sees no such CUDA device")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names() {
        assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
        assert_eq!(parse_device(" CPU ").unwrap(), Device::Cpu);
        let e = |s: &str| parse_device(s).unwrap_err().to_string();
        assert!(e("tpu").contains("unknown device 'tpu'"));
        assert!(e("cuda:x").contains("unknown device"));
        if !tch::Cuda::is_available() {
            assert!(e("cuda").contains("no such CUDA device"));
            assert_eq!(parse_device("auto").unwrap(), Device::Cpu);
        }
    }
}

//! The torchrun-style distributed environment.

use crate::error::{Error, Result};

/// Names of the environment variables read (torchrun's, also set by
/// [`crate::launch`]; under SLURM map them from `SLURM_PROCID`, see
/// docs/distributed.md).
pub mod vars {
    /// Host name or address of rank 0 (the `TCPStore` server).
    pub const MASTER_ADDR: &str = "MASTER_ADDR";
    /// TCP port of the store on rank 0.
    pub const MASTER_PORT: &str = "MASTER_PORT";
    /// This process's rank in `0..WORLD_SIZE`.
    pub const RANK: &str = "RANK";
    /// Number of processes in the job.
    pub const WORLD_SIZE: &str = "WORLD_SIZE";
    /// This process's rank on its machine (picks its GPU).
    pub const LOCAL_RANK: &str = "LOCAL_RANK";
    /// Optional: the network interface Gloo binds to (as in PyTorch).
    pub const GLOO_SOCKET_IFNAME: &str = "GLOO_SOCKET_IFNAME";
}

/// One process's place in a distributed job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DistEnv {
    /// Rank 0's host (store server).
    pub master_addr: String,
    /// The store's port.
    pub master_port: u16,
    /// This rank, `0..world_size`.
    pub rank: usize,
    /// Number of ranks.
    pub world_size: usize,
    /// Rank on this machine.
    pub local_rank: usize,
    /// `GLOO_SOCKET_IFNAME`, if set.
    pub socket_ifname: Option<String>,
}

impl DistEnv {
    /// Reads the environment of this process; `Ok(None)` when
    /// `WORLD_SIZE` is unset (a single-process run).
    pub fn from_env() -> Result<Option<Self>> {
        Self::from_lookup(|k| std::env::var(k).ok())
    }

    /// As [`DistEnv::from_env`], with the variables from `get`.
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Result<Option<Self>> {
        let Some(world) = get(vars::WORLD_SIZE) else {
            return Ok(None);
        };
        let num = |var: &'static str, v: Option<String>| -> Result<usize> {
            let v = v.ok_or_else(|| Error::Env {
                var,
                value: String::new(),
                detail: format!("unset, but {} is set", vars::WORLD_SIZE),
            })?;
            v.trim().parse::<usize>().map_err(|e| Error::Env {
                var,
                value: v.clone(),
                detail: format!("not a non-negative integer ({e})"),
            })
        };
        let world_size = num(vars::WORLD_SIZE, Some(world.clone()))?;
        if world_size == 0 {
            return Err(Error::Env {
                var: vars::WORLD_SIZE,
                value: world,
                detail: "must be at least 1".into(),
            });
        }
        let rank = num(vars::RANK, get(vars::RANK))?;
        if rank >= world_size {
            return Err(Error::Env {
                var: vars::RANK,
                value: rank.to_string(),
                detail: format!("must be below WORLD_SIZE = {world_size}"),
            });
        }
        let local_rank = match get(vars::LOCAL_RANK) {
            None => rank,
            v => num(vars::LOCAL_RANK, v)?,
        };
        let master_addr = get(vars::MASTER_ADDR)
            .filter(|s| !s.trim().is_empty())
            .ok_or_else(|| Error::Env {
                var: vars::MASTER_ADDR,
                value: String::new(),
                detail: "unset, but WORLD_SIZE is set".into(),
            })?;
        let port = num(vars::MASTER_PORT, get(vars::MASTER_PORT))?;
        let master_port =
            u16::try_from(port)
                .ok()
                .filter(|p| *p > 0)
                .ok_or_else(|| Error::Env {
                    var: vars::MASTER_PORT,
                    value: port.to_string(),
                    detail: "not a TCP port (1..=65535)".into(),
                })?;
        Ok(Some(Self {
            master_addr: master_addr.trim().to_string(),
            master_port,
            rank,
            world_size,
            local_rank,
            socket_ifname: get(vars::GLOO_SOCKET_IFNAME).filter(|s| !s.is_empty()),
        }))
    }

    /// Whether rank 0 is on this machine's loopback (single-node runs):
    /// Gloo then binds to 127.0.0.1 as well.
    pub fn is_loopback(&self) -> bool {
        matches!(self.master_addr.as_str(), "127.0.0.1" | "localhost" | "::1")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env(kv: &[(&str, &str)]) -> Result<Option<DistEnv>> {
        let m: HashMap<String, String> = kv
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        DistEnv::from_lookup(|k| m.get(k).cloned())
    }

    #[test]
    fn unset_world_is_single_process() {
        assert_eq!(env(&[("RANK", "3")]).unwrap(), None);
    }

    #[test]
    fn reads_torchrun_env() {
        let e = env(&[
            ("WORLD_SIZE", "4"),
            ("RANK", "2"),
            ("LOCAL_RANK", "0"),
            ("MASTER_ADDR", "node0"),
            ("MASTER_PORT", "29500"),
        ])
        .unwrap()
        .unwrap();
        assert_eq!((e.rank, e.world_size, e.local_rank), (2, 4, 0));
        assert_eq!((e.master_addr.as_str(), e.master_port), ("node0", 29500));
        assert!(!e.is_loopback());
    }

    #[test]
    fn bad_values_name_the_variable() {
        let base = [
            ("WORLD_SIZE", "2"),
            ("MASTER_ADDR", "h"),
            ("MASTER_PORT", "1"),
        ];
        let e = env(&[base[0], base[1], base[2], ("RANK", "2")]).unwrap_err();
        assert!(e.to_string().contains("RANK"), "{e}");
        let e = env(&[base[0], base[1], ("MASTER_PORT", "70000"), ("RANK", "0")]).unwrap_err();
        assert!(e.to_string().contains("MASTER_PORT"), "{e}");
        let e = env(&[base[0], base[2], ("RANK", "0")]).unwrap_err();
        assert!(e.to_string().contains("MASTER_ADDR"), "{e}");
        let e = env(&[("WORLD_SIZE", "x")]).unwrap_err();
        assert!(e.to_string().contains("WORLD_SIZE"), "{e}");
    }
}

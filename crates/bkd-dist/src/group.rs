//! The safe process group over the C++ shim (`shim/dist.cpp`).
#![allow(unsafe_code)]

use std::ffi::{CStr, CString, c_char};
use std::time::Duration;

use tch::{Kind, Tensor};
use torch_sys::C_tensor;

use crate::env::DistEnv;
use crate::error::{Error, Result};

/// Bucket size of [`ProcessGroup::all_reduce_mean_`] and
/// [`ProcessGroup::broadcast_all_`]: 25 MB, PyTorch DDP's default
/// `bucket_cap_mb`.
pub const DEFAULT_BUCKET_BYTES: usize = 25 * 1024 * 1024;

#[repr(C)]
struct RawGroup {
    _private: [u8; 0],
}

unsafe extern "C" {
    fn bkd_dist_free_error(e: *mut c_char);
    fn bkd_dist_new_gloo(
        host: *const c_char,
        port: u16,
        rank: i32,
        world: i32,
        timeout_ms: i64,
        device_iface: *const c_char,
        device_host: *const c_char,
        threads: i32,
        out: *mut *mut RawGroup,
    ) -> *mut c_char;
    fn bkd_dist_new_nccl(
        host: *const c_char,
        port: u16,
        rank: i32,
        world: i32,
        timeout_ms: i64,
        cuda_device: i32,
        out: *mut *mut RawGroup,
    ) -> *mut c_char;
    fn bkd_dist_has_nccl() -> i32;
    fn bkd_dist_allreduce_sum(g: *mut RawGroup, t: *mut C_tensor) -> *mut c_char;
    fn bkd_dist_broadcast(g: *mut RawGroup, t: *mut C_tensor, root: i32) -> *mut c_char;
    fn bkd_dist_barrier(g: *mut RawGroup) -> *mut c_char;
    fn bkd_dist_free(g: *mut RawGroup) -> *mut c_char;
    #[allow(clippy::too_many_arguments)]
    fn bkd_dist_sync_batch_norm(
        g: *mut RawGroup,
        x: *mut C_tensor,
        weight: *mut C_tensor,
        bias: *mut C_tensor,
        running_mean: *mut C_tensor,
        running_var: *mut C_tensor,
        momentum: f64,
        eps: f64,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
}

/// Turns the shim's error string (or null) into a result, freeing it.
fn check(e: *mut c_char) -> Result<()> {
    if e.is_null() {
        return Ok(());
    }
    // SAFETY: a non-null return is a NUL-terminated malloc'd string that
    // the shim hands over; it is read once and freed once.
    let msg = unsafe { CStr::from_ptr(e) }.to_string_lossy().into_owned();
    unsafe { bkd_dist_free_error(e) };
    Err(Error::C10d(msg))
}

fn cstring(what: &'static str, s: &str) -> Result<CString> {
    CString::new(s).map_err(|_| Error::Env {
        var: what,
        value: s.into(),
        detail: "contains a NUL byte".into(),
    })
}

/// How to join a group.
#[derive(Debug, Clone)]
pub struct GroupConfig {
    /// Rank 0's host (the `TCPStore` server).
    pub master_addr: String,
    /// The store's port.
    pub master_port: u16,
    /// This rank.
    pub rank: usize,
    /// Number of ranks.
    pub world_size: usize,
    /// Bound on the rendezvous and on every collective: a rank that does
    /// not answer within it makes the call fail on the others.
    pub timeout: Duration,
    /// Network interface for Gloo's sockets (`GLOO_SOCKET_IFNAME`).
    pub socket_ifname: Option<String>,
    /// Host name/address for Gloo's sockets when no interface is given;
    /// `None`: this machine's host name (loopback if it does not resolve).
    pub socket_host: Option<String>,
    /// Gloo's worker threads (0: its default, 2).
    pub threads: usize,
}

impl GroupConfig {
    /// The rank must be below the world size.
    fn check_rank(&self) -> Result<()> {
        if self.world_size == 0 || self.rank >= self.world_size {
            return Err(Error::Env {
                var: crate::vars::RANK,
                value: self.rank.to_string(),
                detail: format!("not below WORLD_SIZE = {}", self.world_size),
            });
        }
        Ok(())
    }

    /// The collective timeout in milliseconds, as the shim takes it.
    fn timeout_ms(&self) -> i64 {
        self.timeout.as_millis().min(i64::MAX as u128) as i64
    }

    /// The config for `env` with the given timeout; single-node runs
    /// (rank 0 on loopback) bind Gloo to 127.0.0.1.
    pub fn from_env(env: &DistEnv, timeout: Duration) -> Self {
        Self {
            master_addr: env.master_addr.clone(),
            master_port: env.master_port,
            rank: env.rank,
            world_size: env.world_size,
            timeout,
            socket_ifname: env.socket_ifname.clone(),
            socket_host: env.is_loopback().then(|| "127.0.0.1".to_string()),
            threads: 0,
        }
    }
}

/// A c10d Gloo process group (one per process). Collectives are blocking
/// and must be called in the same order on every rank; each fails with
/// [`Error::C10d`] if a peer is gone or does not answer within the
/// timeout. Dropping the group shuts it down.
pub struct ProcessGroup {
    raw: *mut RawGroup,
    rank: usize,
    world_size: usize,
    timeout: Duration,
    backend: Backend,
}

/// The c10d backend of a [`ProcessGroup`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// `ProcessGroupGloo`: CPU tensors (CUDA tensors go through host
    /// memory); any machine.
    Gloo,
    /// `ProcessGroupNCCL` on this CUDA device: CUDA tensors of that device
    /// (CPU tensors handed to a collective are copied there and back).
    Nccl(usize),
}

/// Whether this build of the shim has NCCL (its build script found the
/// CUDA runtime and NCCL headers beside libtorch).
pub fn has_nccl() -> bool {
    // SAFETY: a pure query.
    unsafe { bkd_dist_has_nccl() != 0 }
}

impl std::fmt::Debug for ProcessGroup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ProcessGroup")
            .field("rank", &self.rank)
            .field("world_size", &self.world_size)
            .field("timeout", &self.timeout)
            .field("backend", &self.backend)
            .finish()
    }
}

fn check_dense(name: &str, t: &Tensor) -> Result<()> {
    if !t.is_contiguous() {
        return Err(Error::Tensor {
            name: name.into(),
            detail: "not contiguous".into(),
        });
    }
    Ok(())
}

impl ProcessGroup {
    /// Joins the group: rank 0 starts a `TCPStore` on `master_port`, every
    /// rank connects to it and the Gloo group connects all pairs. Blocks
    /// until all `world_size` ranks arrived or `timeout` passed.
    pub fn new_gloo(cfg: &GroupConfig) -> Result<Self> {
        cfg.check_rank()?;
        let host = cstring(crate::vars::MASTER_ADDR, &cfg.master_addr)?;
        let iface = cstring(
            crate::vars::GLOO_SOCKET_IFNAME,
            cfg.socket_ifname.as_deref().unwrap_or(""),
        )?;
        let dhost = cstring(
            crate::vars::MASTER_ADDR,
            cfg.socket_host.as_deref().unwrap_or(""),
        )?;
        let mut raw = std::ptr::null_mut();
        // SAFETY: all strings outlive the call; `raw` is written by the shim
        // (null on error).
        check(unsafe {
            bkd_dist_new_gloo(
                host.as_ptr(),
                cfg.master_port,
                cfg.rank as i32,
                cfg.world_size as i32,
                cfg.timeout_ms(),
                iface.as_ptr(),
                dhost.as_ptr(),
                cfg.threads.min(i32::MAX as usize) as i32,
                &mut raw,
            )
        })?;
        Ok(Self::joined(raw, cfg, Backend::Gloo))
    }

    /// The group the shim returned in `raw` for `cfg`.
    fn joined(raw: *mut RawGroup, cfg: &GroupConfig, backend: Backend) -> Self {
        Self {
            raw,
            rank: cfg.rank,
            world_size: cfg.world_size,
            timeout: cfg.timeout,
            backend,
        }
    }

    /// Joins an NCCL group (rendezvous as [`ProcessGroup::new_gloo`]; the
    /// Gloo socket settings do not apply) whose rank works on CUDA device
    /// `cuda_device`, which it makes current. Fails with an error, not an
    /// abort, on a machine without that device, and in a build without
    /// NCCL ([`has_nccl`]).
    pub fn new_nccl(cfg: &GroupConfig, cuda_device: usize) -> Result<Self> {
        cfg.check_rank()?;
        let host = cstring(crate::vars::MASTER_ADDR, &cfg.master_addr)?;
        let mut raw = std::ptr::null_mut();
        // SAFETY: as in new_gloo.
        check(unsafe {
            bkd_dist_new_nccl(
                host.as_ptr(),
                cfg.master_port,
                cfg.rank as i32,
                cfg.world_size as i32,
                cfg.timeout_ms(),
                cuda_device.min(i32::MAX as usize) as i32,
                &mut raw,
            )
        })?;
        Ok(Self::joined(raw, cfg, Backend::Nccl(cuda_device)))
    }

    /// The group's backend.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// This process's rank.
    pub fn rank(&self) -> usize {
        self.rank
    }

    /// Number of ranks.
    pub fn world_size(&self) -> usize {
        self.world_size
    }

    /// The collective timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// In place: `t ← Σ_ranks t` (same shape and dtype on every rank;
    /// contiguous).
    pub fn all_reduce_sum_(&self, t: &mut Tensor) -> Result<()> {
        check_dense("all_reduce", t)?;
        self.on_device(t, |raw, t| {
            // SAFETY: `t` is a live tensor handle (`torch::Tensor*`) for
            // the call.
            check(unsafe { bkd_dist_allreduce_sum(raw, t.as_mut_ptr()) })
        })
    }

    /// Runs `op` on `t`, or for an NCCL group on a copy of `t` on its CUDA
    /// device that is copied back (NCCL takes device tensors only).
    fn on_device(
        &self,
        t: &mut Tensor,
        op: impl FnOnce(*mut RawGroup, &mut Tensor) -> Result<()>,
    ) -> Result<()> {
        match self.backend {
            Backend::Nccl(d) if t.device() != tch::Device::Cuda(d) => {
                let mut on = t.f_to_device(tch::Device::Cuda(d))?;
                op(self.raw, &mut on)?;
                tch::no_grad(|| t.f_copy_(&on))?;
                Ok(())
            }
            _ => op(self.raw, t),
        }
    }

    /// In place: `t ← t of rank root` on every rank.
    pub fn broadcast_(&self, t: &mut Tensor, root: usize) -> Result<()> {
        check_dense("broadcast", t)?;
        if root >= self.world_size {
            return Err(Error::Tensor {
                name: "broadcast".into(),
                detail: format!("root {root} not below world size {}", self.world_size),
            });
        }
        self.on_device(t, |raw, t| {
            // SAFETY: as in all_reduce_sum_.
            check(unsafe { bkd_dist_broadcast(raw, t.as_mut_ptr(), root as i32) })
        })
    }

    /// Returns once every rank has called it.
    pub fn barrier(&self) -> Result<()> {
        // SAFETY: the group is live.
        check(unsafe { bkd_dist_barrier(self.raw) })
    }

    /// Averages `tensors` over the ranks in place (`t ← Σ t / world`),
    /// flattened into buckets of at most `bucket_bytes` (one all-reduce per
    /// bucket; a tensor larger than a bucket gets one of its own).
    /// Consecutive tensors of one dtype and device share a bucket. Every
    /// rank passes the same list (names, shapes, dtypes) in the same order.
    pub fn all_reduce_mean_(&self, tensors: &[Tensor], bucket_bytes: usize) -> Result<()> {
        let w = self.world_size as f64;
        self.bucketed(tensors, bucket_bytes, |flat| {
            self.all_reduce_sum_(flat)?;
            if w != 1.0 {
                let _ = flat.f_div_scalar_(w)?;
            }
            Ok(())
        })
    }

    /// Overwrites `tensors` with rank `root`'s values (bucketed as in
    /// [`ProcessGroup::all_reduce_mean_`]).
    pub fn broadcast_all_(
        &self,
        tensors: &[Tensor],
        root: usize,
        bucket_bytes: usize,
    ) -> Result<()> {
        self.bucketed(tensors, bucket_bytes, |flat| self.broadcast_(flat, root))
    }

    fn bucketed(
        &self,
        tensors: &[Tensor],
        bucket_bytes: usize,
        mut op: impl FnMut(&mut Tensor) -> Result<()>,
    ) -> Result<()> {
        tch::no_grad(|| {
            let mut start = 0;
            while start < tensors.len() {
                let kind = tensors[start].kind();
                let device = tensors[start].device();
                let elt = kind_bytes(kind);
                let mut end = start;
                let mut bytes = 0usize;
                while end < tensors.len()
                    && tensors[end].kind() == kind
                    && tensors[end].device() == device
                    && (end == start || bytes + tensors[end].numel() * elt <= bucket_bytes)
                {
                    bytes += tensors[end].numel() * elt;
                    end += 1;
                }
                let group = &tensors[start..end];
                let views: Vec<Tensor> = group.iter().map(|t| t.reshape([-1])).collect();
                let mut flat = Tensor::f_cat(&views, 0)?;
                op(&mut flat)?;
                let mut offset = 0i64;
                for t in group {
                    let n = t.numel() as i64;
                    let part = flat.narrow(0, offset, n).view_as(t);
                    t.shallow_clone().f_copy_(&part)?;
                    offset += n;
                }
                start = end;
            }
            Ok(())
        })
    }

    /// Synchronised BatchNorm in training mode (PyTorch's `SyncBatchNorm`):
    /// normalises `xs` (N×C×…) with the mean and biased variance of all
    /// ranks' batches together (two all-reduces of C values in the forward
    /// pass) and updates `running_mean` / `running_var` with them (unbiased
    /// variance, `momentum` as PyTorch's: `r ← (1 − m)·r + m·stat`); its
    /// backward pass all-reduces Σdy and Σdy·x̂ per channel, so the input
    /// gradient is the global batch's. `weight`/`bias` get this rank's own
    /// gradient sums, which the data-parallel gradient average then turns
    /// into the global batch's. Every rank must call it the same number of
    /// times in the same order (the same network), and the group must
    /// outlive the backward pass. Statistics are computed in fp32 (sums
    /// all-reduced in fp64); the output has `xs`'s dtype.
    #[allow(clippy::too_many_arguments)]
    pub fn sync_batch_norm(
        &self,
        xs: &Tensor,
        weight: Option<&Tensor>,
        bias: Option<&Tensor>,
        running_mean: Option<&Tensor>,
        running_var: Option<&Tensor>,
        momentum: f64,
        eps: f64,
    ) -> Result<Tensor> {
        fn ptr(t: Option<&Tensor>) -> *mut C_tensor {
            t.map_or(std::ptr::null_mut(), |t| t.as_ptr() as *mut C_tensor)
        }
        let mut out: *mut C_tensor = std::ptr::null_mut();
        // SAFETY: every handle is a live `torch::Tensor*` for the call (the
        // shim copies the at::Tensor it points to, updating the running
        // statistics' storage in place, which tch's API allows through a
        // shared handle); on success `out` is a new handle that the
        // returned Tensor owns and frees.
        check(unsafe {
            bkd_dist_sync_batch_norm(
                self.raw,
                xs.as_ptr() as *mut C_tensor,
                ptr(weight),
                ptr(bias),
                ptr(running_mean),
                ptr(running_var),
                momentum,
                eps,
                &mut out,
            )
        })?;
        // SAFETY: `out` is non-null on success and owned by nobody else.
        Ok(unsafe { Tensor::from_ptr(out) })
    }

    /// Shuts the group down now, reporting a failure (dropping does the
    /// same, silently).
    pub fn shutdown(mut self) -> Result<()> {
        let raw = std::mem::replace(&mut self.raw, std::ptr::null_mut());
        // SAFETY: `raw` is the live group, freed exactly once (Drop sees null).
        check(unsafe { bkd_dist_free(raw) })
    }
}

fn kind_bytes(k: Kind) -> usize {
    match k {
        Kind::Double | Kind::Int64 | Kind::ComplexFloat => 8,
        Kind::Float | Kind::Int => 4,
        Kind::Half | Kind::BFloat16 | Kind::Int16 => 2,
        Kind::ComplexDouble => 16,
        _ => 1,
    }
}

impl Drop for ProcessGroup {
    fn drop(&mut self) {
        if !self.raw.is_null() {
            // SAFETY: the live group, freed once.
            let _ = check(unsafe { bkd_dist_free(self.raw) });
            self.raw = std::ptr::null_mut();
        }
    }
}

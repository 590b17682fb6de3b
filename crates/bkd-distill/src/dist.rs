//! Data-parallel training (`docs/distributed.md`): the run's distributed
//! settings (`[dist]`), and [`Dist`], the handle the loop takes — one
//! process (the default), or a rank of a c10d process group
//! ([`bkd_dist::ProcessGroup`]).
//!
//! With W ranks and `loader.batch_size = b`, one step consumes a global
//! batch of W·b samples: the epoch's order is the one a single process
//! would use (`bkd_data::loader::epoch_order`, a function of seed and
//! epoch), global batch k is `order[k·W·b .. (k+1)·W·b]`, and rank r reads
//! its slice `[k·W·b + r·b, k·W·b + (r+1)·b)`. After backward the
//! gradients are averaged over the ranks (bucketed all-reduce), so every
//! rank takes the same optimiser step, and that step equals a single
//! process's with batch W·b wherever the per-sample losses do not depend
//! on the rest of the batch. BatchNorm in training mode does, unless its
//! statistics are those of the global batch: `batch_norm = "sync"`
//! (synchronised BatchNorm, [`ProcessGroup::sync_batch_norm`]) or
//! `"frozen"` (running statistics).

use crate::objective::ObjectivePart;
use std::rc::Rc;

use bkd_dist::ProcessGroup;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::error::{Error, Result};

/// How BatchNorm behaves when training (TOML `[dist] batch_norm`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BatchNormMode {
    /// Batch statistics of each rank's own b samples, running statistics
    /// updated per rank (rank 0's are the ones saved). The default, as
    /// PyTorch DDP without SyncBatchNorm.
    #[default]
    PerRank,
    /// Student and KD modules run in evaluation mode during training:
    /// BatchNorm normalises with (and keeps) its running statistics, so a
    /// sample's loss does not depend on its batch and W ranks × b equal one
    /// process × W·b. Evaluation mode also switches off dropout and the
    /// IB's sampling, so it needs `model.dropout = 0` and is meant for
    /// fine-tuning from weights with meaningful statistics and for
    /// equivalence checks.
    Frozen,
    /// Synchronised BatchNorm, as the reference trains
    /// (`torch.nn.SyncBatchNorm`): every training-mode BatchNorm of the
    /// student and the KD modules normalises with the statistics of all
    /// ranks' batches together (all-reduced in its forward pass, its input
    /// gradient all-reduced in backward), and every rank updates the same
    /// running statistics. With dropout 0 and no sampling (variant `none`,
    /// `model.dropout = 0`) W ranks × b then equal one process × W·b up to
    /// float rounding. Costs three small all-reduces per BatchNorm layer
    /// and step (two in forward, one in backward). In a single process it is plain BatchNorm.
    Sync,
}

/// Distributed settings (TOML table `[dist]`); they apply to a single
/// process as well, so a one-process run and a W-rank run of one config
/// train the same way.
///
/// ```text
/// batch_norm = "per_rank"   # or "sync", "frozen"
/// bucket_mb = 25.0          # gradient all-reduce bucket size
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistSettings {
    /// BatchNorm in training (default per rank).
    pub batch_norm: BatchNormMode,
    /// Gradients are flattened into buckets of at most this many MB (2^20
    /// bytes) and all-reduced one bucket at a time (default 25, PyTorch
    /// DDP's `bucket_cap_mb`).
    pub bucket_mb: f64,
}

impl Default for DistSettings {
    fn default() -> Self {
        Self {
            batch_norm: BatchNormMode::PerRank,
            bucket_mb: 25.0,
        }
    }
}

impl DistSettings {
    /// Checks the values (and `model.dropout` for the frozen mode).
    pub fn validate(&self, model_dropout: f64) -> Result<()> {
        if !(self.bucket_mb.is_finite() && self.bucket_mb > 0.0 && self.bucket_mb <= 4096.0) {
            return Err(Error::config(
                "dist.bucket_mb",
                format!("must be in (0, 4096], got {}", self.bucket_mb),
            ));
        }
        if self.batch_norm == BatchNormMode::Frozen && model_dropout != 0.0 {
            return Err(Error::config(
                "dist.batch_norm",
                format!(
                    "\"frozen\" trains in evaluation mode, which also switches dropout off; \
                     set model.dropout = 0 (it is {})",
                    model_dropout
                ),
            ));
        }
        Ok(())
    }

    /// The bucket size in bytes.
    pub fn bucket_bytes(&self) -> usize {
        (self.bucket_mb * 1024.0 * 1024.0) as usize
    }
}

/// Where the loop runs: one process, or one rank of a process group.
#[derive(Debug, Default)]
pub struct Dist {
    group: Option<Rc<ProcessGroup>>,
}

impl Dist {
    /// A single process (world size 1, no collectives).
    pub fn single() -> Self {
        Self { group: None }
    }

    /// A rank of `group` (a group of size 1 behaves as [`Dist::single`]).
    pub fn new(group: ProcessGroup) -> Self {
        Self {
            group: Some(Rc::new(group)),
        }
    }

    /// Joins the job described by the torchrun environment
    /// (`bkd_dist::DistEnv`) with this collective timeout, or a single
    /// process when `WORLD_SIZE` is unset.
    pub fn from_env(timeout: std::time::Duration) -> Result<Self> {
        Self::from_env_with(timeout, bkd_dist::Backend::Gloo)
    }

    /// [`Dist::from_env`] with the given backend (`Backend::Nccl(d)`: this
    /// rank works on CUDA device d).
    pub fn from_env_with(timeout: std::time::Duration, backend: bkd_dist::Backend) -> Result<Self> {
        match bkd_dist::DistEnv::from_env()? {
            None => Ok(Self::single()),
            Some(env) if env.world_size == 1 => Ok(Self::single()),
            Some(env) => {
                let cfg = bkd_dist::GroupConfig::from_env(&env, timeout);
                Ok(Self::new(match backend {
                    bkd_dist::Backend::Gloo => ProcessGroup::new_gloo(&cfg)?,
                    bkd_dist::Backend::Nccl(d) => ProcessGroup::new_nccl(&cfg, d)?,
                }))
            }
        }
    }

    /// This process's rank.
    pub fn rank(&self) -> usize {
        self.group.as_ref().map_or(0, |g| g.rank())
    }

    /// Number of ranks.
    pub fn world_size(&self) -> usize {
        self.group.as_ref().map_or(1, |g| g.world_size())
    }

    /// Whether this is rank 0 (the one that logs, validates and saves).
    pub fn is_main(&self) -> bool {
        self.rank() == 0
    }

    /// The process group, if distributed.
    pub fn group(&self) -> Option<&ProcessGroup> {
        self.group.as_deref().filter(|g| g.world_size() > 1)
    }

    /// The synchronised-BatchNorm hook for this group (`None` in a single
    /// process, where synchronised BatchNorm is plain BatchNorm): install it
    /// with `bkd_nn::install_batch_norm_sync` around the training steps.
    pub fn batch_norm_sync(&self) -> Option<Rc<dyn bkd_nn::BatchNormSync>> {
        let g = self.group.as_ref().filter(|g| g.world_size() > 1)?;
        Some(Rc::new(GroupBatchNorm(Rc::clone(g))))
    }

    /// This rank's sample indices of an epoch: `order` (the whole epoch's
    /// order) cut into `per_epoch` global batches of `world · b`, of which
    /// this rank takes slice `rank` of each (see the module docs).
    pub fn shard(&self, order: &[usize], per_epoch: usize, b: usize) -> Vec<usize> {
        shard(order, per_epoch, b, self.rank(), self.world_size())
    }

    /// Overwrites `tensors` (all variables, buffers included) with rank
    /// 0's values.
    pub fn broadcast_from_main(&self, tensors: &[Tensor], bucket_bytes: usize) -> Result<()> {
        if let Some(g) = self.group() {
            g.broadcast_all_(tensors, 0, bucket_bytes)?;
        }
        Ok(())
    }

    /// Averages the defined gradients of `params` over the ranks (every
    /// rank has the same parameters, hence the same list). Which gradients
    /// are defined is checked to agree across the ranks first (a term that
    /// ran on some ranks only would otherwise misalign the buckets): a
    /// parameter with a gradient on some ranks only is an error naming it.
    pub fn average_gradients(
        &self,
        params: &[(String, Tensor)],
        bucket_bytes: usize,
    ) -> Result<()> {
        if let Some(g) = self.group() {
            let grads: Vec<Tensor> = params.iter().map(|(_, p)| p.grad()).collect();
            let defined: Vec<f32> = grads
                .iter()
                .map(|g| f32::from(u8::from(g.defined())))
                .collect();
            let mut count = Tensor::from_slice(&defined);
            g.all_reduce_sum_(&mut count)?;
            let count = Vec::<f32>::try_from(&count)?;
            let w = self.world_size() as f32;
            if let Some(i) = count.iter().position(|c| *c != 0.0 && *c != w) {
                return Err(Error::Optim(format!(
                    "parameter '{}' has a gradient on {} of {} ranks this step; \
                     data-parallel training needs the same graph on every rank",
                    params[i].0, count[i], w
                )));
            }
            let grads: Vec<Tensor> = grads.into_iter().filter(|g| g.defined()).collect();
            g.all_reduce_mean_(&grads, bucket_bytes)?;
        }
        Ok(())
    }

    /// Replaces each part's value by its mean over the ranks (the global
    /// batch's objective, which is what is logged and guarded).
    pub fn average_parts(&self, parts: &mut [ObjectivePart]) -> Result<()> {
        if let Some(g) = self.group() {
            let values: Vec<f64> = parts.iter().map(|p| p.value).collect();
            let t = Tensor::from_slice(&values);
            g.all_reduce_mean_(std::slice::from_ref(&t), usize::MAX)?;
            let mean = Vec::<f64>::try_from(&t)?;
            for (p, v) in parts.iter_mut().zip(mean) {
                p.value = v;
            }
        }
        Ok(())
    }

    /// The stop signal every rank agrees on at this step boundary: in a
    /// single process the one this process received
    /// ([`bkd_core::stop::requested`]); across ranks the first of
    /// [`bkd_core::stop::Signal::ALL`] that any rank received (one small
    /// all-reduce per step), so that every rank stops at the same step.
    pub fn stop_requested(&self) -> Result<Option<bkd_core::stop::Signal>> {
        let local = bkd_core::stop::requested();
        let Some(g) = self.group() else {
            return Ok(local);
        };
        let mut hot = [0f32; 3];
        if let Some(s) = local {
            hot[s.index()] = 1.0;
        }
        let mut t = Tensor::from_slice(&hot);
        g.all_reduce_sum_(&mut t)?;
        let sum = Vec::<f32>::try_from(&t)?;
        Ok(bkd_core::stop::Signal::ALL
            .into_iter()
            .find(|s| sum[s.index()] > 0.0))
    }

    /// Waits for every rank.
    pub fn barrier(&self) -> Result<()> {
        if let Some(g) = self.group() {
            g.barrier()?;
        }
        Ok(())
    }
}

/// Synchronised BatchNorm over a process group ([`Dist::batch_norm_sync`]).
struct GroupBatchNorm(Rc<ProcessGroup>);

impl bkd_nn::BatchNormSync for GroupBatchNorm {
    fn batch_norm(
        &self,
        xs: &Tensor,
        bn: &bkd_nn::BatchNorm2d,
    ) -> std::result::Result<Tensor, String> {
        self.0
            .sync_batch_norm(
                xs,
                bn.ws.as_ref(),
                bn.bs.as_ref(),
                Some(&bn.running_mean),
                Some(&bn.running_var),
                bn.momentum,
                bn.eps,
            )
            .map_err(|e| e.to_string())
    }
}

/// [`Dist::shard`] for an explicit rank and world size.
pub fn shard(order: &[usize], per_epoch: usize, b: usize, rank: usize, world: usize) -> Vec<usize> {
    let gb = world * b;
    (0..per_epoch)
        .filter(|k| (k + 1) * gb <= order.len())
        .flat_map(|k| {
            order[k * gb + rank * b..k * gb + (rank + 1) * b]
                .iter()
                .copied()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_are_disjoint_slices_of_the_global_batches() {
        let order: Vec<usize> = (100..111).collect(); // 11 samples
        let (b, w) = (2, 2);
        let per_epoch = order.len() / (w * b); // 2 global batches
        let s0 = shard(&order, per_epoch, b, 0, w);
        let s1 = shard(&order, per_epoch, b, 1, w);
        assert_eq!(s0, vec![100, 101, 104, 105]);
        assert_eq!(s1, vec![102, 103, 106, 107]);
        // One rank: the order itself, cut to whole batches.
        assert_eq!(shard(&order, 5, 2, 0, 1), order[..10].to_vec());
    }

    #[test]
    fn frozen_needs_no_dropout() {
        let s = DistSettings {
            batch_norm: BatchNormMode::Frozen,
            ..DistSettings::default()
        };
        assert!(s.validate(0.0).is_ok());
        let e = s.validate(0.5).unwrap_err();
        assert!(e.to_string().contains("dist.batch_norm"), "{e}");
        let e = DistSettings {
            bucket_mb: 0.0,
            ..DistSettings::default()
        }
        .validate(0.0)
        .unwrap_err();
        assert!(e.to_string().contains("dist.bucket_mb"), "{e}");
    }
}

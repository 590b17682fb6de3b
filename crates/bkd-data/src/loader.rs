//! The batch loader: samples built in worker threads (plain `Vec<f32>`),
//! reassembled in a deterministic order, collated into `tch` tensors on the
//! consuming thread. Bounded prefetch (at most `prefetch` samples in flight
//! or waiting), a seed- and epoch-dependent shuffle, `drop_last`, and a
//! per-epoch [`SkipReport`] of the bad inputs that were skipped.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::thread::JoinHandle;

use bkd_buckets::facts::SceneFacts;
use crossbeam_channel::{Receiver, Sender, bounded};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::error::{Error, Result, SkipReport};
use crate::npz::FEATURE_DIM;
use crate::sample::{Dataset, Sample, SampleId};

/// Loader options. Defaults: batch 32, 2 workers, prefetch 64 samples,
/// shuffled with seed 0, `drop_last` false.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoaderConfig {
    /// Samples per batch (default 32).
    pub batch_size: usize,
    /// Worker threads (default 2).
    pub workers: usize,
    /// Samples in flight or waiting at most (default 64); memory stays
    /// bounded by this many built samples.
    pub prefetch: usize,
    /// Shuffle each epoch (default true).
    pub shuffle: bool,
    /// Shuffle seed (default 0); epoch e uses a seed derived from (seed, e).
    pub seed: u64,
    /// Drop a final batch smaller than `batch_size` (default false).
    pub drop_last: bool,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        LoaderConfig {
            batch_size: 32,
            workers: 2,
            prefetch: 64,
            shuffle: true,
            seed: 0,
            drop_last: false,
        }
    }
}

/// A collated batch. Shapes (B = batch size, H×W = image size, S = BEV side,
/// O = max obstacles):
///
/// | field | shape | dtype |
/// |---|---|---|
/// | image | B×3×H×W | f32 (ImageNet-normalised) |
/// | state | B×9 | f32 |
/// | target_point | B×2 | f32 (ego frame, m) |
/// | waypoints | B×4×2 | f32 (ego frame, m) |
/// | speed | B | f32 (m/s) |
/// | controls | B×3 | f32 (throttle, steer, brake) |
/// | action_index | B | i64 |
/// | future_action_index | B×4 | i64 |
/// | has_expert | B | f32 0/1 |
/// | expert_value | B | f32 |
/// | expert_features | B×1536 | f32 |
/// | future_features | B×4×1536 | f32 |
/// | obstacle_pos / obstacle_vel / obstacle_extent | B×O×2 | f32 |
/// | obstacle_class | B×O | i64 (0 vehicle, 1 walker, 2 static hazard) |
/// | obstacle_mask | B×O | f32 (1 valid, 0 pad) |
/// | bev | B×6×S×S | f32 |
#[derive(Debug)]
pub struct Batch {
    /// B×3×H×W.
    pub image: Tensor,
    /// B×9.
    pub state: Tensor,
    /// B×2.
    pub target_point: Tensor,
    /// B×4×2.
    pub waypoints: Tensor,
    /// B.
    pub speed: Tensor,
    /// B×3.
    pub controls: Tensor,
    /// B (i64).
    pub action_index: Tensor,
    /// B×4 (i64).
    pub future_action_index: Tensor,
    /// B (f32 0/1).
    pub has_expert: Tensor,
    /// B.
    pub expert_value: Tensor,
    /// B×1536.
    pub expert_features: Tensor,
    /// B×4×1536.
    pub future_features: Tensor,
    /// B×O×2.
    pub obstacle_pos: Tensor,
    /// B×O×2.
    pub obstacle_vel: Tensor,
    /// B×O×2.
    pub obstacle_extent: Tensor,
    /// B×O (i64).
    pub obstacle_class: Tensor,
    /// B×O (f32 1 valid / 0 pad).
    pub obstacle_mask: Tensor,
    /// B×6×S×S.
    pub bev: Tensor,
    /// Scene facts per sample.
    pub facts: Vec<SceneFacts>,
    /// Sample ids (clip, frame).
    pub ids: Vec<SampleId>,
}

impl Batch {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// `true` for an empty batch.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Moves every tensor to a device.
    pub fn to_device(&self, d: tch::Device) -> Batch {
        Batch {
            image: self.image.to_device(d),
            state: self.state.to_device(d),
            target_point: self.target_point.to_device(d),
            waypoints: self.waypoints.to_device(d),
            speed: self.speed.to_device(d),
            controls: self.controls.to_device(d),
            action_index: self.action_index.to_device(d),
            future_action_index: self.future_action_index.to_device(d),
            has_expert: self.has_expert.to_device(d),
            expert_value: self.expert_value.to_device(d),
            expert_features: self.expert_features.to_device(d),
            future_features: self.future_features.to_device(d),
            obstacle_pos: self.obstacle_pos.to_device(d),
            obstacle_vel: self.obstacle_vel.to_device(d),
            obstacle_extent: self.obstacle_extent.to_device(d),
            obstacle_class: self.obstacle_class.to_device(d),
            obstacle_mask: self.obstacle_mask.to_device(d),
            bev: self.bev.to_device(d),
            facts: self.facts.clone(),
            ids: self.ids.clone(),
        }
    }
}

fn tensor_f32(v: &[f32], shape: &[i64]) -> Result<Tensor> {
    Ok(Tensor::from_slice(v).f_reshape(shape)?)
}
fn tensor_i64(v: &[i64], shape: &[i64]) -> Result<Tensor> {
    Ok(Tensor::from_slice(v).f_reshape(shape)?.to_kind(Kind::Int64))
}

/// Collates samples into a [`Batch`], padding obstacles to `max_obstacles`.
/// All samples must share image and BEV sizes.
pub fn collate(samples: &[Sample], max_obstacles: usize) -> Result<Batch> {
    let b = samples.len();
    let first = samples
        .first()
        .ok_or_else(|| Error::Config("collate: empty batch".into()))?;
    let (h, w) = first.image_hw;
    let s = first.bev_size;
    if samples
        .iter()
        .any(|x| x.image_hw != (h, w) || x.bev_size != s || x.image.len() != 3 * h * w)
    {
        return Err(Error::Config(
            "collate: samples differ in image or BEV size".into(),
        ));
    }
    let o = max_obstacles;
    let mut image = Vec::with_capacity(b * 3 * h * w);
    let mut bev = Vec::with_capacity(b * 6 * s * s);
    let (mut state, mut tp, mut wp, mut speed, mut ctl) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut act, mut fact, mut has, mut val, mut feat, mut ffeat) = (
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::with_capacity(b * FEATURE_DIM),
        Vec::with_capacity(b * 4 * FEATURE_DIM),
    );
    let mut opos = vec![0f32; b * o * 2];
    let mut ovel = vec![0f32; b * o * 2];
    let mut oext = vec![0f32; b * o * 2];
    let mut ocls = vec![0i64; b * o];
    let mut omask = vec![0f32; b * o];
    for (k, x) in samples.iter().enumerate() {
        image.extend_from_slice(&x.image);
        bev.extend_from_slice(&x.bev);
        state.extend_from_slice(&x.state);
        tp.extend_from_slice(&x.target_point);
        wp.extend(x.waypoints.iter().flatten());
        speed.push(x.speed);
        ctl.extend_from_slice(&x.controls);
        act.push(x.action_index);
        fact.extend_from_slice(&x.future_action_index);
        has.push(if x.has_expert { 1.0 } else { 0.0 });
        val.push(x.expert_value);
        feat.extend_from_slice(&x.expert_features);
        ffeat.extend_from_slice(&x.future_features);
        for (j, ob) in x.obstacles.iter().take(o).enumerate() {
            let at = (k * o + j) * 2;
            opos[at..at + 2].copy_from_slice(&ob.pos);
            ovel[at..at + 2].copy_from_slice(&ob.vel);
            oext[at..at + 2].copy_from_slice(&ob.extent);
            ocls[k * o + j] = ob.class;
            omask[k * o + j] = 1.0;
        }
    }
    let (bi, oi, si) = (b as i64, o as i64, s as i64);
    Ok(Batch {
        image: tensor_f32(&image, &[bi, 3, h as i64, w as i64])?,
        state: tensor_f32(&state, &[bi, 9])?,
        target_point: tensor_f32(&tp, &[bi, 2])?,
        waypoints: tensor_f32(&wp, &[bi, 4, 2])?,
        speed: tensor_f32(&speed, &[bi])?,
        controls: tensor_f32(&ctl, &[bi, 3])?,
        action_index: tensor_i64(&act, &[bi])?,
        future_action_index: tensor_i64(&fact, &[bi, 4])?,
        has_expert: tensor_f32(&has, &[bi])?,
        expert_value: tensor_f32(&val, &[bi])?,
        expert_features: tensor_f32(&feat, &[bi, FEATURE_DIM as i64])?,
        future_features: tensor_f32(&ffeat, &[bi, 4, FEATURE_DIM as i64])?,
        obstacle_pos: tensor_f32(&opos, &[bi, oi, 2])?,
        obstacle_vel: tensor_f32(&ovel, &[bi, oi, 2])?,
        obstacle_extent: tensor_f32(&oext, &[bi, oi, 2])?,
        obstacle_class: tensor_i64(&ocls, &[bi, oi])?,
        obstacle_mask: tensor_f32(&omask, &[bi, oi])?,
        bev: tensor_f32(&bev, &[bi, 6, si, si])?,
        facts: samples.iter().map(|x| x.facts.clone()).collect(),
        ids: samples.iter().map(|x| x.id.clone()).collect(),
    })
}

/// The sample order of an epoch: identity, or a shuffle seeded by
/// `(seed, epoch)` (SplitMix-style mixing, then ChaCha8).
pub fn epoch_order(n: usize, cfg: &LoaderConfig, epoch: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    if cfg.shuffle {
        let mut z = cfg.seed ^ epoch.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(z));
    }
    order
}

/// The loader: a dataset shared with worker threads.
#[derive(Debug, Clone)]
pub struct Loader {
    dataset: Arc<Dataset>,
    cfg: LoaderConfig,
}

impl Loader {
    /// A loader over a dataset.
    pub fn new(dataset: Arc<Dataset>, cfg: LoaderConfig) -> Result<Loader> {
        if cfg.batch_size == 0 || cfg.workers == 0 || cfg.prefetch == 0 {
            return Err(Error::Config(format!(
                "batch_size ({}), workers ({}) and prefetch ({}) must be ≥ 1",
                cfg.batch_size, cfg.workers, cfg.prefetch
            )));
        }
        if cfg.workers > 1024 || cfg.batch_size > 1 << 20 || cfg.prefetch > 1 << 20 {
            return Err(Error::Config(format!(
                "batch_size {}, workers {}, prefetch {}: out of range",
                cfg.batch_size, cfg.workers, cfg.prefetch
            )));
        }
        Ok(Loader { dataset, cfg })
    }

    /// The dataset.
    pub fn dataset(&self) -> &Dataset {
        &self.dataset
    }

    /// Starts epoch `epoch`: an iterator of batches. Skipped samples do not
    /// leave holes: batches are filled from the following samples, so every
    /// batch but the last has `batch_size` samples.
    pub fn epoch(&self, epoch: u64) -> EpochIter {
        self.epoch_with_order(epoch, epoch_order(self.dataset.len(), &self.cfg, epoch))
    }

    /// As [`Loader::epoch`], over the sample indices `order` instead of the
    /// epoch's own order (a distributed rank's shard of it; indices must be
    /// below the dataset's length). `epoch` still seeds the per-sample
    /// augmentation.
    pub fn epoch_with_order(&self, epoch: u64, order: Vec<usize>) -> EpochIter {
        let window = self.cfg.prefetch.max(self.cfg.workers).max(1);
        let (job_tx, job_rx) = bounded::<(usize, usize)>(window);
        let (res_tx, res_rx) = bounded::<(usize, Result<Sample>)>(window);
        let workers = (0..self.cfg.workers)
            .map(|_| {
                let ds = Arc::clone(&self.dataset);
                let rx: Receiver<(usize, usize)> = job_rx.clone();
                let tx: Sender<(usize, Result<Sample>)> = res_tx.clone();
                std::thread::spawn(move || {
                    for (seq, k) in rx {
                        if tx.send((seq, ds.get_for_epoch(k, epoch))).is_err() {
                            break;
                        }
                    }
                })
            })
            .collect();
        let samples = order.len();
        let mut batcher = Batcher {
            dataset: Arc::clone(&self.dataset),
            cfg: self.cfg.clone(),
            order,
            issued: 0,
            next: 0,
            window,
            job_tx: Some(job_tx),
            job_rx,
            res_rx,
            pending: BTreeMap::new(),
            workers,
            report: SkipReport::default(),
            done: false,
        };
        // The collating thread: orders samples, fills batches and builds
        // their tensors one batch ahead of the caller, so collation too
        // overlaps the caller's compute.
        let (tx, rx) = bounded::<(Option<Result<Batch>>, SkipReport)>(1);
        let collator = std::thread::spawn(move || {
            loop {
                let b = batcher.next_batch();
                let delta = std::mem::take(&mut batcher.report);
                let end = b.is_none();
                if tx.send((b, delta)).is_err() || end {
                    break;
                }
            }
        });
        EpochIter {
            rx: Some(rx),
            collator: Some(collator),
            report: SkipReport::default(),
            samples,
            done: false,
        }
    }
}

/// One epoch's batches; [`EpochIter::report`] gives the skips so far (the
/// whole epoch's once the iterator is exhausted).
///
/// Threads: `workers` sample builders, fed `prefetch` sample indices ahead
/// of the batch being filled, and one collating thread that reorders their
/// results by sequence number and builds each batch's tensors while the
/// caller still works on the previous batch (one finished batch waits at
/// most). The caller's `next()` only receives.
pub struct EpochIter {
    rx: Option<Receiver<(Option<Result<Batch>>, SkipReport)>>,
    collator: Option<JoinHandle<()>>,
    report: SkipReport,
    samples: usize,
    done: bool,
}

impl EpochIter {
    /// Skips (and successes) counted so far this epoch (up to the batches
    /// received).
    pub fn report(&self) -> &SkipReport {
        &self.report
    }

    /// Number of samples in this epoch's order.
    pub fn samples(&self) -> usize {
        self.samples
    }
}

impl Iterator for EpochIter {
    type Item = Result<Batch>;

    fn next(&mut self) -> Option<Result<Batch>> {
        if self.done {
            return None;
        }
        match self.rx.as_ref().map(|rx| rx.recv()) {
            Some(Ok((b, delta))) => {
                self.report.merge(&delta);
                if b.as_ref().is_none_or(|r| r.is_err()) {
                    self.done = true;
                }
                b
            }
            _ => {
                self.done = true;
                None
            }
        }
    }
}

impl Drop for EpochIter {
    fn drop(&mut self) {
        // Closing the channel stops the collator at its next send; it then
        // drops its batcher, which stops and joins the workers.
        self.rx = None;
        if let Some(h) = self.collator.take() {
            let _ = h.join();
        }
    }
}

/// The epoch's state on the collating thread.
struct Batcher {
    dataset: Arc<Dataset>,
    cfg: LoaderConfig,
    order: Vec<usize>,
    issued: usize,
    next: usize,
    window: usize,
    job_tx: Option<Sender<(usize, usize)>>,
    job_rx: Receiver<(usize, usize)>,
    res_rx: Receiver<(usize, Result<Sample>)>,
    pending: BTreeMap<usize, Result<Sample>>,
    workers: Vec<JoinHandle<()>>,
    report: SkipReport,
    done: bool,
}

impl Batcher {
    /// The next sample in order (blocking), or `None` at the end.
    fn next_sample(&mut self) -> Option<Result<Sample>> {
        if self.next >= self.order.len() {
            return None;
        }
        // Keep at most `window` samples issued but not yet consumed.
        if let Some(tx) = &self.job_tx {
            while self.issued < self.order.len() && self.issued < self.next + self.window {
                if tx.send((self.issued, self.order[self.issued])).is_err() {
                    break;
                }
                self.issued += 1;
            }
        }
        loop {
            if let Some(r) = self.pending.remove(&self.next) {
                self.next += 1;
                return Some(r);
            }
            match self.res_rx.recv() {
                Ok((seq, r)) => {
                    self.pending.insert(seq, r);
                }
                Err(_) => {
                    self.next = self.order.len();
                    return Some(Err(Error::Config("loader workers stopped".into())));
                }
            }
        }
    }
}

impl Batcher {
    /// The next batch (blocking), `None` at the end; a strict-mode failure
    /// ends the epoch after it is returned.
    fn next_batch(&mut self) -> Option<Result<Batch>> {
        if self.done {
            return None;
        }
        let mut batch = Vec::with_capacity(self.cfg.batch_size);
        while batch.len() < self.cfg.batch_size {
            match self.next_sample() {
                None => break,
                Some(Ok(s)) => {
                    self.report.ok += 1;
                    s.notes.record(&s.id.clip, &mut self.report);
                    batch.push(s);
                }
                Some(Err(e)) => {
                    if e.skip_reason().is_some() && !self.dataset.cfg.strict {
                        self.report.record(&e);
                    } else {
                        self.done = true;
                        return Some(Err(e));
                    }
                }
            }
        }
        if batch.is_empty() || (self.cfg.drop_last && batch.len() < self.cfg.batch_size) {
            self.done = true;
            return None;
        }
        Some(collate(&batch, self.dataset.cfg.max_obstacles))
    }
}

impl Drop for Batcher {
    fn drop(&mut self) {
        // Close and empty the job queue: workers finish the sample in hand
        // and stop. The result channel holds `window` results, at least the
        // number outstanding, so no worker blocks on sending.
        self.job_tx = None;
        while self.job_rx.try_recv().is_ok() {}
        for h in self.workers.drain(..) {
            let _ = h.join();
        }
    }
}

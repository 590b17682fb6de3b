//! One TCP training sample from a Bench2Drive clip, built as the reference
//! does (docs/data.md, "The reference's TCP
//! sample"), plus what the KD code needs (docs/method.md, "SWD inputs"):
//! obstacles, scene facts and the BEV raster. [`Dataset`] holds the index.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use bkd_buckets::facts::SceneFacts;
use bkd_tcp::actions::nearest_action;
use bkd_tcp::input::{STATE_DIM, state_vector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::anno::{MAX_SPEED, read_frame, validate_frame};
use crate::augment::AugmentConfig;
use crate::camera::Camera;
use crate::clip::{Clip, FUTURE_OFFSETS, discover_checked, read_list};
use crate::error::{CacheCounters, Error, Result, SkipReason, SkipReport};
use crate::geometry::EgoFrame;
use crate::image::{ImageConfig, jpeg_size, normalise};
use crate::npz::{FEATURE_DIM, read_expert};
use crate::scene::{
    BevConfig, Obstacle, TriggerRule, all_obstacles, bev_raster, nearest_obstacles, scene_facts,
};
use crate::source::ImageSource;
use crate::track::TrackCache;

/// Reader options. Defaults: image 256×900 `exact` path, BEV 180×180 at
/// 0.25 m/px, 32 obstacles within 25 m, trigger lookahead 4 m, no
/// augmentation, lenient (skip bad input).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// Camera image options.
    pub image: ImageConfig,
    /// BEV raster options.
    pub bev: BevConfig,
    /// Most obstacles kept per sample (default 32).
    pub max_obstacles: usize,
    /// Obstacle radius around the ego, metres (default 25).
    pub obstacle_radius: f32,
    /// Turn skips into errors naming the file and field (default false).
    pub strict: bool,
    /// Path length ahead of the ego tested against stop-sign and light
    /// trigger volumes, metres (default 4, the leaderboard's stop test).
    pub trigger_lookahead: f64,
    /// Frames of per-clip parsed annotations kept in memory (default
    /// 500000; [`crate::track`]).
    pub track_cache_frames: usize,
    /// Photometric augmentation (default off).
    pub augment: AugmentConfig,
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            image: ImageConfig::default(),
            bev: BevConfig::default(),
            max_obstacles: 32,
            obstacle_radius: 25.0,
            strict: false,
            trigger_lookahead: 4.0,
            track_cache_frames: 500_000,
            augment: AugmentConfig::default(),
        }
    }
}

fn finite_in(name: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(Error::Config(format!(
            "{name} = {v} must be finite and in [{lo}, {hi}]"
        )))
    }
}

impl DataConfig {
    /// Checks every numeric field: finite and in range (a NaN resolution or
    /// a negative radius is an error naming the field).
    pub fn validate(&self) -> Result<()> {
        self.image.validate()?;
        if self.bev.size == 0 || self.bev.size > 2048 {
            return Err(Error::Config(format!(
                "bev.size = {} must be in [1, 2048]",
                self.bev.size
            )));
        }
        finite_in("bev.resolution", self.bev.resolution as f64, 1e-3, 10.0)?;
        finite_in(
            "bev.target_radius",
            self.bev.target_radius as f64,
            0.0,
            100.0,
        )?;
        if self.max_obstacles == 0 || self.max_obstacles > 4096 {
            return Err(Error::Config(format!(
                "max_obstacles = {} must be in [1, 4096]",
                self.max_obstacles
            )));
        }
        finite_in("obstacle_radius", self.obstacle_radius as f64, 1e-3, 1000.0)?;
        finite_in("trigger_lookahead", self.trigger_lookahead, 0.0, 100.0)?;
        if self.track_cache_frames == 0 {
            return Err(Error::Config("track_cache_frames must be ≥ 1".into()));
        }
        self.augment.validate()?;
        Ok(())
    }

    /// Reads a TOML file (unknown keys rejected) and validates it; errors
    /// name the file.
    pub fn from_toml_file(path: &Path) -> Result<DataConfig> {
        let cfg: DataConfig = bkd_core::read_toml(path)?;
        cfg.validate()
            .map_err(|e| Error::Config(format!("{}: {e}", path.display())))?;
        Ok(cfg)
    }
}

/// Identifies a sample: clip name and current frame.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct SampleId {
    /// Clip folder name.
    pub clip: String,
    /// Current frame number.
    pub frame: usize,
}

/// One sample, as plain vectors (built in worker threads; collated into
/// tensors by [`crate::loader::collate`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Which sample.
    pub id: SampleId,
    /// Normalised image, 3×H×W row-major (`image_hw` = (H, W)).
    pub image: Vec<f32>,
    /// (H, W) of `image`.
    pub image_hw: (usize, usize),
    /// TCP state `[speed/12, target_x, target_y, command one-hot(6)]`.
    pub state: [f32; STATE_DIM],
    /// Target point, ego frame, metres.
    pub target_point: [f32; 2],
    /// Expert waypoints at +0.5/1.0/1.5/2.0 s, ego frame, metres.
    pub waypoints: [[f32; 2]; 4],
    /// Ego speed, m/s.
    pub speed: f32,
    /// The expert's decision at this frame, (throttle, steer, brake): the
    /// control recorded in the *next* frame's annotation (docs/data.md,
    /// "(c) Control timing").
    pub controls: [f32; 3],
    /// Current action label (expert assessment, else nearest table entry).
    pub action_index: i64,
    /// Action labels at the 4 future frames.
    pub future_action_index: [i64; 4],
    /// Expert assessments present at the current and all 4 future frames.
    pub has_expert: bool,
    /// Expert value (0 when absent).
    pub expert_value: f32,
    /// Expert feature, 1536 (zeros when absent).
    pub expert_features: Vec<f32>,
    /// Future expert features, 4×1536 (zeros when absent).
    pub future_features: Vec<f32>,
    /// Nearest obstacles (≤ max), unpadded, nearest first.
    pub obstacles: Vec<Obstacle>,
    /// BEV raster, 6×S×S.
    pub bev: Vec<f32>,
    /// BEV side S.
    pub bev_size: usize,
    /// Planning-state facts of the current frame.
    pub facts: SceneFacts,
    /// The joined cameras (FRONT_LEFT, FRONT, FRONT_RIGHT, or FRONT for
    /// `front_only`) from the frame's `sensors` block; empty when absent.
    pub cameras: Vec<Camera>,
    /// Counted events of this sample (not skips): see [`SampleNotes`].
    pub notes: SampleNotes,
}

/// Events a sample counts without being skipped (summed in
/// [`SkipReport::notes`] per clip).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SampleNotes {
    /// Obstacle boxes placed by `location` for lack of a finite `center`.
    pub center_fallbacks: usize,
    /// `speed` was null/NaN and read as 0.
    pub speed_null: bool,
    /// The stop-sign trigger test disagreed with the flags.
    pub stop_flag_disagrees: bool,
    /// The light trigger test disagreed with the flags.
    pub light_flag_disagrees: bool,
    /// This sample's image-cache lookup (`cached` path only; summed in
    /// [`SkipReport::cache`]).
    pub cache: CacheCounters,
}

impl SampleNotes {
    /// Adds these notes to a report under the sample's clip.
    pub fn record(&self, clip: &str, r: &mut SkipReport) {
        r.note(clip, "center_fallback", self.center_fallbacks);
        r.note(clip, "speed_null", self.speed_null as usize);
        r.note(
            clip,
            "stop_flag_disagrees",
            self.stop_flag_disagrees as usize,
        );
        r.note(
            clip,
            "light_flag_disagrees",
            self.light_flag_disagrees as usize,
        );
        r.cache.add(&self.cache);
    }
}

/// A set of clips and the sample index over them. Clones share the
/// per-clip annotation cache.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Clips with at least one sample, in sorted order.
    pub clips: Vec<Clip>,
    /// `(clip index, frame)` of every sample, clips in order.
    pub index: Vec<(usize, usize)>,
    /// The options.
    pub cfg: DataConfig,
    /// Clip-level skips found while indexing (counted per clip).
    pub index_report: SkipReport,
    /// Parsed per-clip annotations, shared by workers and epochs.
    pub tracks: Arc<TrackCache>,
    /// Where images come from, chosen once from `cfg.image` and `cfg.strict`.
    source: ImageSource,
}

impl Dataset {
    /// Indexes every clip under `root` (or the clips of a list file, when
    /// `root` is a file).
    pub fn open(root: &Path, cfg: DataConfig) -> Result<Dataset> {
        if root.is_file() {
            return Dataset::from_dirs(&read_list(root)?, cfg);
        }
        let (dirs, bad) = discover_checked(root)?;
        if let Some(e) = bad.first()
            && cfg.strict
        {
            return Err(e
                .clone_invalid()
                .unwrap_or_else(|| Error::Config(e.to_string())));
        }
        let mut ds = Dataset::from_dirs(&dirs, cfg);
        if let Ok(ds) = &mut ds {
            for e in &bad {
                ds.index_report.record(e);
            }
        }
        ds
    }

    /// Indexes the given clip folders (sorted first). Clips that give no
    /// sample are skipped (`ClipTooShort`), or whose needed camera folders
    /// are absent (`CameraMissing`); strict mode returns those as errors.
    pub fn from_dirs(dirs: &[PathBuf], cfg: DataConfig) -> Result<Dataset> {
        cfg.validate()?;
        let mut dirs = dirs.to_vec();
        dirs.sort();
        let mut clips = Vec::new();
        let mut index = Vec::new();
        let mut report = SkipReport::default();
        for d in &dirs {
            let clip = match Clip::open(d) {
                Ok(c) => c,
                Err(e) if e.skip_reason().is_some() && !cfg.strict => {
                    report.record(&e);
                    continue;
                }
                Err(e) => return Err(e),
            };
            let frames = clip.sample_frames();
            let err = if frames.is_empty() {
                Some(Error::invalid(
                    SkipReason::ClipTooShort,
                    d.join("anno"),
                    "frames",
                    format!(
                        "{} annotation frames give no sample (need ≥ 27)",
                        clip.frames
                    ),
                ))
            } else {
                cfg.image
                    .cameras()
                    .iter()
                    .map(|c| d.join("camera").join(c))
                    .find(|p| !p.is_dir())
                    .map(|p| {
                        Error::invalid(SkipReason::CameraMissing, &p, "camera", "folder absent")
                    })
            };
            if let Some(e) = err {
                if cfg.strict {
                    return Err(e);
                }
                report.record(&e);
                continue;
            }
            let ci = clips.len();
            index.extend(frames.map(|f| (ci, f)));
            clips.push(clip);
        }
        if clips.is_empty() && report.skipped() == 0 {
            return Err(Error::NoClips(dirs.first().cloned().unwrap_or_default()));
        }
        let tracks = Arc::new(TrackCache::new(cfg.track_cache_frames));
        let source = ImageSource::new(&cfg.image, cfg.strict);
        Ok(Dataset {
            clips,
            index,
            cfg,
            index_report: report,
            tracks,
            source,
        })
    }

    /// A dataset over a subset of this one's clip folders (same options).
    pub fn subset(&self, dirs: &[PathBuf]) -> Result<Dataset> {
        Dataset::from_dirs(dirs, self.cfg.clone())
    }

    /// The image source (from `cfg.image` at construction).
    pub fn image_source(&self) -> &ImageSource {
        &self.source
    }

    /// Number of samples in the index.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// `true` when there is no sample.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Total annotation frames over the indexed clips.
    pub fn frames(&self) -> usize {
        self.clips.iter().map(|c| c.frames).sum()
    }

    /// The id of sample `k`.
    pub fn id(&self, k: usize) -> Result<SampleId> {
        let &(c, f) = self.index.get(k).ok_or(Error::OutOfRange {
            index: k,
            len: self.len(),
        })?;
        Ok(SampleId {
            clip: self.clips[c].name.clone(),
            frame: f,
        })
    }

    /// `(width, height)` of sample `k`'s front camera JPEG (header only).
    pub fn camera_size(&self, k: usize) -> Result<(usize, usize)> {
        let &(ci, i) = self.index.get(k).ok_or(Error::OutOfRange {
            index: k,
            len: self.len(),
        })?;
        self.clips[ci].camera_size(i)
    }

    /// Builds sample `k` (no augmentation). A bad input gives
    /// `Err(Error::Invalid)` naming the reason, file and field (the loader
    /// skips it unless strict).
    pub fn get(&self, k: usize) -> Result<Sample> {
        self.build(k, None)
    }

    /// Builds sample `k` for epoch `epoch`: with `augment.enabled`, the
    /// image is augmented deterministically for (seed, epoch, k).
    pub fn get_for_epoch(&self, k: usize, epoch: u64) -> Result<Sample> {
        let aug = self.cfg.augment.enabled.then_some(epoch);
        self.build(k, aug)
    }

    /// Checks sample `k`'s files without decoding images (annotations
    /// parsed and range-checked, JPEG headers read and compared, expert
    /// files parsed); returns the sample's notes.
    pub fn check(&self, k: usize) -> Result<SampleNotes> {
        let (sample, scene) = self.labels(k)?;
        check_camera_files(&scene.cams, &sample.cameras, &self.cfg.image)?;
        check_sample(&sample, &scene.cur_path, &self.cfg)?;
        Ok(sample.notes)
    }

    /// Checks every sample in parallel; the report counts the clip-level
    /// skips of the index plus every failing sample, and the notes
    /// (center fallbacks, flag disagreements) per clip. Strict mode returns
    /// the first failure (in sample order).
    pub fn check_all(&self) -> Result<SkipReport> {
        let results: Vec<Result<SampleNotes>> = (0..self.len())
            .into_par_iter()
            .map(|k| self.check(k))
            .collect();
        let mut report = self.index_report.clone();
        for (k, r) in results.into_iter().enumerate() {
            match r {
                Ok(n) => {
                    report.ok += 1;
                    n.record(&self.clips[self.index[k].0].name, &mut report);
                }
                Err(e) if e.skip_reason().is_some() && !self.cfg.strict => {
                    report.record(&e);
                }
                Err(e) => return Err(e),
            }
        }
        Ok(report)
    }

    /// Sample `k` without its image, obstacles and BEV (every label,
    /// checked), and what the image and scene parts need.
    fn labels(&self, k: usize) -> Result<(Sample, SceneInputs)> {
        let &(ci, i) = self.index.get(k).ok_or(Error::OutOfRange {
            index: k,
            len: self.len(),
        })?;
        let clip = &self.clips[ci];
        let cfg = &self.cfg;
        let cur_path = clip.anno_path(i);
        let cur = read_frame(&cur_path)?;
        validate_frame(&cur, &cur_path)?;
        let mut notes = SampleNotes {
            speed_null: cur.speed.is_none_or(f64::is_nan),
            ..Default::default()
        };
        let ego = EgoFrame::new(cur.x, cur.y, cur.theta_or_zero());
        let target_point = ego.to_ego_f32([cur.x_target, cur.y_target]);
        let speed = cur.speed_or_zero() as f32;
        let state = state_vector(speed, target_point, cur.next_command).ok_or_else(|| {
            Error::invalid(
                SkipReason::BadCommand,
                &cur_path,
                "next_command",
                format!("{} is not a CARLA RoadOption", cur.next_command),
            )
        })?;
        // The other frames this sample reads, from the clip's track.
        let anno = |f: usize| clip.anno_path(f);
        let track = self.tracks.get(ci, clip.frames, anno);
        // The decision made at frame t is the control recorded at t + 1.
        let decision = |t: usize| -> Result<([f32; 3], bool)> {
            let r = track.row(t + 1, anno)?;
            Ok((r.controls, r.reverse))
        };
        let (controls, reverse) = decision(i)?;
        let mut waypoints = [[0f32; 2]; 4];
        let mut future_decisions = [([0f32; 3], false); 4];
        for (j, off) in FUTURE_OFFSETS.iter().enumerate() {
            waypoints[j] = ego.to_ego_f32(track.row(i + off, anno)?.pos);
            future_decisions[j] = decision(i + off)?;
        }
        let prev: Option<std::collections::HashMap<String, [f64; 2]>> = if i > 0 {
            Some(track.row(i - 1, anno)?.walkers.iter().cloned().collect())
        } else {
            None
        };
        // Expert assessments at the current and future frames.
        let cur_expert = read_expert(&clip.expert_path(i))?;
        let mut fut_expert = Vec::with_capacity(4);
        for off in FUTURE_OFFSETS {
            fut_expert.push(read_expert(&clip.expert_path(i + off))?);
        }
        let has_expert = cur_expert.is_some() && fut_expert.iter().all(Option::is_some);
        let action_index = match &cur_expert {
            Some(e) => e.action_index,
            None => nearest_action(controls[0], controls[1], controls[2], reverse) as i64,
        };
        let mut future_action_index = [0i64; 4];
        for j in 0..4 {
            future_action_index[j] = match &fut_expert[j] {
                Some(e) => e.action_index,
                None => {
                    let (c, rev) = future_decisions[j];
                    nearest_action(c[0], c[1], c[2], rev) as i64
                }
            };
        }
        let (expert_value, expert_features, future_features) = if has_expert {
            let mut fut = Vec::with_capacity(4 * FEATURE_DIM);
            for e in fut_expert.iter().flatten() {
                fut.extend_from_slice(&e.feature);
            }
            let c = cur_expert.as_ref().map(|e| (e.value, e.feature.clone()));
            let (v, f) = c.unwrap_or_default();
            (v, f, fut)
        } else {
            (0.0, vec![0.0; FEATURE_DIM], vec![0.0; 4 * FEATURE_DIM])
        };
        // Scene: obstacles (checked even without decoding), facts, cameras.
        let (all, fallbacks) = all_obstacles(&cur, &ego, prev.as_ref(), &cur_path)?;
        notes.center_fallbacks = fallbacks;
        let rule = TriggerRule {
            lookahead: cfg.trigger_lookahead,
            ..TriggerRule::default()
        };
        let (facts, flags) = scene_facts(&cur, &ego, target_point, controls, &rule);
        notes.stop_flag_disagrees = flags.stop_disagrees;
        notes.light_flag_disagrees = flags.light_disagrees;
        let cam_keys: &[&str] = if cfg.image.front_only {
            &["CAM_FRONT"]
        } else {
            &["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"]
        };
        let mut cameras = Vec::new();
        for key in cam_keys {
            if let Some(e) = cur.sensors.get(*key)
                && let Some(c) = Camera::from_entry(key, e, &cur_path)?
            {
                cameras.push(c);
            }
        }
        let ego_ext = cur
            .ego_box()
            .map(|b| {
                let e = |j: usize| {
                    b.extent
                        .get(j)
                        .copied()
                        .filter(|v| v.is_finite() && v.abs() <= crate::anno::MAX_EXTENT)
                };
                [
                    e(0).unwrap_or(2.45).abs() as f32,
                    e(1).unwrap_or(1.0).abs() as f32,
                ]
            })
            .unwrap_or([2.45, 1.0]);
        let cams: Vec<PathBuf> = cfg
            .image
            .cameras()
            .iter()
            .map(|c| clip.image_path(c, i))
            .collect();
        let sample = Sample {
            id: SampleId {
                clip: clip.name.clone(),
                frame: i,
            },
            image: Vec::new(),
            image_hw: (0, 0),
            state,
            target_point,
            waypoints,
            speed,
            controls,
            action_index,
            future_action_index,
            has_expert,
            expert_value,
            expert_features,
            future_features,
            obstacles: Vec::new(),
            bev: Vec::new(),
            bev_size: cfg.bev.size,
            facts,
            cameras,
            notes,
        };
        let scene = SceneInputs {
            all,
            ego_ext,
            cams,
            cur_path,
        };
        Ok((sample, scene))
    }

    /// Builds sample `k`: [`Dataset::labels`], then the image (augmented
    /// for `aug_epoch`), the nearest obstacles and the BEV raster.
    fn build(&self, k: usize, aug_epoch: Option<u64>) -> Result<Sample> {
        let (mut s, scene) = self.labels(k)?;
        let cfg = &self.cfg;
        let cam_refs: Vec<&Path> = scene.cams.iter().map(PathBuf::as_path).collect();
        let counts = &mut s.notes.cache;
        s.image = match aug_epoch {
            Some(epoch) => {
                let mut u8img = self.source.image_u8(&cam_refs, counts)?;
                crate::augment::augment(
                    &mut u8img,
                    cfg.image.height,
                    cfg.image.width,
                    &cfg.augment,
                    epoch,
                    k as u64,
                    self.len() as u64,
                );
                normalise(&u8img)
            }
            None => self.source.image(&cam_refs, counts)?,
        };
        s.image_hw = (cfg.image.height, cfg.image.width);
        s.obstacles = nearest_obstacles(&scene.all, cfg.obstacle_radius, cfg.max_obstacles);
        s.bev = bev_raster(&cfg.bev, &s.obstacles, scene.ego_ext, s.target_point);
        check_sample(&s, &scene.cur_path, cfg)?;
        Ok(s)
    }
}

/// What [`Dataset::labels`] leaves for the image and scene parts.
struct SceneInputs {
    /// Every obstacle of the frame, ego frame.
    all: Vec<Obstacle>,
    /// The ego's (length, width) half extents, metres.
    ego_ext: [f32; 2],
    /// The camera JPEGs, [`ImageConfig::cameras`] order.
    cams: Vec<PathBuf>,
    /// The current frame's annotation file.
    cur_path: PathBuf,
}

/// Reads the camera JPEGs' headers (no decode): all the same size, and the
/// size the frame's `sensors` block gives, where it gives one.
fn check_camera_files(cams: &[PathBuf], cameras: &[Camera], cfg: &ImageConfig) -> Result<()> {
    let mut first: Option<((usize, usize), &Path)> = None;
    for (p, key) in cams.iter().zip(cfg.cameras()) {
        let b = std::fs::read(p).map_err(|e| Error::image_io(p, e))?;
        let size = jpeg_size(&b, p)?;
        match first {
            None => first = Some((size, p)),
            Some((s0, p0)) if s0 != size => {
                return Err(Error::invalid(
                    SkipReason::ImageCorrupt,
                    p,
                    "size",
                    format!(
                        "{}×{} differs from {}: {}×{}",
                        size.0,
                        size.1,
                        p0.display(),
                        s0.0,
                        s0.1
                    ),
                ));
            }
            _ => {}
        }
        let sensor = crate::image::sensor_key(key);
        if let Some(c) = cameras.iter().find(|c| Some(c.name.as_str()) == sensor)
            && (c.width, c.height) != size
        {
            return Err(Error::invalid(
                SkipReason::ImageCorrupt,
                p,
                "size",
                format!(
                    "{}×{} but sensors.{}.image_size is {}×{}",
                    size.0, size.1, c.name, c.width, c.height
                ),
            ));
        }
    }
    Ok(())
}

/// Largest |target point| / |waypoint| coordinate accepted, metres.
pub const MAX_EGO_COORD: f32 = 1000.0;

/// The rule "every tensor a sample produces is finite and every value in
/// its documented range": state (speed/12 within ±[`MAX_SPEED`]/12, target
/// within ±[`MAX_EGO_COORD`], one-hot 0/1), target_point and waypoints
/// within ±[`MAX_EGO_COORD`] m, speed within ±[`MAX_SPEED`], controls in
/// their ranges, action indices in [0, 39), expert value and features
/// finite, obstacles within the radius with velocities ≤ [`MAX_SPEED`] and
/// extents in [0, 50], BEV and image finite. A violation is a `bad_value`
/// error naming the tensor (and the current frame's file).
pub fn check_sample(s: &Sample, path: &Path, cfg: &DataConfig) -> Result<()> {
    let bad = |field: &str, d: String| Error::invalid(SkipReason::BadValue, path, field, d);
    let within = |field: &str, v: &[f32], lim: f32| -> Result<()> {
        match v.iter().position(|x| !(x.is_finite() && x.abs() <= lim)) {
            Some(j) => Err(bad(
                field,
                format!("element {j} = {} is not within ±{lim}", v[j]),
            )),
            None => Ok(()),
        }
    };
    within("state", &s.state[..3], MAX_EGO_COORD)?;
    within("target_point", &s.target_point, MAX_EGO_COORD)?;
    let wp: Vec<f32> = s.waypoints.iter().flatten().copied().collect();
    within("waypoints", &wp, MAX_EGO_COORD)?;
    within("speed", &[s.speed], MAX_SPEED as f32)?;
    within("controls", &s.controls, 1.0 + 1e-6)?;
    let n = bkd_tcp::actions::NUM_ACTIONS as i64;
    for (name, a) in std::iter::once(("action_index", s.action_index)).chain(
        s.future_action_index
            .iter()
            .map(|&a| ("future_action_index", a)),
    ) {
        if !(0..n).contains(&a) {
            return Err(bad(name, format!("{a} is not in [0, {n})")));
        }
    }
    within("expert_value", &[s.expert_value], f32::MAX)?;
    within("expert_features", &s.expert_features, f32::MAX)?;
    within("future_features", &s.future_features, f32::MAX)?;
    for o in &s.obstacles {
        within("obstacle_pos", &o.pos, cfg.obstacle_radius + 1e-3)?;
        within("obstacle_vel", &o.vel, MAX_SPEED as f32)?;
        within("obstacle_extent", &o.extent, crate::anno::MAX_EXTENT as f32)?;
        within("obstacle_yaw", &[o.yaw], 1e4)?;
    }
    within("bev", &s.bev, f32::MAX)?;
    within("image", &s.image, f32::MAX)?;
    Ok(())
}

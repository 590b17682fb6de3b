//! One TCP training sample from a Bench2Drive clip, built as the reference
//! does (`reference/bench2drive.md`, "How the reference builds a TCP
//! training sample"), plus what the KD code needs (`reference/method.md`):
//! obstacles, scene facts and the BEV raster. [`Dataset`] holds the index.

use std::path::{Path, PathBuf};

use bkd_buckets::facts::SceneFacts;
use bkd_tcp::actions::nearest_action;
use bkd_tcp::input::{STATE_DIM, state_vector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::anno::{read_boxes, read_frame, read_light_frame};
use crate::clip::{Clip, FUTURE_OFFSETS, discover, read_list};
use crate::error::{Error, Result, SkipReason, SkipReport};
use crate::geometry::EgoFrame;
use crate::image::{ImageConfig, build_image, jpeg_size};
use crate::npz::{FEATURE_DIM, read_expert};
use crate::scene::{
    BevConfig, Obstacle, all_obstacles, bev_raster, nearest_obstacles, scene_facts,
    walker_positions,
};

/// Reader options. Defaults: image 256×900 fast path, BEV 180×180 at
/// 0.25 m/px, 32 obstacles within 25 m, lenient (skip bad input).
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
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            image: ImageConfig::default(),
            bev: BevConfig::default(),
            max_obstacles: 32,
            obstacle_radius: 25.0,
            strict: false,
        }
    }
}

impl DataConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        self.image.validate()?;
        if self.bev.size == 0 || self.bev.size > 2048 || self.bev.resolution <= 0.0 {
            return Err(Error::Config(format!(
                "bev size {} / resolution {} out of range",
                self.bev.size, self.bev.resolution
            )));
        }
        if self.max_obstacles == 0 {
            return Err(Error::Config("max_obstacles must be ≥ 1".into()));
        }
        Ok(())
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
    /// Expert controls (throttle, steer, brake).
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
}

/// A set of clips and the sample index over them.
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
}

impl Dataset {
    /// Indexes every clip under `root` (or the clips of a list file, when
    /// `root` is a file).
    pub fn open(root: &Path, cfg: DataConfig) -> Result<Dataset> {
        let dirs = if root.is_file() {
            read_list(root)?
        } else {
            discover(root)?
        };
        Dataset::from_dirs(&dirs, cfg)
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
            let clip = Clip::open(d)?;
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
        Ok(Dataset {
            clips,
            index,
            cfg,
            index_report: report,
        })
    }

    /// A dataset over a subset of this one's clip folders (same options).
    pub fn subset(&self, dirs: &[PathBuf]) -> Result<Dataset> {
        Dataset::from_dirs(dirs, self.cfg.clone())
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
        let p = self.clips[ci].image_path(crate::image::CAMERAS[1], i);
        let b = std::fs::read(&p).map_err(|e| Error::Io {
            path: p.clone(),
            source: e,
        })?;
        jpeg_size(&b, &p)
    }

    /// Builds sample `k`. A bad input gives `Err(Error::Invalid)` naming
    /// the reason, file and field (the loader skips it unless strict).
    pub fn get(&self, k: usize) -> Result<Sample> {
        self.build(k, true)
    }

    /// Checks sample `k`'s files without decoding images (annotations
    /// parsed, JPEG headers read, expert files parsed).
    pub fn check(&self, k: usize) -> Result<()> {
        self.build(k, false).map(|_| ())
    }

    /// Checks every sample in parallel; the report counts the clip-level
    /// skips of the index plus every failing sample. Strict mode returns
    /// the first failure (in sample order).
    pub fn check_all(&self) -> Result<SkipReport> {
        let results: Vec<Result<()>> = (0..self.len())
            .into_par_iter()
            .map(|k| self.check(k))
            .collect();
        let mut report = self.index_report.clone();
        for r in results {
            match r {
                Ok(()) => report.ok += 1,
                Err(e) if e.skip_reason().is_some() && !self.cfg.strict => {
                    report.record(&e);
                }
                Err(e) => return Err(e),
            }
        }
        Ok(report)
    }

    fn build(&self, k: usize, decode: bool) -> Result<Sample> {
        let &(ci, i) = self.index.get(k).ok_or(Error::OutOfRange {
            index: k,
            len: self.len(),
        })?;
        let clip = &self.clips[ci];
        let cfg = &self.cfg;
        let cur_path = clip.anno_path(i);
        let cur = read_frame(&cur_path)?;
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
        let controls = cur.controls();
        let mut waypoints = [[0f32; 2]; 4];
        let mut future_controls = [([0f32; 3], false); 4];
        for (j, off) in FUTURE_OFFSETS.iter().enumerate() {
            let f = read_light_frame(&clip.anno_path(i + off))?;
            waypoints[j] = ego.to_ego_f32([f.x, f.y]);
            let g = |v: Option<f64>| v.filter(|v| v.is_finite()).unwrap_or(0.0) as f32;
            future_controls[j] = (
                [g(f.throttle), g(f.steer), g(f.brake)],
                f.reverse.unwrap_or(false),
            );
        }
        let prev = if i > 0 {
            Some(walker_positions(
                &read_boxes(&clip.anno_path(i - 1))?.bounding_boxes,
            ))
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
            None => nearest_action(
                controls[0],
                controls[1],
                controls[2],
                cur.reverse.unwrap_or(false),
            ) as i64,
        };
        let mut future_action_index = [0i64; 4];
        for j in 0..4 {
            future_action_index[j] = match &fut_expert[j] {
                Some(e) => e.action_index,
                None => {
                    let (c, rev) = future_controls[j];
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
        // Images last: the expensive part, after every cheap check passed.
        let cams: Vec<PathBuf> = cfg
            .image
            .cameras()
            .iter()
            .map(|c| clip.image_path(c, i))
            .collect();
        let cam_refs: Vec<&Path> = cams.iter().map(PathBuf::as_path).collect();
        let (image, image_hw, obstacles, bev, facts) = if decode {
            let image = if cfg.image.image_path == crate::image::ImagePath::Cached {
                crate::cache::build_image_cached(&cam_refs, &cfg.image, cfg.strict)?
            } else {
                build_image(&cam_refs, &cfg.image)?
            };
            let all = all_obstacles(&cur, &ego, prev.as_ref());
            let obstacles = nearest_obstacles(&all, cfg.obstacle_radius, cfg.max_obstacles);
            let ego_ext = cur
                .ego_box()
                .map(|b| {
                    let e = |j: usize| b.extent.get(j).copied().filter(|v| v.is_finite());
                    [e(0).unwrap_or(2.45) as f32, e(1).unwrap_or(1.0) as f32]
                })
                .unwrap_or([2.45, 1.0]);
            let bev = bev_raster(&cfg.bev, &obstacles, ego_ext, target_point);
            let facts = scene_facts(&cur, &ego, target_point);
            (
                image,
                (cfg.image.height, cfg.image.width),
                obstacles,
                bev,
                facts,
            )
        } else {
            for p in &cam_refs {
                let b = std::fs::read(p).map_err(|e| {
                    if e.kind() == std::io::ErrorKind::NotFound {
                        Error::invalid(SkipReason::ImageMissing, p, "file", "not found")
                    } else {
                        Error::Io {
                            path: p.to_path_buf(),
                            source: e,
                        }
                    }
                })?;
                jpeg_size(&b, p)?;
            }
            Default::default()
        };
        Ok(Sample {
            id: SampleId {
                clip: clip.name.clone(),
                frame: i,
            },
            image,
            image_hw,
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
            obstacles,
            bev,
            bev_size: cfg.bev.size,
            facts,
        })
    }
}

//! Per-clip parsed annotations ("tracks"): the few fields of every frame
//! that *other* samples read (the ego position for future waypoints, the
//! recorded controls for action labels and planning-state facts, walker
//! positions for the next frame's walker velocities).
//!
//! Without this, one sample parses six annotation files (its frame, four
//! futures, the previous frame) and each file is parsed by up to six
//! samples. With it, a clip's files are read once into a [`ClipTrack`]
//! (shared by all worker threads and kept across epochs) and a sample
//! parses only its own frame in full: per epoch every annotation file is
//! fully parsed once, plus once per clip for the track while the track
//! stays cached. [`TrackCache`] bounds memory by the number of frames held
//! (LRU over clips; `DataConfig::track_cache_frames`).

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use crate::anno::{read_track_frame, validate_ego};
use crate::error::{Error, Result, SkipReason};

/// One frame of a track.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackRow {
    /// Ego world `[x, y]`, metres.
    pub pos: [f64; 2],
    /// Recorded `(throttle, steer, brake)`: the control applied during the
    /// step that ended at this frame (the previous frame's decision).
    pub controls: [f32; 3],
    /// Reverse gear.
    pub reverse: bool,
    /// Walker world positions by id (box `center`, else `location`).
    pub walkers: Vec<(String, [f64; 2])>,
}

/// A frame whose track row could not be read: the error's parts, so it can
/// be given back to every sample that needs the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BadFrame {
    /// Skip reason.
    pub reason: SkipReason,
    /// The file.
    pub path: PathBuf,
    /// The field.
    pub field: String,
    /// What was wrong.
    pub detail: String,
}

impl BadFrame {
    fn from_error(e: &Error, path: &Path) -> BadFrame {
        match e {
            Error::Invalid {
                reason,
                path,
                field,
                detail,
            } => BadFrame {
                reason: *reason,
                path: path.clone(),
                field: field.clone(),
                detail: detail.clone(),
            },
            other => BadFrame {
                reason: SkipReason::FileUnreadable,
                path: path.to_path_buf(),
                field: "file".into(),
                detail: other.to_string(),
            },
        }
    }

    /// The error this frame gives.
    pub fn error(&self) -> Error {
        Error::invalid(self.reason, &self.path, &self.field, &self.detail)
    }
}

/// A clip's track: one entry per frame number `0..N`.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipTrack {
    /// Per frame: the row, or why the frame cannot be used.
    pub rows: Vec<std::result::Result<TrackRow, BadFrame>>,
}

impl ClipTrack {
    /// Reads frames `0..n` of a clip (`anno_path(f)` gives each file).
    pub fn read(n: usize, anno_path: impl Fn(usize) -> PathBuf) -> ClipTrack {
        let rows = (0..n)
            .map(|f| {
                let p = anno_path(f);
                read_row(&p).map_err(|e| BadFrame::from_error(&e, &p))
            })
            .collect();
        ClipTrack { rows }
    }

    /// Frame `f`'s row, or its error (`anno_missing` past the end).
    pub fn row(&self, f: usize, anno_path: impl Fn(usize) -> PathBuf) -> Result<&TrackRow> {
        match self.rows.get(f) {
            Some(Ok(r)) => Ok(r),
            Some(Err(b)) => Err(b.error()),
            None => Err(Error::invalid(
                SkipReason::AnnoMissing,
                anno_path(f),
                "file",
                "past the clip's last frame",
            )),
        }
    }
}

fn read_row(p: &Path) -> Result<TrackRow> {
    let t = read_track_frame(p)?;
    validate_ego(p, t.x, t.y, [t.throttle, t.steer, t.brake])?;
    let g = |v: Option<f64>| v.unwrap_or(0.0) as f32;
    let mut walkers = Vec::new();
    for (k, b) in t.bounding_boxes.iter().enumerate() {
        if b.class != "walker" {
            continue;
        }
        let Some(id) = b.id.clone() else { continue };
        let xy = crate::scene::world_xy(&b.center, &b.location).ok_or_else(|| {
            Error::invalid(
                SkipReason::BadValue,
                p,
                format!("bounding_boxes[{k}].center"),
                "walker has no finite center or location",
            )
        })?;
        walkers.push((id, xy.0));
    }
    Ok(TrackRow {
        pos: [t.x, t.y],
        controls: [g(t.throttle), g(t.steer), g(t.brake)],
        reverse: t.reverse.unwrap_or(false),
        walkers,
    })
}

type Slot = Arc<OnceLock<Arc<ClipTrack>>>;

#[derive(Debug, Default)]
struct Lru {
    slots: HashMap<usize, (Slot, usize)>,
    order: VecDeque<usize>,
    frames: usize,
}

/// A bounded, thread-safe cache of [`ClipTrack`]s by clip index. A track is
/// built once (concurrent requests for the same clip wait for the first);
/// when more than `max_frames` frames are held, least recently used clips
/// are dropped (a clip in use stays alive through its `Arc`).
#[derive(Debug)]
pub struct TrackCache {
    max_frames: usize,
    lru: Mutex<Lru>,
    builds: std::sync::atomic::AtomicU64,
}

impl TrackCache {
    /// A cache holding at most about `max_frames` frames (at least one clip).
    pub fn new(max_frames: usize) -> TrackCache {
        TrackCache {
            max_frames,
            lru: Mutex::new(Lru::default()),
            builds: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// How many tracks were built (a clip's annotations read) so far.
    pub fn builds(&self) -> u64 {
        self.builds.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The track of clip `ci` with `n` frames, building it on first use.
    pub fn get(&self, ci: usize, n: usize, anno_path: impl Fn(usize) -> PathBuf) -> Arc<ClipTrack> {
        let slot = {
            let mut l = self.lru.lock().unwrap_or_else(|p| p.into_inner());
            let slot = if let Some((s, _)) = l.slots.get(&ci) {
                let s = Arc::clone(s);
                if let Some(pos) = l.order.iter().position(|&c| c == ci) {
                    l.order.remove(pos);
                }
                s
            } else {
                let s: Slot = Arc::new(OnceLock::new());
                l.slots.insert(ci, (Arc::clone(&s), n));
                l.frames += n;
                s
            };
            l.order.push_back(ci);
            while l.frames > self.max_frames && l.order.len() > 1 {
                let Some(old) = l.order.pop_front() else {
                    break;
                };
                if let Some((_, m)) = l.slots.remove(&old) {
                    l.frames -= m;
                }
            }
            slot
        };
        Arc::clone(slot.get_or_init(|| {
            self.builds
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Arc::new(ClipTrack::read(n, anno_path))
        }))
    }
}

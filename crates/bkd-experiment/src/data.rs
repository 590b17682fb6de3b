//! The dataset and route-set cell's library side, shared with the main job
//! (`bkd distill` with no arguments): recording synthetic clips once (a
//! `generated.json` marker holds the settings; a changed setting re-records),
//! the closed-loop route subset, and the check that no route reuses a clip's
//! seed.

use std::path::Path;

use bkd_sim::clip::{ClipInfo, GenConfig, clip_spec, generate_with};
use bkd_sim::scenario::{RouteSpec, ScenarioKind, route_set};
use bkd_sim::visuals::VisualsMode;

use super::config::{ExperimentConfig, RouteSetSpec};
use super::{ExperimentError, Result};

/// The settings marker of a recorded clip folder.
pub const GENERATED: &str = "generated.json";

/// How a folder of clips was (or is to be) recorded.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClipSet {
    /// Clips.
    pub clips: usize,
    /// Frames per clip at most.
    pub frames: usize,
    /// Camera width, pixels.
    pub width: u32,
    /// Camera height, pixels.
    pub height: u32,
    /// Master seed (`bkd_sim::clip::clip_spec`).
    pub seed: u64,
    /// The look (`bkd_sim::visuals`); plain is not written, so a plain
    /// folder's marker is what it was before this field.
    #[serde(
        default = "VisualsMode::plain",
        skip_serializing_if = "VisualsMode::is_plain"
    )]
    pub visuals: VisualsMode,
}

impl ClipSet {
    /// The per-clip route seeds this set records.
    pub fn clip_seeds(&self) -> Vec<u64> {
        (0..self.clips)
            .map(|k| clip_spec(k, self.seed).seed)
            .collect()
    }
}

/// What [`ensure_clips`] did.
#[derive(Debug, Clone)]
pub enum Recorded {
    /// The folder already held clips recorded with these settings.
    Cached,
    /// Clips were recorded now.
    Fresh(Vec<ClipInfo>),
}

/// Records `set` into `dir/clips` unless `dir/generated.json` says it already
/// holds exactly that set; a folder with other settings is removed whole
/// first. The marker is written last, so an interrupted recording is redone.
/// `progress(done, total, info)` is called per clip.
pub fn ensure_clips(
    set: &ClipSet,
    dir: &Path,
    progress: &(dyn Fn(usize, usize, &ClipInfo) + Sync),
) -> Result<Recorded> {
    let marker = dir.join(GENERATED);
    if let Ok(t) = std::fs::read_to_string(&marker)
        && serde_json::from_str::<ClipSet>(&t).ok().as_ref() == Some(set)
    {
        return Ok(Recorded::Cached);
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    }
    let infos = generate_with(
        &GenConfig {
            out: dir.join("clips"),
            clips: set.clips,
            seed: set.seed,
            width: set.width,
            height: set.height,
            max_frames: Some(set.frames),
        },
        set.visuals,
        progress,
    )?;
    let text = serde_json::to_string_pretty(set).map_err(|e| ExperimentError::json(&marker, e))?;
    bkd_core::atomic::write(&marker, text.as_bytes())?;
    Ok(Recorded::Fresh(infos))
}

/// The first `limit` routes (all `16 · per_type` when `None`) of
/// `bkd_sim::scenario::route_set(per_type, seed)`, in the look `visuals`.
pub fn routes(
    per_type: usize,
    seed: u64,
    limit: Option<usize>,
    visuals: VisualsMode,
) -> Vec<RouteSpec> {
    let all = route_set(per_type.max(1), seed);
    let n = limit.unwrap_or(all.len()).min(all.len());
    all.into_iter()
        .take(n)
        .map(|r| r.with_visuals(visuals))
        .collect()
}

/// The routes of `set`, one of `cfg`'s route-set tables (`[routes]`, the
/// test routes, or `[validation_routes]`), in the look of `cfg`'s clips.
pub fn routes_of(cfg: &ExperimentConfig, set: &RouteSetSpec) -> Vec<RouteSpec> {
    routes(set.per_type, set.seed, set.limit, cfg.data.visuals)
}

/// `per_type` for `n` routes: enough instances that the set has `n`.
pub fn per_type_for(n: usize) -> usize {
    n.div_ceil(ScenarioKind::ALL.len()).max(1)
}

/// The first of `routes` whose seed is one of `seeds`.
pub fn route_seen<'a>(routes: &'a [RouteSpec], seeds: &[u64]) -> Option<&'a RouteSpec> {
    routes.iter().find(|r| seeds.contains(&r.seed))
}

/// Errors when a route's seed is one of `clip_seeds` (the closed loop would
/// drive a scene some clip recorded).
pub fn check_routes_unseen(routes: &[RouteSpec], clip_seeds: &[u64]) -> Result<()> {
    if let Some(r) = route_seen(routes, clip_seeds) {
        return Err(ExperimentError::Refused(format!(
            "closed-loop route {} reuses a recorded clip's seed {}; pick another route seed",
            r.id, r.seed
        )));
    }
    Ok(())
}

/// Errors when the two clip sets share a clip seed.
pub fn check_clips_disjoint(a: &ClipSet, b: &ClipSet) -> Result<()> {
    let sa = a.clip_seeds();
    if let Some(s) = b.clip_seeds().iter().find(|s| sa.contains(s)) {
        return Err(ExperimentError::Refused(format!(
            "the training and validation clips share the clip seed {s}; pick another data.val_seed"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn route_subset_and_seed_checks() {
        let r = routes(2, 7, Some(11), VisualsMode::Plain);
        assert_eq!(r.len(), 11);
        assert_eq!(
            routes(1, 7, None, VisualsMode::Plain).len(),
            ScenarioKind::ALL.len()
        );
        let types = ScenarioKind::ALL.len();
        assert_eq!(per_type_for(types - 1), 1);
        assert_eq!(per_type_for(types), 1);
        assert_eq!(per_type_for(types + 1), 2);
        let seeds: Vec<u64> = r.iter().map(|x| x.seed).collect();
        assert!(check_routes_unseen(&r, &[seeds[3]]).is_err());
        assert!(check_routes_unseen(&r, &[]).is_ok());
        let a = ClipSet {
            clips: 9,
            frames: 40,
            width: 64,
            height: 36,
            seed: 0,
            visuals: VisualsMode::Plain,
        };
        assert!(check_clips_disjoint(&a, &a).is_err());
        let b = ClipSet {
            seed: 1,
            ..a.clone()
        };
        assert!(check_clips_disjoint(&a, &b).is_ok());
    }
}

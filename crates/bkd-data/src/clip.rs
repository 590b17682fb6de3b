//! Clips on disk (docs/data.md, "A clip on disk"): discovery
//! under a root (folders holding `anno/`) or from a list file, the sample
//! index of the reference, and the validation split by clip.

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, SkipReason};

/// Future frame offsets of the labels: 0.5, 1.0, 1.5, 2.0 s at 10 Hz.
pub const FUTURE_OFFSETS: [usize; 4] = [5, 10, 15, 20];

/// One clip folder and its annotation frame count.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    /// The clip folder.
    pub dir: PathBuf,
    /// Folder name (`{Scenario}_{TownXX}_Route{N}_Weather{M}`).
    pub name: String,
    /// N: the number of frames, one past the highest `anno/NNNNN.json.gz`
    /// number (missing numbers below it are gaps, reported per sample).
    pub frames: usize,
    /// Frame numbers that have an annotation file, ascending.
    pub present: Vec<usize>,
    /// Optional `meta.json` content (scenario, seed, …), unknown keys kept.
    pub meta: Option<serde_json::Value>,
}

impl Clip {
    /// Reads a clip folder's `anno/` listing and optional `meta.json`.
    /// `anno` that is not a folder is `file_unreadable`; a `meta.json` that
    /// is not a JSON object is `meta_corrupt` (both skip the clip).
    pub fn open(dir: &Path) -> Result<Clip> {
        let anno = dir.join("anno");
        if anno.exists() && !anno.is_dir() {
            return Err(Error::invalid(
                SkipReason::FileUnreadable,
                &anno,
                "anno",
                "is a file, not a folder of NNNNN.json.gz",
            ));
        }
        let rd = std::fs::read_dir(&anno)
            .map_err(|e| Error::data_io(SkipReason::AnnoMissing, &anno, e))?;
        let mut present = Vec::new();
        for e in rd.flatten() {
            let n = e.file_name();
            let Some(n) = n.to_str() else { continue };
            if let Some(num) = n.strip_suffix(".json.gz")
                && num.len() == 5
                && let Ok(k) = num.parse::<usize>()
            {
                present.push(k);
            }
        }
        present.sort_unstable();
        let frames = present.last().map_or(0, |k| k + 1);
        let meta_path = dir.join("meta.json");
        let meta = match std::fs::read(&meta_path) {
            Ok(b) => match serde_json::from_slice::<serde_json::Value>(&b) {
                Ok(v) if v.is_object() => Some(v),
                Ok(_) => {
                    return Err(Error::invalid(
                        SkipReason::MetaCorrupt,
                        &meta_path,
                        "json",
                        "not a JSON object",
                    ));
                }
                Err(e) => {
                    return Err(Error::invalid(
                        SkipReason::MetaCorrupt,
                        &meta_path,
                        "json",
                        e.to_string(),
                    ));
                }
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(Error::data_io(SkipReason::MetaCorrupt, &meta_path, e)),
        };
        Ok(Clip {
            name: dir
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            dir: dir.to_path_buf(),
            frames,
            present,
            meta,
        })
    }

    /// `anno/NNNNN.json.gz` of a frame.
    pub fn anno_path(&self, frame: usize) -> PathBuf {
        self.dir.join("anno").join(format!("{frame:05}.json.gz"))
    }

    /// `camera/<cam>/NNNNN.jpg` of a frame.
    pub fn image_path(&self, cam: &str, frame: usize) -> PathBuf {
        self.dir
            .join("camera")
            .join(cam)
            .join(format!("{frame:05}.jpg"))
    }

    /// `(width, height)` of a frame's front camera JPEG (header only): the
    /// camera the clip was recorded with.
    pub fn camera_size(&self, frame: usize) -> Result<(usize, usize)> {
        let p = self.image_path(crate::image::CAMERAS[1], frame);
        let b = std::fs::read(&p).map_err(|e| Error::Io {
            path: p.clone(),
            source: e,
        })?;
        crate::image::jpeg_size(&b, &p)
    }

    /// `expert_assessment/NNNNN.npz` of a frame.
    pub fn expert_path(&self, frame: usize) -> PathBuf {
        self.dir
            .join("expert_assessment")
            .join(format!("{frame:05}.npz"))
    }

    /// The sample frames of the reference's index: [`sample_frames`] of N.
    pub fn sample_frames(&self) -> std::ops::Range<usize> {
        sample_frames(self.frames)
    }
}

/// The reference's sample index for a clip of `n` annotation files: the
/// last frame is dropped (L = n − 1); L < 21 gives none; else the frames
/// `0 ..= L − 26` (i < L − 25), each with futures at +5/+10/+15/+20.
pub fn sample_frames(n: usize) -> std::ops::Range<usize> {
    let l = n.saturating_sub(1);
    if l < 21 {
        return 0..0;
    }
    0..l.saturating_sub(25)
}

/// Clip folders under `root` (any depth; a clip is a folder holding
/// `anno/`), sorted by path. The root itself may be a clip. Symbolic links
/// are followed but each real folder is visited once (a link `root/loop →
/// root` adds nothing). Folders whose `anno` is a file are returned too
/// (opening them gives `file_unreadable`). Folders below the root whose
/// name starts with `.` are passed over (an unfinished synthetic clip is
/// written as `.{name}.partial`).
pub fn discover(root: &Path) -> Result<Vec<PathBuf>> {
    Ok(discover_checked(root)?.0)
}

/// [`discover`], also returning why folders were passed over (none today:
/// kept for reporting; the list is empty unless a folder could not be read).
pub fn discover_checked(root: &Path) -> Result<(Vec<PathBuf>, Vec<Error>)> {
    let mut out = Vec::new();
    let mut bad = Vec::new();
    if !root.is_dir() {
        return Err(Error::Io {
            path: root.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "not a folder"),
        });
    }
    let mut seen = std::collections::HashSet::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        let real = std::fs::canonicalize(&d).unwrap_or_else(|_| d.clone());
        if !seen.insert(real) {
            continue;
        }
        if d.join("anno").exists() {
            out.push(d);
            continue;
        }
        let rd = match std::fs::read_dir(&d) {
            Ok(rd) => rd,
            Err(e) => {
                bad.push(Error::data_io(SkipReason::FileUnreadable, &d, e));
                continue;
            }
        };
        for e in rd.flatten() {
            let p = e.path();
            // Hidden folders are never clips (Bench2Drive's names start
            // with the scenario): bkd-sim writes a clip into
            // `.{name}.partial` and renames it into place when complete.
            let hidden = e.file_name().to_string_lossy().starts_with('.');
            if p.is_dir() && !hidden {
                stack.push(p);
            }
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(Error::NoClips(root.to_path_buf()));
    }
    Ok((out, bad))
}

/// Clip folders from a list file: one path a line (relative paths are
/// relative to the list's folder; `#` comments and blank lines skipped).
/// A file that is not UTF-8 text, or a line that does not name a folder
/// holding `anno/`, is an [`Error::List`] naming the list and the line.
pub fn read_list(list: &Path) -> Result<Vec<PathBuf>> {
    let bytes = std::fs::read(list).map_err(|e| Error::Io {
        path: list.to_path_buf(),
        source: e,
    })?;
    let text = String::from_utf8(bytes).map_err(|_| Error::List {
        path: list.to_path_buf(),
        line: 0,
        detail: "not a text list of clip folders (not UTF-8)".into(),
    })?;
    let base = list.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for (n, l) in text.lines().enumerate() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let p = PathBuf::from(l);
        let p = if p.is_absolute() { p } else { base.join(p) };
        if !p.join("anno").exists() {
            return Err(Error::List {
                path: list.to_path_buf(),
                line: n + 1,
                detail: format!(
                    "{} is not a clip folder (no anno/){}",
                    p.display(),
                    if p.exists() {
                        ""
                    } else {
                        ": it does not exist"
                    }
                ),
            });
        }
        out.push(p);
    }
    if out.is_empty() {
        return Err(Error::List {
            path: list.to_path_buf(),
            line: 0,
            detail: "names no clip".into(),
        });
    }
    Ok(out)
}

/// Clip names from a validation list (names or paths, one a line; the
/// clips need not exist here).
fn read_names(list: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(list).map_err(|e| Error::Io {
        path: list.to_path_buf(),
        source: e,
    })?;
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .filter_map(|l| {
            Path::new(l)
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
        })
        .collect())
}

/// How the validation clips are chosen. Default: a held-out fraction 0.05
/// of the clips, seed 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SplitConfig {
    /// A list file of validation clips (names or paths, one a line); when
    /// set, `val_fraction` is ignored.
    pub val_list: Option<PathBuf>,
    /// Fraction of clips held out for validation (default 0.05; at least
    /// one clip when > 0 and there are ≥ 2 clips).
    pub val_fraction: f64,
    /// Seed of the held-out draw (default 0).
    pub seed: u64,
}

impl Default for SplitConfig {
    fn default() -> Self {
        SplitConfig {
            val_list: None,
            val_fraction: 0.05,
            seed: 0,
        }
    }
}

/// Splits clip folders into (train, validation) by clip.
pub fn split_clips(clips: &[PathBuf], cfg: &SplitConfig) -> Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let name = |p: &Path| {
        p.file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    if let Some(list) = &cfg.val_list {
        let val_names: std::collections::HashSet<String> = read_names(list)?.into_iter().collect();
        let (v, t): (Vec<PathBuf>, Vec<PathBuf>) = clips
            .iter()
            .cloned()
            .partition(|p| val_names.contains(&name(p)));
        return Ok((t, v));
    }
    if !(0.0..=1.0).contains(&cfg.val_fraction) {
        return Err(Error::Config(format!(
            "val_fraction {} not in [0, 1]",
            cfg.val_fraction
        )));
    }
    let mut order: Vec<usize> = (0..clips.len()).collect();
    order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed));
    let mut k = (clips.len() as f64 * cfg.val_fraction).round() as usize;
    if cfg.val_fraction > 0.0 && k == 0 && clips.len() >= 2 {
        k = 1;
    }
    let mut is_val = vec![false; clips.len()];
    for &i in &order[..k.min(clips.len())] {
        is_val[i] = true;
    }
    let (mut t, mut v) = (Vec::new(), Vec::new());
    for (p, val) in clips.iter().zip(is_val) {
        if val {
            v.push(p.clone())
        } else {
            t.push(p.clone())
        }
    }
    Ok((t, v))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hidden_folders_are_not_clips() {
        let d = std::env::temp_dir().join(format!("bkd-discover-{}", std::process::id()));
        for c in [
            "A_Town01_Route0_Weather0",
            ".B_Town01_Route1_Weather0.partial",
        ] {
            std::fs::create_dir_all(d.join(c).join("anno")).unwrap();
        }
        let found = discover(&d).unwrap();
        std::fs::remove_dir_all(&d).unwrap();
        assert_eq!(found, [d.join("A_Town01_Route0_Weather0")]);
    }

    #[test]
    fn index_counts() {
        assert_eq!(sample_frames(46), 0..20);
        assert_eq!(sample_frames(46).len(), 20);
        assert_eq!(sample_frames(27), 0..1);
        assert_eq!(sample_frames(26).len(), 0);
        assert_eq!(sample_frames(22).len(), 0); // L = 21 ≥ 21 but L − 25 < 0
        assert_eq!(sample_frames(0).len(), 0);
        // The last sample's +20 future is inside the kept frames.
        let n = 46;
        assert!(sample_frames(n).end - 1 + 20 < n - 1);
    }

    #[test]
    fn split_is_by_clip_and_seeded() {
        let clips: Vec<PathBuf> = (0..20).map(|i| PathBuf::from(format!("c{i:02}"))).collect();
        let cfg = SplitConfig {
            val_fraction: 0.25,
            seed: 3,
            ..Default::default()
        };
        let (t, v) = split_clips(&clips, &cfg).unwrap();
        assert_eq!((t.len(), v.len()), (15, 5));
        assert_eq!(split_clips(&clips, &cfg).unwrap().1, v);
        let other = split_clips(&clips, &SplitConfig { seed: 4, ..cfg })
            .unwrap()
            .1;
        assert_ne!(other, v);
    }
}

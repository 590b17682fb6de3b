//! Resized image caches (`bkd data prepare`): per clip and frame, the
//! final joined + resized u8 image of the `exact` path
//! (docs/data.md, "The camera image"; docs/performance.md, "Image pipeline": the
//! image pipeline dominates a sample's cost), so training reads 3·H·W bytes
//! and normalises instead of decoding three 1600×900 JPEGs.
//!
//! File: `<clip>/cache/rgb_{H}x{W}[_front]/NNNNN.u8`, little-endian:
//!
//! | offset | bytes | field |
//! |---|---|---|
//! | 0 | 4 | magic `BKDC` |
//! | 4 | 4 | version (2) |
//! | 8 | 4·3 | H, W, C (C = 3) |
//! | 20 | 1 | layout (0 = planar CHW) |
//! | 21 | 1 | front_only (0/1) |
//! | 22 | 2 | number of source JPEGs n |
//! | 24 | 16·n | per source (camera order): byte length u64, XXH3-64 of the whole file |
//! | 24 + 16n | 8 | XXH3-64 of the payload (the C·H·W bytes below) |
//! | 32 + 16n | C·H·W | the u8 image, planar CHW |
//!
//! A cache file is used only when the header matches the configuration,
//! the file length is exactly header + C·H·W, the payload's checksum
//! matches (flipped or overwritten cache bytes are `corrupt`), and every
//! source JPEG's signature ([`source_signature`]: its length and the XXH3-64
//! of all its bytes, no decode; any edit of a source is `stale`) matches;
//! otherwise [`load_u8`] says why ([`CacheMiss`]) and the image source
//! ([`crate::source::ImageSource`]) falls back to the exact path and counts
//! it in the run's [`CacheCounters`]. This module only reads and writes
//! the files. Files are written to a temp name and renamed (atomic on
//! one file system), so a reader never sees a half-written file under the
//! final name.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;

use crate::clip::{discover, read_list};
use crate::error::{Error, Result, SkipReport};
use crate::image::{Decode, ImageConfig, decode_join};

pub use crate::error::CacheCounters;

/// Magic bytes of a cache file.
pub const MAGIC: [u8; 4] = *b"BKDC";
/// Cache format version.
pub const VERSION: u32 = 2;
/// Fixed header bytes before the per-source signatures.
const FIXED_HEADER: usize = 24;

/// The cache folder of a clip for an image configuration:
/// `<clip>/cache/rgb_{H}x{W}` (+ `_front` for `front_only`).
pub fn cache_dir(clip_dir: &Path, cfg: &ImageConfig) -> PathBuf {
    let front = if cfg.front_only { "_front" } else { "" };
    clip_dir
        .join("cache")
        .join(format!("rgb_{}x{}{front}", cfg.height, cfg.width))
}

/// The cache file of one frame: `<cache_dir>/NNNNN.u8`.
pub fn cache_file(clip_dir: &Path, frame: usize, cfg: &ImageConfig) -> PathBuf {
    cache_dir(clip_dir, cfg).join(format!("{frame:05}.u8"))
}

/// The cache file for camera JPEGs laid out as
/// `<clip>/camera/<cam>/NNNNN.jpg` (the first path decides); `None` when
/// the path does not have that shape.
pub fn cache_file_for(cams: &[&Path], cfg: &ImageConfig) -> Option<PathBuf> {
    let p = cams.first()?;
    let stem = p.file_stem()?.to_str()?;
    let frame: usize = stem.parse().ok()?;
    let cam_dir = p.parent()?;
    let camera = cam_dir.parent()?;
    if camera.file_name()? != "camera" {
        return None;
    }
    Some(cache_file(camera.parent()?, frame, cfg))
}

/// A source file's content check: `(byte length, XXH3-64 of every byte)`.
/// Detects any change of a JPEG (rewritten, truncated, a same-length edit
/// anywhere) without decoding it; hashing runs at memory speed (≈ 0.1 ms
/// for a 1600×900 q20 JPEG). Not cryptographic; mtimes are not used, so
/// copied datasets keep their caches.
pub fn source_signature(path: &Path) -> Result<(u64, u64)> {
    let bytes = std::fs::read(path).map_err(|e| Error::image_io(path, e))?;
    Ok((bytes.len() as u64, xxhash_rust::xxh3::xxh3_64(&bytes)))
}

fn header(cfg: &ImageConfig, sigs: &[(u64, u64)], payload_hash: u64) -> Vec<u8> {
    let mut h = Vec::with_capacity(FIXED_HEADER + 16 * sigs.len() + 8);
    h.extend_from_slice(&MAGIC);
    h.extend_from_slice(&VERSION.to_le_bytes());
    for v in [cfg.height, cfg.width, 3] {
        h.extend_from_slice(&(v as u32).to_le_bytes());
    }
    h.push(0);
    h.push(cfg.front_only as u8);
    h.extend_from_slice(&(sigs.len() as u16).to_le_bytes());
    for (len, hash) in sigs {
        h.extend_from_slice(&len.to_le_bytes());
        h.extend_from_slice(&hash.to_le_bytes());
    }
    h.extend_from_slice(&payload_hash.to_le_bytes());
    h
}

/// Why a cache file was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissKind {
    /// No cache file (never prepared), or the camera paths are not in the
    /// clip layout.
    Missing,
    /// A source JPEG changed since the file was written, or the header is
    /// for another configuration.
    Stale,
    /// Bad magic/version, or the wrong length (truncated).
    Corrupt,
}

/// A cache file not used: why, which file, what was wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct CacheMiss {
    /// Why.
    pub kind: MissKind,
    /// The cache file (empty when the layout gave none).
    pub path: PathBuf,
    /// What was wrong.
    pub detail: String,
}

/// Loads the cached u8 CHW image (`3 × H × W`) for these cameras, checking
/// the header against `cfg` and the sources' signatures.
pub fn load_u8(cams: &[&Path], cfg: &ImageConfig) -> std::result::Result<Vec<u8>, CacheMiss> {
    let Some(path) = cache_file_for(cams, cfg) else {
        return Err(CacheMiss {
            kind: MissKind::Missing,
            path: PathBuf::new(),
            detail: "camera paths are not <clip>/camera/<cam>/NNNNN.jpg".into(),
        });
    };
    let miss = |kind, detail: String| CacheMiss {
        kind,
        path: path.clone(),
        detail,
    };
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(miss(MissKind::Missing, "not prepared".into()));
        }
        Err(e) => return Err(miss(MissKind::Corrupt, e.to_string())),
    };
    if bytes.len() < FIXED_HEADER || bytes[..4] != MAGIC {
        return Err(miss(
            MissKind::Corrupt,
            "bad magic (not a BKDC file)".into(),
        ));
    }
    let u32_at =
        |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    let version = u32_at(4);
    if version != VERSION {
        return Err(miss(
            MissKind::Corrupt,
            format!("version {version}, expected {VERSION}"),
        ));
    }
    let (h, w, c) = (u32_at(8) as usize, u32_at(12) as usize, u32_at(16) as usize);
    let n = u16::from_le_bytes([bytes[22], bytes[23]]) as usize;
    let head_len = FIXED_HEADER + 16 * n + 8;
    let want = head_len + c * h * w;
    if bytes.len() != want {
        return Err(miss(
            MissKind::Corrupt,
            format!(
                "{} bytes, header says {want} ({h}×{w}×{c}, {n} sources): truncated?",
                bytes.len()
            ),
        ));
    }
    if (h, w, c, bytes[20], bytes[21] != 0, n)
        != (cfg.height, cfg.width, 3, 0, cfg.front_only, cams.len())
    {
        return Err(miss(
            MissKind::Stale,
            format!(
                "header {h}×{w}×{c} front_only={} for {n} sources does not match the configuration",
                bytes[21]
            ),
        ));
    }
    let stored = u64::from_le_bytes(bytes[head_len - 8..head_len].try_into().unwrap_or([0; 8]));
    let payload_hash = xxhash_rust::xxh3::xxh3_64(&bytes[head_len..]);
    if payload_hash != stored {
        return Err(miss(
            MissKind::Corrupt,
            format!(
                "payload checksum {payload_hash:016x} ≠ stored {stored:016x}: cache bytes damaged"
            ),
        ));
    }
    let mut sigs = Vec::with_capacity(n);
    for p in cams {
        match source_signature(p) {
            Ok(s) => sigs.push(s),
            Err(e) => return Err(miss(MissKind::Stale, format!("source: {e}"))),
        }
    }
    if header(cfg, &sigs, payload_hash) != bytes[..head_len] {
        return Err(miss(
            MissKind::Stale,
            "a source JPEG changed since the cache was written".into(),
        ));
    }
    let mut bytes = bytes;
    bytes.drain(..head_len);
    Ok(bytes)
}

/// Builds the exact-path u8 image of these cameras and writes it to
/// `path` atomically (temp file in the same folder, then rename).
pub fn write_cache(cams: &[&Path], cfg: &ImageConfig, path: &Path) -> Result<()> {
    let sigs = cams
        .iter()
        .map(|p| source_signature(p))
        .collect::<Result<Vec<_>>>()?;
    let img = decode_join(cams, cfg, Decode::Exact)?;
    let mut bytes = header(cfg, &sigs, xxhash_rust::xxh3::xxh3_64(&img));
    bytes.extend_from_slice(&img);
    let dir = path.parent().unwrap_or(Path::new("."));
    let io = |p: &Path, e: std::io::Error| Error::Io {
        path: p.to_path_buf(),
        source: e,
    };
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    bkd_core::atomic::write_no_sync(path, &bytes).map_err(|e| io(&e.path, e.source))
}

/// What [`prepare`] did.
#[derive(Debug, Clone, Default)]
pub struct PrepareReport {
    /// Clips visited.
    pub clips: usize,
    /// Frames seen (a JPEG in the first camera's folder).
    pub frames: usize,
    /// Cache files written.
    pub written: usize,
    /// Frames whose cache file was already valid (not rewritten).
    pub fresh: usize,
    /// Frames not written, by reason (`image_missing`: another camera's
    /// JPEG absent; `image_corrupt`: a JPEG does not decode). `ok` counts
    /// written + fresh.
    pub skips: SkipReport,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Frame numbers of the `NNNNN.jpg` files in a folder, ascending.
fn jpeg_frames(dir: &Path) -> Vec<usize> {
    let mut v: Vec<usize> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let n = e.file_name();
            let n = n.to_str()?;
            let s = n.strip_suffix(".jpg")?;
            (s.len() == 5).then(|| s.parse().ok()).flatten()
        })
        .collect();
    v.sort_unstable();
    v
}

/// Writes the caches of every clip under `root` (or of a list file's
/// clips): [`prepare_dirs`].
pub fn prepare(
    root: &Path,
    cfg: &ImageConfig,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<PrepareReport> {
    let dirs = if root.is_file() {
        read_list(root)?
    } else {
        discover(root)?
    };
    prepare_dirs(&dirs, cfg, progress)
}

/// Writes, for each clip and each frame with a JPEG in the first needed
/// camera folder, the exact-path u8 image to [`cache_file`] (in parallel
/// over frames, on the current rayon pool). Valid existing files are kept;
/// frames with a missing or corrupt JPEG are skipped and counted, never a
/// panic. `progress(done, total)` is called after each clip. Errors only on
/// I/O failures writing the cache.
pub fn prepare_dirs(
    dirs: &[PathBuf],
    cfg: &ImageConfig,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<PrepareReport> {
    cfg.validate()?;
    let t = Instant::now();
    let mut rep = PrepareReport::default();
    for (k, d) in dirs.iter().enumerate() {
        let cam_dirs: Vec<PathBuf> = cfg
            .cameras()
            .iter()
            .map(|c| d.join("camera").join(c))
            .collect();
        let frames = jpeg_frames(&cam_dirs[0]);
        enum Done {
            Written,
            Fresh,
            Skipped(Error),
        }
        let results: Vec<Result<Done>> = frames
            .par_iter()
            .map(|&f| {
                let cams: Vec<PathBuf> = cam_dirs
                    .iter()
                    .map(|c| c.join(format!("{f:05}.jpg")))
                    .collect();
                let refs: Vec<&Path> = cams.iter().map(PathBuf::as_path).collect();
                if load_u8(&refs, cfg).is_ok() {
                    return Ok(Done::Fresh);
                }
                match write_cache(&refs, cfg, &cache_file(d, f, cfg)) {
                    Ok(()) => Ok(Done::Written),
                    Err(e) if e.skip_reason().is_some() => Ok(Done::Skipped(e)),
                    Err(e) => Err(e),
                }
            })
            .collect();
        rep.clips += 1;
        rep.frames += frames.len();
        for r in results {
            match r? {
                Done::Written => rep.written += 1,
                Done::Fresh => rep.fresh += 1,
                Done::Skipped(e) => {
                    rep.skips.record(&e);
                }
            }
        }
        progress(k + 1, dirs.len());
    }
    rep.skips.ok = rep.written + rep.fresh;
    rep.seconds = t.elapsed().as_secs_f64();
    Ok(rep)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::SkipReason;
    use crate::fixtures::{ClipSpec, write_clip};
    use crate::image::ImagePath;

    fn exact_u8(r: &[&Path], c: &ImageConfig) -> Vec<u8> {
        decode_join(r, c, Decode::Exact).unwrap()
    }

    fn cams(clip: &Path, f: usize) -> Vec<PathBuf> {
        crate::image::CAMERAS
            .iter()
            .map(|c| clip.join("camera").join(c).join(format!("{f:05}.jpg")))
            .collect()
    }

    fn cfg() -> ImageConfig {
        ImageConfig {
            height: 32,
            width: 96,
            image_path: ImagePath::Cached,
            ..Default::default()
        }
    }

    #[test]
    fn paths_follow_the_layout() {
        let c = cfg();
        let p = cams(Path::new("/d/Clip1"), 7);
        let r: Vec<&Path> = p.iter().map(PathBuf::as_path).collect();
        assert_eq!(
            cache_file_for(&r, &c).unwrap(),
            PathBuf::from("/d/Clip1/cache/rgb_32x96/00007.u8")
        );
        let front = ImageConfig {
            front_only: true,
            ..c.clone()
        };
        assert_eq!(
            cache_dir(Path::new("/d/C"), &front),
            PathBuf::from("/d/C/cache/rgb_32x96_front")
        );
        assert!(cache_file_for(&[Path::new("/x/00001.jpg")], &c).is_none());
    }

    #[test]
    fn prepare_then_read_is_exact_and_checks_sources() {
        let t = tempfile::tempdir().unwrap();
        let clip = write_clip(
            t.path(),
            "C",
            &ClipSpec {
                frames: 3,
                width: 160,
                height: 90,
                seed: 4,
                ..Default::default()
            },
        )
        .unwrap();
        let c = cfg();
        let rep = prepare(t.path(), &c, &|_, _| {}).unwrap();
        assert_eq!((rep.clips, rep.frames, rep.written), (1, 3, 3));
        assert_eq!(rep.skips.skipped(), 0);
        // A second run keeps the valid files.
        let again = prepare(t.path(), &c, &|_, _| {}).unwrap();
        assert_eq!((again.written, again.fresh), (0, 3));
        for f in 0..3 {
            let p = cams(&clip, f);
            let r: Vec<&Path> = p.iter().map(PathBuf::as_path).collect();
            let cached = load_u8(&r, &c).unwrap();
            assert_eq!(cached, exact_u8(&r, &c));
        }
        // Another configuration does not use these files.
        let other = ImageConfig {
            width: 64,
            ..c.clone()
        };
        let p = cams(&clip, 0);
        let r: Vec<&Path> = p.iter().map(PathBuf::as_path).collect();
        assert_eq!(load_u8(&r, &other).unwrap_err().kind, MissKind::Missing);
        // A rewritten source JPEG makes the file stale.
        std::fs::copy(&cams(&clip, 1)[1], &p[1]).unwrap();
        let m = load_u8(&r, &c).unwrap_err();
        assert_eq!(m.kind, MissKind::Stale, "{m:?}");
        // Same length, one byte changed in the tail: still detected.
        let p2 = cams(&clip, 2);
        let r2: Vec<&Path> = p2.iter().map(PathBuf::as_path).collect();
        let mut b = std::fs::read(&p2[0]).unwrap();
        let n = b.len();
        b[n - 3] ^= 1;
        std::fs::write(&p2[0], &b).unwrap();
        assert_eq!(load_u8(&r2, &c).unwrap_err().kind, MissKind::Stale);
        // Same length, one byte changed in the middle (the old signature
        // read only the first and last 4 KiB): detected.
        prepare(t.path(), &c, &|_, _| {}).unwrap();
        assert!(load_u8(&r2, &c).is_ok());
        let mut b = std::fs::read(&p2[1]).unwrap();
        let mid = b.len() / 2;
        b[mid] ^= 0x10;
        std::fs::write(&p2[1], &b).unwrap();
        assert_eq!(load_u8(&r2, &c).unwrap_err().kind, MissKind::Stale);
    }

    #[test]
    fn flipped_cache_bytes_are_corrupt() {
        let t = tempfile::tempdir().unwrap();
        let clip = write_clip(
            t.path(),
            "C",
            &ClipSpec {
                frames: 1,
                ..Default::default()
            },
        )
        .unwrap();
        let c = ImageConfig {
            height: 256,
            width: 900,
            image_path: ImagePath::Cached,
            ..Default::default()
        };
        prepare(t.path(), &c, &|_, _| {}).unwrap();
        let file = cache_file(&clip, 0, &c);
        let mut b = std::fs::read(&file).unwrap();
        assert!(b.len() > 200_000);
        // 100 KB of flipped payload bytes, length unchanged.
        for v in &mut b[50_000..150_000] {
            *v ^= 0xFF;
        }
        std::fs::write(&file, &b).unwrap();
        let p = cams(&clip, 0);
        let r: Vec<&Path> = p.iter().map(PathBuf::as_path).collect();
        let m = load_u8(&r, &c).unwrap_err();
        assert_eq!(m.kind, MissKind::Corrupt, "{m:?}");
        assert!(m.detail.contains("checksum"), "{}", m.detail);
        assert!(m.path.ends_with("00000.u8"), "{m:?}");
    }

    #[test]
    fn truncated_cache_is_detected() {
        let t = tempfile::tempdir().unwrap();
        let clip = write_clip(
            t.path(),
            "C",
            &ClipSpec {
                frames: 1,
                ..Default::default()
            },
        )
        .unwrap();
        let c = cfg();
        prepare(t.path(), &c, &|_, _| {}).unwrap();
        let file = cache_file(&clip, 0, &c);
        let b = std::fs::read(&file).unwrap();
        std::fs::write(&file, &b[..b.len() - 100]).unwrap();
        let p = cams(&clip, 0);
        let r: Vec<&Path> = p.iter().map(PathBuf::as_path).collect();
        assert_eq!(load_u8(&r, &c).unwrap_err().kind, MissKind::Corrupt);
        // Bad magic too.
        std::fs::write(&file, b"JUNKJUNKJUNKJUNKJUNKJUNKJUNK").unwrap();
        assert_eq!(load_u8(&r, &c).unwrap_err().kind, MissKind::Corrupt);
        // prepare rewrites it.
        let rep = prepare(t.path(), &c, &|_, _| {}).unwrap();
        assert_eq!(rep.written, 1);
        assert!(load_u8(&r, &c).is_ok());
    }

    #[test]
    fn corrupt_jpeg_is_skipped_and_counted() {
        let t = tempfile::tempdir().unwrap();
        let clip = write_clip(
            t.path(),
            "C",
            &ClipSpec {
                frames: 3,
                ..Default::default()
            },
        )
        .unwrap();
        let p = cams(&clip, 1);
        let b = std::fs::read(&p[2]).unwrap();
        std::fs::write(&p[2], &b[..b.len() / 3]).unwrap();
        std::fs::remove_file(&cams(&clip, 2)[1]).unwrap();
        let rep = prepare(t.path(), &cfg(), &|_, _| {}).unwrap();
        assert_eq!(rep.written, 1);
        assert_eq!(rep.skips.count(SkipReason::ImageCorrupt), 1);
        assert_eq!(rep.skips.count(SkipReason::ImageMissing), 1);
        assert_eq!(rep.skips.ok, 1);
        assert!(!cache_file(&clip, 1, &cfg()).exists());
        // No temp files left behind.
        let left: Vec<_> = std::fs::read_dir(cache_dir(&clip, &cfg()))
            .unwrap()
            .flatten()
            .collect();
        assert_eq!(left.len(), 1);
    }
}

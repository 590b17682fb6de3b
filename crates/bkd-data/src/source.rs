//! Where a sample's image comes from, chosen once per dataset: decoded from
//! the camera JPEGs ([`crate::image`], `exact` or `fast`), or read from
//! `bkd data prepare`'s cache ([`crate::cache`], `cached`) with a fallback
//! to the exact decode. Data flows one way: `image` ← `cache` ← `source`
//! ← [`crate::Dataset`]; neither `image` nor `cache` chooses a path.
//!
//! Cache lookups are counted by the caller's [`CacheCounters`] (one per
//! sample, summed into the run's report by the loader), never in process
//! state.

use std::path::Path;

use crate::cache::{MissKind, load_u8};
use crate::error::{CacheCounters, Error, Result, SkipReason};
use crate::image::{
    Decode, ImageConfig, ImagePath, decode_join, decode_join_normalised, normalise,
};

/// How this source produces an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// Decode the JPEGs.
    Decode(Decode),
    /// Read the cache; fall back to the exact decode. `strict`: a corrupt
    /// cache file is an error instead of a fallback.
    Cache { strict: bool },
}

/// The one value that knows how to produce a sample's image (planar CHW,
/// `3 × height × width`) for an [`ImageConfig`]; built once by
/// [`ImageSource::new`] from the configuration's [`ImagePath`].
#[derive(Debug, Clone, PartialEq)]
pub struct ImageSource {
    cfg: ImageConfig,
    kind: Kind,
}

impl ImageSource {
    /// The source `cfg.image_path` names. `strict` (the reader's strict
    /// mode) turns a corrupt cache file into an error; missing or stale
    /// files always fall back to the exact decode.
    pub fn new(cfg: &ImageConfig, strict: bool) -> ImageSource {
        let kind = match cfg.image_path {
            ImagePath::Exact => Kind::Decode(Decode::Exact),
            ImagePath::Fast => Kind::Decode(Decode::Fast),
            ImagePath::Cached => Kind::Cache { strict },
        };
        ImageSource {
            cfg: cfg.clone(),
            kind,
        }
    }

    /// The image options.
    pub fn config(&self) -> &ImageConfig {
        &self.cfg
    }

    /// `true` when images are read from the cache.
    pub fn is_cached(&self) -> bool {
        matches!(self.kind, Kind::Cache { .. })
    }

    /// The u8 image of the cameras `cams` ([`ImageConfig::cameras`] order,
    /// `<clip>/camera/<cam>/NNNNN.jpg`), planar CHW. Cache lookups are
    /// added to `counts`. A strict-mode corrupt cache file is
    /// `Error::Invalid { reason: image_corrupt, path: <cache file>, field: "cache" }`.
    pub fn image_u8(&self, cams: &[&Path], counts: &mut CacheCounters) -> Result<Vec<u8>> {
        match self.kind {
            Kind::Decode(d) => decode_join(cams, &self.cfg, d),
            Kind::Cache { strict } => match self.cached(cams, counts, strict)? {
                Some(v) => Ok(v),
                None => decode_join(cams, &self.cfg, Decode::Exact),
            },
        }
    }

    /// [`ImageSource::image_u8`], ImageNet-normalised: 3×H×W `f32` (the
    /// decode paths fuse the resize and the normalisation; the cache's
    /// image is equal bit for bit to the exact path's).
    pub fn image(&self, cams: &[&Path], counts: &mut CacheCounters) -> Result<Vec<f32>> {
        match self.kind {
            Kind::Decode(d) => decode_join_normalised(cams, &self.cfg, d),
            Kind::Cache { strict } => match self.cached(cams, counts, strict)? {
                Some(v) => Ok(normalise(&v)),
                None => decode_join_normalised(cams, &self.cfg, Decode::Exact),
            },
        }
    }

    /// The cached image, `None` for a fallback (counted either way).
    fn cached(
        &self,
        cams: &[&Path],
        counts: &mut CacheCounters,
        strict: bool,
    ) -> Result<Option<Vec<u8>>> {
        match load_u8(cams, &self.cfg) {
            Ok(v) => {
                counts.hits += 1;
                Ok(Some(v))
            }
            Err(m) => {
                match m.kind {
                    MissKind::Missing => counts.missing += 1,
                    MissKind::Stale => counts.stale += 1,
                    MissKind::Corrupt => counts.corrupt += 1,
                }
                if strict && m.kind == MissKind::Corrupt {
                    return Err(Error::invalid(
                        SkipReason::ImageCorrupt,
                        &m.path,
                        "cache",
                        m.detail,
                    ));
                }
                Ok(None)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cache::{cache_file, prepare};
    use crate::fixtures::{ClipSpec, write_clip};
    use crate::image::CAMERAS;
    use std::path::PathBuf;

    fn cams(clip: &Path, f: usize) -> Vec<PathBuf> {
        CAMERAS
            .iter()
            .map(|c| clip.join("camera").join(c).join(format!("{f:05}.jpg")))
            .collect()
    }

    fn cfg(p: ImagePath) -> ImageConfig {
        ImageConfig {
            height: 32,
            width: 96,
            image_path: p,
            ..Default::default()
        }
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn the_path_is_chosen_once() {
        for (p, cached) in [
            (ImagePath::Exact, false),
            (ImagePath::Fast, false),
            (ImagePath::Cached, true),
        ] {
            let s = ImageSource::new(&cfg(p), false);
            assert_eq!(s.is_cached(), cached);
            assert_eq!(s.config(), &cfg(p));
        }
    }

    #[test]
    fn cache_hits_fallbacks_and_strict_errors_are_counted() {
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
        let c = cfg(ImagePath::Cached);
        let lenient = ImageSource::new(&c, false);
        let strict = ImageSource::new(&c, true);
        let exact = ImageSource::new(&cfg(ImagePath::Exact), false);
        let paths: Vec<Vec<PathBuf>> = (0..3).map(|f| cams(&clip, f)).collect();
        let r: Vec<Vec<&Path>> = paths
            .iter()
            .map(|p| p.iter().map(PathBuf::as_path).collect())
            .collect();
        let mut none = CacheCounters::default();
        let want: Vec<Vec<f32>> = r
            .iter()
            .map(|r| exact.image(r, &mut none).unwrap())
            .collect();
        assert_eq!(none, CacheCounters::default(), "decoding counts nothing");
        // Not prepared: missing, the exact image.
        let mut n = CacheCounters::default();
        assert_eq!(bits(&lenient.image(&r[0], &mut n).unwrap()), bits(&want[0]));
        assert_eq!((n.missing, n.lookups()), (1, 1));
        prepare(t.path(), &c, &|_, _| {}).unwrap();
        // Prepared: hits, bit-equal to the exact path.
        let mut n = CacheCounters::default();
        for f in 0..3 {
            assert_eq!(bits(&strict.image(&r[f], &mut n).unwrap()), bits(&want[f]));
            let u8img = strict.image_u8(&r[f], &mut n).unwrap();
            assert_eq!(
                u8img,
                decode_join(&r[f], &c, Decode::Exact).unwrap(),
                "frame {f}"
            );
        }
        assert_eq!(
            n,
            CacheCounters {
                hits: 6,
                ..Default::default()
            }
        );
        // A rewritten source: stale, falls back even when strict.
        std::fs::copy(&paths[1][1], &paths[0][1]).unwrap();
        let mut n = CacheCounters::default();
        let fell_back = strict.image(&r[0], &mut n).unwrap();
        assert_eq!(
            bits(&fell_back),
            bits(&exact.image(&r[0], &mut none).unwrap())
        );
        assert_eq!((n.stale, n.fallbacks()), (1, 1));
        // Truncated cache file: lenient falls back, strict names the file.
        let file = cache_file(&clip, 2, &c);
        let b = std::fs::read(&file).unwrap();
        std::fs::write(&file, &b[..b.len() - 100]).unwrap();
        let mut n = CacheCounters::default();
        assert_eq!(bits(&lenient.image(&r[2], &mut n).unwrap()), bits(&want[2]));
        let e = strict.image(&r[2], &mut n).unwrap_err();
        assert_eq!(e.skip_reason(), Some(SkipReason::ImageCorrupt));
        assert!(e.to_string().contains("00002.u8"), "{e}");
        assert_eq!(n.corrupt, 2);
    }

    #[test]
    fn dataset_cached_equals_exact() {
        let t = tempfile::tempdir().unwrap();
        write_clip(t.path(), "C", &ClipSpec::default()).unwrap();
        let mk = |p| crate::sample::DataConfig {
            image: cfg(p),
            ..Default::default()
        };
        prepare(t.path(), &cfg(ImagePath::Cached), &|_, _| {}).unwrap();
        let ex = crate::Dataset::open(t.path(), mk(ImagePath::Exact)).unwrap();
        let ca = crate::Dataset::open(t.path(), mk(ImagePath::Cached)).unwrap();
        for k in [0, ex.len() - 1] {
            let (a, mut b) = (ex.get(k).unwrap(), ca.get(k).unwrap());
            assert_eq!(bits(&a.image), bits(&b.image));
            assert_eq!(
                b.notes.cache,
                CacheCounters {
                    hits: 1,
                    ..Default::default()
                }
            );
            b.notes.cache = CacheCounters::default();
            assert_eq!(a, b);
        }
    }
}

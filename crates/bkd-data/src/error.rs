//! Errors of `bkd-data`, the named reasons a sample or clip is skipped, and
//! the per-epoch skip report (docs/data.md, "Skip reasons"; docs/architecture.md, "Conventions": "crashes
//! on one corrupt file out of a million" is what this replaces).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

/// Why a sample (or a whole clip) was skipped. Every bad input maps to one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum SkipReason {
    /// The clip has too few annotation frames to give any sample
    /// (L = N − 1 < 26, the reference's index gives none).
    ClipTooShort,
    /// A camera folder the image needs (`camera/rgb_front*`) is absent.
    CameraMissing,
    /// An annotation file the sample needs is absent (a gap in the frames).
    AnnoMissing,
    /// An annotation file is not gzip (bad magic bytes).
    AnnoNotGzip,
    /// An annotation file's gzip stream is truncated or corrupt.
    AnnoTruncated,
    /// An annotation decompresses but is not valid JSON, or a required
    /// field is missing or has the wrong type.
    AnnoBadJson,
    /// `next_command` is not a CARLA RoadOption TCP knows.
    BadCommand,
    /// A camera JPEG of the current frame is absent.
    ImageMissing,
    /// A camera JPEG does not decode, or the cameras differ in size.
    ImageCorrupt,
    /// An `expert_assessment/*.npz` exists but is not a readable npz with
    /// `arr_0` of ≥ 1538 finite floats and a valid action index.
    ExpertCorrupt,
    /// A value is not finite or is outside its documented range (a
    /// coordinate of 1e300, a speed of 1e39, a NaN box centre, a throttle of
    /// 3, …), in an annotation or in a tensor the sample would produce.
    BadValue,
    /// A path the reader needs is not a readable file (a folder where a
    /// file should be, `anno` as a file, permission denied).
    FileUnreadable,
    /// A clip's `meta.json` exists but is not a JSON object.
    MetaCorrupt,
}

impl SkipReason {
    /// Every reason, in report order.
    pub const ALL: [SkipReason; 13] = [
        SkipReason::ClipTooShort,
        SkipReason::CameraMissing,
        SkipReason::AnnoMissing,
        SkipReason::AnnoNotGzip,
        SkipReason::AnnoTruncated,
        SkipReason::AnnoBadJson,
        SkipReason::BadCommand,
        SkipReason::ImageMissing,
        SkipReason::ImageCorrupt,
        SkipReason::ExpertCorrupt,
        SkipReason::BadValue,
        SkipReason::FileUnreadable,
        SkipReason::MetaCorrupt,
    ];

    /// A short snake_case name, as printed in reports.
    pub fn name(self) -> &'static str {
        match self {
            SkipReason::ClipTooShort => "clip_too_short",
            SkipReason::CameraMissing => "camera_missing",
            SkipReason::AnnoMissing => "anno_missing",
            SkipReason::AnnoNotGzip => "anno_not_gzip",
            SkipReason::AnnoTruncated => "anno_truncated",
            SkipReason::AnnoBadJson => "anno_bad_json",
            SkipReason::BadCommand => "bad_command",
            SkipReason::ImageMissing => "image_missing",
            SkipReason::ImageCorrupt => "image_corrupt",
            SkipReason::ExpertCorrupt => "expert_corrupt",
            SkipReason::BadValue => "bad_value",
            SkipReason::FileUnreadable => "file_unreadable",
            SkipReason::MetaCorrupt => "meta_corrupt",
        }
    }
}

impl fmt::Display for SkipReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Errors of `bkd-data`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A bad input file: in lenient mode the sample is skipped with
    /// `reason`; in strict mode this is returned.
    #[error("{path}: {field}: {detail} ({reason})")]
    Invalid {
        /// The named reason.
        reason: SkipReason,
        /// The offending file (or folder).
        path: PathBuf,
        /// The field or part of the file at fault (`"gzip"`, `"x_target"`, `"arr_0"` …).
        field: String,
        /// What was wrong.
        detail: String,
    },
    /// A TOML config file could not be read or parsed
    /// ([`bkd_core::read_toml`]: the file and the source error).
    #[error(transparent)]
    Toml(#[from] bkd_core::TomlError),
    /// A file or folder could not be read for a reason other than bad content.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// No clip (a folder holding `anno/`) was found.
    #[error("{0}: no clips found (a clip is a folder holding anno/)")]
    NoClips(PathBuf),
    /// A configuration value is out of range.
    #[error("config: {0}")]
    Config(String),
    /// A clip list file names something that is not a clip, or is not a
    /// text list at all.
    #[error("{path}:{line}: {detail}")]
    List {
        /// The list file.
        path: PathBuf,
        /// 1-based line number (0: the file as a whole).
        line: usize,
        /// What is wrong.
        detail: String,
    },
    /// A sample index past the end.
    #[error("sample {index} out of range: the dataset has {len} samples")]
    OutOfRange {
        /// Requested index.
        index: usize,
        /// Number of samples.
        len: usize,
    },
    /// A libtorch call failed (collation).
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

impl Error {
    /// An I/O error on an image file: a missing file is the skip reason
    /// `image_missing`, anything else (a folder, permission denied) is
    /// `file_unreadable` (a skip, never an abort of a lenient pass).
    pub fn image_io(path: &Path, e: std::io::Error) -> Error {
        Error::data_io(SkipReason::ImageMissing, path, e)
    }

    /// An I/O error on a data file: `NotFound` is `missing` (the caller's
    /// reason for an absent file), anything else `file_unreadable`.
    pub fn data_io(missing: SkipReason, path: &Path, e: std::io::Error) -> Error {
        if e.kind() == std::io::ErrorKind::NotFound {
            Error::invalid(missing, path, "file", "not found")
        } else if path.is_dir() {
            Error::invalid(
                SkipReason::FileUnreadable,
                path,
                "file",
                "is a folder, not a file",
            )
        } else {
            Error::invalid(SkipReason::FileUnreadable, path, "file", e.to_string())
        }
    }

    /// A copy of a bad-input error (`None` for other kinds, which hold an
    /// `io::Error` and cannot be copied).
    pub fn clone_invalid(&self) -> Option<Error> {
        match self {
            Error::Invalid {
                reason,
                path,
                field,
                detail,
            } => Some(Error::Invalid {
                reason: *reason,
                path: path.clone(),
                field: field.clone(),
                detail: detail.clone(),
            }),
            _ => None,
        }
    }

    /// Builds an [`Error::Invalid`].
    pub fn invalid(
        reason: SkipReason,
        path: impl AsRef<Path>,
        field: impl Into<String>,
        detail: impl Into<String>,
    ) -> Self {
        Error::Invalid {
            reason,
            path: path.as_ref().to_path_buf(),
            field: field.into(),
            detail: detail.into(),
        }
    }

    /// The skip reason, if this is a bad-input error.
    pub fn skip_reason(&self) -> Option<SkipReason> {
        match self {
            Error::Invalid { reason, .. } => Some(*reason),
            _ => None,
        }
    }
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// How many example paths a report keeps per reason.
pub const REPORT_EXAMPLES: usize = 3;

/// Counts of skipped samples per reason, with the first few offending files.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SkipReport {
    /// Samples built successfully.
    pub ok: usize,
    /// Skipped samples (or clips, for clip-level reasons) per reason.
    pub counts: BTreeMap<SkipReason, usize>,
    /// Up to [`REPORT_EXAMPLES`] `(file, "field: detail")` per reason, first seen first.
    pub examples: BTreeMap<SkipReason, Vec<(PathBuf, String)>>,
    /// Counted events that do not skip a sample, per name, over all clips
    /// (`center_fallback`: a box without a finite `center` placed by its
    /// `location`; `speed_null`: `speed` null/NaN read as 0;
    /// `stop_flag_disagrees` / `light_flag_disagrees`: the trigger-volume
    /// test and the `affects_ego` flag disagree, see docs/data.md).
    pub notes: BTreeMap<String, usize>,
    /// The same notes per clip name.
    pub clip_notes: BTreeMap<String, BTreeMap<String, usize>>,
    /// Image-cache lookups of the samples built (all zero unless the
    /// image path is `cached`).
    pub cache: CacheCounters,
}

/// Counts of one run's image-cache lookups (the `cached` image path,
/// [`crate::source::ImageSource`]): each built image is one hit or one
/// fallback to the exact path. Kept per sample ([`crate::SampleNotes`])
/// and summed in the run's [`SkipReport`], so two loaders in one process
/// count separately.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheCounters {
    /// Images read from the cache.
    pub hits: u64,
    /// Fallbacks to the exact path: no cache file.
    pub missing: u64,
    /// Fallbacks: a source changed or the header is for another config.
    pub stale: u64,
    /// Fallbacks (lenient) or errors (strict): a corrupt cache file.
    pub corrupt: u64,
}

impl CacheCounters {
    /// All fallbacks to the exact path.
    pub fn fallbacks(&self) -> u64 {
        self.missing + self.stale + self.corrupt
    }

    /// All lookups (hits + fallbacks).
    pub fn lookups(&self) -> u64 {
        self.hits + self.fallbacks()
    }

    /// Adds another run's counts.
    pub fn add(&mut self, o: &CacheCounters) {
        self.hits += o.hits;
        self.missing += o.missing;
        self.stale += o.stale;
        self.corrupt += o.corrupt;
    }
}

impl fmt::Display for CacheCounters {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} hit, {} fell back to exact (missing {}, stale {}, corrupt {})",
            self.hits,
            self.fallbacks(),
            self.missing,
            self.stale,
            self.corrupt
        )
    }
}

impl SkipReport {
    /// Records one skip from a bad-input error; other errors are ignored
    /// (they are not skips) and `false` is returned.
    pub fn record(&mut self, e: &Error) -> bool {
        if let Error::Invalid {
            reason,
            path,
            field,
            detail,
        } = e
        {
            self.add(*reason, path, format!("{field}: {detail}"));
            true
        } else {
            false
        }
    }

    /// Records one skip.
    pub fn add(&mut self, reason: SkipReason, path: &Path, what: String) {
        *self.counts.entry(reason).or_default() += 1;
        let ex = self.examples.entry(reason).or_default();
        if ex.len() < REPORT_EXAMPLES {
            ex.push((path.to_path_buf(), what));
        }
    }

    /// Counts `n` events `name` of clip `clip` (nothing when `n` is 0).
    pub fn note(&mut self, clip: &str, name: &str, n: usize) {
        if n == 0 {
            return;
        }
        *self.notes.entry(name.to_string()).or_default() += n;
        *self
            .clip_notes
            .entry(clip.to_string())
            .or_default()
            .entry(name.to_string())
            .or_default() += n;
    }

    /// Count of note `name` over all clips.
    pub fn noted(&self, name: &str) -> usize {
        self.notes.get(name).copied().unwrap_or(0)
    }

    /// Total skips over all reasons.
    pub fn skipped(&self) -> usize {
        self.counts.values().sum()
    }

    /// Count for one reason.
    pub fn count(&self, reason: SkipReason) -> usize {
        self.counts.get(&reason).copied().unwrap_or(0)
    }

    /// Adds another report's counts (examples kept up to the limit).
    pub fn merge(&mut self, other: &SkipReport) {
        self.ok += other.ok;
        self.cache.add(&other.cache);
        for (r, n) in &other.counts {
            *self.counts.entry(*r).or_default() += n;
        }
        for (r, ex) in &other.examples {
            let mine = self.examples.entry(*r).or_default();
            for e in ex {
                if mine.len() < REPORT_EXAMPLES {
                    mine.push(e.clone());
                }
            }
        }
        for (clip, notes) in &other.clip_notes {
            for (name, n) in notes {
                self.note(clip, name, *n);
            }
        }
    }
}

impl fmt::Display for SkipReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "ok: {}, skipped: {}", self.ok, self.skipped())?;
        for (r, n) in &self.counts {
            writeln!(f, "  {r}: {n}")?;
            for (p, what) in self.examples.get(r).into_iter().flatten() {
                writeln!(f, "    {}: {what}", p.display())?;
            }
        }
        for (name, n) in &self.notes {
            writeln!(f, "  note {name}: {n}")?;
        }
        if self.cache.lookups() > 0 {
            writeln!(f, "  image cache: {}", self.cache)?;
        }
        Ok(())
    }
}

//! Errors of `bkd-data`, the named reasons a sample or clip is skipped, and
//! the per-epoch skip report (`reference/bench2drive.md`; STYLE.md: "crashes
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
    /// `arr_0` of ≥ 1538 floats and a valid action index.
    ExpertCorrupt,
}

impl SkipReason {
    /// Every reason, in report order.
    pub const ALL: [SkipReason; 10] = [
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
    /// An I/O error on `path`; a missing file is the skip reason
    /// `image_missing` (the reader only opens image files through this).
    pub fn image_io(path: &Path, e: std::io::Error) -> Error {
        if e.kind() == std::io::ErrorKind::NotFound {
            Error::invalid(SkipReason::ImageMissing, path, "file", "not found")
        } else {
            Error::Io {
                path: path.to_path_buf(),
                source: e,
            }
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
        Ok(())
    }
}

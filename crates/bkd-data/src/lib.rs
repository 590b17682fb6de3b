//! `bkd-data`: Bench2Drive clips → TCP training samples, and a fast batch
//! loader (docs/data.md; KD extras from docs/method.md).
//!
//! - [`clip`]: clip discovery, the reference's sample index, the split.
//! - [`anno`]: typed per-frame annotations (NaN/null tolerant, typed
//!   errors naming the field, value ranges).
//! - [`track`]: per-clip parsed annotations shared by workers and epochs.
//! - [`camera`]: Bench2Drive's camera matrices and the one projection.
//! - [`augment`]: optional photometric augmentation (upstream's `img_aug`).
//! - [`npz`]: expert assessments (`arr_0` of an npz).
//! - [`geometry`]: the ego frame.
//! - [`image`]: the three-camera join, exact and fast resize paths.
//! - [`cache`]: `bkd data prepare`'s resized u8 image caches (the files).
//! - [`source`]: where a sample's image comes from (decode or cache), chosen once.
//! - [`scene`]: obstacles, scene facts, the BEV raster.
//! - [`sample`]: one sample, the [`Dataset`] index.
//! - [`loader`]: the multi-threaded loader and tensor [`Batch`].
//! - [`viz`]: a picture of a sample for people.
//! - [`error`]: errors, skip reasons and the skip report.

pub mod anno;
pub mod augment;
pub mod cache;
pub mod camera;
pub mod clip;
pub mod error;
#[doc(hidden)]
pub mod fixtures;
pub mod geometry;
pub mod image;
pub mod loader;
pub mod npz;
pub mod sample;
pub mod scene;
pub mod source;
pub mod track;
mod views;
pub mod viz;

pub use augment::AugmentConfig;
pub use camera::Camera;
pub use error::{CacheCounters, Error, Result, SkipReason, SkipReport};
pub use image::{ImageConfig, ImagePath};
pub use loader::{Batch, Loader, LoaderConfig, collate};
pub use sample::{DataConfig, Dataset, Sample, SampleId, SampleNotes};
pub use scene::BevConfig;
pub use source::ImageSource;

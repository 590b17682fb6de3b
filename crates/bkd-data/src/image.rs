//! The camera input of TCP (docs/data.md, "The camera image"):
//! front_left columns `[0, 1400)`, front `[200, 1400)`, front_right
//! `[200, 1600)` (scaled by W/1600 for other camera widths) joined side by
//! side, resized bilinearly with PyTorch's `F.interpolate(mode="bilinear",
//! align_corners=False, antialias=False)` semantics computed in `f32` on the
//! u8 values and truncated to u8, then ImageNet-normalised → 3×H×W `f32`.
//!
//! Two paths (`ImagePath`): `exact` decodes the JPEGs at full size and
//! reproduces the reference's resize bit for bit; `fast` decodes at the
//! smallest reduced-DCT scale (1/8, 1/4, 1/2, 1) that keeps at least the
//! output resolution in both axes, and resizes from there with the same
//! kernel. Neither path copies the crop or the join: the resize reads the
//! three decoded buffers through a per-column table. A third choice,
//! `cached`, reads the exact path's u8 image from `bkd data prepare`'s files
//! ([`crate::cache`]); which of the three a dataset uses is decided once,
//! in [`crate::source::ImageSource`]. This module only decodes: it does not
//! know about the cache.

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, SkipReason};

/// ImageNet mean (RGB) applied to x/255.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet std (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Camera folders of the joined image, left to right.
pub const CAMERAS: [&str; 3] = ["rgb_front_left", "rgb_front", "rgb_front_right"];

/// The `sensors` key of a camera folder (`rgb_front_left` → `CAM_FRONT_LEFT`).
pub fn sensor_key(folder: &str) -> Option<&'static str> {
    Some(match folder {
        "rgb_front_left" => "CAM_FRONT_LEFT",
        "rgb_front" => "CAM_FRONT",
        "rgb_front_right" => "CAM_FRONT_RIGHT",
        "rgb_back_left" => "CAM_BACK_LEFT",
        "rgb_back" => "CAM_BACK",
        "rgb_back_right" => "CAM_BACK_RIGHT",
        "rgb_top_down" => "TOP_DOWN",
        _ => return None,
    })
}

/// Which decode/resize path builds the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImagePath {
    /// Full-size decode + the reference's resize, bit-exact given the same
    /// u8 pixels. Default (upstream's image).
    #[default]
    Exact,
    /// Reduced-DCT decode (≥ output resolution) + the same resize. Opt-in:
    /// against upstream's PIL decode + `F.interpolate` its mean difference
    /// is 0.021 and 99th percentile 0.19 normalised units (`exact`:
    /// 0.0018 / 0.034), see docs/data.md.
    Fast,
    /// The `bkd data prepare` cache (`<clip>/cache/rgb_{H}x{W}/NNNNN.u8`,
    /// [`crate::cache`]): the exact path's u8 image, read and normalised;
    /// falls back to `exact` when the file is missing, stale or corrupt
    /// (counted per run, [`crate::error::CacheCounters`]). Same tensor as
    /// `exact`. Chosen by [`crate::source::ImageSource`].
    Cached,
}

/// How JPEGs are decoded and resized: the part of an [`ImagePath`] this
/// module implements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decode {
    /// Full-size decode + the reference's resize.
    Exact,
    /// Reduced-DCT decode + the same resize.
    Fast,
}

impl ImagePath {
    /// The decode this path uses when it decodes: `cached` holds (and
    /// falls back to) the exact image, so it decodes exactly.
    pub fn decode(self) -> Decode {
        match self {
            ImagePath::Exact | ImagePath::Cached => Decode::Exact,
            ImagePath::Fast => Decode::Fast,
        }
    }
}

/// Image options. Defaults: 256×900 (H×W), three cameras, `exact`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageConfig {
    /// Output height (default 256).
    pub height: usize,
    /// Output width (default 900).
    pub width: usize,
    /// Use the whole front camera only, instead of the three-camera join (default false).
    pub front_only: bool,
    /// `exact`, `fast` or `cached` (default `exact`).
    pub image_path: ImagePath,
}

impl Default for ImageConfig {
    fn default() -> Self {
        ImageConfig {
            height: 256,
            width: 900,
            front_only: false,
            image_path: ImagePath::Exact,
        }
    }
}

impl ImageConfig {
    /// Checks the sizes.
    pub fn validate(&self) -> Result<()> {
        if self.height == 0 || self.width == 0 || self.height > 8192 || self.width > 16384 {
            return Err(Error::Config(format!(
                "image size {}×{} out of range",
                self.height, self.width
            )));
        }
        Ok(())
    }

    /// Camera folders this configuration reads.
    pub fn cameras(&self) -> &'static [&'static str] {
        if self.front_only {
            &CAMERAS[1..2]
        } else {
            &CAMERAS
        }
    }
}

/// A decoded RGB image, interleaved HWC u8.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgb {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height × width × 3` bytes.
    pub data: Vec<u8>,
}

/// Column crops `[c0, c1)` of (front_left, front, front_right) for a camera
/// of width `w`: the reference's 1600-px crops scaled by w/1600 and rounded.
pub fn crop_columns(w: usize) -> [(usize, usize); 3] {
    let s = |c: usize| ((c * w) as f64 / 1600.0).round() as usize;
    [(0, s(1400)), (s(200), s(1400)), (s(200), w)]
}

/// A column range of one source image, as a part of the joined image.
#[derive(Debug, Clone, Copy)]
pub struct Segment<'a> {
    /// The source image.
    pub img: &'a Rgb,
    /// First column used.
    pub c0: usize,
    /// One past the last column used.
    pub c1: usize,
}

/// PyTorch's linear-interpolation indices and weights along one axis
/// (`align_corners=False`, no scale factor): `src = (in/out)·(o + 0.5) − 0.5`
/// clamped at 0, `i0 = min(floor(src), in−1)`, `λ = clamp(src − i0, 0, 1)`,
/// `i1 = i0 + 1` unless at the edge, weights `(1 − λ, λ)`; all in `f32`.
pub fn linear_weights(in_len: usize, out_len: usize) -> Vec<(usize, usize, f32, f32)> {
    let scale = in_len as f32 / out_len as f32;
    (0..out_len)
        .map(|o| {
            let mut src = scale * (o as f32 + 0.5) - 0.5;
            if src < 0.0 {
                src = 0.0;
            }
            let i0 = (src.floor() as usize).min(in_len - 1);
            let l = (src - i0 as f32).clamp(0.0, 1.0);
            let i1 = if i0 < in_len - 1 { i0 + 1 } else { i0 };
            (i0, i1, 1.0 - l, l)
        })
        .collect()
}

/// Bilinear resize of the join of `segs` (all the same height) to
/// `out_h × out_w`, PyTorch's arithmetic in `f32`, truncated to u8, each
/// value then mapped through `emit(channel, u8)`; planar CHW output
/// (`3 × out_h × out_w`).
fn resize_segments_with<T: Copy + Default>(
    segs: &[Segment<'_>],
    out_h: usize,
    out_w: usize,
    emit: impl Fn(usize, u8) -> T,
) -> Vec<T> {
    let in_h = segs[0].img.height;
    let in_w: usize = segs.iter().map(|s| s.c1 - s.c0).sum();
    // Column table: joined column → (segment, byte offset in its row).
    let mut col_src = Vec::with_capacity(in_w);
    for (k, s) in segs.iter().enumerate() {
        for c in s.c0..s.c1 {
            col_src.push((k, c * 3));
        }
    }
    let cols: Vec<(usize, usize, usize, usize, f32, f32)> = linear_weights(in_w, out_w)
        .into_iter()
        .map(|(a, b, w0, w1)| {
            (
                col_src[a].0,
                col_src[a].1,
                col_src[b].0,
                col_src[b].1,
                w0,
                w1,
            )
        })
        .collect();
    let rows = linear_weights(in_h, out_h);
    let plane = out_h * out_w;
    let mut out = vec![T::default(); 3 * plane];
    let mut row0: Vec<&[u8]> = Vec::with_capacity(segs.len());
    let mut row1: Vec<&[u8]> = Vec::with_capacity(segs.len());
    for (oy, &(y0, y1, h0, h1)) in rows.iter().enumerate() {
        row0.clear();
        row1.clear();
        for s in segs {
            let stride = s.img.width * 3;
            row0.push(&s.img.data[y0 * stride..(y0 + 1) * stride]);
            row1.push(&s.img.data[y1 * stride..(y1 + 1) * stride]);
        }
        let (rr, rest) = out.split_at_mut(plane);
        let (gg, bb) = rest.split_at_mut(plane);
        let base = oy * out_w;
        let (rr, gg, bb) = (
            &mut rr[base..base + out_w],
            &mut gg[base..base + out_w],
            &mut bb[base..base + out_w],
        );
        for (ox, &(ka, oa, kb, ob, w0, w1)) in cols.iter().enumerate() {
            let p00 = &row0[ka][oa..oa + 3];
            let p01 = &row0[kb][ob..ob + 3];
            let p10 = &row1[ka][oa..oa + 3];
            let p11 = &row1[kb][ob..ob + 3];
            // libtorch's generic kernel (Interpolate<2>, height outer):
            // t0 = x00·w0 + x01·w1; t1 = x10·w0 + x11·w1; out = t0·h0 + t1·h1.
            let v = |c: usize| {
                let t0 = p00[c] as f32 * w0 + p01[c] as f32 * w1;
                let t1 = p10[c] as f32 * w0 + p11[c] as f32 * w1;
                (t0 * h0 + t1 * h1) as u8
            };
            rr[ox] = emit(0, v(0));
            gg[ox] = emit(1, v(1));
            bb[ox] = emit(2, v(2));
        }
    }
    out
}

/// Bilinear resize of the join of `segs` (all the same height) to
/// `out_h × out_w`, PyTorch's arithmetic in `f32`, truncated to u8; planar
/// CHW output (`3 × out_h × out_w`).
pub fn resize_segments(segs: &[Segment<'_>], out_h: usize, out_w: usize) -> Vec<u8> {
    resize_segments_with(segs, out_h, out_w, |_, v| v)
}

/// [`resize_segments`] fused with [`normalise`] (the same floats, one pass).
pub fn resize_segments_normalised(segs: &[Segment<'_>], out_h: usize, out_w: usize) -> Vec<f32> {
    let lut = normalise_lut();
    resize_segments_with(segs, out_h, out_w, |c, v| lut[c][v as usize])
}

/// [`resize_segments`] of a single HWC image.
pub fn resize_u8(src: &Rgb, out_h: usize, out_w: usize) -> Vec<u8> {
    resize_segments(
        &[Segment {
            img: src,
            c0: 0,
            c1: src.width,
        }],
        out_h,
        out_w,
    )
}

/// ImageNet normalisation of a planar u8 CHW image: `(v/255 − mean)/std`
/// per channel, in `f32` as torchvision does (through a 256-entry table,
/// which gives the same floats).
pub fn normalise(chw: &[u8]) -> Vec<f32> {
    let plane = chw.len() / 3;
    let lut = normalise_lut();
    let mut out = Vec::with_capacity(chw.len());
    for (c, l) in lut.iter().enumerate() {
        out.extend(
            chw[c * plane..(c + 1) * plane]
                .iter()
                .map(|&v| l[v as usize]),
        );
    }
    out
}

/// The table of [`normalise`]: `lut[c][v] = (v/255 − mean[c]) / std[c]` in `f32`.
pub fn normalise_lut() -> [[f32; 256]; 3] {
    let mut lut = [[0f32; 256]; 3];
    for (c, l) in lut.iter_mut().enumerate() {
        for (v, x) in l.iter_mut().enumerate() {
            *x = (v as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    lut
}

/// Inverse of [`normalise`] (rounded), for pictures of a sample.
pub fn denormalise(chw: &[f32]) -> Vec<u8> {
    let plane = chw.len() / 3;
    chw.iter()
        .enumerate()
        .map(|(i, &x)| {
            let c = (i / plane.max(1)).min(2);
            ((x * IMAGENET_STD[c] + IMAGENET_MEAN[c]) * 255.0)
                .round()
                .clamp(0.0, 255.0) as u8
        })
        .collect()
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::image_io(path, e))
}

/// JPEG header size `(width, height)` without decoding.
pub fn jpeg_size(bytes: &[u8], path: &Path) -> Result<(usize, usize)> {
    let mut d = jpeg_decoder::Decoder::new(bytes);
    d.read_info()
        .map_err(|e| Error::invalid(SkipReason::ImageCorrupt, path, "jpeg", e.to_string()))?;
    let info = d
        .info()
        .ok_or_else(|| Error::invalid(SkipReason::ImageCorrupt, path, "jpeg", "no header"))?;
    Ok((info.width as usize, info.height as usize))
}

/// Decodes a JPEG to RGB, at the reduced-DCT scale `eighths` / 8 (1, 2, 4
/// or 8; 8 = full size).
pub fn decode_jpeg(bytes: &[u8], path: &Path, eighths: usize) -> Result<Rgb> {
    let corrupt = |d: String| Error::invalid(SkipReason::ImageCorrupt, path, "jpeg", d);
    let mut d = jpeg_decoder::Decoder::new(bytes);
    d.read_info().map_err(|e| corrupt(e.to_string()))?;
    let info = d.info().ok_or_else(|| corrupt("no header".into()))?;
    if eighths < 8 {
        let sc = |v: u16| ((v as usize * eighths).div_ceil(8)).max(1) as u16;
        d.scale(sc(info.width), sc(info.height))
            .map_err(|e| corrupt(e.to_string()))?;
    }
    let px = d.decode().map_err(|e| corrupt(e.to_string()))?;
    let info = d.info().ok_or_else(|| corrupt("no header".into()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let data = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => px,
        jpeg_decoder::PixelFormat::L8 => px.iter().flat_map(|&v| [v, v, v]).collect(),
        f => return Err(corrupt(format!("unsupported pixel format {f:?}"))),
    };
    if data.len() != w * h * 3 {
        return Err(corrupt(format!("decoded {} bytes for {w}×{h}", data.len())));
    }
    Ok(Rgb {
        width: w,
        height: h,
        data,
    })
}

/// The reduced-DCT scale (in eighths) the fast path uses for cameras of
/// `w × h` whose (cropped) join is `joined_w` wide: the smallest of 1, 2, 4,
/// 8 keeping ≥ `out_h` rows and ≥ `out_w` joined columns.
pub fn fast_scale(_w: usize, h: usize, joined_w: usize, out_h: usize, out_w: usize) -> usize {
    for k in [1usize, 2, 4] {
        let sh = (h * k).div_ceil(8);
        let sj = joined_w * k / 8; // crops shrink with the image, rounded down
        if sh >= out_h && sj >= out_w {
            return k;
        }
    }
    8
}

/// Builds the normalised 3×H×W image of one frame from the camera JPEG
/// files (`paths` in [`ImageConfig::cameras`] order), decoding as
/// `cfg.image_path` does ([`ImagePath::decode`]: `cached` decodes exactly;
/// reading the cache is [`crate::source::ImageSource`]'s job).
pub fn build_image(paths: &[&Path], cfg: &ImageConfig) -> Result<Vec<f32>> {
    decode_join_normalised(paths, cfg, cfg.image_path.decode())
}

/// [`build_image`] before normalisation: planar u8 CHW.
pub fn build_image_u8(paths: &[&Path], cfg: &ImageConfig) -> Result<Vec<u8>> {
    decode_join(paths, cfg, cfg.image_path.decode())
}

/// Decodes, crops, joins and resizes the cameras with `decode` (whatever
/// `cfg.image_path` says): planar u8 CHW, `3 × cfg.height × cfg.width`.
pub fn decode_join(paths: &[&Path], cfg: &ImageConfig, decode: Decode) -> Result<Vec<u8>> {
    with_segments(paths, cfg, decode, |segs| {
        resize_segments(segs, cfg.height, cfg.width)
    })
}

/// [`decode_join`] fused with [`normalise`]: 3×H×W `f32`.
pub fn decode_join_normalised(
    paths: &[&Path],
    cfg: &ImageConfig,
    decode: Decode,
) -> Result<Vec<f32>> {
    with_segments(paths, cfg, decode, |segs| {
        resize_segments_normalised(segs, cfg.height, cfg.width)
    })
}

/// [`build_image`] from JPEG bytes already in memory (a closed-loop agent's
/// camera frames, JPEG-encoded as the dataset's are). `names` label each
/// camera in errors. In-memory frames have no cache, so `cached` decodes
/// exactly, as the cache was written. The cameras are decoded in parallel
/// on rayon's pool (a closed loop waits on this; the training loader, whose
/// workers already fill the cores, decodes each sample's cameras in turn);
/// the result is the same on any number of threads.
pub fn build_image_from_jpegs(
    jpegs: &[&[u8]],
    names: &[&Path],
    cfg: &ImageConfig,
) -> Result<Vec<f32>> {
    if jpegs.len() != names.len() || jpegs.len() != cfg.cameras().len() {
        return Err(Error::invalid(
            SkipReason::CameraMissing,
            names.first().copied().unwrap_or(Path::new("<memory>")),
            "cameras",
            format!(
                "{} JPEGs for {} names, {} cameras expected",
                jpegs.len(),
                names.len(),
                cfg.cameras().len()
            ),
        ));
    }
    segments_of(jpegs, names, cfg, cfg.image_path.decode(), true, |segs| {
        resize_segments_normalised(segs, cfg.height, cfg.width)
    })
}

/// Reads and decodes the cameras and hands the crop segments to `f`.
fn with_segments<T>(
    paths: &[&Path],
    cfg: &ImageConfig,
    decode: Decode,
    f: impl FnOnce(&[Segment<'_>]) -> T,
) -> Result<T> {
    let bytes = paths
        .iter()
        .map(|p| read_bytes(p))
        .collect::<Result<Vec<_>>>()?;
    let refs: Vec<&[u8]> = bytes.iter().map(|b| b.as_slice()).collect();
    segments_of(&refs, paths, cfg, decode, false, f)
}

/// Decodes the cameras' JPEG bytes (in parallel if `parallel`) and hands
/// the crop segments to `f`.
fn segments_of<T>(
    bytes: &[&[u8]],
    paths: &[&Path],
    cfg: &ImageConfig,
    decode: Decode,
    parallel: bool,
    f: impl FnOnce(&[Segment<'_>]) -> T,
) -> Result<T> {
    let (w, h) = jpeg_size(bytes[0], paths[0])?;
    for (b, p) in bytes.iter().zip(paths).skip(1) {
        let s = jpeg_size(b, p)?;
        if s != (w, h) {
            return Err(Error::invalid(
                SkipReason::ImageCorrupt,
                p,
                "size",
                format!(
                    "{}×{} differs from {}: {w}×{h}",
                    s.0,
                    s.1,
                    paths[0].display()
                ),
            ));
        }
    }
    let crops_full: Vec<(usize, usize)> = if cfg.front_only {
        vec![(0, w)]
    } else {
        crop_columns(w).to_vec()
    };
    let joined: usize = crops_full.iter().map(|(a, b)| b - a).sum();
    let k = match decode {
        Decode::Exact => 8,
        Decode::Fast => fast_scale(w, h, joined, cfg.height, cfg.width),
    };
    let imgs = if parallel {
        bytes
            .par_iter()
            .zip(paths)
            .map(|(b, p)| decode_jpeg(b, p, k))
            .collect::<Result<Vec<_>>>()?
    } else {
        bytes
            .iter()
            .zip(paths)
            .map(|(b, p)| decode_jpeg(b, p, k))
            .collect::<Result<Vec<_>>>()?
    };
    let sw = imgs[0].width;
    if imgs
        .iter()
        .any(|i| i.width != sw || i.height != imgs[0].height)
    {
        return Err(Error::invalid(
            SkipReason::ImageCorrupt,
            paths[0],
            "size",
            "decoded cameras differ in size",
        ));
    }
    let scale_col = |c: usize| ((c * sw) as f64 / w as f64).round() as usize;
    let segs: Vec<Segment<'_>> = imgs
        .iter()
        .zip(&crops_full)
        .map(|(img, &(a, b))| Segment {
            img,
            c0: scale_col(a),
            c1: scale_col(b).min(sw),
        })
        .collect();
    if segs.iter().any(|s| s.c1 <= s.c0) {
        return Err(Error::invalid(
            SkipReason::ImageCorrupt,
            paths[0],
            "size",
            format!("camera {w}×{h} too small to crop"),
        ));
    }
    Ok(f(&segs))
}

/// Mean absolute difference of two equal-length byte arrays.
pub fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    let s: u64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as i32 - y as i32).unsigned_abs() as u64)
        .sum();
    s as f64 / a.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_scale_with_width() {
        assert_eq!(crop_columns(1600), [(0, 1400), (200, 1400), (200, 1600)]);
        assert_eq!(crop_columns(160), [(0, 140), (20, 140), (20, 160)]);
        assert_eq!(crop_columns(800), [(0, 700), (100, 700), (100, 800)]);
    }

    #[test]
    fn scale_choice() {
        // 1600×900 cameras, join 4000 wide, 256×900 output: height needs 1/2.
        assert_eq!(fast_scale(1600, 900, 4000, 256, 900), 4);
        // Output 120×450: 1/8 keeps only 113 rows; 1/4 keeps 225 and 1000 columns.
        assert_eq!(fast_scale(1600, 900, 4000, 120, 450), 2);
        assert_eq!(fast_scale(1600, 900, 4000, 112, 450), 1);
        assert_eq!(fast_scale(160, 90, 400, 256, 900), 8);
    }

    #[test]
    fn weights_match_hand_values() {
        // 4 → 2: src = 2·(o + 0.5) − 0.5 = 0.5, 2.5.
        let w = linear_weights(4, 2);
        assert_eq!(w, vec![(0, 1, 0.5, 0.5), (2, 3, 0.5, 0.5)]);
        // 2 → 4: src = 0.5·(o + 0.5) − 0.5 = −0.25 → 0, 0.25, 0.75, 1.25 (edge).
        let w = linear_weights(2, 4);
        assert_eq!(w[0], (0, 1, 1.0, 0.0));
        assert_eq!(w[1], (0, 1, 0.75, 0.25));
        assert_eq!(w[3], (1, 1, 0.75, 0.25));
    }

    #[test]
    fn constant_image_stays_constant_and_normalises() {
        let img = Rgb {
            width: 7,
            height: 5,
            data: [10u8, 128, 250].repeat(35),
        };
        let out = resize_u8(&img, 3, 4);
        assert!(out[..12].iter().all(|&v| v == 10));
        assert!(out[24..].iter().all(|&v| v == 250));
        let n = normalise(&out);
        assert!((n[0] - (10.0 / 255.0 - 0.485) / 0.229).abs() < 1e-6);
        assert_eq!(denormalise(&n), out);
        let seg = [Segment {
            img: &img,
            c0: 0,
            c1: 7,
        }];
        assert_eq!(resize_segments_normalised(&seg, 3, 4), n);
    }

    #[test]
    fn in_memory_jpegs_give_the_file_paths_image() {
        use crate::fixtures::{encode_jpeg, synthetic_image};
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (160, 90);
        let jpegs: Vec<Vec<u8>> = (0..3)
            .map(|cam| encode_jpeg(&synthetic_image(w, h, 0, cam, 5), w, h, 20).unwrap())
            .collect();
        let paths: Vec<std::path::PathBuf> = (0..3)
            .map(|cam| {
                let p = dir.path().join(format!("cam{cam}.jpg"));
                std::fs::write(&p, &jpegs[cam]).unwrap();
                p
            })
            .collect();
        let refs: Vec<&Path> = paths.iter().map(|p| p.as_path()).collect();
        let bytes: Vec<&[u8]> = jpegs.iter().map(|j| j.as_slice()).collect();
        for image_path in [ImagePath::Exact, ImagePath::Fast] {
            let cfg = ImageConfig {
                height: 64,
                width: 224,
                image_path,
                ..ImageConfig::default()
            };
            let from_files = build_image(&refs, &cfg).unwrap();
            let from_memory = build_image_from_jpegs(&bytes, &refs, &cfg).unwrap();
            assert_eq!(from_files, from_memory, "{image_path:?}");
        }
        let cfg = ImageConfig::default();
        assert!(build_image_from_jpegs(&bytes[..2], &refs[..2], &cfg).is_err());
    }
}

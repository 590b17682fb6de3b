//! A pinhole-camera rasteriser in plain Rust: a [`RenderScene`] seen from
//! a [`CameraPose`] as an RGB image. The camera model (frames, intrinsics,
//! [`project`](super::rig::project)) and Bench2Drive's rig are
//! [`super::rig`]'s.
//!
//! # What is drawn, in order
//! 1. Per row: sky (a gradient by elevation) above the horizon; below it each
//!    pixel's ray is cut with the plane z = 0 (exact, no texture mapping), and
//!    the ground point's colour comes from the topmost covering ground
//!    polygon ([`GroundIndex`]) or the base ground colour, with a faint
//!    world-anchored brightness jitter and distance fog. The ground's depth
//!    seeds the z-buffer, so nothing below the ground shows.
//! 2. Boxes (the scene's and the traffic lights' poles and heads): each
//!    outward face that faces the camera is clipped against the near plane
//!    (z = [`NEAR_PLANE_M`]), projected, scan-converted and depth-tested per
//!    pixel with its exact inverse depth (from the face's plane equation),
//!    flat-shaded by its normal against a fixed sun.
//! 3. Lamps: each lamp facing the camera (within 60°, [`LAMP_MIN_COS`]) is
//!    a screen-space ellipse of its projected radius (at least
//!    [`RenderStyle::lamp_min_radius_px`] when lit, so that a lit lamp stays
//!    visible far away), narrowed horizontally by the viewing angle;
//!    depth-tested.
//!
//! Deterministic: the same input gives the same bytes on any number of
//! threads (an image is drawn in horizontal bands, the cameras of a rig side
//! by side, in parallel on rayon's pool).

use image::RgbImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::ground::GroundIndex;
use super::rig::{NEAR_PLANE_M, View, bench2drive_rig, dot, sub};
use super::scene::{Box3, CameraPose, GroundPolygon, RenderScene, Rgb};
use super::shapes::{Lamp, light_parts};

/// Lamps seen more than 60° off their axis (horizontally) are not drawn.
pub const LAMP_MIN_COS: f32 = 0.5;

/// Colours and lighting of the rasteriser. Serialised with serde; every
/// field has the default shown on [`RenderStyle::default`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderStyle {
    /// Sky colour at the horizon (also the fog colour). Default `[200, 214, 228]`.
    pub sky_horizon: Rgb,
    /// Sky colour straight up. Default `[84, 132, 206]`.
    pub sky_zenith: Rgb,
    /// Ground where no polygon lies (grass). Default `[88, 128, 62]`.
    pub base_ground: Rgb,
    /// Direction toward the sun, world frame (normalised on use).
    /// Default `[0.35, 0.5, 0.8]` (high, to the south-east).
    pub sun_dir: [f32; 3],
    /// Share of a face's colour lit regardless of the sun, in [0, 1].
    /// Default 0.55.
    pub ambient: f32,
    /// Fog: a surface at depth `z` keeps `exp(−z / fog_distance_m)` of its
    /// colour and takes the rest from `sky_horizon`. 0 turns fog off.
    /// Default 220 m.
    pub fog_distance_m: f32,
    /// Amplitude of the ground's brightness jitter (±share, on 0.5 m world
    /// cells, faded out by 50 m) that gives the ground a texture. Default 0.025.
    pub ground_texture: f32,
    /// Smallest radius of a lit lamp's disc, pixels (big enough to keep its
    /// colour through JPEG quality 20's chroma subsampling). Default 2.0.
    pub lamp_min_radius_px: f32,
    /// Ground farther than this (depth, metres) is drawn as fog. Default 1000.
    pub max_ground_distance_m: f32,
    /// Colour of the light on boxes (a per-channel factor of their shaded
    /// colour: dim and warm at sunset, dim under rain). The ground's
    /// polygons carry their light already ([`crate::visuals`]).
    /// Default `[1, 1, 1]`.
    pub light: [f32; 3],
}

impl Default for RenderStyle {
    fn default() -> Self {
        Self {
            sky_horizon: [200, 214, 228],
            sky_zenith: [84, 132, 206],
            base_ground: [88, 128, 62],
            sun_dir: [0.35, 0.5, 0.8],
            ambient: 0.55,
            fog_distance_m: 220.0,
            ground_texture: 0.025,
            lamp_min_radius_px: 2.0,
            max_ground_distance_m: 1000.0,
            light: [1.0, 1.0, 1.0],
        }
    }
}

/// A renderer that keeps the ground index of the last scene it drew, so that
/// a static ground is indexed once rather than once per image.
#[derive(Debug, Clone, Default)]
pub struct Renderer {
    style: RenderStyle,
    cache: (Vec<GroundPolygon>, GroundIndex),
}

impl Renderer {
    /// A renderer with the given style.
    pub fn new(style: RenderStyle) -> Self {
        Self {
            style,
            cache: Default::default(),
        }
    }

    /// The style it draws with.
    pub fn style(&self) -> &RenderStyle {
        &self.style
    }

    /// Draws with `style` from now on (the ground index is kept).
    pub fn set_style(&mut self, style: RenderStyle) {
        self.style = style;
    }

    /// Renders `scene` from `cam` into a `width × height` image; rebuilds
    /// the ground index only when `scene.ground` differs from the last call's.
    pub fn render(
        &mut self,
        scene: &RenderScene,
        cam: &CameraPose,
        width: u32,
        height: u32,
    ) -> RgbImage {
        let index = Self::index_for(&mut self.cache, &scene.ground);
        render_camera_indexed(scene, index, cam, width, height, &self.style)
    }

    /// Renders `scene` from each of `cams`, the cameras in parallel on
    /// rayon's pool: each image is exactly the one [`Renderer::render`]
    /// draws (a pixel depends only on the scene, its camera and the
    /// style), so the thread count never changes a byte.
    pub fn render_all<const N: usize>(
        &mut self,
        scene: &RenderScene,
        cams: &[CameraPose; N],
        width: u32,
        height: u32,
    ) -> [RgbImage; N] {
        let index = Self::index_for(&mut self.cache, &scene.ground);
        let style = &self.style;
        let mut out: [RgbImage; N] = std::array::from_fn(|_| RgbImage::new(0, 0));
        out.par_iter_mut()
            .zip(cams.par_iter())
            .for_each(|(img, cam)| {
                *img = render_camera_indexed(scene, index, cam, width, height, style);
            });
        out
    }

    /// The ground index of `ground`, rebuilt only when `ground` differs
    /// from the last call's (the cache starts as the empty ground's index).
    fn index_for<'c>(
        cache: &'c mut (Vec<GroundPolygon>, GroundIndex),
        ground: &[GroundPolygon],
    ) -> &'c GroundIndex {
        if cache.0 != ground {
            *cache = (ground.to_vec(), GroundIndex::new(ground));
        }
        &cache.1
    }

    /// Renders Bench2Drive's (front_left, front, front_right) views for an
    /// ego at `ego_xy` with heading `ego_yaw` ([`bench2drive_rig`]).
    pub fn render_rig(
        &mut self,
        scene: &RenderScene,
        ego_xy: [f32; 2],
        ego_yaw: f32,
        width: u32,
        height: u32,
    ) -> [RgbImage; 3] {
        self.render_all(scene, &bench2drive_rig(ego_xy, ego_yaw), width, height)
    }
}

/// Renders `scene` from `cam` into a `width × height` image with the default
/// style, indexing the ground on the way (use [`Renderer`] to reuse the
/// index across frames).
pub fn render_camera(scene: &RenderScene, cam: &CameraPose, width: u32, height: u32) -> RgbImage {
    let index = GroundIndex::new(&scene.ground);
    render_camera_indexed(scene, &index, cam, width, height, &RenderStyle::default())
}

/// Horizontal bands a camera image is split into, drawn in parallel on
/// rayon's pool (the lower bands hold most of the ground, so more bands than
/// threads keep the threads even).
const BANDS: usize = 4;

/// Renders `scene` from `cam` with a prebuilt ground index (which must be
/// built from `scene.ground`; the polygons themselves are not read again).
///
/// The image is drawn in [`BANDS`] horizontal bands in parallel: a pixel's
/// colour depends only on the scene, the camera and the style (each band
/// draws every box in the same order, with the same depth test), so the
/// bytes are those of a single pass on any number of threads (tested).
pub fn render_camera_indexed(
    scene: &RenderScene,
    index: &GroundIndex,
    cam: &CameraPose,
    width: u32,
    height: u32,
    style: &RenderStyle,
) -> RgbImage {
    let mut img = RgbImage::new(width, height);
    if width == 0 || height == 0 {
        return img;
    }
    let (w, h) = (width as usize, height as usize);
    let band_rows = h.div_ceil(BANDS);
    img.par_chunks_mut(band_rows * w * 3)
        .enumerate()
        .for_each(|(b, rgb)| {
            let r0 = b * band_rows;
            let r1 = (r0 + band_rows).min(h);
            render_band(scene, index, cam, (w, h), (r0, r1), style, rgb);
        });
    img
}

/// Draws rows `r0..r1` of the `w × h` image of `scene` from `cam` into
/// `rgb` (those rows only, RGB).
fn render_band(
    scene: &RenderScene,
    index: &GroundIndex,
    cam: &CameraPose,
    (w, h): (usize, usize),
    (r0, r1): (usize, usize),
    style: &RenderStyle,
    rgb: &mut [u8],
) {
    let view = View::new(cam, w as u32, h as u32);
    let mut frame = Frame {
        w,
        h,
        r0,
        r1,
        rgb,
        inv_z: vec![0.0; w * (r1 - r0)],
        view,
        style,
        sun: normalize(style.sun_dir),
        inv_fog: if style.fog_distance_m > 0.0 {
            1.0 / style.fog_distance_m
        } else {
            0.0
        },
        fog: [
            style.sky_horizon[0] as f32,
            style.sky_horizon[1] as f32,
            style.sky_horizon[2] as f32,
        ],
    };
    frame.sky_and_ground(index);
    let mut boxes: Vec<&Box3> = scene.boxes.iter().collect();
    let mut lamps = Vec::with_capacity(scene.lights.len() * 3);
    let parts: Vec<_> = scene.lights.iter().map(light_parts).collect();
    for p in &parts {
        boxes.push(&p.pole);
        boxes.push(&p.head);
        lamps.extend(p.lamps);
    }
    // Front to back (by the nearest point of the bounding sphere), so that
    // hidden surfaces fail the depth test instead of being shaded and
    // overwritten; the z-buffer makes the image independent of this order.
    let mut keyed: Vec<(f32, usize)> = boxes
        .iter()
        .enumerate()
        .map(|(k, b)| {
            let z = view.world_to_cam(b.center)[2] - dot(b.half_extent, b.half_extent).sqrt();
            (if z.is_finite() { z } else { f32::INFINITY }, k)
        })
        .collect();
    keyed.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for (_, k) in keyed {
        frame.draw_box(boxes[k]);
    }
    for l in &lamps {
        frame.draw_lamp(l);
    }
}

// ----- internals -----------------------------------------------------------

fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 && n.is_finite() {
        [a[0] / n, a[1] / n, a[2] / n]
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// Image band, its z-buffer (inverse camera depth, 0 = infinitely far) and
/// the settings of one render: `rgb` and `inv_z` hold rows `r0..r1` of the
/// `w × h` image.
struct Frame<'a> {
    w: usize,
    h: usize,
    r0: usize,
    r1: usize,
    rgb: &'a mut [u8],
    inv_z: Vec<f32>,
    view: View,
    style: &'a RenderStyle,
    sun: [f32; 3],
    inv_fog: f32,
    fog: [f32; 3],
}

/// Cheap world-anchored hash in [−1, 1] for the ground texture.
#[inline]
fn jitter(x: f32, y: f32) -> f32 {
    let ix = floor_i32(x * 2.0) as u32;
    let iy = floor_i32(y * 2.0) as u32;
    let mut h = ix.wrapping_mul(0x9E37_79B1) ^ iy.wrapping_mul(0x85EB_CA77);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    (h & 0xFFFF) as f32 * (2.0 / 65535.0) - 1.0
}

/// `v.floor() as i32`, without the libm call that the baseline x86-64
/// target makes of `floor` (no SSE4.1 `roundss`): the same value for every
/// `f32`, NaN (0) and the saturated ends included (tested).
#[inline]
fn floor_i32(v: f32) -> i32 {
    let t = v as i32; // truncates toward zero, saturates, NaN → 0
    if (t as f32) > v {
        t.saturating_sub(1)
    } else {
        t
    }
}

#[inline]
fn to_u8(v: f32) -> u8 {
    v.clamp(0.0, 255.0) as u8
}

/// Fog table resolution: entries per fog distance.
const FOG_STEPS_PER_DIST: f32 = 128.0;
/// `exp(−(k + 0.5)/128)` for k < 128·12 (beyond 12 fog distances: 0).
static FOG_TABLE: std::sync::LazyLock<Vec<f32>> = std::sync::LazyLock::new(|| {
    (0..(12.0 * FOG_STEPS_PER_DIST) as usize)
        .map(|k| (-(k as f32 + 0.5) / FOG_STEPS_PER_DIST).exp())
        .collect()
});

/// Face corner indices (bit 0: +forward, bit 1: +right, bit 2: +up), in
/// cyclic order, with the face's outward axis (0 forward, 1 right, 2 up) and
/// sign.
const FACES: [([usize; 4], usize, f32); 6] = [
    ([1, 3, 7, 5], 0, 1.0),
    ([0, 2, 6, 4], 0, -1.0),
    ([2, 3, 7, 6], 1, 1.0),
    ([0, 1, 5, 4], 1, -1.0),
    ([4, 5, 7, 6], 2, 1.0),
    ([0, 1, 3, 2], 2, -1.0),
];

impl Frame<'_> {
    /// Share of a surface's colour left by the fog at camera depth `depth`:
    /// `exp(−depth / fog_distance)`, from a table in steps of 1/128 of the
    /// fog distance (an error under 0.4 %).
    #[inline]
    fn fog_keep(&self, depth: f32) -> f32 {
        if self.inv_fog > 0.0 {
            let k = (depth * self.inv_fog * FOG_STEPS_PER_DIST).max(0.0) as usize;
            FOG_TABLE.get(k).copied().unwrap_or(0.0)
        } else {
            1.0
        }
    }

    #[inline]
    fn put(&mut self, idx: usize, c: [f32; 3]) {
        let o = idx * 3;
        self.rgb[o] = to_u8(c[0]);
        self.rgb[o + 1] = to_u8(c[1]);
        self.rgb[o + 2] = to_u8(c[2]);
    }

    /// Step 1: sky rows and ground rows.
    fn sky_and_ground(&mut self, index: &GroundIndex) {
        let v = self.view;
        let st = self.style;
        let hz = st.sky_horizon.map(|c| c as f32);
        let zn = st.sky_zenith.map(|c| c as f32);
        let base = st.base_ground.map(|c| c as f32);
        let fog_px = self.fog.map(to_u8);
        let w = self.w;
        for j in self.r0..self.r1 {
            let yn = (j as f32 + 0.5 - v.cy) / v.focal;
            // World z of the (unnormalised) ray f + yn·d + xn·r; r has no z.
            let dz = v.f[2] + yn * v.d[2];
            let row = (j - self.r0) * w;
            let pixels = &mut self.rgb[row * 3..(row + w) * 3];
            if dz < -1e-6 && v.c[2] > 0.0 {
                let t = -v.c[2] / dz; // also the camera depth
                self.inv_z[row..row + w].fill(1.0 / t);
                if t > st.max_ground_distance_m || !t.is_finite() {
                    for px in pixels.chunks_exact_mut(3) {
                        px.copy_from_slice(&fog_px);
                    }
                    continue;
                }
                let keep = if self.inv_fog > 0.0 {
                    (-t * self.inv_fog).exp()
                } else {
                    1.0
                };
                let haze = hz.map(|c| c * (1.0 - keep));
                let tex = st.ground_texture * (1.0 - t / 50.0).max(0.0);
                // Ground point at column i: p0 + (i + 0.5 − cx)/f · t·r.
                let p0 = [
                    v.c[0] + t * (v.f[0] + yn * v.d[0]),
                    v.c[1] + t * (v.f[1] + yn * v.d[1]),
                ];
                let k = t / v.focal;
                let step = [k * v.r[0], k * v.r[1]];
                for (i, px) in pixels.chunks_exact_mut(3).enumerate() {
                    let s = i as f32 + 0.5 - v.cx;
                    let gx = p0[0] + s * step[0];
                    let gy = p0[1] + s * step[1];
                    let col = match index.lookup(gx, gy) {
                        Some(c) => c.map(|c| c as f32),
                        None => base,
                    };
                    let m = if tex > 0.0 {
                        keep * (1.0 + tex * jitter(gx, gy))
                    } else {
                        keep
                    };
                    px[0] = to_u8(col[0] * m + haze[0]);
                    px[1] = to_u8(col[1] * m + haze[1]);
                    px[2] = to_u8(col[2] * m + haze[2]);
                }
            } else {
                let norm = (1.0 + yn * yn).sqrt();
                let s = (dz / norm).clamp(0.0, 1.0).sqrt();
                let c = [0, 1, 2].map(|k| to_u8(hz[k] + (zn[k] - hz[k]) * s));
                for px in pixels.chunks_exact_mut(3) {
                    px.copy_from_slice(&c);
                }
            }
        }
    }

    /// Step 2: one box.
    fn draw_box(&mut self, b: &Box3) {
        let finite =
            b.center.iter().chain(&b.half_extent).all(|v| v.is_finite()) && b.yaw.is_finite();
        if !finite || b.half_extent.iter().any(|&h| h <= 0.0) {
            return;
        }
        let v = self.view;
        // Cull by bounding sphere: behind the near plane or outside the
        // frustum's side planes.
        let cc = v.world_to_cam(b.center);
        let rad = dot(b.half_extent, b.half_extent).sqrt();
        if cc[2] + rad < NEAR_PLANE_M {
            return;
        }
        let tx = v.cx / v.focal;
        let ty = v.cy / v.focal;
        if cc[0].abs() - tx * cc[2] > rad * (1.0 + tx * tx).sqrt()
            || cc[1].abs() - ty * cc[2] > rad * (1.0 + ty * ty).sqrt()
        {
            return;
        }
        let (s, c) = b.yaw.sin_cos();
        let axes_w = [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]];
        let axes_c = axes_w.map(|a| v.dir_to_cam(a));
        let mut corners = [[0.0f32; 3]; 8];
        for (k, corner) in corners.iter_mut().enumerate() {
            let mut p = cc;
            for (a, ax) in axes_c.iter().enumerate() {
                let sg = if k >> a & 1 == 1 { 1.0 } else { -1.0 };
                let h = sg * b.half_extent[a];
                p = [p[0] + h * ax[0], p[1] + h * ax[1], p[2] + h * ax[2]];
            }
            *corner = p;
        }
        let base = b.color.map(|c| c as f32);
        for (idx, axis, sign) in FACES {
            let n_c = axes_c[axis].map(|x| x * sign);
            let p0 = corners[idx[0]];
            let dpl = dot(n_c, p0);
            if dpl >= -1e-6 {
                continue; // back face (or edge-on)
            }
            let n_w = axes_w[axis].map(|x| x * sign);
            let lit = self.style.ambient + (1.0 - self.style.ambient) * dot(n_w, self.sun).max(0.0);
            let light = self.style.light;
            let color = [0, 1, 2].map(|k| base[k] * lit * light[k]);
            self.draw_face(&idx.map(|i| corners[i]), n_c, dpl, color);
        }
    }

    /// Clips a planar convex polygon (camera coordinates) against the near
    /// plane, then scan-converts it with the plane's exact inverse depth.
    fn draw_face(&mut self, poly: &[[f32; 3]; 4], n: [f32; 3], dpl: f32, color: [f32; 3]) {
        // Sutherland–Hodgman against z >= NEAR.
        let mut clipped = [[0.0f32; 3]; 8];
        let mut m = 0;
        for k in 0..4 {
            let a = poly[k];
            let b = poly[(k + 1) % 4];
            let ina = a[2] >= NEAR_PLANE_M;
            let inb = b[2] >= NEAR_PLANE_M;
            if ina {
                clipped[m] = a;
                m += 1;
            }
            if ina != inb {
                let t = (NEAR_PLANE_M - a[2]) / (b[2] - a[2]);
                clipped[m] = [
                    a[0] + t * (b[0] - a[0]),
                    a[1] + t * (b[1] - a[1]),
                    NEAR_PLANE_M,
                ];
                m += 1;
            }
        }
        if m < 3 {
            return;
        }
        let v = self.view;
        let mut sp = [[0.0f32; 2]; 8];
        let (mut ymin, mut ymax) = (f32::INFINITY, f32::NEG_INFINITY);
        for k in 0..m {
            let q = clipped[k];
            sp[k] = [v.cx + v.focal * q[0] / q[2], v.cy + v.focal * q[1] / q[2]];
            ymin = ymin.min(sp[k][1]);
            ymax = ymax.max(sp[k][1]);
        }
        let hf = self.h as f32;
        let wf = self.w as f32;
        if !(ymax > 0.0 && ymin < hf) {
            return;
        }
        let j0 = (ymin - 0.5).ceil().max(0.0) as usize;
        let j1 = ((ymax - 0.5).ceil().min(hf)) as usize; // exclusive
        let (j0, j1) = (j0.max(self.r0), j1.min(self.r1)); // this band's rows
        // 1/z = (n · (xn, yn, 1)) / dpl, xn = (u − cx)/f, yn = (v − cy)/f.
        let a_u = n[0] / (v.focal * dpl);
        let c0 = (n[2] - n[0] * v.cx / v.focal) / dpl;
        for j in j0..j1 {
            let vc = j as f32 + 0.5;
            let (mut xl, mut xr) = (f32::INFINITY, f32::NEG_INFINITY);
            for k in 0..m {
                let a = sp[k];
                let b = sp[(k + 1) % m];
                if (a[1] <= vc) != (b[1] <= vc) {
                    let x = a[0] + (vc - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
                    xl = xl.min(x);
                    xr = xr.max(x);
                }
            }
            if !(xr > 0.0 && xl < wf) {
                continue;
            }
            let i0 = (xl - 0.5).ceil().max(0.0) as usize;
            let i1 = ((xr - 0.5).ceil().min(wf)) as usize;
            let row_c = c0 + n[1] * (vc - v.cy) / (v.focal * dpl);
            let row = (j - self.r0) * self.w;
            for i in i0..i1 {
                let iz = a_u * (i as f32 + 0.5) + row_c;
                let idx = row + i;
                if iz > self.inv_z[idx] {
                    self.inv_z[idx] = iz;
                    let keep = self.fog_keep(1.0 / iz);
                    let c = [
                        color[0] * keep + self.fog[0] * (1.0 - keep),
                        color[1] * keep + self.fog[1] * (1.0 - keep),
                        color[2] * keep + self.fog[2] * (1.0 - keep),
                    ];
                    self.put(idx, c);
                }
            }
        }
    }

    /// Step 3: a lamp as a depth-tested screen-space disc.
    fn draw_lamp(&mut self, l: &Lamp) {
        if l.center.iter().any(|v| !v.is_finite()) {
            return;
        }
        let v = self.view;
        let to_cam = sub(v.c, l.center);
        let horiz = (to_cam[0] * to_cam[0] + to_cam[1] * to_cam[1]).sqrt();
        // Cosine of the horizontal angle between the lamp's axis and the
        // camera; lamps sit in a visor, so they go dark beyond 60° off axis.
        let cos = (l.facing[0] * to_cam[0] + l.facing[1] * to_cam[1]) / horiz.max(1e-6);
        if cos.is_nan() || cos < LAMP_MIN_COS {
            return;
        }
        let q = v.world_to_cam(l.center);
        if q[2] < NEAR_PLANE_M {
            return;
        }
        let u = v.cx + v.focal * q[0] / q[2];
        let vv = v.cy + v.focal * q[1] / q[2];
        let mut r = v.focal * l.radius / q[2];
        if l.lit {
            r = r.max(self.style.lamp_min_radius_px);
        }
        // A disc seen off axis is an ellipse, narrower horizontally.
        let rh = r * cos;
        let (wf, hf) = (self.w as f32, self.h as f32);
        if u + r < 0.0 || u - r > wf || vv + r < 0.0 || vv - r > hf {
            return;
        }
        // Slightly in front of the lamp so it wins against its own housing.
        let iz = 1.0 / (q[2] - 0.05).max(NEAR_PLANE_M);
        let c = l.color.map(|c| c as f32);
        let keep = if l.lit { 1.0 } else { self.fog_keep(q[2]) };
        let col = [
            c[0] * keep + self.fog[0] * (1.0 - keep),
            c[1] * keep + self.fog[1] * (1.0 - keep),
            c[2] * keep + self.fog[2] * (1.0 - keep),
        ];
        let j0 = (vv - r - 0.5).ceil().max(0.0) as usize;
        let j1 = ((vv + r - 0.5).floor() + 1.0).clamp(0.0, hf) as usize;
        let (j0, j1) = (j0.max(self.r0), j1.min(self.r1)); // this band's rows
        let i0 = (u - rh - 0.5).ceil().max(0.0) as usize;
        let i1 = ((u + rh - 0.5).floor() + 1.0).clamp(0.0, wf) as usize;
        let (ih2, iv2) = (1.0 / (rh * rh), 1.0 / (r * r));
        for j in j0..j1 {
            let dy = j as f32 + 0.5 - vv;
            for i in i0..i1 {
                let dx = i as f32 + 0.5 - u;
                let idx = (j - self.r0) * self.w + i;
                if dx * dx * ih2 + dy * dy * iv2 <= 1.0 && iz > self.inv_z[idx] {
                    self.inv_z[idx] = iz;
                    self.put(idx, col);
                }
            }
        }
    }
}
#[cfg(test)]
#[path = "camera_tests.rs"]
mod tests;

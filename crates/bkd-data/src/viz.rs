//! A picture of one sample for a person to look at: the joined camera image
//! with the expert waypoints (magenta) and the obstacles' ground points
//! (vehicles blue, walkers red, static hazards orange) projected into it
//! with [`Camera::project_ego`] — the sample's own `sensors` matrices when
//! its frame has them, else Bench2Drive's front rig (docs/data.md, "(a)
//! Camera matrices") — beside the BEV raster with obstacles and their
//! velocities as arrows (1 s long).

use std::path::Path;

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::image::{crop_columns, denormalise};
use crate::sample::Sample;

/// Projects an ego-frame point `[x fwd, y right, z up]` (metres, origin on
/// the ground) into the resized joined image (`out_w × out_h`) of cameras
/// `cam_w × cam_h` (the JPEG size): the first camera, left to right, whose
/// crop sees it. `cameras` in join order (empty: the standard rig);
/// `(column, row)` in output pixels.
pub fn project_joined(
    p: [f32; 3],
    cameras: &[Camera],
    cam_w: usize,
    cam_h: usize,
    out_w: usize,
    out_h: usize,
) -> Option<(f32, f32)> {
    let rig;
    let cams = if cameras.is_empty() {
        rig = Camera::front_rig(cam_w, cam_h);
        &rig[..]
    } else {
        cameras
    };
    let crops: Vec<(usize, usize)> = if cams.len() == 1 {
        vec![(0, cam_w)]
    } else {
        crop_columns(cam_w).to_vec()
    };
    let joined: usize = crops.iter().map(|(a, b)| b - a).sum();
    let mut offset = 0usize;
    for (cam, &(c0, c1)) in cams.iter().zip(&crops) {
        if let Some((u, v, _)) = cam.project_ego([p[0] as f64, p[1] as f64, p[2] as f64]) {
            // The matrices' image size may differ from the JPEGs' (scaled copies).
            let u = (u * cam_w as f64 / cam.width.max(1) as f64) as f32;
            let v = (v * cam_h as f64 / cam.height.max(1) as f64) as f32;
            if u >= c0 as f32 && u < c1 as f32 && v >= 0.0 && v < cam_h as f32 {
                let jx = offset as f32 + (u - c0 as f32);
                let sx = out_w as f32 / joined as f32;
                let sy = out_h as f32 / cam_h as f32;
                return Some(((jx + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5));
            }
        }
        offset += c1 - c0;
    }
    None
}

/// An RGB canvas.
struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let at = (y as usize * self.w + x as usize) * 3;
            self.px[at..at + 3].copy_from_slice(&c);
        }
    }
    fn dot(&mut self, x: f32, y: f32, r: i64, c: [u8; 3]) {
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r {
                    self.put(cx + dx, cy + dy, c);
                }
            }
        }
    }
    fn line(&mut self, a: (f32, f32), b: (f32, f32), c: [u8; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f32 / n as f32;
            self.put(
                (a.0 + t * (b.0 - a.0)).round() as i64,
                (a.1 + t * (b.1 - a.1)).round() as i64,
                c,
            );
        }
    }
    fn arrow(&mut self, a: (f32, f32), b: (f32, f32), c: [u8; 3]) {
        self.line(a, b, c);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let l = dx.hypot(dy);
        if l < 2.0 {
            return;
        }
        let (ux, uy) = (dx / l, dy / l);
        for s in [-1.0f32, 1.0] {
            let hx = b.0 - 5.0 * ux + s * 3.0 * uy;
            let hy = b.1 - 5.0 * uy - s * 3.0 * ux;
            self.line(b, (hx, hy), c);
        }
    }
}

/// Renders the picture: camera image (with projected waypoints, magenta)
/// left, BEV raster right, drawn `bev_px` pixels square (nearest
/// neighbour; `None`: the camera image's height, so that neither half
/// leaves a band, but never smaller than the raster). Returns `(width,
/// height, RGB)`.
pub fn render(
    sample: &Sample,
    cam_w: usize,
    cam_h: usize,
    bev_px: Option<usize>,
) -> (usize, usize, Vec<u8>) {
    let (ih, iw) = sample.image_hw;
    let s = sample.bev_size;
    let bw = bev_px.unwrap_or(ih).max(s).max(1);
    // canvas pixels per BEV cell
    let z = bw as f32 / s.max(1) as f32;
    let gap = 8;
    let w = iw + gap + bw;
    let h = ih.max(bw);
    let mut cv = Canvas {
        w,
        h,
        px: vec![30u8; w * h * 3],
    };
    // Camera image.
    let u8img = denormalise(&sample.image);
    let plane = ih * iw;
    for y in 0..ih {
        for x in 0..iw {
            let i = y * iw + x;
            cv.put(
                x as i64,
                y as i64,
                [u8img[i], u8img[plane + i], u8img[2 * plane + i]],
            );
        }
    }
    for o in &sample.obstacles {
        let col = match o.class {
            crate::scene::CLASS_WALKER => [255, 60, 60],
            crate::scene::CLASS_STATIC => [255, 150, 0],
            _ => [60, 120, 255],
        };
        if let Some(p) = project_joined(
            [o.pos[0], o.pos[1], 0.0],
            &sample.cameras,
            cam_w,
            cam_h,
            iw,
            ih,
        ) {
            cv.line((p.0 - 4.0, p.1), (p.0 + 4.0, p.1), col);
            cv.line((p.0, p.1 - 4.0), (p.0, p.1 + 4.0), col);
        }
    }
    let mut prev: Option<(f32, f32)> = None;
    for wp in &sample.waypoints {
        if let Some(p) = project_joined([wp[0], wp[1], 0.0], &sample.cameras, cam_w, cam_h, iw, ih)
        {
            if let Some(q) = prev {
                cv.line(q, p, [255, 0, 255]);
            }
            cv.dot(p.0, p.1, 3, [255, 0, 255]);
            prev = Some(p);
        }
    }
    // BEV.
    let ox = iw + gap;
    let bplane = s * s;
    let colours: [(usize, [u8; 3]); 4] = [
        (3, [200, 180, 40]),
        (0, [60, 120, 255]),
        (1, [255, 60, 60]),
        (2, [60, 220, 60]),
    ];
    for py in 0..bw {
        for px in 0..bw {
            let (r, c) = ((py * s / bw).min(s - 1), (px * s / bw).min(s - 1));
            let mut col = [0u8, 0, 0];
            for &(ch, rgb) in &colours {
                if sample
                    .bev
                    .get(ch * bplane + r * s + c)
                    .copied()
                    .unwrap_or(0.0)
                    > 0.5
                {
                    col = rgb;
                }
            }
            cv.put((ox + px) as i64, py as i64, col);
        }
    }
    // BEV pixel coordinates of an ego-frame point (zoomed canvas).
    let bev_res = match sample.bev.get(4 * bplane..4 * bplane + 2) {
        Some(v) if s > 1 => (v[0] - sample.bev[4 * bplane + s]).abs(),
        _ => 0.25,
    };
    let to_px = |x: f32, y: f32| {
        let hh = s as f32 / 2.0;
        let r = hh - x / bev_res - 0.5;
        let c = y / bev_res + hh - 0.5;
        (ox as f32 + (c + 0.5) * z, (r + 0.5) * z)
    };
    for o in &sample.obstacles {
        let a = to_px(o.pos[0], o.pos[1]);
        let b = to_px(o.pos[0] + o.vel[0], o.pos[1] + o.vel[1]);
        cv.arrow(a, b, [255, 255, 255]);
    }
    for wp in &sample.waypoints {
        let p = to_px(wp[0], wp[1]);
        cv.dot(p.0, p.1, 2, [255, 0, 255]);
    }
    (w, h, cv.px)
}

/// Writes [`render`] as a PNG.
pub fn write_png(sample: &Sample, cam_w: usize, cam_h: usize, out: &Path) -> Result<()> {
    let (w, h, px) = render(sample, cam_w, cam_h, None);
    let io = |p: &Path, source| Error::Io {
        path: p.to_path_buf(),
        source,
    };
    bkd_core::atomic::write_with(
        out,
        |tmp| {
            image::save_buffer(tmp, &px, w as u32, h as u32, image::ExtendedColorType::Rgb8)
                .map_err(|e| io(out, std::io::Error::other(e)))
        },
        io,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_of_points_ahead() {
        // A ground point straight ahead lands on the front camera's centre
        // column, below the horizon.
        let rig = Camera::front_rig(1600, 900);
        let (u, v, _) = rig[1].project_ego([20.0, 0.0, 0.0]).unwrap();
        assert!((u - 800.0).abs() < 1e-9);
        let focal = 1600.0 / (2.0 * 35f64.to_radians().tan());
        assert!((v - (450.0 + focal * 1.6 / 19.2)).abs() < 1e-6);
        assert!(rig[1].project_ego([-5.0, 0.0, 0.0]).is_none());
        // Joined: the front crop starts at joined column 1400 − 200.
        let (x, _) = project_joined([20.0, 0.0, 0.0], &[], 1600, 900, 4000, 900).unwrap();
        assert!((x - (1400.0 + 600.0)).abs() < 1e-2, "{x}");
        // A point far to the right falls in the right camera.
        let (x, _) = project_joined([3.0, 8.0, 0.0], &[], 1600, 900, 4000, 900).unwrap();
        assert!(x > 2600.0, "{x}");
        // The same rig given explicitly projects the same.
        let (y, _) = project_joined([3.0, 8.0, 0.0], &rig, 1600, 900, 4000, 900).unwrap();
        assert_eq!(x, y);
    }
}

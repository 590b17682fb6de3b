//! A picture of one sample for a person to look at: the joined camera image
//! with the expert waypoints projected into it through the Bench2Drive
//! camera rig (`reference/bench2drive.md`: FRONT at (0.80, 0, 1.60) yaw 0,
//! FRONT_LEFT/RIGHT at (0.27, ∓0.55, 1.60) yaw ∓55, FOV 70, pinhole with
//! focal = width / (2·tan(FOV/2))), beside the BEV raster with obstacles
//! and their velocities as arrows (1 s long).

use std::path::Path;

use crate::error::{Error, Result};
use crate::image::{crop_columns, denormalise};
use crate::sample::Sample;

/// One camera of the rig: position in the ego frame (x fwd, y right, z up,
/// metres), yaw in degrees (positive = to the right), horizontal FOV.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigCamera {
    /// Position `[x, y, z]`, metres.
    pub pos: [f32; 3],
    /// Yaw, degrees.
    pub yaw_deg: f32,
    /// Horizontal field of view, degrees.
    pub fov_deg: f32,
}

/// The front rig, in join order: FRONT_LEFT, FRONT, FRONT_RIGHT.
pub const RIG: [RigCamera; 3] = [
    RigCamera {
        pos: [0.27, -0.55, 1.60],
        yaw_deg: -55.0,
        fov_deg: 70.0,
    },
    RigCamera {
        pos: [0.80, 0.0, 1.60],
        yaw_deg: 0.0,
        fov_deg: 70.0,
    },
    RigCamera {
        pos: [0.27, 0.55, 1.60],
        yaw_deg: 55.0,
        fov_deg: 70.0,
    },
];

impl RigCamera {
    /// Projects an ego-frame point into a `w × h` image of this camera:
    /// `(column, row)` in pixels, or `None` behind the camera or outside.
    pub fn project(&self, p: [f32; 3], w: usize, h: usize) -> Option<(f32, f32)> {
        let d = [p[0] - self.pos[0], p[1] - self.pos[1], p[2] - self.pos[2]];
        let (s, c) = self.yaw_deg.to_radians().sin_cos();
        let fwd = d[0] * c + d[1] * s;
        let right = -d[0] * s + d[1] * c;
        if fwd <= 0.1 {
            return None;
        }
        let focal = w as f32 / (2.0 * (self.fov_deg.to_radians() / 2.0).tan());
        let u = w as f32 / 2.0 + focal * right / fwd;
        let v = h as f32 / 2.0 - focal * d[2] / fwd;
        (u >= 0.0 && u < w as f32 && v >= 0.0 && v < h as f32).then_some((u, v))
    }
}

/// Projects an ego-frame point into the resized joined image
/// (`out_w × out_h`) of cameras `cam_w × cam_h`: the first camera (left to
/// right) whose crop sees it. `(column, row)` in output pixels.
pub fn project_joined(
    p: [f32; 3],
    cam_w: usize,
    cam_h: usize,
    out_w: usize,
    out_h: usize,
) -> Option<(f32, f32)> {
    let crops = crop_columns(cam_w);
    let joined: usize = crops.iter().map(|(a, b)| b - a).sum();
    let mut offset = 0usize;
    for (cam, &(c0, c1)) in RIG.iter().zip(&crops) {
        if let Some((u, v)) = cam.project(p, cam_w, cam_h)
            && u >= c0 as f32
            && u < c1 as f32
        {
            let jx = offset as f32 + (u - c0 as f32);
            let sx = out_w as f32 / joined as f32;
            let sy = out_h as f32 / cam_h as f32;
            return Some(((jx + 0.5) * sx - 0.5, (v + 0.5) * sy - 0.5));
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
/// left, BEV raster (×`bev_zoom`) right. Returns `(width, height, RGB)`.
pub fn render(
    sample: &Sample,
    cam_w: usize,
    cam_h: usize,
    bev_zoom: usize,
) -> (usize, usize, Vec<u8>) {
    let (ih, iw) = sample.image_hw;
    let s = sample.bev_size;
    let z = bev_zoom.max(1);
    let bw = s * z;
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
    let mut prev: Option<(f32, f32)> = None;
    for wp in &sample.waypoints {
        if let Some(p) = project_joined([wp[0], wp[1], 0.0], cam_w, cam_h, iw, ih) {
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
    for r in 0..s {
        for c in 0..s {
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
            for dy in 0..z {
                for dx in 0..z {
                    cv.put((ox + c * z + dx) as i64, (r * z + dy) as i64, col);
                }
            }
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
        (ox as f32 + (c + 0.5) * z as f32, (r + 0.5) * z as f32)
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
    let (w, h, px) = render(sample, cam_w, cam_h, 2);
    image::save_buffer(out, &px, w as u32, h as u32, image::ExtendedColorType::Rgb8).map_err(|e| {
        Error::Io {
            path: out.to_path_buf(),
            source: std::io::Error::other(e),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_of_points_ahead() {
        // A ground point straight ahead lands on the front camera's centre
        // column, below the horizon.
        let (u, v) = RIG[1].project([20.0, 0.0, 0.0], 1600, 900).unwrap();
        assert!((u - 800.0).abs() < 1e-3);
        let focal = 1600.0 / (2.0 * 35f32.to_radians().tan());
        assert!((v - (450.0 + focal * 1.6 / 19.2)).abs() < 1e-2);
        assert!(RIG[1].project([-5.0, 0.0, 0.0], 1600, 900).is_none());
        // Joined: the front crop starts at joined column 1400 − 200.
        let (x, _) = project_joined([20.0, 0.0, 0.0], 1600, 900, 4000, 900).unwrap();
        assert!((x - (1400.0 + 600.0)).abs() < 1e-2, "{x}");
        // A point far to the right falls in the right camera.
        let (x, _) = project_joined([3.0, 8.0, 0.0], 1600, 900, 4000, 900).unwrap();
        assert!(x > 2600.0, "{x}");
    }
}

//! Bench2Drive's camera model (docs/data.md, "(a) Camera matrices"): the
//! `sensors` entries' `intrinsic`, `world2cam` and `cam2ego`, and the one
//! projection the project uses ([`Camera::project_cam`]), as upstream's
//! `tools/utils.py::get_image_point` does it:
//!
//! `p_c = world2cam · [x, y, z, 1]` (CARLA camera axes: x forward, y right,
//! z up) → `(y_c, −z_c, x_c)` (OpenCV axes) → `K ·` → divide by depth
//! `x_c`: `u = f_x·y_c/x_c + c_x`, `v = −f_y·z_c/x_c + c_y`.

use crate::anno::SensorEntry;
use crate::error::{Error, Result, SkipReason};

/// A 4×4 transform, row-major.
pub type Mat4 = [[f64; 4]; 4];

/// CARLA's `Transform.get_matrix()` (`tools/utils.py::get_matrix`):
/// location in metres, rotation `[pitch, roll, yaw]` in degrees.
pub fn carla_matrix(loc: [f64; 3], pitch_roll_yaw: [f64; 3]) -> Mat4 {
    let [p, r, y] = pitch_roll_yaw.map(f64::to_radians);
    let (sy, cy) = y.sin_cos();
    let (sr, cr) = r.sin_cos();
    let (sp, cp) = p.sin_cos();
    [
        [
            cp * cy,
            cy * sp * sr - sy * cr,
            -cy * sp * cr - sy * sr,
            loc[0],
        ],
        [
            sy * cp,
            sy * sp * sr + cy * cr,
            -sy * sp * cr + cy * sr,
            loc[1],
        ],
        [sp, -cp * sr, cp * cr, loc[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// Inverse of a rigid transform `[R t; 0 1]`: `[Rᵀ −Rᵀt; 0 1]`.
pub fn invert_rigid(m: &Mat4) -> Mat4 {
    let mut o = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = m[j][i];
        }
        o[i][3] = -(0..3).map(|k| m[k][i] * m[k][3]).sum::<f64>();
    }
    o[3][3] = 1.0;
    o
}

/// `m · [p, 1]`, the first three components.
pub fn apply(m: &Mat4, p: [f64; 3]) -> [f64; 3] {
    let r = |i: usize| m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3];
    [r(0), r(1), r(2)]
}

/// Bench2Drive's intrinsic (`build_projection_matrix`): f = w / (2·tan(fov/2)).
pub fn intrinsic(width: f64, height: f64, fov_deg: f64) -> [[f64; 3]; 3] {
    let f = width / (2.0 * (fov_deg.to_radians() / 2.0).tan());
    [
        [f, 0.0, width / 2.0],
        [0.0, f, height / 2.0],
        [0.0, 0.0, 1.0],
    ]
}

/// One camera: intrinsic, the world → camera transform when the frame has
/// it, and the mount (camera → ego).
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// `sensors` key (`CAM_FRONT`, …).
    pub name: String,
    /// K, 3×3.
    pub intrinsic: [[f64; 3]; 3],
    /// World → camera (CARLA camera axes); `None` for a rig built from mounts.
    pub world2cam: Option<Mat4>,
    /// Camera → ego actor frame (CARLA axes: x forward, y right, z up).
    pub cam2ego: Mat4,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
}

/// Mounts of the three front cameras, in join order (FRONT_LEFT, FRONT,
/// FRONT_RIGHT): `(sensors key, (x, y, z), yaw°, fov°)`; pitch = roll = 0.
pub const FRONT_RIG: [(&str, [f64; 3], f64, f64); 3] = [
    ("CAM_FRONT_LEFT", [0.27, -0.55, 1.60], -55.0, 70.0),
    ("CAM_FRONT", [0.80, 0.0, 1.60], 0.0, 70.0),
    ("CAM_FRONT_RIGHT", [0.27, 0.55, 1.60], 55.0, 70.0),
];

fn mat<const R: usize, const C: usize>(
    rows: &[Vec<f64>],
    name: &str,
    field: &str,
) -> std::result::Result<[[f64; C]; R], String> {
    if rows.len() != R || rows.iter().any(|r| r.len() != C) {
        return Err(format!(
            "{name}.{field}: expected {R}×{C}, found {} rows",
            rows.len()
        ));
    }
    let mut o = [[0.0; C]; R];
    for (i, r) in rows.iter().enumerate() {
        for (j, &v) in r.iter().enumerate() {
            if !v.is_finite() {
                return Err(format!("{name}.{field}[{i}][{j}] is not finite"));
            }
            o[i][j] = v;
        }
    }
    Ok(o)
}

impl Camera {
    /// A camera from its mount (the standard rig, when a frame has no
    /// `sensors` block): K from `fov`, `cam2ego` = CARLA matrix of the mount.
    pub fn from_mount(
        name: &str,
        pos: [f64; 3],
        yaw_deg: f64,
        fov_deg: f64,
        width: usize,
        height: usize,
    ) -> Camera {
        Camera {
            name: name.to_string(),
            intrinsic: intrinsic(width as f64, height as f64, fov_deg),
            world2cam: None,
            cam2ego: carla_matrix(pos, [0.0, 0.0, yaw_deg]),
            width,
            height,
        }
    }

    /// The standard front rig at `width × height` (join order).
    pub fn front_rig(width: usize, height: usize) -> Vec<Camera> {
        FRONT_RIG
            .iter()
            .map(|&(n, p, y, f)| Camera::from_mount(n, p, y, f, width, height))
            .collect()
    }

    /// A camera from a `sensors` entry. `Ok(None)` for an entry without
    /// `intrinsic` (radar, lidar); an error naming the field when a camera
    /// entry's matrices are malformed or not finite.
    pub fn from_entry(
        name: &str,
        e: &SensorEntry,
        path: &std::path::Path,
    ) -> Result<Option<Camera>> {
        if e.intrinsic.is_empty() {
            return Ok(None);
        }
        let err =
            |d: String| Error::invalid(SkipReason::BadValue, path, format!("sensors.{name}"), d);
        let k = mat::<3, 3>(&e.intrinsic, name, "intrinsic").map_err(err)?;
        let w2c = mat::<4, 4>(&e.world2cam, name, "world2cam").map_err(err)?;
        let c2e = mat::<4, 4>(&e.cam2ego, name, "cam2ego").map_err(err)?;
        let size = |v: Option<f64>, d: f64| v.filter(|v| v.is_finite() && *v >= 1.0).unwrap_or(d);
        Ok(Some(Camera {
            name: name.to_string(),
            intrinsic: k,
            world2cam: Some(w2c),
            cam2ego: c2e,
            width: size(e.image_size_x, 2.0 * k[0][2]) as usize,
            height: size(e.image_size_y, 2.0 * k[1][2]) as usize,
        }))
    }

    /// Projects a point in CARLA camera axes (x forward, y right, z up):
    /// `(u, v, depth)` in pixels / metres, `None` when `depth ≤ 0.1` (behind
    /// or at the camera). Not clipped to the image.
    pub fn project_cam(&self, p: [f64; 3]) -> Option<(f64, f64, f64)> {
        let q = [p[1], -p[2], p[0]];
        if q[2] <= 0.1 {
            return None;
        }
        let k = &self.intrinsic;
        let x = k[0][0] * q[0] + k[0][1] * q[1] + k[0][2] * q[2];
        let y = k[1][0] * q[0] + k[1][1] * q[1] + k[1][2] * q[2];
        let z = k[2][0] * q[0] + k[2][1] * q[1] + k[2][2] * q[2];
        Some((x / z, y / z, q[2]))
    }

    /// Projects a world point through `world2cam` (`None` without it).
    pub fn project_world(&self, p: [f64; 3]) -> Option<(f64, f64, f64)> {
        self.project_cam(apply(self.world2cam.as_ref()?, p))
    }

    /// Projects a point of the ego actor frame (x forward, y right, z up,
    /// origin on the ground; our ego frame with z added) through
    /// `cam2ego⁻¹`.
    pub fn project_ego(&self, p: [f64; 3]) -> Option<(f64, f64, f64)> {
        self.project_cam(apply(&invert_rigid(&self.cam2ego), p))
    }

    /// `true` when `(u, v)` lies inside the image.
    pub fn inside(&self, u: f64, v: f64) -> bool {
        u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_matches_carla_yaw_and_inverse() {
        let m = carla_matrix([1.0, 2.0, 3.0], [0.0, 0.0, 90.0]);
        // Yaw 90°: local forward (1, 0, 0) → world +y.
        let p = apply(&m, [1.0, 0.0, 0.0]);
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[1] - 3.0).abs() < 1e-12);
        let back = apply(&invert_rigid(&m), p);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12);
        let m = carla_matrix([0.3, -0.2, 1.1], [10.0, -5.0, 33.0]);
        let q = apply(&invert_rigid(&m), apply(&m, [4.0, 5.0, 6.0]));
        assert!(
            q.iter()
                .zip([4.0, 5.0, 6.0])
                .all(|(a, b)| (a - b).abs() < 1e-9)
        );
    }

    #[test]
    fn projection_is_get_image_point() {
        // A front camera at the origin: a point 20 m ahead, 2 m right, 1 m
        // down lands right of and below the centre.
        let c = Camera::from_mount("CAM_FRONT", [0.0; 3], 0.0, 70.0, 1600, 900);
        let f = 1600.0 / (2.0 * 35f64.to_radians().tan());
        let (u, v, d) = c.project_ego([20.0, 2.0, -1.0]).unwrap();
        assert!((u - (800.0 + f * 2.0 / 20.0)).abs() < 1e-9);
        assert!((v - (450.0 + f * 1.0 / 20.0)).abs() < 1e-9);
        assert_eq!(d, 20.0);
        assert!(c.project_ego([-5.0, 0.0, 0.0]).is_none());
        // world2cam = inverse(camera world transform): same pixel.
        let cam_world = carla_matrix([100.0, 50.0, 1.6], [0.0, 0.0, 30.0]);
        let c2 = Camera {
            world2cam: Some(invert_rigid(&cam_world)),
            ..c.clone()
        };
        let pw = apply(&cam_world, [20.0, 2.0, -1.0]);
        let (u2, v2, _) = c2.project_world(pw).unwrap();
        assert!((u2 - u).abs() < 1e-6 && (v2 - v).abs() < 1e-6);
    }
}

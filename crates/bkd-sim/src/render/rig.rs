//! The camera model and the Bench2Drive camera rig (`docs/sim.md`,
//! "Clips"; Bench2Drive's collector: FRONT (0.80, 0, 1.60) yaw 0,
//! FRONT_LEFT/RIGHT (0.27, ∓0.55, 1.60) yaw ∓55°, FOV 70°, principal point at
//! the image centre, focal = width / (2·tan(FOV/2))): poses, intrinsics,
//! `world2cam`/`cam2ego` and the projection of a world point to a pixel,
//! shared by the rasteriser ([`super::camera`]) and the clip writer.
//!
//! # Frames
//! * World: CARLA's left-handed frame, x east, y south, z up (see
//!   [`super::scene`]).
//! * Ego: x forward, y right, z up, origin on the ground under the ego.
//! * Camera: OpenCV's, x right, y down, z forward along the optical axis.
//!   Pixel `(u, v)` (continuous; pixel `i` covers `[i, i+1)`, its centre is
//!   `i + 0.5`) of camera point `(x, y, z)` is `u = cx + f·x/z`,
//!   `v = cy + f·y/z` with `cx = width/2`, `cy = height/2`, i.e.
//!   `[u v 1]ᵀ ∝ K·[x y z]ᵀ` with `K` from [`intrinsic`].

use super::scene::CameraPose;

/// Distance of the near clipping plane in front of the camera, metres.
pub const NEAR_PLANE_M: f32 = 0.05;

/// Bench2Drive's image size (width, height) in pixels.
pub const BENCH2DRIVE_IMAGE: (u32, u32) = (1600, 900);

/// One camera of a rig, mounted on the ego.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigCamera {
    /// Bench2Drive's sensor name (`CAM_FRONT`, ...).
    pub name: &'static str,
    /// Optical centre in the ego frame (x forward, y right, z up), metres.
    pub position: [f32; 3],
    /// Yaw relative to the ego's heading, degrees, positive to the right.
    pub yaw_deg: f32,
    /// Horizontal field of view, degrees.
    pub fov_deg: f32,
}

/// Bench2Drive's three front cameras, in the order (front_left, front,
/// front_right): bkd-data's mounts ([`bkd_data::camera::FRONT_RIG`], the
/// reader's standard rig), in the renderer's `f32`.
pub const BENCH2DRIVE_RIG: [RigCamera; 3] = {
    let r = bkd_data::camera::FRONT_RIG;
    [
        RigCamera::from_mount(r[0]),
        RigCamera::from_mount(r[1]),
        RigCamera::from_mount(r[2]),
    ]
};

impl RigCamera {
    /// A camera from a bkd-data mount `(sensors key, (x, y, z) m, yaw°,
    /// fov°)`.
    const fn from_mount((name, p, yaw_deg, fov_deg): (&'static str, [f64; 3], f64, f64)) -> Self {
        RigCamera {
            name,
            position: [p[0] as f32, p[1] as f32, p[2] as f32],
            yaw_deg: yaw_deg as f32,
            fov_deg: fov_deg as f32,
        }
    }

    /// The camera's world pose for an ego at `ego_xy` (world metres, on the
    /// ground) with heading `ego_yaw` (radians): position
    /// `ego + x·forward + y·right`, height `z`, yaw `ego_yaw + yaw_deg`.
    pub fn pose(&self, ego_xy: [f32; 2], ego_yaw: f32) -> CameraPose {
        let (s, c) = ego_yaw.sin_cos();
        let [x, y, z] = self.position;
        CameraPose {
            position: [ego_xy[0] + x * c - y * s, ego_xy[1] + x * s + y * c, z],
            yaw: ego_yaw + self.yaw_deg.to_radians(),
            pitch: 0.0,
            fov_deg: self.fov_deg,
        }
    }

    /// 4×4 homogeneous transform from this camera's frame (OpenCV: x right,
    /// y down, z forward) to the ego frame (x forward, y right, z up):
    /// `p_ego = cam2ego · [x y z 1]ᵀ`. Columns are the camera's right, down
    /// and forward axes in the ego frame, then its position.
    pub fn cam2ego(&self) -> [[f32; 4]; 4] {
        let (s, c) = self.yaw_deg.to_radians().sin_cos();
        let r = [-s, c, 0.0];
        let d = [0.0, 0.0, -1.0];
        let f = [c, s, 0.0];
        let p = self.position;
        [
            [r[0], d[0], f[0], p[0]],
            [r[1], d[1], f[1], p[1]],
            [r[2], d[2], f[2], p[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}

/// Poses of Bench2Drive's (front_left, front, front_right) cameras for an
/// ego at `ego_xy` with heading `ego_yaw` (radians); see [`RigCamera::pose`].
pub fn bench2drive_rig(ego_xy: [f32; 2], ego_yaw: f32) -> [CameraPose; 3] {
    BENCH2DRIVE_RIG.map(|r| r.pose(ego_xy, ego_yaw))
}

/// Focal length in pixels for an image `width` pixels wide with horizontal
/// field of view `fov_deg`: `width / (2·tan(fov/2))`. A field of view outside
/// (0°, 180°) or NaN is replaced by 70°, clamped to [1°, 179°].
pub fn focal_px(width: u32, fov_deg: f32) -> f32 {
    let fov = if fov_deg.is_finite() && fov_deg > 0.0 && fov_deg < 180.0 {
        fov_deg.clamp(1.0, 179.0)
    } else {
        70.0
    };
    width as f32 / (2.0 * (0.5 * fov).to_radians().tan())
}

/// The 3×3 intrinsic matrix `[[f, 0, w/2], [0, f, h/2], [0, 0, 1]]` (square
/// pixels, principal point at the image centre, `f` from [`focal_px`]).
pub fn intrinsic(width: u32, height: u32, fov_deg: f32) -> [[f32; 3]; 3] {
    let f = focal_px(width, fov_deg);
    [
        [f, 0.0, width as f32 * 0.5],
        [0.0, f, height as f32 * 0.5],
        [0.0, 0.0, 1.0],
    ]
}

/// The camera's axes in the world frame: (right, down, forward), unit.
fn axes(cam: &CameraPose) -> ([f32; 3], [f32; 3], [f32; 3]) {
    let (sy, cy) = cam.yaw.sin_cos();
    let (sp, cp) = cam.pitch.sin_cos();
    let f = [cy * cp, sy * cp, sp];
    let r = [-sy, cy, 0.0];
    let d = [cy * sp, sy * sp, -cp];
    (r, d, f)
}

/// 4×4 homogeneous transform from the world frame to the camera frame
/// (OpenCV: x right, y down, z forward): `p_cam = world2cam · [x y z 1]ᵀ`.
/// Rows are the camera's right, down and forward axes in world coordinates,
/// each with `−axis·position` as translation.
pub fn world2cam(cam: &CameraPose) -> [[f32; 4]; 4] {
    let (r, d, f) = axes(cam);
    let c = cam.position;
    let row = |a: [f32; 3]| [a[0], a[1], a[2], -dot(a, c)];
    [row(r), row(d), row(f), [0.0, 0.0, 0.0, 1.0]]
}

/// Pixel `(u, v)` (continuous, see the module doc) of world point `p` in an
/// image `width × height`, or `None` when `p` is not in front of the near
/// plane. The pixel may lie outside the image.
pub fn project(cam: &CameraPose, width: u32, height: u32, p: [f32; 3]) -> Option<[f32; 2]> {
    let v = View::new(cam, width, height);
    let q = v.world_to_cam(p);
    (q[2] >= NEAR_PLANE_M).then(|| [v.cx + v.focal * q[0] / q[2], v.cy + v.focal * q[1] / q[2]])
}

#[inline]
pub(super) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub(super) fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// A camera ready for projection.
#[derive(Debug, Clone, Copy)]
pub(super) struct View {
    pub(super) c: [f32; 3],
    pub(super) r: [f32; 3],
    pub(super) d: [f32; 3],
    pub(super) f: [f32; 3],
    pub(super) focal: f32,
    pub(super) cx: f32,
    pub(super) cy: f32,
}

impl View {
    pub(super) fn new(cam: &CameraPose, width: u32, height: u32) -> Self {
        let (r, d, f) = axes(cam);
        Self {
            c: cam.position,
            r,
            d,
            f,
            focal: focal_px(width, cam.fov_deg),
            cx: width as f32 * 0.5,
            cy: height as f32 * 0.5,
        }
    }

    #[inline]
    pub(super) fn world_to_cam(&self, p: [f32; 3]) -> [f32; 3] {
        let q = sub(p, self.c);
        [dot(self.r, q), dot(self.d, q), dot(self.f, q)]
    }

    #[inline]
    pub(super) fn dir_to_cam(&self, n: [f32; 3]) -> [f32; 3] {
        [dot(self.r, n), dot(self.d, n), dot(self.f, n)]
    }
}

/// A level 70° camera 1.6 m above `(x, y)` facing `yaw`, for the
/// renderer's tests.
#[cfg(test)]
pub(crate) fn cam_at(x: f32, y: f32, yaw: f32) -> CameraPose {
    CameraPose {
        position: [x, y, 1.6],
        yaw,
        pitch: 0.0,
        fov_deg: 70.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    fn close(a: [f32; 2], b: [f32; 2]) -> bool {
        (a[0] - b[0]).abs() < 1e-3 && (a[1] - b[1]).abs() < 1e-3
    }

    #[test]
    fn intrinsics_of_bench2drive() {
        let k = intrinsic(1600, 900, 70.0);
        assert!((k[0][0] - 1142.5).abs() < 0.1, "{}", k[0][0]);
        assert_eq!(k[1][1], k[0][0]);
        assert_eq!([k[0][2], k[1][2]], [800.0, 450.0]);
        assert_eq!(focal_px(400, f32::NAN), focal_px(400, 70.0));
    }

    #[test]
    fn projection_by_hand() {
        let f = focal_px(1600, 70.0);
        // Facing east: 10 m ahead on the axis is the principal point.
        let cam = cam_at(0.0, 0.0, 0.0);
        assert!(close(
            project(&cam, 1600, 900, [10.0, 0.0, 1.6]).unwrap(),
            [800.0, 450.0]
        ));
        // 1 m right (south, +y), 1.6 m below.
        let p = project(&cam, 1600, 900, [10.0, 1.0, 0.0]).unwrap();
        assert!(close(p, [800.0 + f * 0.1, 450.0 + f * 0.16]), "{p:?}");
        // Facing south (yaw +90°): ahead is +y, right is west (−x).
        let cam = cam_at(5.0, 5.0, FRAC_PI_2);
        let p = project(&cam, 1600, 900, [4.0, 15.0, 0.0]).unwrap();
        assert!(close(p, [800.0 + f * 0.1, 450.0 + f * 0.16]), "{p:?}");
        // Behind the camera: nothing.
        assert!(project(&cam, 1600, 900, [5.0, 0.0, 1.6]).is_none());
        // Pitched down onto a ground point 10 m ahead: it is the principal point.
        let mut cam = cam_at(0.0, 0.0, 0.0);
        cam.pitch = -(1.6f32 / 10.0).atan();
        assert!(close(
            project(&cam, 1600, 900, [10.0, 0.0, 0.0]).unwrap(),
            [800.0, 450.0]
        ));
    }

    #[test]
    fn side_cameras_see_their_side() {
        // Ego facing east: north (−y) is left. A point 10 m ahead-left at 55°
        // is the centre of FRONT_LEFT and outside FRONT_RIGHT.
        let [l, f, r] = bench2drive_rig([0.0, 0.0], 0.0);
        let a = -55f32.to_radians();
        let p = [
            l.position[0] + 10.0 * a.cos(),
            l.position[1] + 10.0 * a.sin(),
            1.6,
        ];
        assert!(close(project(&l, 400, 225, p).unwrap(), [200.0, 112.5]));
        let in_image =
            |c: &CameraPose| project(c, 400, 225, p).is_some_and(|q| (0.0..400.0).contains(&q[0]));
        assert!(!in_image(&r));
        assert!(
            project(&f, 400, 225, p).unwrap()[0] < 0.0,
            "left of FRONT's view"
        );
    }

    #[test]
    fn world2cam_matches_project_and_rig() {
        let ego = ([12.0, -3.0], 0.7f32);
        let w2e = {
            let (s, c) = ego.1.sin_cos();
            // world -> ego: R·(p − ego), R = [[c, s], [−s, c]].
            [
                [c, s, 0.0, -(c * ego.0[0] + s * ego.0[1])],
                [-s, c, 0.0, s * ego.0[0] - c * ego.0[1]],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]
        };
        let p = [20.0f32, 4.0, 0.5, 1.0];
        for rig in BENCH2DRIVE_RIG {
            let pose = rig.pose(ego.0, ego.1);
            let m = world2cam(&pose);
            let q: Vec<f32> = (0..4)
                .map(|r| (0..4).map(|k| m[r][k] * p[k]).sum())
                .collect();
            // cam2ego · world2cam · p must equal world2ego · p.
            let e = rig.cam2ego();
            let pe: Vec<f32> = (0..4)
                .map(|r| (0..4).map(|k| e[r][k] * q[k]).sum())
                .collect();
            let want: Vec<f32> = (0..4)
                .map(|r| (0..4).map(|k| w2e[r][k] * p[k]).sum())
                .collect();
            for k in 0..3 {
                assert!(
                    (pe[k] - want[k]).abs() < 1e-4,
                    "{}: {pe:?} vs {want:?}",
                    rig.name
                );
            }
            if q[2] > NEAR_PLANE_M {
                let k3 = intrinsic(1600, 900, 70.0);
                let uv = [
                    k3[0][0] * q[0] / q[2] + k3[0][2],
                    k3[1][1] * q[1] / q[2] + k3[1][2],
                ];
                let pr = project(&pose, 1600, 900, [p[0], p[1], p[2]]).unwrap();
                assert!((uv[0] - pr[0]).abs() < 1e-2 && (uv[1] - pr[1]).abs() < 1e-2);
            }
        }
    }

    #[test]
    fn rig_poses() {
        // bkd-data's mounts in f32 are exactly Bench2Drive's numbers
        let want = [
            ("CAM_FRONT_LEFT", [0.27f32, -0.55, 1.60], -55.0f32),
            ("CAM_FRONT", [0.80, 0.0, 1.60], 0.0),
            ("CAM_FRONT_RIGHT", [0.27, 0.55, 1.60], 55.0),
        ];
        for (cam, (name, position, yaw_deg)) in BENCH2DRIVE_RIG.iter().zip(want) {
            assert_eq!(
                (cam.name, cam.position, cam.yaw_deg, cam.fov_deg),
                (name, position, yaw_deg, 70.0)
            );
        }
        let yaw = 0.4f32;
        let [l, f, r] = bench2drive_rig([10.0, 20.0], yaw);
        assert!((l.yaw - (yaw - 55f32.to_radians())).abs() < 1e-6);
        assert!((r.yaw - (yaw + 55f32.to_radians())).abs() < 1e-6);
        assert_eq!(f.yaw, yaw);
        // Facing south: forward +y, left is east (+x).
        let [l, f, _] = bench2drive_rig([10.0, 20.0], FRAC_PI_2);
        assert!(close([f.position[0], f.position[1]], [10.0, 20.8]));
        assert!(close([l.position[0], l.position[1]], [10.55, 20.27]));
        assert_eq!(l.position[2], 1.6);
    }
}

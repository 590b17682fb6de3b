//! The three front cameras of Bench2Drive's rig (`docs/sim.md`,
//! "Clips", via [`crate::render::rig::BENCH2DRIVE_RIG`]): rendering,
//! JPEG quality 20 encoding (as the dataset and the reference agent do),
//! and the per-camera annotation entries (location, rotation, intrinsic,
//! world2cam, cam2ego, fov, image size).
//!
//! Matrices follow Bench2Drive's collector (`docs/sim.md`, "Clips"):
//! `world2cam` is the inverse of the camera's world transform, i.e. it maps
//! world points to CARLA's camera axes (x forward, y right, z up), and
//! `cam2ego` is CARLA's transform matrix of the camera's mounting
//! (location, pitch/roll/yaw) on the ego. To project, swap the axes to
//! `(y, −z, x)` before the intrinsic: `[u v 1]ᵀ ∝ K·(y, −z, x)`; the one
//! implementation of that projection is bkd-data's
//! `bkd_data::camera::Camera::project_world`, which reads these entries back. The `sensors` block also holds the radar and
//! lidar entries real clips have (their poses only; no `intrinsic`).

use crate::SimError;
use crate::geom::V2;
use crate::render::camera::Renderer;
use crate::render::rig::{BENCH2DRIVE_RIG, intrinsic};
use crate::world::World;
use image::RgbImage;
use serde_json::{Value, json};

/// Bench2Drive's JPEG quality.
pub const JPEG_QUALITY: u8 = 20;

/// Their image folders under `camera/`.
pub const CAMERA_DIRS: [&str; 3] = ["rgb_front_left", "rgb_front", "rgb_front_right"];

/// Renders the three front cameras (keeps the ground index between frames).
#[derive(Debug, Clone, Default)]
pub struct Cameras {
    renderer: Renderer,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl Cameras {
    /// Cameras of `width × height` pixels.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            renderer: Renderer::default(),
            width,
            height,
        }
    }
    /// Renders (front_left, front, front_right) with the world's own look
    /// ([`World::visuals`]: the clip writer and the closed loop both draw
    /// through here, so they show the same world). The three cameras are
    /// drawn in parallel ([`Renderer::render_all`]; the same bytes on any
    /// number of threads).
    pub fn render(&mut self, world: &World) -> [RgbImage; 3] {
        if *self.renderer.style() != world.visuals.style {
            self.renderer.set_style(world.visuals.style.clone());
        }
        let scene = world.render_scene(false);
        let xy = world.ego.pos.f32();
        let yaw = world.ego.yaw as f32;
        let poses = BENCH2DRIVE_RIG.map(|cam| cam.pose(xy, yaw));
        self.renderer
            .render_all(&scene, &poses, self.width, self.height)
    }
}

/// Encodes an RGB image as a baseline JPEG at `quality`.
pub fn encode_jpeg(img: &RgbImage, quality: u8) -> Result<Vec<u8>, SimError> {
    let mut out = Vec::with_capacity((img.width() * img.height() / 8) as usize);
    let (w, h) = (img.width(), img.height());
    if w > u16::MAX as u32 || h > u16::MAX as u32 {
        return Err(SimError::Config(format!(
            "image {w}×{h} is too large for JPEG"
        )));
    }
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(
            img.as_raw(),
            w as u16,
            h as u16,
            jpeg_encoder::ColorType::Rgb,
        )
        .map_err(|source| SimError::JpegEncode {
            path: "<memory>".into(),
            source,
        })?;
    Ok(out)
}

/// Decodes a JPEG into RGB.
pub fn decode_jpeg(bytes: &[u8]) -> Result<RgbImage, SimError> {
    image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
        .map(|i| i.to_rgb8())
        .map_err(|source| SimError::ImageDecode {
            path: "<memory>".into(),
            source,
        })
}

/// JPEG-encodes at quality 20 and decodes again, as the reference TCP agent
/// does before using a camera frame.
pub fn jpeg_roundtrip(img: &RgbImage) -> Result<RgbImage, SimError> {
    decode_jpeg(&encode_jpeg(img, JPEG_QUALITY)?)
}

fn m4(m: &[[f64; 4]; 4]) -> Value {
    json!(m.iter().map(|r| r.to_vec()).collect::<Vec<_>>())
}

/// CARLA's `Transform.get_matrix()` and the inverse of a rigid transform
/// (CARLA's `get_inverse_matrix()` of the same pose): bkd-data's, so the
/// writer and the reader share one definition.
pub use bkd_data::camera::{carla_matrix, invert_rigid as rigid_inverse};

/// `a · b` for 4×4 matrices.
pub fn matmul4(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut out = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            out[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// Bench2Drive's radar mountings on the ego (name, location m, yaw deg), as
/// its collector configures them.
pub const BENCH2DRIVE_RADARS: [(&str, [f64; 3], f64); 5] = [
    ("RADAR_FRONT", [2.27, 0.0, 0.48], 0.0),
    ("RADAR_FRONT_LEFT", [1.21, -0.85, 0.74], -90.0),
    ("RADAR_FRONT_RIGHT", [1.21, 0.85, 0.74], 90.0),
    ("RADAR_BACK_LEFT", [-2.0, -0.67, 0.51], -90.0),
    ("RADAR_BACK_RIGHT", [-2.0, 0.67, 0.51], -90.0),
];

/// Bench2Drive's top lidar mounting on the ego (location m, yaw deg).
pub const BENCH2DRIVE_LIDAR: ([f64; 3], f64) = ([-0.39, 0.0, 1.84], 0.0);

/// Bench2Drive's IMU mounting on the ego (location m); yaw 0.
pub const BENCH2DRIVE_IMU: [f64; 3] = [-1.4, 0.0, 0.0];

/// The ego's world transform (CARLA's `get_matrix()` of the ego actor).
pub fn ego_matrix(world: &World) -> [[f64; 4]; 4] {
    let e = &world.ego;
    carla_matrix([e.pos.x, e.pos.y, 0.0], [0.0, 0.0, e.yaw.to_degrees()])
}

/// World location and `[pitch, roll, yaw]` (deg) of a mounting `m2ego`.
fn world_pose(
    ego: &[[f64; 4]; 4],
    m2ego: &[[f64; 4]; 4],
    yaw_deg: f64,
    ego_yaw_deg: f64,
) -> ([f64; 3], [f64; 3]) {
    let w = matmul4(ego, m2ego);
    (
        [w[0][3], w[1][3], w[2][3]],
        [0.0, 0.0, ego_yaw_deg + yaw_deg],
    )
}

/// The `sensors` object of an annotation, as Bench2Drive's collector writes
/// it: per camera `location`, `rotation` `[pitch, roll, yaw]` (world, deg),
/// `intrinsic` 3×3, `world2cam` 4×4, `cam2ego` 4×4, `fov`, `image_size_x/y`;
/// per radar `location`, `rotation`, `world2radar`, `radar2ego`; the lidar
/// `location`, `rotation`, `world2lidar`, `lidar2ego`.
pub fn sensors_json(world: &World, width: u32, height: u32) -> Value {
    let ego = ego_matrix(world);
    let ego_yaw = world.ego.yaw.to_degrees();
    let mut map = serde_json::Map::new();
    let v3 = |a: [f64; 3]| json!(a.to_vec());
    for cam in BENCH2DRIVE_RIG {
        let loc = cam.position.map(|v| v as f64);
        let yaw = cam.yaw_deg as f64;
        let cam2ego = carla_matrix(loc, [0.0, 0.0, yaw]);
        let (wl, wr) = world_pose(&ego, &cam2ego, yaw, ego_yaw);
        let world2cam = rigid_inverse(&matmul4(&ego, &cam2ego));
        let k = intrinsic(width, height, cam.fov_deg);
        map.insert(
            cam.name.to_string(),
            json!({
                "location": v3(wl),
                "rotation": v3(wr),
                "intrinsic": k.iter().map(|r| r.iter().map(|&v| v as f64).collect::<Vec<_>>()).collect::<Vec<_>>(),
                "world2cam": m4(&world2cam),
                "cam2ego": m4(&cam2ego),
                "fov": cam.fov_deg as f64,
                "image_size_x": width,
                "image_size_y": height,
            }),
        );
    }
    for (name, loc, yaw) in BENCH2DRIVE_RADARS {
        let r2e = carla_matrix(loc, [0.0, 0.0, yaw]);
        let (wl, wr) = world_pose(&ego, &r2e, yaw, ego_yaw);
        map.insert(
            name.to_string(),
            json!({
                "location": v3(wl),
                "rotation": v3(wr),
                "world2radar": m4(&rigid_inverse(&matmul4(&ego, &r2e))),
                "radar2ego": m4(&r2e),
            }),
        );
    }
    let (loc, yaw) = BENCH2DRIVE_LIDAR;
    let l2e = carla_matrix(loc, [0.0, 0.0, yaw]);
    let (wl, wr) = world_pose(&ego, &l2e, yaw, ego_yaw);
    map.insert(
        "LIDAR_TOP".to_string(),
        json!({
            "location": v3(wl),
            "rotation": v3(wr),
            "world2lidar": m4(&rigid_inverse(&matmul4(&ego, &l2e))),
            "lidar2ego": m4(&l2e),
        }),
    );
    Value::Object(map)
}

/// CARLA's IMU as Bench2Drive mounts it ([`BENCH2DRIVE_IMU`]): the
/// accelerometer is the second difference of the sensor's world position
/// over the last three ticks plus gravity (9.81 m/s²) on world z, rotated
/// into the sensor frame (x forward, y right, z up), m/s²; the gyroscope is
/// the body angular velocity, rad/s, z = the yaw rate (positive turning
/// right, CARLA's yaw direction). No noise. The first two ticks use the
/// start position for the missing history (a car at rest reads
/// (0, 0, 9.81)).
#[derive(Debug, Clone, Default)]
pub struct Imu {
    prev: Option<[V2; 2]>,
}

/// Gravity added by CARLA's accelerometer, m/s².
pub const GRAVITY: f64 = 9.81;

impl Imu {
    /// The `(acceleration, angular_velocity)` reading of this tick.
    pub fn measure(&mut self, world: &World) -> ([f64; 3], [f64; 3]) {
        let e = &world.ego;
        let f = V2::from_yaw(e.yaw);
        let p0 = e.pos + f * BENCH2DRIVE_IMU[0] + f.right() * BENCH2DRIVE_IMU[1];
        let [p2, p1] = self.prev.unwrap_or([p0, p0]);
        self.prev = Some([p1, p0]);
        let dt = world.dt;
        let a = (p0 - p1 * 2.0 + p2) * (1.0 / (dt * dt));
        (
            [a.dot(f), a.dot(f.right()), GRAVITY],
            [0.0, 0.0, e.yaw_rate],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::rig::project;
    use crate::scenario::{Scenario, ScenarioKind};
    use bkd_data::camera::Camera;
    use std::path::Path;

    fn mat4(v: &Value) -> [[f64; 4]; 4] {
        let mut m = [[0.0; 4]; 4];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = v[i][j].as_f64().unwrap();
            }
        }
        m
    }

    #[test]
    fn bench2drive_matrices_read_back_project_like_the_renderer() {
        let mut sc = Scenario::build(ScenarioKind::LaneFollowing, 3).unwrap();
        sc.world.ego.yaw = 0.7;
        let (w, h) = (320, 180);
        let s = sensors_json(&sc.world, w, h);
        let ego = ego_matrix(&sc.world);
        let world2ego = rigid_inverse(&ego);
        for (cam, pose) in BENCH2DRIVE_RIG
            .iter()
            .zip(crate::render::rig::bench2drive_rig(
                sc.world.ego.pos.f32(),
                sc.world.ego.yaw as f32,
            ))
        {
            let e = &s[cam.name];
            let w2c = mat4(&e["world2cam"]);
            let c2e = mat4(&e["cam2ego"]);
            // cam2ego · world2cam = world2ego (Bench2Drive's convention)
            let prod = matmul4(&c2e, &w2c);
            for i in 0..4 {
                for j in 0..4 {
                    assert!((prod[i][j] - world2ego[i][j]).abs() < 1e-9);
                }
            }
            // camera axes: x forward, y right, z up
            let fwd = [pose.yaw.cos() as f64, pose.yaw.sin() as f64];
            assert!((w2c[0][0] - fwd[0]).abs() < 1e-6 && (w2c[0][1] - fwd[1]).abs() < 1e-6);
            assert!((w2c[2][2] - 1.0).abs() < 1e-9);
            // the reader's camera, from the entry as written
            let entry: bkd_data::anno::SensorEntry = serde_json::from_value(e.clone()).unwrap();
            let reader = Camera::from_entry(cam.name, &entry, Path::new("sensors"))
                .unwrap()
                .unwrap();
            assert_eq!((reader.width, reader.height), (w as usize, h as usize));
            // a point 15 m ahead of the camera, 2 m right, 0.5 m up
            let p = [
                pose.position[0] as f64 + 15.0 * fwd[0] - 2.0 * fwd[1],
                pose.position[1] as f64 + 15.0 * fwd[1] + 2.0 * fwd[0],
                pose.position[2] as f64 + 0.5,
            ];
            let (u, v, depth) = reader.project_world(p).unwrap();
            assert!((depth - 15.0).abs() < 1e-4, "{depth}");
            let r = project(&pose, w, h, [p[0] as f32, p[1] as f32, p[2] as f32]).unwrap();
            assert!(
                (u - r[0] as f64).abs() < 1e-2 && (v - r[1] as f64).abs() < 1e-2,
                "{:?} vs {r:?}",
                (u, v)
            );
            assert!(
                u > w as f64 / 2.0 && v < h as f64 / 2.0,
                "right and up of centre"
            );
            // behind the camera: no pixel
            let back = [
                pose.position[0] as f64 - fwd[0],
                pose.position[1] as f64 - fwd[1],
                1.0,
            ];
            assert!(reader.project_world(back).is_none());
        }
        // the entry kinds real clips have, radars and lidar without intrinsic
        for (name, _, _) in BENCH2DRIVE_RADARS {
            assert!(s[name].get("world2radar").is_some() && s[name].get("intrinsic").is_none());
        }
        assert!(s["LIDAR_TOP"].get("lidar2ego").is_some());
        let l = &s["LIDAR_TOP"]["location"];
        assert!((l[2].as_f64().unwrap() - 1.84).abs() < 1e-9);
    }

    #[test]
    fn image_errors_keep_their_source() {
        use std::error::Error as _;
        let err = decode_jpeg(b"not a jpeg").unwrap_err();
        assert!(matches!(err, SimError::ImageDecode { .. }), "{err:?}");
        assert!(err.source().unwrap().is::<image::ImageError>());
        let err = encode_jpeg(&RgbImage::new(70_000, 1), JPEG_QUALITY).unwrap_err();
        assert!(matches!(err, SimError::Config(_)), "{err:?}");
    }

    #[test]
    fn imu_reads_gravity_at_rest_and_body_frame_acceleration() {
        let mut sc = Scenario::build(ScenarioKind::LaneFollowing, 3).unwrap();
        let w = &mut sc.world;
        w.ego.yaw = 1.0;
        w.ego.speed = 0.0;
        let mut imu = Imu::default();
        let (a, g) = imu.measure(w);
        assert_eq!(a, [0.0, 0.0, GRAVITY]);
        assert_eq!(g, [0.0, 0.0, 0.0]);
        // constant forward acceleration of 2 m/s² along the heading
        let f = V2::from_yaw(w.ego.yaw);
        let mut imu = Imu::default();
        let p0 = w.ego.pos;
        for k in 0..3 {
            let t = k as f64 * crate::world::DT;
            w.ego.pos = p0 + f * (t * t);
            imu.measure(w);
        }
        let t = 3.0 * crate::world::DT;
        w.ego.pos = p0 + f * (t * t);
        w.ego.yaw_rate = 0.25;
        let (a, g) = imu.measure(w);
        assert!(
            (a[0] - 2.0).abs() < 1e-9 && a[1].abs() < 1e-9 && a[2] == GRAVITY,
            "{a:?}"
        );
        assert_eq!(g, [0.0, 0.0, 0.25]);
    }
}

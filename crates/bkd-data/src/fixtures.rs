//! Test support: writes tiny clips in the real Bench2Drive layout
//! (docs/data.md, "A clip on disk"): gzip JSON annotations,
//! q20 JPEGs with real structure, optional expert npz and `meta.json`.
//! Used by this crate's tests, the CLI tests and the data benchmark.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::image::CAMERAS;
use crate::npz::{FEATURE_DIM, npy_bytes_f32, zip_bytes};

/// What to write.
#[derive(Debug, Clone)]
pub struct ClipSpec {
    /// Number of annotation frames N (≥ 27 for one sample; 46 gives 20).
    pub frames: usize,
    /// Camera width (default 160).
    pub width: usize,
    /// Camera height (default 90).
    pub height: usize,
    /// Write images (default true).
    pub images: bool,
    /// Write images only for the first this many frames (default: all).
    pub image_frames: Option<usize>,
    /// Write `expert_assessment/*.npz` (default true).
    pub expert: bool,
    /// JPEG quality (default 20).
    pub quality: u8,
    /// Frames whose `theta` is written as the token `NaN`.
    pub nan_theta: Vec<usize>,
    /// Frames whose `speed` is written as null.
    pub null_speed: Vec<usize>,
    /// Seed of the scene (positions, textures).
    pub seed: u64,
    /// Add road hazards: a `static.prop.constructioncone` 6 m ahead and
    /// 1.5 m left, and a `static.prop.trafficwarning` trailer 15 m ahead
    /// (`traffic_sign` boxes, as Bench2Drive files them).
    pub hazards: bool,
    /// Add a truck 10 m ahead in the right lane whose `location` (actor
    /// origin) is 2 m behind its box `center`.
    pub truck: bool,
    /// Write a full Bench2Drive `sensors` block (six cameras and TOP_DOWN
    /// with `intrinsic`/`world2cam`/`cam2ego` in Bench2Drive's convention,
    /// five radars and the lidar without `intrinsic`) instead of the short one.
    pub full_sensors: bool,
    /// Give the stop sign a trigger volume 2 m ahead of the ego (its flag
    /// stays false; with `hazards` the cone carries `affects_ego` instead).
    pub stop_trigger_ahead: bool,
}

impl Default for ClipSpec {
    fn default() -> Self {
        ClipSpec {
            frames: 30,
            width: 160,
            height: 90,
            images: true,
            image_frames: None,
            expert: true,
            quality: 20,
            nan_theta: vec![],
            null_speed: vec![],
            seed: 0,
            hazards: false,
            truck: false,
            full_sensors: false,
            stop_trigger_ahead: false,
        }
    }
}

/// The ego's world pose at frame `t` of a fixture clip: drives at 5 m/s
/// along a gentle left arc starting east from (100, 50).
pub fn ego_pose(t: usize) -> (f64, f64, f64) {
    let s = t as f64 * 0.5; // metres along the path
    let k = 0.01; // curvature, 1/m; heading turns toward −y (left)
    (
        100.0 + (k * s).sin() / k,
        50.0 + ((k * s).cos() - 1.0) / k,
        -k * s,
    )
}

/// The fixture ego's IMU at every frame (constant speed 5 m/s on an arc of
/// curvature 0.01/m turning left): accelerometer `[0, −0.25, 9.81]` m/s²
/// (centripetal 0.25 m/s² to the left, gravity on z), gyroscope
/// `[0, 0, −0.05]` rad/s (yaw decreasing).
pub const FIXTURE_IMU: ([f64; 3], [f64; 3]) = ([0.0, -0.25, 9.81], [0.0, 0.0, -0.05]);

fn m4(m: &crate::camera::Mat4) -> Value {
    json!(m.iter().map(|r| r.to_vec()).collect::<Vec<_>>())
}

/// A Bench2Drive `sensors` block for an ego at world `(x, y, 0)` with yaw
/// `yaw_deg` and cameras of `w × h` (docs/data.md, "(a) Camera matrices" and "(f) `sensors` entries without `intrinsic`").
pub fn sensors_json(x: f64, y: f64, yaw_deg: f64, w: usize, h: usize) -> Value {
    use crate::camera::{carla_matrix, intrinsic, invert_rigid};
    let ego = carla_matrix([x, y, 0.0], [0.0, 0.0, yaw_deg]);
    let mul = |a: &crate::camera::Mat4, b: &crate::camera::Mat4| {
        let mut o = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                o[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        o
    };
    let mut out = serde_json::Map::new();
    let cams: [(&str, [f64; 3], [f64; 3], f64); 7] = [
        ("CAM_FRONT", [0.80, 0.0, 1.60], [0.0, 0.0, 0.0], 70.0),
        (
            "CAM_FRONT_LEFT",
            [0.27, -0.55, 1.60],
            [0.0, 0.0, -55.0],
            70.0,
        ),
        (
            "CAM_FRONT_RIGHT",
            [0.27, 0.55, 1.60],
            [0.0, 0.0, 55.0],
            70.0,
        ),
        ("CAM_BACK", [-2.0, 0.0, 1.60], [0.0, 0.0, 180.0], 110.0),
        (
            "CAM_BACK_LEFT",
            [-0.32, -0.55, 1.60],
            [0.0, 0.0, -110.0],
            70.0,
        ),
        (
            "CAM_BACK_RIGHT",
            [-0.32, 0.55, 1.60],
            [0.0, 0.0, 110.0],
            70.0,
        ),
        ("TOP_DOWN", [0.0, 0.0, 50.0], [-90.0, 0.0, 0.0], 110.0),
    ];
    for (name, pos, rot, fov) in cams {
        let c2e = carla_matrix(pos, rot);
        let world = mul(&ego, &c2e);
        out.insert(
            name.into(),
            json!({
                "location": [world[0][3], world[1][3], world[2][3]],
                "rotation": [rot[0], rot[1], rot[2] + yaw_deg],
                "intrinsic": intrinsic(w as f64, h as f64, fov).iter().map(|r| r.to_vec()).collect::<Vec<_>>(),
                "world2cam": m4(&invert_rigid(&world)),
                "cam2ego": m4(&c2e),
                "fov": fov, "image_size_x": w, "image_size_y": h,
            }),
        );
    }
    let radars: [(&str, [f64; 3], f64); 5] = [
        ("RADAR_FRONT", [2.27, 0.0, 0.48], 0.0),
        ("RADAR_FRONT_LEFT", [1.21, -0.85, 0.74], -90.0),
        ("RADAR_FRONT_RIGHT", [1.21, 0.85, 0.74], 90.0),
        ("RADAR_BACK_LEFT", [-2.0, -0.67, 0.51], -90.0),
        ("RADAR_BACK_RIGHT", [-2.0, 0.67, 0.51], -90.0),
    ];
    for (name, pos, yaw) in radars {
        let r2e = carla_matrix(pos, [0.0, 0.0, yaw]);
        let world = mul(&ego, &r2e);
        out.insert(
            name.into(),
            json!({
                "location": [world[0][3], world[1][3], world[2][3]],
                "rotation": [0.0, 0.0, yaw + yaw_deg],
                "world2radar": m4(&invert_rigid(&world)),
                "radar2ego": m4(&r2e),
            }),
        );
    }
    let l2e = carla_matrix([-0.39, 0.0, 1.84], [0.0; 3]);
    let world = mul(&ego, &l2e);
    out.insert(
        "LIDAR_TOP".into(),
        json!({
            "location": [world[0][3], world[1][3], world[2][3]],
            "rotation": [0.0, 0.0, yaw_deg],
            "world2lidar": m4(&invert_rigid(&world)),
            "lidar2ego": m4(&l2e),
        }),
    );
    Value::Object(out)
}

/// The annotation JSON of frame `t` (as text; may hold `NaN` tokens).
pub fn frame_json(spec: &ClipSpec, t: usize) -> String {
    let (x, y, yaw) = ego_pose(t);
    let theta = yaw + std::f64::consts::FRAC_PI_2;
    let k = spec.seed as f64;
    let ahead = |d: f64, side: f64| {
        let (s, c) = yaw.sin_cos();
        [x + d * c - side * s, y + d * s + side * c]
    };
    let car = ahead(12.0 + 0.1 * t as f64, 0.0);
    let parked = ahead(8.0, 3.5);
    // A walker crossing world −y at 1.2 m/s (recorded speed 0), fixed in
    // the world (not moving with the ego).
    let wk = [115.0, 54.0 - 0.12 * t as f64];
    let light = ahead(30.0, 2.0);
    let mut v = json!({
        "x": x, "y": y,
        "theta": if spec.nan_theta.contains(&t) { json!("__NAN__") } else { json!(theta) },
        "speed": if spec.null_speed.contains(&t) { Value::Null } else { json!(5.0) },
        "throttle": 0.5, "steer": 0.05 * (t % 3) as f64, "brake": 0.0, "reverse": false,
        "x_target": ahead(40.0, 0.0)[0], "y_target": ahead(40.0, 0.0)[1],
        "next_command": 4, "command_near": 4,
        "x_command_near": x, "y_command_near": y, "command_far": 4,
        "should_brake": false, "only_ap_brake": false,
        "weather": {"cloudiness": 10.0 + k},
        "acceleration": FIXTURE_IMU.0, "angular_velocity": FIXTURE_IMU.1,
        "junction": if t.is_multiple_of(2) { "no" } else { "approaching" },
        "sensors": {"CAM_FRONT": {"fov": 70, "image_size_x": spec.width, "image_size_y": spec.height}},
        "bounding_boxes": [
            {"class": "ego_vehicle", "id": 1, "location": [x, y, 0.0],
             "rotation": [0.0, 0.0, yaw.to_degrees()], "extent": [2.45, 1.0, 0.75], "speed": 5.0,
             "world2ego": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
            {"class": "vehicle", "state": "dynamic", "id": 20, "location": [car[0], car[1], 0.0],
             "rotation": [0.0, 0.0, yaw.to_degrees()], "center": [car[0], car[1], 0.7],
             "extent": [2.2, 0.9, 0.7], "speed": 6.0, "brake": 0.0, "num_points": 50,
             "distance": 12.0, "light_state": "None"},
            {"class": "vehicle", "state": "static", "id": 21, "location": [0.0, 0.0, 0.0],
             "rotation": [0.0, 0.0, yaw.to_degrees()], "center": [parked[0], parked[1], 0.7],
             "extent": [2.0, 0.9, 0.7], "speed": 0.0},
            {"class": "walker", "id": 30, "location": [wk[0], wk[1], 0.0],
             "rotation": [0.0, 0.0, 0.0], "extent": [0.3, 0.3, 0.9], "speed": 0.0},
            {"class": "traffic_light", "id": 40, "location": [light[0], light[1], 0.0],
             "state": if t.is_multiple_of(2) { json!("Red") } else { json!(2) }, "affects_ego": true,
             "trigger_volume_location": [light[0], light[1], 0.0]},
            {"class": "traffic_sign", "id": 41, "type_id": "traffic.stop", "affects_ego": false,
             "location": [light[0], light[1], 0.0]}
        ]
    });
    let yd = yaw.to_degrees();
    let boxes = v["bounding_boxes"].as_array_mut().expect("array");
    if spec.stop_trigger_ahead {
        let tv = ahead(2.0, 0.0);
        let stop = &mut boxes[5];
        stop["trigger_volume_location"] = json!([tv[0], tv[1], 0.0]);
        stop["trigger_volume_rotation"] = json!([0.0, 0.0, yd]);
        stop["trigger_volume_extent"] = json!([1.5, 1.8, 1.0]);
    }
    if spec.hazards {
        let cone = ahead(6.0, -1.5);
        boxes.push(json!({"class": "traffic_sign", "id": 50, "type_id": "static.prop.constructioncone",
            "location": [cone[0], cone[1], 0.0], "center": [cone[0], cone[1], 0.3],
            "rotation": [0.0, 0.0, yd], "extent": [0.2, 0.2, 0.3], "affects_ego": spec.stop_trigger_ahead,
            "bbx_loc": [0.0, 0.0, 0.3], "distance": 6.2}));
        let trailer = ahead(15.0, 0.0);
        boxes.push(
            json!({"class": "traffic_sign", "id": 51, "type_id": "static.prop.trafficwarning",
            "location": [trailer[0], trailer[1], 0.0], "center": [trailer[0], trailer[1], 1.2],
            "rotation": [0.0, 0.0, yd + 90.0], "extent": [1.1, 1.6, 1.2], "affects_ego": false,
            "distance": 15.0}),
        );
    }
    if spec.truck {
        let c = ahead(10.0, 3.5);
        let origin = ahead(8.0, 3.5);
        boxes.push(json!({"class": "vehicle", "state": "dynamic", "id": 60,
            "type_id": "vehicle.carlamotors.carlacola",
            "location": [origin[0], origin[1], 0.0], "center": [c[0], c[1], 1.3],
            "rotation": [0.0, 0.0, yd], "extent": [2.6, 1.3, 1.3], "speed": 4.0,
            "bbx_loc": [2.0, 0.0, 1.3], "distance": 10.6}));
    }
    if spec.full_sensors {
        v["sensors"] = sensors_json(x, y, yd, spec.width, spec.height);
    }
    v.to_string().replace("\"__NAN__\"", "NaN")
}

/// A camera picture with real structure (sky gradient, road, lane marks,
/// boxes, texture) for frame `t`, camera `cam`; RGB HWC.
pub fn synthetic_image(w: usize, h: usize, t: usize, cam: usize, seed: u64) -> Vec<u8> {
    let mut out = vec![0u8; w * h * 3];
    let mut rng = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add((t as u64).wrapping_mul(1442695040888963407))
        .wrapping_add(cam as u64 * 97 + 1);
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let boxes: Vec<(usize, usize, usize, usize, [u8; 3])> = (0..6)
        .map(|_| {
            let bw = w / 12 + (next() as usize) % (w / 6 + 1);
            let bh = h / 12 + (next() as usize) % (h / 5 + 1);
            let x0 = (next() as usize) % w;
            let y0 = h / 3 + (next() as usize) % (h / 2 + 1);
            let c = next();
            (x0, y0, bw, bh, [c as u8, (c >> 8) as u8, (c >> 16) as u8])
        })
        .collect();
    for yy in 0..h {
        for xx in 0..w {
            let fy = yy as f32 / h as f32;
            let fx = xx as f32 / w as f32;
            let mut px = if fy < 0.45 {
                [
                    (90.0 + 120.0 * fy) as u8,
                    (140.0 + 80.0 * fy) as u8,
                    (230.0 - 30.0 * fx) as u8,
                ]
            } else {
                let road = (fx - 0.5).abs() < (fy - 0.45) * 1.2;
                let lane = road && ((fx - 0.5).abs() < 0.01 + 0.01 * fy) && ((yy / 6) % 2 == 0);
                if lane {
                    [240, 240, 230]
                } else if road {
                    [90, 90, 95]
                } else {
                    [70, (120.0 + 60.0 * fx) as u8, 60]
                }
            };
            for &(x0, y0, bw, bh, c) in &boxes {
                if xx >= x0 && xx < x0 + bw && yy >= y0 && yy < y0 + bh {
                    px = c;
                    if (xx - x0) < 2 || (yy - y0) < 2 {
                        px = [20, 20, 20];
                    }
                }
            }
            let n = (next() % 17) as i32 - 8;
            let at = (yy * w + xx) * 3;
            for c in 0..3 {
                out[at + c] = (px[c] as i32 + n).clamp(0, 255) as u8;
            }
        }
    }
    out
}

/// Encodes RGB HWC as a JPEG at `quality`.
pub fn encode_jpeg(rgb: &[u8], w: usize, h: usize, quality: u8) -> std::io::Result<Vec<u8>> {
    let mut buf = Vec::new();
    jpeg_encoder::Encoder::new(&mut buf, quality)
        .encode(rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .map_err(std::io::Error::other)?;
    Ok(buf)
}

/// Gzips bytes.
pub fn gzip(bytes: &[u8]) -> std::io::Result<Vec<u8>> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes)?;
    e.finish()
}

/// The expert `arr_0` of frame `t`: feature `sin(t + i/100)`, value `t/10`,
/// action index `t % 39`.
pub fn expert_array(t: usize) -> Vec<f32> {
    let mut v: Vec<f32> = (0..FEATURE_DIM)
        .map(|i| (t as f32 + i as f32 / 100.0).sin())
        .collect();
    v.push(t as f32 / 10.0);
    v.push((t % 39) as f32);
    v
}

/// Writes a clip folder `root/name` in the Bench2Drive layout; returns it.
pub fn write_clip(root: &Path, name: &str, spec: &ClipSpec) -> std::io::Result<PathBuf> {
    let dir = root.join(name);
    std::fs::create_dir_all(dir.join("anno"))?;
    for t in 0..spec.frames {
        let js = frame_json(spec, t);
        std::fs::write(
            dir.join("anno").join(format!("{t:05}.json.gz")),
            gzip(js.as_bytes())?,
        )?;
        if spec.images && spec.image_frames.is_none_or(|k| t < k) {
            for (c, cam) in CAMERAS.iter().enumerate() {
                let d = dir.join("camera").join(cam);
                std::fs::create_dir_all(&d)?;
                let img = synthetic_image(spec.width, spec.height, t, c, spec.seed);
                std::fs::write(
                    d.join(format!("{t:05}.jpg")),
                    encode_jpeg(&img, spec.width, spec.height, spec.quality)?,
                )?;
            }
        }
        if spec.expert {
            let d = dir.join("expert_assessment");
            std::fs::create_dir_all(&d)?;
            let npy = npy_bytes_f32(&expert_array(t));
            std::fs::write(
                d.join(format!("{t:05}.npz")),
                zip_bytes("arr_0.npy", &npy, t % 2 == 1),
            )?;
        }
    }
    std::fs::write(
        dir.join("meta.json"),
        json!({"scenario": "fixture", "seed": spec.seed, "extra": [1, 2]}).to_string(),
    )?;
    Ok(dir)
}

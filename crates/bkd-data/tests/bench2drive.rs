//! The reader against Bench2Drive's own conventions (docs/data.md, "Bench2Drive
//! conventions"): road hazards as static obstacles, box `center` for every
//! box, the `sensors` block with radars and the lidar and Bench2Drive-
//! convention camera matrices, the IMU, derived stop-sign / light facts,
//! and the control timing of action labels.

use std::path::Path;

use bkd_data::anno::read_frame;
use bkd_data::camera::{Camera, apply, carla_matrix};
use bkd_data::fixtures::{ClipSpec, FIXTURE_IMU, ego_pose, write_clip};
use bkd_data::scene::{CLASS_STATIC, CLASS_VEHICLE};
use bkd_data::{BevConfig, DataConfig, Dataset, ImageConfig};
use serde_json::Value;

fn cfg() -> DataConfig {
    DataConfig {
        image: ImageConfig {
            height: 32,
            width: 90,
            ..Default::default()
        },
        bev: BevConfig {
            size: 120,
            ..Default::default()
        },
        strict: true,
        ..Default::default()
    }
}

/// Rewrites every annotation of a clip through `f(json, frame)`.
fn rewrite(clip: &Path, frames: usize, f: impl Fn(&mut Value, usize)) {
    for t in 0..frames {
        let p = clip.join(format!("anno/{t:05}.json.gz"));
        let mut v: Value = serde_json::from_slice(&bkd_data::anno::read_gz(&p).unwrap()).unwrap();
        f(&mut v, t);
        std::fs::write(
            &p,
            bkd_data::fixtures::gzip(v.to_string().as_bytes()).unwrap(),
        )
        .unwrap();
    }
}

#[test]
fn hazards_are_static_obstacles_and_boxes_use_center() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ClipSpec {
        frames: 27,
        hazards: true,
        truck: true,
        ..Default::default()
    };
    write_clip(dir.path(), "Construction_Town01_Route1_Weather0", &spec).unwrap();
    let ds = Dataset::open(dir.path(), cfg()).unwrap();
    let s = ds.get(0).unwrap();
    let near = |x: f32, y: f32| {
        s.obstacles
            .iter()
            .find(|o| (o.pos[0] - x).abs() < 1e-3 && (o.pos[1] - y).abs() < 1e-3)
            .unwrap_or_else(|| panic!("no obstacle at ({x}, {y}): {:?}", s.obstacles))
    };
    // The cone: class static, its own extent, no velocity.
    let cone = near(6.0, -1.5);
    assert_eq!(cone.class, CLASS_STATIC);
    assert_eq!(cone.extent, [0.2, 0.2]);
    assert_eq!(cone.vel, [0.0, 0.0]);
    // The warning trailer, turned 90° to the lane.
    let trailer = near(15.0, 0.0);
    assert_eq!(trailer.class, CLASS_STATIC);
    assert_eq!(trailer.extent, [1.1, 1.6]);
    assert!((trailer.yaw - std::f32::consts::FRAC_PI_2).abs() < 1e-4);
    // The truck sits at its box centre, 2 m ahead of its actor origin.
    let truck = near(10.0, 3.5);
    assert_eq!(truck.class, CLASS_VEHICLE);
    assert!(!s.obstacles.iter().any(|o| o.class == CLASS_VEHICLE
        && (o.pos[0] - 8.0).abs() < 1e-3
        && (o.pos[1] - 3.5).abs() < 1e-3
        && o.extent == [2.6, 1.3]));
    // Hazards are drawn in the BEV's vehicle channel (0), walkers not.
    let bev = &s.bev;
    let at = |ch: usize, x: f32, y: f32| {
        let (r, c) = ds.cfg.bev.to_pixel(x, y);
        bev[ch * 120 * 120 + r.round() as usize * 120 + c.round() as usize]
    };
    assert_eq!(at(0, 6.0, -1.5), 1.0);
    assert_eq!(at(0, 14.0, 0.5), 1.0);
    assert_eq!(at(1, 6.0, -1.5), 0.0);
    // Hazards are not vehicles in the planning-state facts.
    assert_eq!(s.facts.vehicles.len(), 3);
    // The fixture walker has only `location`: one counted fallback.
    assert_eq!(s.notes.center_fallbacks, 1);
    let r = ds.check_all().unwrap();
    assert_eq!(r.noted("center_fallback"), ds.len());
    assert_eq!(
        r.clip_notes["Construction_Town01_Route1_Weather0"]["center_fallback"],
        ds.len()
    );
}

#[test]
fn sensors_block_with_radars_lidar_and_bench2drive_matrices() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ClipSpec {
        frames: 27,
        full_sensors: true,
        truck: true,
        ..Default::default()
    };
    let clip = write_clip(dir.path(), "clip", &spec).unwrap();
    let f = read_frame(&clip.join("anno/00000.json.gz")).unwrap();
    // Radars and the lidar parse, without an intrinsic.
    for k in ["RADAR_FRONT", "RADAR_BACK_RIGHT", "LIDAR_TOP"] {
        let e = &f.sensors[k];
        assert!(e.intrinsic.is_empty(), "{k}");
        assert!(Camera::from_entry(k, e, Path::new("x")).unwrap().is_none());
    }
    assert_eq!(f.sensors["RADAR_FRONT"].world2radar.len(), 4);
    assert_eq!(f.sensors["LIDAR_TOP"].lidar2ego.len(), 4);
    assert!(f.sensors.contains_key("TOP_DOWN") && f.sensors.contains_key("CAM_BACK"));
    // The sample carries the three front cameras' matrices.
    let ds = Dataset::open(dir.path(), cfg()).unwrap();
    let s = ds.get(0).unwrap();
    let names: Vec<&str> = s.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"]);
    let front = &s.cameras[1];
    // world2cam is in CARLA camera axes: the truck's world box centre,
    // projected with K and the (y, −z, x) swap, lands where the same point
    // in the ego frame does through cam2ego.
    let (x, y, yaw) = ego_pose(0);
    let c = |d: f64, side: f64| {
        let (sn, cs) = yaw.sin_cos();
        [x + d * cs - side * sn, y + d * sn + side * cs, 1.3]
    };
    let (u1, v1, d1) = front.project_world(c(10.0, 3.5)).unwrap();
    let (u2, v2, d2) = front.project_ego([10.0, 3.5, 1.3]).unwrap();
    assert!((u1 - u2).abs() < 1e-6 && (v1 - v2).abs() < 1e-6 && (d1 - d2).abs() < 1e-9);
    // Hand check of the pinhole: depth 10 − 0.8 m, right 3.5 m, up −0.3 m.
    let fpx = 160.0 / (2.0 * 35f64.to_radians().tan());
    assert!((u1 - (80.0 + fpx * 3.5 / 9.2)).abs() < 1e-6, "{u1}");
    assert!((v1 - (45.0 + fpx * 0.3 / 9.2)).abs() < 1e-6, "{v1}");
    // cam2ego · world2cam = world2ego (the inverse of the ego transform).
    let ego_world = carla_matrix([x, y, 0.0], [0.0, 0.0, yaw.to_degrees()]);
    let p = apply(&ego_world, [3.0, -1.0, 0.5]);
    let back = apply(&front.cam2ego, apply(front.world2cam.as_ref().unwrap(), p));
    assert!(
        back.iter()
            .zip([3.0, -1.0, 0.5])
            .all(|(a, b)| (a - b).abs() < 1e-9)
    );
    // The standard rig (a frame without sensors) is the same camera.
    let rig = Camera::front_rig(160, 90);
    let (u3, v3, _) = rig[1].project_ego([10.0, 3.5, 1.3]).unwrap();
    assert!((u3 - u2).abs() < 1e-9 && (v3 - v2).abs() < 1e-9);
}

#[test]
fn imu_as_bench2drive_writes_it() {
    let dir = tempfile::tempdir().unwrap();
    let clip = write_clip(
        dir.path(),
        "clip",
        &ClipSpec {
            frames: 2,
            ..Default::default()
        },
    )
    .unwrap();
    let f = read_frame(&clip.join("anno/00001.json.gz")).unwrap();
    let imu = f.imu().unwrap();
    // Body axes, m/s² with gravity on z, rad/s (negative z: turning left).
    assert_eq!(imu.acceleration, FIXTURE_IMU.0);
    assert_eq!(imu.angular_velocity, FIXTURE_IMU.1);
    assert!((imu.acceleration[2] - 9.81).abs() < 1e-9);
    // The fixture's yaw rate matches its path: yaw(t) = −0.01·0.5·t per 0.1 s.
    let (_, _, y0) = ego_pose(0);
    let (_, _, y1) = ego_pose(1);
    assert!(((y1 - y0) / 0.1 - imu.angular_velocity[2]).abs() < 1e-9);
}

#[test]
fn stop_sign_hidden_by_a_cone_is_derived_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ClipSpec {
        frames: 27,
        hazards: true,
        stop_trigger_ahead: true,
        ..Default::default()
    };
    write_clip(dir.path(), "Stop_Town01_Route2_Weather0", &spec).unwrap();
    let ds = Dataset::open(dir.path(), cfg()).unwrap();
    let s = ds.get(0).unwrap();
    // The cone carries `affects_ego`; the stop sign's flag is false, but
    // its trigger volume is 2 m ahead of the ego.
    assert!(s.facts.stop_sign);
    assert!(s.notes.stop_flag_disagrees);
    let r = ds.check_all().unwrap();
    assert_eq!(r.noted("stop_flag_disagrees"), ds.len());
    // Without the trigger volume the flag alone decides (false).
    let dir2 = tempfile::tempdir().unwrap();
    write_clip(
        dir2.path(),
        "c",
        &ClipSpec {
            stop_trigger_ahead: false,
            ..spec
        },
    )
    .unwrap();
    let s2 = Dataset::open(dir2.path(), cfg()).unwrap().get(0).unwrap();
    assert!(!s2.facts.stop_sign && !s2.notes.stop_flag_disagrees);
}

#[test]
fn light_without_flag_is_derived_from_its_trigger_volume() {
    let dir = tempfile::tempdir().unwrap();
    let n = 27;
    let clip = write_clip(
        dir.path(),
        "clip",
        &ClipSpec {
            frames: n,
            ..Default::default()
        },
    )
    .unwrap();
    // Every light `affects_ego: false` (as in some real frames), a red
    // light whose trigger volume covers the lane 3 m ahead.
    rewrite(&clip, n, |v, t| {
        let (x, y, yaw) = ego_pose(t);
        let (sn, cs) = yaw.sin_cos();
        let light = &mut v["bounding_boxes"][4];
        light["affects_ego"] = Value::Bool(false);
        light["state"] = serde_json::json!(0);
        light["trigger_volume_location"] = serde_json::json!([x + 3.0 * cs, y + 3.0 * sn, 0.0]);
        light["trigger_volume_rotation"] = serde_json::json!([0.0, 0.0, yaw.to_degrees()]);
        light["trigger_volume_extent"] = serde_json::json!([1.0, 1.5, 1.0]);
    });
    let ds = Dataset::open(dir.path(), cfg()).unwrap();
    let s = ds.get(0).unwrap();
    assert_eq!(
        s.facts.traffic_light,
        Some(bkd_buckets::facts::LightState::Red)
    );
    assert!(s.notes.light_flag_disagrees);
    // A lookahead of 0 m: the ego's own position is not in the volume.
    let mut c = cfg();
    c.trigger_lookahead = 0.0;
    let s = Dataset::open(dir.path(), c).unwrap().get(0).unwrap();
    assert_eq!(s.facts.traffic_light, None);
    assert!(!s.notes.light_flag_disagrees);
}

#[test]
fn action_labels_and_control_facts_use_the_next_frames_control() {
    let dir = tempfile::tempdir().unwrap();
    let n = 30;
    let clip = write_clip(
        dir.path(),
        "clip",
        &ClipSpec {
            frames: n,
            expert: false,
            ..Default::default()
        },
    )
    .unwrap();
    // Frame t records steer −0.3 / 0 / 0.3 (t mod 3) at throttle 0.7:
    // table actions 2 / 5 / 8.
    let steer = |t: usize| [-0.3, 0.0, 0.3][t % 3];
    let action = |t: usize| [2i64, 5, 8][t % 3];
    rewrite(&clip, n, |v, t| {
        v["throttle"] = serde_json::json!(0.7);
        v["steer"] = serde_json::json!(steer(t));
    });
    let ds = Dataset::open(dir.path(), cfg()).unwrap();
    for k in 0..ds.len() {
        let s = ds.get(k).unwrap();
        let i = s.id.frame;
        // The decision made at frame i is recorded in anno i + 1.
        assert_eq!(s.action_index, action(i + 1), "sample {i}");
        assert_eq!(s.controls, [0.7, steer(i + 1) as f32, 0.0]);
        assert_eq!(s.facts.steer, steer(i + 1) as f32);
        for (j, off) in [5usize, 10, 15, 20].iter().enumerate() {
            assert_eq!(s.future_action_index[j], action(i + off + 1));
        }
    }
}

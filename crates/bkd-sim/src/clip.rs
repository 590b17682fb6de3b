//! The clip writer of `bkd sim gen`: records expert drives in the
//! Bench2Drive layout (`docs/sim.md`, "Clips"; `docs/data.md`, "Bench2Drive
//! conventions"): `anno/00000.json.gz` per frame, the three front
//! cameras as JPEG quality 20 under `camera/rgb_front{,_left,_right}/`, and
//! `meta.json`. Output is a pure function of the seed: JSON objects are
//! key-sorted (serde_json's BTreeMap), gzip has a fixed level and no time
//! stamp, nothing reads the clock.

use crate::SimError;
use crate::expert::Expert;
use crate::geom::V2;
use crate::map::LaneKind;
use crate::metrics::{Criteria, EndReason, RouteMonitor};
use crate::route::{Route, RoutePlanner};
use crate::scenario::{RouteSpec, Scenario, ScenarioKind};
use crate::sensors::{CAMERA_DIRS, Cameras, Imu, JPEG_QUALITY, encode_jpeg, sensors_json};
use crate::visuals::{Visuals, VisualsMode, WeatherPreset};
use crate::world::{EGO_ID, LIGHT_ID_BASE, World};
use rayon::prelude::*;
use serde_json::{Value, json};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Objects farther than this from the ego are not annotated (Bench2Drive: 100 m).
pub const ANNO_RADIUS_M: f64 = 100.0;

/// Settings of a recording run.
#[derive(Debug, Clone, PartialEq)]
pub struct GenConfig {
    /// Output folder (one sub-folder per clip).
    pub out: PathBuf,
    /// Number of clips.
    pub clips: usize,
    /// Master seed.
    pub seed: u64,
    /// Image width, pixels (Bench2Drive: 1600).
    pub width: u32,
    /// Image height, pixels (Bench2Drive: 900).
    pub height: u32,
    /// Frame cap per clip (None: until the route ends).
    pub max_frames: Option<usize>,
}

/// What was written for one clip.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClipInfo {
    /// Folder name.
    pub name: String,
    /// Frames written.
    pub frames: usize,
    /// Route completion of the expert, percent.
    pub route_completion: f64,
    /// Why recording stopped.
    pub end_reason: EndReason,
    /// True when an older clip of the same name was replaced (removed
    /// whole: old and new frames are never mixed).
    pub replaced: bool,
    /// True when the frame limit ended the clip while the expert stood
    /// still (below [`WAITING_SPEED`]): the clip holds a wait but not the
    /// start after it, so no sample teaches when to move off there.
    /// Recorded in `meta.json` as `ends_waiting`.
    pub ends_waiting: bool,
}

/// Below this speed (m/s) the expert counts as standing still for
/// [`ClipInfo::ends_waiting`].
pub const WAITING_SPEED: f64 = 0.1;

/// The route spec of clip `k` of a run with master seed `seed`: type
/// `k mod 16` ([`ScenarioKind::ALL`]), instance seed mixed from both.
pub fn clip_spec(k: usize, seed: u64) -> RouteSpec {
    let kind = ScenarioKind::ALL[k % ScenarioKind::ALL.len()];
    RouteSpec {
        id: k,
        kind,
        seed: seed
            .wrapping_mul(0x2545_F491_4F6C_DD1D)
            .wrapping_add(k as u64 * 977 + 17),
        visuals: VisualsMode::Plain,
    }
}

fn r3(v: f64) -> f64 {
    // 1e-4 resolution keeps files small and bytes stable
    (v * 1e4).round() / 1e4
}

/// The annotation's `weather`: in the varied look CARLA's preset of the id
/// (what the cameras show; the sun's azimuth as drawn), in the plain look
/// the numbers written before the looks existed (annotation only).
fn weather_json(id: u32, visuals: &Visuals) -> Value {
    if visuals.varied() {
        let p = WeatherPreset::of(id);
        return json!({
            "id": id,
            "name": p.name,
            "cloudiness": r3(p.cloudiness),
            "precipitation": r3(p.precipitation),
            "precipitation_deposits": r3(p.precipitation_deposits),
            "wind_intensity": r3(p.wind_intensity),
            "sun_azimuth_angle": r3(visuals.sun_azimuth_deg),
            "sun_altitude_angle": r3(p.sun_altitude_angle),
            "fog_density": r3(p.fog_density),
            "wetness": r3(p.wetness() * 100.0),
        });
    }
    let f = id as f64;
    json!({
        "id": id,
        "cloudiness": r3((f * 7.0) % 100.0),
        "precipitation": r3(if id % 7 == 3 { 30.0 } else { 0.0 }),
        "precipitation_deposits": 0.0,
        "wind_intensity": r3((f * 3.0) % 50.0),
        "sun_azimuth_angle": r3((f * 25.0) % 360.0),
        "sun_altitude_angle": r3(15.0 + (f * 5.0) % 60.0),
        "fog_density": 0.0,
        "wetness": 0.0,
    })
}

fn world2local(pos: V2, yaw: f64) -> Value {
    let (s, c) = yaw.sin_cos();
    json!([
        [r3(c), r3(s), 0.0, r3(-(c * pos.x + s * pos.y))],
        [r3(-s), r3(c), 0.0, r3(-(-s * pos.x + c * pos.y))],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0]
    ])
}

/// `"no" | "approaching" | "in_junction"` for the ego at route arc length `s`.
pub fn junction_state(world: &World, route: &Route, s: f64) -> &'static str {
    if world.map.in_junction(world.ego.pos).is_some() {
        "in_junction"
    } else if route
        .next_junction(s)
        .is_some_and(|(j0, _)| j0 - s <= 30.0 && j0 >= s)
    {
        "approaching"
    } else {
        "no"
    }
}

/// Inputs of one annotation beyond the world.
#[derive(Debug, Clone, Copy)]
pub struct FrameCommands {
    /// Near command point and option.
    pub near: (V2, i64),
    /// Far command point and option (also the target point).
    pub far: (V2, i64),
    /// Expert brake flag.
    pub should_brake: bool,
    /// Ego's arc length on the route.
    pub s: f64,
}

/// The annotation JSON of the current world state. As Bench2Drive's
/// collector (`docs/sim.md`, "Clips"), the control written is the one
/// applied during the last step (`world.ego.control`: the decision made at
/// the previous frame, zero at frame 0), and `imu` is the IMU reading of
/// this tick (`(acceleration m/s², angular_velocity rad/s)`, sensor frame).
pub fn annotation(
    world: &World,
    route: &Route,
    cmds: &FrameCommands,
    imu: ([f64; 3], [f64; 3]),
    weather: u32,
    width: u32,
    height: u32,
) -> Value {
    let e = &world.ego;
    let c = &e.control;
    let fwd = V2::from_yaw(e.yaw);
    let half = world.ego_params.half;
    let deg = |r: f64| r3(r.to_degrees());
    let mut boxes = vec![];
    let (road_id, lane_id) = match world
        .map
        .road_lane_at(e.pos)
        .map(|(l, _)| world.map.lanes[l].kind)
    {
        Some(LaneKind::Road {
            road,
            forward,
            index,
        }) => (
            road as i64,
            if forward {
                -(index as i64 + 1)
            } else {
                index as i64 + 1
            },
        ),
        _ => (-1, 0),
    };
    boxes.push(json!({
        "class": "ego_vehicle",
        "id": EGO_ID,
        "location": [r3(e.pos.x), r3(e.pos.y), 0.0],
        "rotation": [0.0, 0.0, deg(e.yaw)],
        "center": [r3(e.pos.x), r3(e.pos.y), r3(half[2])],
        "extent": [half[0], half[1], half[2]],
        "speed": r3(e.speed),
        "brake": r3(c.brake),
        "road_id": road_id,
        "lane_id": lane_id,
        "section_id": 0,
        "world2ego": world2local(e.pos, e.yaw),
        "semantic_tags": [10],
        "type_id": "vehicle.lincoln.mkz_2020",
    }));
    for v in &world.vehicles {
        let (p, yaw) = world.vehicle_pose(v);
        let d = p.dist(e.pos);
        if d > ANNO_RADIUS_M {
            continue;
        }
        boxes.push(json!({
            "class": "vehicle",
            "state": "dynamic",
            "id": v.id,
            "location": [r3(p.x), r3(p.y), 0.0],
            "rotation": [0.0, 0.0, deg(yaw)],
            "center": [r3(p.x), r3(p.y), r3(v.half[2])],
            "extent": [v.half[0], v.half[1], v.half[2]],
            "speed": r3(v.speed),
            "brake": if v.braking { 1.0 } else { 0.0 },
            "distance": r3(d),
            "world2vehicle": world2local(p, yaw),
            "light_state": "NONE",
            "type_id": "vehicle.synthetic.sedan",
        }));
    }
    for p in &world.parked {
        let d = p.obb.c.dist(e.pos);
        if d > ANNO_RADIUS_M {
            continue;
        }
        boxes.push(json!({
            "class": "vehicle",
            "state": "static",
            "id": p.id,
            "location": [r3(p.obb.c.x), r3(p.obb.c.y), 0.0],
            "rotation": [0.0, 0.0, deg(p.obb.yaw)],
            "center": [r3(p.obb.c.x), r3(p.obb.c.y), r3(p.half_z)],
            "extent": [p.obb.half[0], p.obb.half[1], p.half_z],
            "speed": 0.0,
            "brake": 0.0,
            "distance": r3(d),
            "type_id": "static.prop.parked_car",
        }));
    }
    for w in &world.walkers {
        let p = w.pos();
        let d = p.dist(e.pos);
        if d > ANNO_RADIUS_M {
            continue;
        }
        // the footprint and box the walker has (its own in the varied look)
        let half = w.look.map_or([0.3, 0.3, 0.9], |l| l.half.map(r3));
        boxes.push(json!({
            "class": "walker",
            "id": w.id,
            "location": [r3(p.x), r3(p.y), 0.0],
            "rotation": [0.0, 0.0, deg(w.yaw())],
            "center": [r3(p.x), r3(p.y), half[2]],
            "extent": half,
            // CARLA records walker speeds as 0; readers recover them from positions
            "speed": 0.0,
            "distance": r3(d),
            "type_id": "walker.pedestrian.synthetic",
        }));
    }
    // road-hazard props as the collector writes them: class traffic_sign,
    // a static.prop.* type id, the box centre and half extents, never the
    // sign that "most affects" the ego here (no speed-limit / stop signs)
    for p in &world.props {
        let d = p.obb.c.dist(e.pos);
        if d > ANNO_RADIUS_M {
            continue;
        }
        boxes.push(json!({
            "class": "traffic_sign",
            "id": p.id,
            "location": [r3(p.obb.c.x), r3(p.obb.c.y), 0.0],
            "rotation": [0.0, 0.0, deg(p.obb.yaw)],
            "center": [r3(p.obb.c.x), r3(p.obb.c.y), r3(p.half_z)],
            "extent": [r3(p.obb.half[0]), r3(p.obb.half[1]), r3(p.half_z)],
            "bbx_loc": [0.0, 0.0, r3(p.half_z)],
            "type_id": p.type_id,
            "distance": r3(d),
            "affects_ego": false,
            "world2sign": world2local(p.obb.c, p.obb.yaw),
        }));
    }
    for (i, l) in world.map.lights.iter().enumerate() {
        let d = l.stop_center.dist(e.pos);
        if d > ANNO_RADIUS_M {
            continue;
        }
        let ahead = (l.stop_center - e.pos).dot(fwd) > -2.0;
        let affects = ahead && fwd.dot(l.heading) > 0.7 && {
            let lat = (e.pos - l.stop_center).dot(l.heading.right());
            lat.abs() <= crate::map::ROAD_HALF / 2.0 + 0.5
        };
        boxes.push(json!({
            "class": "traffic_light",
            "id": LIGHT_ID_BASE + i as u32,
            "location": [r3(l.pole.x), r3(l.pole.y), 0.0],
            "rotation": [0.0, 0.0, deg(crate::geom::wrap_angle(l.heading.yaw() + std::f64::consts::PI))],
            "state": world.light_state(i).carla(),
            "affects_ego": affects,
            "trigger_volume_location": [r3(l.stop_center.x), r3(l.stop_center.y), 0.0],
            "trigger_volume_rotation": [0.0, 0.0, deg(l.heading.yaw())],
            "trigger_volume_extent": [1.0, crate::map::ROAD_HALF / 2.0, 1.0],
            "distance": r3(d),
        }));
    }
    json!({
        "x": r3(e.pos.x),
        "y": r3(e.pos.y),
        "theta": r3(e.yaw + std::f64::consts::FRAC_PI_2),
        "speed": r3(e.speed),
        "throttle": r3(c.throttle),
        "steer": r3(c.steer),
        "brake": r3(c.brake),
        "reverse": false,
        "x_command_near": r3(cmds.near.0.x),
        "y_command_near": r3(cmds.near.0.y),
        "command_near": cmds.near.1,
        "x_command_far": r3(cmds.far.0.x),
        "y_command_far": r3(cmds.far.0.y),
        "command_far": cmds.far.1,
        "x_target": r3(cmds.far.0.x),
        "y_target": r3(cmds.far.0.y),
        "next_command": cmds.far.1,
        "should_brake": cmds.should_brake,
        "only_ap_brake": false,
        "weather": weather_json(weather, &world.visuals),
        "acceleration": imu.0.map(r3),
        "angular_velocity": imu.1.map(r3),
        "sensors": sensors_json(world, width, height),
        "bounding_boxes": boxes,
        "junction": junction_state(world, route, cmds.s),
        "frame": world.frame,
    })
}

/// Gzips bytes at a fixed level with a zero time stamp.
pub fn gzip(bytes: &[u8]) -> Result<Vec<u8>, SimError> {
    let mut enc = flate2::GzBuilder::new()
        .mtime(0)
        .write(Vec::new(), flate2::Compression::new(6));
    enc.write_all(bytes)
        .map_err(|e| SimError::io("<gzip>", e))?;
    enc.finish().map_err(|e| SimError::io("<gzip>", e))
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), SimError> {
    std::fs::write(path, bytes).map_err(|e| SimError::io(path, e))
}

/// Records one clip under `root`; returns what was written. The clip is
/// written into `root/.{name}.partial` and renamed to `root/{name}` when
/// complete, replacing an older clip of that name whole, so a folder never
/// mixes frames of two recordings (and an interrupted run leaves no
/// half-written clip under the real name).
pub fn write_clip(
    spec: &RouteSpec,
    root: &Path,
    width: u32,
    height: u32,
    max_frames: Option<usize>,
) -> Result<ClipInfo, SimError> {
    let sc = Scenario::for_route(spec)?;
    let name = sc.folder_name(spec.id);
    let fin = root.join(&name);
    let dir = root.join(format!(".{name}.partial"));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| SimError::io(&dir, e))?;
    }
    for sub in [
        "anno",
        "camera/rgb_front",
        "camera/rgb_front_left",
        "camera/rgb_front_right",
    ] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| SimError::io(&p, e))?;
    }
    let mut world = sc.world.clone();
    let route = &sc.route;
    let mut expert = Expert::default();
    let mut mon = RouteMonitor::new(route, sc.zone, Criteria::default(), world.ego.pos);
    let mut near = RoutePlanner::new(&route.plan_near, 4.0, 50.0);
    let mut far = RoutePlanner::new(&route.plan, 4.0, 50.0);
    let mut cams = Cameras::new(width, height);
    let mut imu = Imu::default();
    let mut frames = 0usize;
    let cap = max_frames.unwrap_or(usize::MAX);
    let end = loop {
        if frames >= cap {
            break EndReason::FrameLimit;
        }
        let out = expert.act(&world, route);
        let s = route.path.project(world.ego.pos).s;
        let cmds = FrameCommands {
            near: near.run_step(world.ego.pos),
            far: far.run_step(world.ego.pos),
            should_brake: out.should_brake,
            s,
        };
        // as the real collector: the state of this tick and the control
        // applied during the last step (decided at the previous frame)
        let reading = imu.measure(&world);
        let anno = annotation(&world, route, &cmds, reading, sc.weather, width, height);
        let anno_file = dir.join(format!("anno/{frames:05}.json.gz"));
        let text = serde_json::to_vec(&anno).map_err(|e| SimError::json(&anno_file, e))?;
        write(&anno_file, &gzip(&text)?)?;
        let imgs = cams.render(&world);
        for (img, sub) in imgs.iter().zip(CAMERA_DIRS) {
            write(
                &dir.join(format!("camera/{sub}/{frames:05}.jpg")),
                &encode_jpeg(img, JPEG_QUALITY)?,
            )?;
        }
        frames += 1;
        world.step(&out.control);
        if let Some(r) = mon.update(&world) {
            break r;
        }
    };
    let (rc, _) = mon.finish(&world);
    let ends_waiting = end == EndReason::FrameLimit && world.ego.speed < WAITING_SPEED;
    let mut meta = json!({
        "scenario": sc.kind.name(),
        "town": sc.town,
        "route": spec.id,
        "seed": spec.seed,
        "weather": sc.weather,
        "frames": frames,
        "width": width,
        "height": height,
        "fps": 10,
        "route_length_m": r3(route.length()),
        "expert_route_completion": r3(rc),
        "end_reason": end,
        "ends_waiting": ends_waiting,
        "generator": "bkd-sim (synthetic stand-in for CARLA 0.9.15 + Think2Drive)",
    });
    if sc.world.visuals.varied()
        && let Some(m) = meta.as_object_mut()
    {
        m.insert("visuals".into(), json!(spec.visuals.name()));
        m.insert(
            "weather_preset".into(),
            json!(WeatherPreset::of(sc.weather).name),
        );
    }
    let text =
        serde_json::to_vec_pretty(&meta).map_err(|e| SimError::json(dir.join("meta.json"), e))?;
    write(&dir.join("meta.json"), &text)?;
    let replaced = fin.exists();
    if replaced {
        std::fs::remove_dir_all(&fin).map_err(|e| SimError::io(&fin, e))?;
    }
    std::fs::rename(&dir, &fin).map_err(|e| SimError::io(&fin, e))?;
    Ok(ClipInfo {
        name,
        frames,
        route_completion: rc,
        end_reason: end,
        replaced,
        ends_waiting,
    })
}

/// Records `cfg.clips` clips in parallel (rayon) in the plain look;
/// `progress` is called once per finished clip with (done, total, info).
/// Results are in clip order.
pub fn generate(
    cfg: &GenConfig,
    progress: &(dyn Fn(usize, usize, &ClipInfo) + Sync),
) -> Result<Vec<ClipInfo>, SimError> {
    generate_with(cfg, VisualsMode::Plain, progress)
}

/// [`generate`] in the look `visuals` (clip `k` is
/// `clip_spec(k, seed).with_visuals(visuals)`).
pub fn generate_with(
    cfg: &GenConfig,
    visuals: VisualsMode,
    progress: &(dyn Fn(usize, usize, &ClipInfo) + Sync),
) -> Result<Vec<ClipInfo>, SimError> {
    std::fs::create_dir_all(&cfg.out).map_err(|e| SimError::io(&cfg.out, e))?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let res: Vec<Result<ClipInfo, SimError>> = (0..cfg.clips)
        .into_par_iter()
        .map(|k| {
            let info = write_clip(
                &clip_spec(k, cfg.seed).with_visuals(visuals),
                &cfg.out,
                cfg.width,
                cfg.height,
                cfg.max_frames,
            )?;
            let n = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
            progress(n, cfg.clips, &info);
            Ok(info)
        })
        .collect();
    res.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read_anno(dir: &Path, i: usize) -> Value {
        let f = std::fs::File::open(dir.join(format!("anno/{i:05}.json.gz"))).unwrap();
        serde_json::from_reader(flate2::read::GzDecoder::new(f)).unwrap()
    }

    /// A clip cut off while the expert waits at a T-junction merge says so;
    /// one cut off while it drives, and one that reaches its goal, do not.
    #[test]
    fn a_clip_cut_off_during_a_wait_is_flagged() {
        let root = tempfile::tempdir().unwrap();
        // clip 23 of seed 0 (type 23 mod 16 = 7): the expert stops for the
        // main road's traffic and is still waiting at frame 250
        let spec = clip_spec(23, 0);
        assert_eq!(spec.kind, ScenarioKind::TJunctionMerge);
        let waiting = write_clip(&spec, root.path(), 48, 27, Some(250)).unwrap();
        assert_eq!(waiting.end_reason, EndReason::FrameLimit);
        assert!(waiting.ends_waiting, "{waiting:?}");
        let meta: serde_json::Value = serde_json::from_slice(
            &std::fs::read(root.path().join(&waiting.name).join("meta.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(meta["ends_waiting"], json!(true));
        let driving = write_clip(&spec, root.path(), 48, 27, Some(60)).unwrap();
        assert_eq!(driving.end_reason, EndReason::FrameLimit);
        assert!(!driving.ends_waiting, "{driving:?}");
        let other = clip_spec(8, 0);
        let done = write_clip(&other, root.path(), 48, 27, None).unwrap();
        assert_eq!(done.end_reason, EndReason::Completed);
        assert!(!done.ends_waiting, "{done:?}");
    }

    #[test]
    fn control_timing_props_and_replacing_an_older_clip() {
        let root = tempfile::tempdir().unwrap();
        let spec = RouteSpec {
            id: 8,
            kind: ScenarioKind::ConstructionObstacle,
            seed: 5,
            visuals: VisualsMode::Plain,
        };
        let info = write_clip(&spec, root.path(), 48, 27, Some(3)).unwrap();
        assert!(!info.replaced);
        let dir = root.path().join(&info.name);
        // anno i holds the control applied between frames i−1 and i
        let sc = Scenario::build(spec.kind, spec.seed).unwrap();
        let mut ex = Expert::default();
        let c0 = ex.act(&sc.world, &sc.route).control;
        let a0 = read_anno(&dir, 0);
        let a1 = read_anno(&dir, 1);
        for k in ["throttle", "steer", "brake"] {
            assert_eq!(a0[k].as_f64(), Some(0.0), "frame 0 {k}");
        }
        assert_eq!(
            a1["throttle"].as_f64(),
            Some(r3(c0.throttle.clamp(0.0, 1.0)))
        );
        assert_eq!(a1["brake"].as_f64(), Some(r3(c0.brake.clamp(0.0, 1.0))));
        assert_eq!(a1["steer"].as_f64(), Some(r3(c0.steer.clamp(-1.0, 1.0))));
        // IMU at rest on frame 0: gravity only; rad/s
        assert_eq!(a0["acceleration"], json!([0.0, 0.0, 9.81]));
        // the work zone: traffic_sign boxes with static.prop.* ids and extents
        let boxes = a0["bounding_boxes"].as_array().unwrap();
        let props: Vec<&Value> = boxes
            .iter()
            .filter(|b| b["class"] == "traffic_sign")
            .collect();
        assert!(props.len() >= 6, "{}", props.len());
        assert!(props.iter().all(|b| {
            b["type_id"].as_str().unwrap().starts_with("static.prop.")
                && b["extent"][0].as_f64().unwrap() > 0.0
                && b.get("center").is_some()
        }));
        assert!(
            props
                .iter()
                .any(|b| b["type_id"] == "static.prop.constructioncone")
        );
        // a later frame left behind by an older, longer recording
        let stale = dir.join("anno/00099.json.gz");
        std::fs::write(&stale, b"old").unwrap();
        let again = write_clip(&spec, root.path(), 48, 27, Some(2)).unwrap();
        assert!(again.replaced && again.name == info.name);
        assert!(!stale.exists());
        assert!(!dir.join("anno/00002.json.gz").exists());
        assert!(dir.join("anno/00001.json.gz").exists());
        let names: Vec<_> = std::fs::read_dir(root.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "no partial folder left: {names:?}");
    }
}

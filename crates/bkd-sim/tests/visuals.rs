//! The varied look (`bkd_sim::visuals`): deterministic per seed, one world
//! for the clip writer's cameras and the closed loop's, actor sizes that
//! are the same in the physics, the annotation and the images, and an
//! expert that still drives every route.

use bkd_sim::SimError;
use bkd_sim::agents::Control;
use bkd_sim::clip::{GenConfig, clip_spec, generate_with, write_clip};
use bkd_sim::eval::{
    EVAL_DT, EvalConfig, ExpertPolicy, Policy, RouteInfo, RunRecord, SensorFrame, run_route,
};
use bkd_sim::expert::Expert;
use bkd_sim::metrics::{Criteria, RouteMonitor, RouteResult};
use bkd_sim::scenario::{RouteSpec, Scenario, ScenarioKind, route_set};
use bkd_sim::sensors::{Cameras, JPEG_QUALITY, encode_jpeg};
use bkd_sim::visuals::{VisualsMode, WeatherPreset};
use bkd_sim::world::World;
use std::path::Path;

fn tree(root: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, root, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = vec![];
    walk(root, root, &mut out);
    out.sort();
    out
}

fn read_anno(dir: &Path, i: usize) -> serde_json::Value {
    let f = std::fs::File::open(dir.join(format!("anno/{i:05}.json.gz"))).unwrap();
    serde_json::from_reader(flate2::read::GzDecoder::new(f)).unwrap()
}

#[test]
fn varied_clips_are_deterministic_and_not_plain() {
    let gen_in = |mode: VisualsMode| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = GenConfig {
            out: dir.path().to_path_buf(),
            clips: 3,
            seed: 4,
            width: 64,
            height: 36,
            max_frames: Some(12),
        };
        generate_with(&cfg, mode, &|_, _, _| {}).unwrap();
        (tree(dir.path()), dir)
    };
    let (a, _da) = gen_in(VisualsMode::Varied);
    let (b, _db) = gen_in(VisualsMode::Varied);
    let (p, _dp) = gen_in(VisualsMode::Plain);
    assert!(a == b, "varied: same seed, other bytes");
    let images = |t: &[(String, Vec<u8>)]| -> Vec<Vec<u8>> {
        (t.iter().filter(|(n, _)| n.ends_with(".jpg")))
            .map(|(_, b)| b.clone())
            .collect()
    };
    let (ia, ip) = (images(&a), images(&p));
    assert_eq!(ia.len(), ip.len());
    assert!(
        ia.iter().zip(&ip).all(|(x, y)| x != y),
        "every varied frame differs from plain"
    );
}

/// The images a closed loop's policy gets at its first frame.
struct FirstFrame(ExpertPolicy, Option<[image::RgbImage; 3]>);

impl Policy for FirstFrame {
    fn name(&self) -> String {
        "first-frame".into()
    }
    fn reset(&mut self, info: &RouteInfo) -> Result<(), SimError> {
        self.0.reset(info)
    }
    fn act(&mut self, frame: &SensorFrame, _world: &World) -> Result<Control, SimError> {
        self.1 = Some(frame.images.clone());
        Err(SimError::Policy("one frame is enough".into()))
    }
}

/// The clip's frame-0 JPEGs and the closed loop's frame-0 images, encoded
/// alike, for `spec`.
fn clip_and_loop_frame0(spec: &RouteSpec) -> (Vec<Vec<u8>>, Vec<Vec<u8>>) {
    let root = tempfile::tempdir().unwrap();
    let info = write_clip(spec, root.path(), 96, 54, Some(1)).unwrap();
    let dir = root.path().join(&info.name);
    let clip: Vec<Vec<u8>> = ["rgb_front_left", "rgb_front", "rgb_front_right"]
        .iter()
        .map(|c| std::fs::read(dir.join(format!("camera/{c}/00000.jpg"))).unwrap())
        .collect();
    let cfg = EvalConfig {
        out: root.path().join("eval"),
        width: 96,
        height: 54,
        criteria: Criteria::default(),
        topdown: false,
        record: RunRecord::plain("first-frame", 0, 1, 1, 96, 54),
        restart: false,
    };
    let mut pol = FirstFrame(ExpertPolicy::default(), None);
    let _ = run_route(spec, &mut pol, &cfg);
    let looped = (pol.1.unwrap().iter())
        .map(|i| encode_jpeg(i, JPEG_QUALITY).unwrap())
        .collect();
    (clip, looped)
}

#[test]
fn clip_cameras_show_the_world_the_scenario_builds() {
    // what the clip writer draws is the scenario's world through `Cameras`,
    // the renderer the closed loop's policies get their frames from
    for k in [0, 5, 7, 12] {
        let spec = clip_spec(k, 3).with_visuals(VisualsMode::Varied);
        let root = tempfile::tempdir().unwrap();
        let info = write_clip(&spec, root.path(), 96, 54, Some(1)).unwrap();
        let front = std::fs::read(
            root.path()
                .join(&info.name)
                .join("camera/rgb_front/00000.jpg"),
        )
        .unwrap();
        let sc = Scenario::for_route(&spec).unwrap();
        let imgs = Cameras::new(96, 54).render(&sc.world);
        assert_eq!(
            encode_jpeg(&imgs[1], JPEG_QUALITY).unwrap(),
            front,
            "clip {k}"
        );
        let plain = Scenario::for_route(&spec.with_visuals(VisualsMode::Plain)).unwrap();
        let p = Cameras::new(96, 54).render(&plain.world);
        assert_ne!(
            p[1].as_raw(),
            imgs[1].as_raw(),
            "clip {k}: varied looks plain"
        );
    }
}

#[test]
fn plain_clip_and_closed_loop_show_the_same_world() {
    let spec = clip_spec(2, 9);
    let (clip, looped) = clip_and_loop_frame0(&spec);
    assert_eq!(clip, looped);
}

/// The closed loop builds its world with `Scenario::for_route(spec)`, so
/// it takes the route's look: a varied clip's first frame is the varied
/// closed loop's.
#[test]
fn varied_clip_and_closed_loop_show_the_same_world() {
    let spec = clip_spec(2, 9).with_visuals(VisualsMode::Varied);
    let (clip, looped) = clip_and_loop_frame0(&spec);
    assert_eq!(clip, looped);
}

#[test]
fn sizes_agree_in_physics_annotation_and_images() {
    let root = tempfile::tempdir().unwrap();
    // ParkingCrossingPedestrian: parked cars and walkers; LaneFollowing: cars
    for kind in [
        ScenarioKind::ParkingCrossingPedestrian,
        ScenarioKind::LaneFollowing,
    ] {
        let k = ScenarioKind::ALL.iter().position(|&x| x == kind).unwrap();
        let spec = clip_spec(k, 6).with_visuals(VisualsMode::Varied);
        let sc = Scenario::for_route(&spec).unwrap();
        let info = write_clip(&spec, root.path(), 48, 27, Some(1)).unwrap();
        let anno = read_anno(&root.path().join(&info.name), 0);
        let p = WeatherPreset::of(sc.weather);
        assert_eq!(anno["weather"]["name"], p.name);
        assert_eq!(anno["weather"]["precipitation"], p.precipitation);
        let boxes = anno["bounding_boxes"].as_array().unwrap();
        let ext = |id: u32| -> Vec<f64> {
            let b = boxes.iter().find(|b| b["id"] == id).unwrap();
            (0..3).map(|i| b["extent"][i].as_f64().unwrap()).collect()
        };
        let r4 = |v: f64| (v * 1e4).round() / 1e4;
        let w = &sc.world;
        let mut lengths = vec![];
        for v in &w.vehicles {
            if w.vehicle_pose(v).0.dist(w.ego.pos) <= 100.0 {
                assert_eq!(ext(v.id), v.half.to_vec(), "vehicle {}", v.id);
                lengths.push(v.half[0]);
            }
        }
        for pk in &w.parked {
            if pk.obb.c.dist(w.ego.pos) <= 100.0 {
                assert_eq!(ext(pk.id), vec![pk.obb.half[0], pk.obb.half[1], pk.half_z]);
                lengths.push(pk.obb.half[0]);
            }
        }
        assert!(
            lengths.iter().any(|&l| l != lengths[0]),
            "{kind:?}: one size"
        );
        let scene = w.render_scene(false);
        for wk in &w.walkers {
            let look = wk.look.expect("a varied walker has a look");
            if wk.pos().dist(w.ego.pos) <= 100.0 {
                assert_eq!(ext(wk.id), look.half.map(r4).to_vec());
            }
            assert_eq!(wk.obb().half, [look.half[0], look.half[1]]);
            // its drawn boxes: the body's footprint and the full height
            let body = (scene.boxes.iter())
                .find(|b| {
                    (b.center[0] - wk.pos().x as f32).abs() < 1e-4
                        && (b.center[1] - wk.pos().y as f32).abs() < 1e-4
                        && b.half_extent[0] == look.half[0] as f32
                })
                .expect("walker body drawn at its size");
            assert_eq!(body.half_extent[1], look.half[1] as f32);
        }
    }
}

/// The expert on `spec` in the route's own look, scored as the closed loop
/// scores it (20 Hz, Bench2Drive's rules).
pub fn drive_expert(spec: &RouteSpec) -> RouteResult {
    let sc = Scenario::for_route(spec).unwrap();
    let mut world = sc.world.clone();
    world.dt = EVAL_DT;
    let mut ex = Expert::default();
    let mut mon = RouteMonitor::new(&sc.route, sc.zone, Criteria::default(), world.ego.pos);
    let end = loop {
        let c = ex.act(&world, &sc.route).control;
        world.step(&c);
        if let Some(r) = mon.update(&world) {
            break r;
        }
    };
    let (rc, pen) = mon.finish(&world);
    let name = spec.kind.name();
    let len = sc.route.length();
    RouteResult::new(
        spec.id,
        name,
        spec.seed,
        len,
        rc,
        pen,
        end,
        &mon,
        world.frame,
    )
}

#[test]
fn the_expert_drives_every_varied_route() {
    use rayon::prelude::*;
    let routes: Vec<RouteSpec> = (route_set(1, 0).into_iter())
        .map(|r| r.with_visuals(VisualsMode::Varied))
        .collect();
    let res: Vec<RouteResult> = routes.par_iter().map(drive_expert).collect();
    let ds = res.iter().map(|r| r.score).sum::<f64>() / res.len() as f64;
    let low: Vec<String> = (res.iter().filter(|r| r.score < 100.0))
        .map(|r| format!("{} {} {:.1} {:?}", r.id, r.scenario, r.score, r.events))
        .collect();
    assert!(
        ds >= 98.0,
        "expert DS {ds:.2} on the varied routes: {low:?}"
    );
}

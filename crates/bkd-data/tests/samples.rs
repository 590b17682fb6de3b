//! End-to-end tests on fixture clips written in the Bench2Drive layout:
//! the index, sample fields, NaN theta, every corrupt-input class, loader
//! determinism.

use std::path::Path;
use std::sync::Arc;

use bkd_buckets::facts::{JunctionState, LightState};
use bkd_data::fixtures::{ClipSpec, ego_pose, expert_array, write_clip};
use bkd_data::geometry::EgoFrame;
use bkd_data::{DataConfig, Dataset, Loader, LoaderConfig, SkipReason};

fn small_cfg() -> DataConfig {
    let mut c = DataConfig::default();
    c.image.height = 32;
    c.image.width = 90;
    c.bev.size = 40;
    c
}

#[test]
fn index_of_46_frames_gives_20_samples() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ClipSpec {
        frames: 46,
        images: false,
        expert: false,
        ..Default::default()
    };
    write_clip(dir.path(), "A_Town01_Route1_Weather1", &spec).unwrap();
    // Too short: 26 frames give none.
    write_clip(
        dir.path(),
        "B_short",
        &ClipSpec {
            frames: 26,
            ..spec.clone()
        },
    )
    .unwrap();
    std::fs::create_dir_all(
        dir.path()
            .join("A_Town01_Route1_Weather1/camera/rgb_front_left"),
    )
    .unwrap();
    std::fs::create_dir_all(dir.path().join("A_Town01_Route1_Weather1/camera/rgb_front")).unwrap();
    std::fs::create_dir_all(
        dir.path()
            .join("A_Town01_Route1_Weather1/camera/rgb_front_right"),
    )
    .unwrap();
    let ds = Dataset::open(dir.path(), small_cfg()).unwrap();
    assert_eq!(ds.len(), 20);
    assert_eq!(ds.clips.len(), 1);
    assert_eq!(ds.index_report.count(SkipReason::ClipTooShort), 1);
    assert_eq!(ds.id(19).unwrap().frame, 19);
    // Strict: the short clip is an error naming it.
    let mut strict = small_cfg();
    strict.strict = true;
    let e = Dataset::open(dir.path(), strict).unwrap_err();
    assert!(e.to_string().contains("B_short"), "{e}");
}

#[test]
fn sample_fields_match_the_reference_rules() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ClipSpec {
        frames: 28,
        ..Default::default()
    };
    write_clip(dir.path(), "clip", &spec).unwrap();
    let ds = Dataset::open(dir.path(), small_cfg()).unwrap();
    assert_eq!(ds.len(), 2);
    let s = ds.get(1).unwrap();
    assert_eq!(s.id.frame, 1);
    // Waypoints: frames 6, 11, 16, 21 in frame 1's ego frame.
    let (x, y, yaw) = ego_pose(1);
    let ego = EgoFrame::new(x, y, yaw + std::f64::consts::FRAC_PI_2);
    for (j, off) in [5, 10, 15, 20].iter().enumerate() {
        let (fx, fy, _) = ego_pose(1 + off);
        let want = ego.to_ego([fx, fy]);
        assert!((s.waypoints[j][0] as f64 - want[0]).abs() < 1e-4);
        assert!((s.waypoints[j][1] as f64 - want[1]).abs() < 1e-4);
    }
    // 0.5 m/frame forward, curving left (negative y).
    assert!((s.waypoints[0][0] - 2.5).abs() < 0.01, "{:?}", s.waypoints);
    assert!(s.waypoints[3][1] < 0.0);
    // Target 40 m straight ahead, command LANEFOLLOW (4 → index 3).
    assert!((s.target_point[0] - 40.0).abs() < 1e-3 && s.target_point[1].abs() < 1e-3);
    assert_eq!(s.state[0], 5.0 / 12.0);
    assert_eq!(s.state[1..3], s.target_point);
    assert_eq!(s.state[3..], [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
    // Expert labels from the npz (action t % 39) at the current and futures.
    assert!(s.has_expert);
    assert_eq!(s.action_index, 1);
    assert_eq!(s.future_action_index, [6, 11, 16, 21]);
    assert_eq!(s.expert_value, 0.1);
    assert_eq!(s.expert_features, expert_array(1)[..1536].to_vec());
    assert_eq!(s.future_features[1536..3072], expert_array(11)[..1536]);
    // Obstacles: the car 12.1 m ahead (6 m/s along the ego's heading), the
    // parked car (centre, 3.5 m right), the walker crossing toward the left
    // at 1.2 m/s (finite difference ×10 Hz).
    assert_eq!(s.obstacles.len(), 3);
    let car = s
        .obstacles
        .iter()
        .find(|o| (o.pos[0] - 12.1).abs() < 1e-3)
        .unwrap();
    assert!((car.vel[0] - 6.0).abs() < 1e-3 && car.vel[1].abs() < 1e-3);
    let parked = s
        .obstacles
        .iter()
        .find(|o| (o.pos[1] - 3.5).abs() < 1e-3)
        .unwrap();
    assert!((parked.pos[0] - 8.0).abs() < 1e-3);
    let w = s.obstacles.iter().find(|o| o.class == 1).unwrap();
    let wp = ego.to_ego([115.0, 54.0 - 0.12]);
    assert!((w.pos[0] as f64 - wp[0]).abs() < 1e-3 && (w.pos[1] as f64 - wp[1]).abs() < 1e-3);
    assert!(
        w.vel[0].abs() < 1e-2 && (w.vel[1] + 1.2).abs() < 1e-2,
        "{:?}",
        w.vel
    );
    // Nearest first.
    assert!(
        s.obstacles
            .windows(2)
            .all(|p| p[0].pos[0].hypot(p[0].pos[1]) <= p[1].pos[0].hypot(p[1].pos[1]))
    );
    // Scene facts.
    let f = &s.facts;
    assert_eq!(f.vehicles.len(), 2);
    assert_eq!(f.walkers.len(), 1);
    assert_eq!(f.traffic_light, Some(LightState::Green)); // frame 1: numeric 2
    assert!(!f.stop_sign);
    assert_eq!(f.junction, Some(JunctionState::Approaching));
    assert_eq!((f.command_near, f.next_command), (4, 4));
    assert!((f.target_distance - 40.0).abs() < 1e-3);
    assert_eq!(f.speed, 5.0);
    assert_eq!(
        ds.get(0).unwrap().facts.traffic_light,
        Some(LightState::Red)
    );
    // Frame 0: no previous frame → walker velocity zero.
    let s0 = ds.get(0).unwrap();
    assert_eq!(
        s0.obstacles.iter().find(|o| o.class == 1).unwrap().vel,
        [0.0, 0.0]
    );
    // Image and BEV sizes.
    assert_eq!(s.image.len(), 3 * 32 * 90);
    assert_eq!(s.bev.len(), 6 * 40 * 40);
    assert!(s.bev[2 * 1600..3 * 1600].iter().sum::<f32>() > 0.0);
}

#[test]
fn nan_theta_null_speed_and_no_expert() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ClipSpec {
        frames: 27,
        nan_theta: vec![0],
        null_speed: vec![0],
        expert: false,
        ..Default::default()
    };
    write_clip(dir.path(), "clip", &spec).unwrap();
    let ds = Dataset::open(dir.path(), small_cfg()).unwrap();
    let s = ds.get(0).unwrap();
    // theta NaN → 0 → ψ = −π/2: the ego is taken to face world −y.
    let ego = EgoFrame::new(100.0, 50.0, 0.0);
    let (fx, fy, _) = ego_pose(5);
    let want = ego.to_ego([fx, fy]);
    assert!((s.waypoints[0][0] as f64 - want[0]).abs() < 1e-4);
    assert!((s.waypoints[0][1] as f64 - want[1]).abs() < 1e-4);
    assert_eq!(s.speed, 0.0);
    assert!(!s.has_expert);
    // Action from the nearest table entry of (0.5, 0.0, 0.0): throttle 0.3 / 0.7
    // are equally near; the lower index (throttle 0.7, steer 0 = 5) wins.
    assert_eq!(
        s.action_index,
        bkd_tcp::actions::nearest_action(0.5, 0.0, 0.0, false) as i64
    );
    assert!(s.expert_features.iter().all(|&v| v == 0.0));
}

fn corrupt_one(name: &str, f: impl Fn(&Path)) -> (Dataset, usize) {
    let dir = tempfile::tempdir().unwrap().keep();
    let clip = write_clip(
        &dir,
        "clip",
        &ClipSpec {
            frames: 30,
            ..Default::default()
        },
    )
    .unwrap();
    f(&clip);
    let ds = Dataset::open(&dir, small_cfg()).unwrap_or_else(|e| panic!("{name}: {e}"));
    let n = ds.len();
    (ds, n)
}

fn skips_of(ds: &Dataset) -> bkd_data::SkipReport {
    let loader = Loader::new(
        Arc::new(ds.clone()),
        LoaderConfig {
            batch_size: 2,
            shuffle: false,
            ..Default::default()
        },
    )
    .unwrap();
    let mut it = loader.epoch(0);
    let mut n = 0;
    for b in it.by_ref() {
        n += b.unwrap().len();
    }
    let r = it.report().clone();
    assert_eq!(r.ok, n);
    r
}

#[test]
fn every_corrupt_input_is_skipped_with_its_reason() {
    // Samples of a 30-frame clip: frames 0..4 (L = 29, i < 4). Frame 3's
    // images and expert file belong to sample 3 only; its annotation is also
    // sample 2's decision frame (the decision made at i is recorded at
    // i + 1), so annotation cases corrupt frame 4: only sample 3 reads it
    // (as its decision frame), and no sample's past or waypoint.
    type Corrupt = Box<dyn Fn(&Path)>;
    let cases: Vec<(&str, SkipReason, Corrupt)> = vec![
        (
            "truncated gzip",
            SkipReason::AnnoTruncated,
            Box::new(|c: &Path| {
                let p = c.join("anno/00004.json.gz");
                let b = std::fs::read(&p).unwrap();
                std::fs::write(&p, &b[..b.len() / 2]).unwrap();
            }),
        ),
        (
            "not gzip",
            SkipReason::AnnoNotGzip,
            Box::new(|c: &Path| {
                std::fs::write(c.join("anno/00004.json.gz"), b"{\"x\": 1}").unwrap()
            }),
        ),
        (
            "bad json",
            SkipReason::AnnoBadJson,
            Box::new(|c: &Path| {
                let gz = bkd_data::fixtures::gzip(b"{\"x\": 1, \"y\": ").unwrap();
                std::fs::write(c.join("anno/00004.json.gz"), gz).unwrap()
            }),
        ),
        (
            "missing field",
            SkipReason::AnnoBadJson,
            Box::new(|c: &Path| {
                let gz =
                    bkd_data::fixtures::gzip(b"{\"x\": 1, \"y\": 2, \"next_command\": 4}").unwrap();
                std::fs::write(c.join("anno/00004.json.gz"), gz).unwrap()
            }),
        ),
        (
            "missing jpeg",
            SkipReason::ImageMissing,
            Box::new(|c: &Path| {
                std::fs::remove_file(c.join("camera/rgb_front/00003.jpg")).unwrap()
            }),
        ),
        (
            "corrupt jpeg",
            SkipReason::ImageCorrupt,
            Box::new(|c: &Path| {
                let p = c.join("camera/rgb_front_right/00003.jpg");
                let b = std::fs::read(&p).unwrap();
                std::fs::write(&p, &b[..b.len() / 3]).unwrap();
            }),
        ),
        (
            "garbage jpeg",
            SkipReason::ImageCorrupt,
            Box::new(|c: &Path| {
                std::fs::write(c.join("camera/rgb_front_left/00003.jpg"), b"not a jpeg").unwrap()
            }),
        ),
        (
            "corrupt npz",
            SkipReason::ExpertCorrupt,
            Box::new(|c: &Path| {
                std::fs::write(c.join("expert_assessment/00003.npz"), b"PK\x03\x04junk").unwrap()
            }),
        ),
        (
            "bad command",
            SkipReason::BadCommand,
            Box::new(|c: &Path| {
                let js = bkd_data::fixtures::frame_json(&ClipSpec::default(), 3)
                    .replace("\"next_command\":4", "\"next_command\":9");
                std::fs::write(
                    c.join("anno/00003.json.gz"),
                    bkd_data::fixtures::gzip(js.as_bytes()).unwrap(),
                )
                .unwrap()
            }),
        ),
    ];
    for (name, reason, f) in cases {
        let (ds, n) = corrupt_one(name, f);
        assert_eq!(n, 4, "{name}");
        let r = skips_of(&ds);
        assert_eq!(r.count(reason), 1, "{name}: {r}");
        assert_eq!(r.skipped(), 1, "{name}: {r}");
        assert_eq!(r.ok, 3, "{name}");
        let ex = &r.examples[&reason][0];
        let frame = if name.contains("gzip") || name.contains("json") || name.contains("field") {
            "00004"
        } else {
            "00003"
        };
        assert!(ex.0.to_string_lossy().contains(frame), "{name}: {ex:?}");
        // Strict: an error naming the file.
        let mut strict = ds.clone();
        strict.cfg.strict = true;
        let e = strict.get(3).unwrap_err();
        assert_eq!(e.skip_reason(), Some(reason), "{name}");
        assert!(e.to_string().contains(frame), "{name}: {e}");
        let loader = Loader::new(
            Arc::new(strict),
            LoaderConfig {
                batch_size: 4,
                shuffle: false,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(
            loader.epoch(0).any(|b| b.is_err()),
            "{name}: strict loader errs"
        );
        // The index check finds the same.
        let rc = ds.check_all().unwrap();
        if reason != SkipReason::ImageCorrupt || name == "garbage jpeg" {
            assert_eq!(rc.count(reason), 1, "{name} (check): {rc}");
        }
    }
    // A future frame missing: frame 22 is the +20 waypoint of sample 2 and
    // the +20 decision frame (22 = 1 + 20 + 1) of sample 1.
    let (ds, _) = corrupt_one("gap", |c| {
        std::fs::remove_file(c.join("anno/00022.json.gz")).unwrap()
    });
    let r = skips_of(&ds);
    assert_eq!(r.count(SkipReason::AnnoMissing), 2, "{r}");
    // A missing camera folder: the clip is skipped at indexing.
    let dir = tempfile::tempdir().unwrap();
    let c = write_clip(
        dir.path(),
        "nocam",
        &ClipSpec {
            frames: 27,
            ..Default::default()
        },
    )
    .unwrap();
    write_clip(
        dir.path(),
        "ok",
        &ClipSpec {
            frames: 27,
            ..Default::default()
        },
    )
    .unwrap();
    std::fs::remove_dir_all(c.join("camera/rgb_front_left")).unwrap();
    let ds = Dataset::open(dir.path(), small_cfg()).unwrap();
    assert_eq!(ds.len(), 1);
    assert_eq!(ds.index_report.count(SkipReason::CameraMissing), 1);
    let mut front = small_cfg();
    front.image.front_only = true;
    assert_eq!(Dataset::open(dir.path(), front).unwrap().len(), 2);
}

#[test]
fn loader_is_deterministic_and_reshuffles_per_epoch() {
    let dir = tempfile::tempdir().unwrap();
    for k in 0..2 {
        write_clip(
            dir.path(),
            &format!("c{k}"),
            &ClipSpec {
                frames: 32,
                seed: k,
                expert: false,
                ..Default::default()
            },
        )
        .unwrap();
    }
    let ds = Arc::new(Dataset::open(dir.path(), small_cfg()).unwrap());
    assert_eq!(ds.len(), 12);
    let ids = |workers: usize, epoch: u64, seed: u64, drop_last: bool| {
        let l = Loader::new(
            Arc::clone(&ds),
            LoaderConfig {
                batch_size: 5,
                workers,
                prefetch: 3,
                seed,
                drop_last,
                ..Default::default()
            },
        )
        .unwrap();
        let mut out = Vec::new();
        let mut sizes = Vec::new();
        for b in l.epoch(epoch) {
            let b = b.unwrap();
            assert_eq!(b.image.size(), [b.len() as i64, 3, 32, 90]);
            assert_eq!(b.obstacle_pos.size(), [b.len() as i64, 32, 2]);
            assert_eq!(b.bev.size(), [b.len() as i64, 6, 40, 40]);
            assert_eq!(b.action_index.kind(), tch::Kind::Int64);
            sizes.push(b.len());
            out.extend(b.ids.iter().map(|i| (i.clip.clone(), i.frame)));
        }
        (out, sizes)
    };
    let (a, sa) = ids(1, 0, 7, false);
    let (b, _) = ids(3, 0, 7, false);
    assert_eq!(a, b, "same seed and epoch, any worker count");
    assert_eq!(sa, vec![5, 5, 2]);
    let (c, _) = ids(2, 1, 7, false);
    assert_ne!(a, c, "epoch reshuffles");
    let mut sorted = c.clone();
    sorted.sort();
    let mut all = a.clone();
    all.sort();
    assert_eq!(sorted, all, "a permutation");
    let (_, sd) = ids(2, 0, 7, true);
    assert_eq!(sd, vec![5, 5]);
    // Mask and padding.
    let l = Loader::new(
        Arc::clone(&ds),
        LoaderConfig {
            batch_size: 2,
            shuffle: false,
            ..Default::default()
        },
    )
    .unwrap();
    let b = l.epoch(0).next().unwrap().unwrap();
    let m: Vec<f32> = Vec::try_from(b.obstacle_mask.get(0)).unwrap();
    assert_eq!(m.iter().sum::<f32>(), 3.0);
    assert_eq!(m[..3], [1.0, 1.0, 1.0]);
}

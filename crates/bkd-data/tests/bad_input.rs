//! Bad input that used to pass silently (issue: "nothing silently wrong"):
//! every case ends in a clear error naming the file and field, or a
//! counted, named skip; `strict` fails naming file and field.

use std::path::Path;

use bkd_data::fixtures::{ClipSpec, write_clip};
use bkd_data::{BevConfig, DataConfig, Dataset, Error, ImageConfig, SkipReason};
use serde_json::{Value, json};

fn cfg(strict: bool) -> DataConfig {
    DataConfig {
        image: ImageConfig {
            height: 32,
            width: 90,
            ..Default::default()
        },
        bev: BevConfig {
            size: 40,
            ..Default::default()
        },
        strict,
        ..Default::default()
    }
}

fn edit(clip: &Path, t: usize, f: impl Fn(&mut Value)) {
    let p = clip.join(format!("anno/{t:05}.json.gz"));
    let mut v: Value = serde_json::from_slice(&bkd_data::anno::read_gz(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(
        &p,
        bkd_data::fixtures::gzip(v.to_string().as_bytes()).unwrap(),
    )
    .unwrap();
}

/// Frame 0 (sample 0's own frame) edited by `f`: the lenient index skips
/// sample 0 with `reason` (and sample 1 too when the field is one other
/// samples read: frame 0 is sample 1's previous frame), and strict names
/// `field`.
fn expect(name: &str, reason: SkipReason, field: &str, f: impl Fn(&mut Value)) {
    let shared = ["x", "y", "throttle", "steer", "brake", "bounding_boxes"].contains(&field);
    expect_n(name, reason, field, if shared { 2 } else { 1 }, f)
}

fn expect_n(name: &str, reason: SkipReason, field: &str, skipped: usize, f: impl Fn(&mut Value)) {
    let dir = tempfile::tempdir().unwrap();
    let clip = write_clip(
        dir.path(),
        "clip",
        &ClipSpec {
            frames: 28,
            ..Default::default()
        },
    )
    .unwrap();
    edit(&clip, 0, f);
    let ds = Dataset::open(dir.path(), cfg(false)).unwrap();
    assert_eq!(ds.len(), 2);
    let r = ds.check_all().unwrap();
    assert_eq!(
        (r.ok, r.count(reason), r.skipped()),
        (2 - skipped, skipped, skipped),
        "{name}: {r}"
    );
    // Building (not only checking) skips it the same way.
    let e = ds.get(0).unwrap_err();
    assert_eq!(e.skip_reason(), Some(reason), "{name}: {e}");
    let strict = Dataset::open(dir.path(), cfg(true)).unwrap();
    let e = strict.check_all().unwrap_err();
    match &e {
        Error::Invalid {
            path, field: got, ..
        } => {
            assert!(path.ends_with("anno/00000.json.gz"), "{name}: {e}");
            assert_eq!(got, field, "{name}: {e}");
        }
        other => panic!("{name}: {other}"),
    }
}

#[test]
fn values_that_used_to_pass_silently() {
    use SkipReason::{AnnoBadJson, BadValue};
    expect("speed as text", AnnoBadJson, "speed", |v| {
        v["speed"] = json!("fast")
    });
    expect("no bounding_boxes", AnnoBadJson, "bounding_boxes", |v| {
        v.as_object_mut().unwrap().remove("bounding_boxes");
    });
    expect("missing speed", AnnoBadJson, "speed", |v| {
        v.as_object_mut().unwrap().remove("speed");
    });
    expect("x 1e300", BadValue, "x", |v| v["x"] = json!(1e300));
    expect("target 1e300", BadValue, "x_target", |v| {
        v["x_target"] = json!(-1e300)
    });
    expect("speed 1e39", BadValue, "speed", |v| {
        v["speed"] = json!(1e39)
    });
    expect("throttle 3", BadValue, "throttle", |v| {
        v["throttle"] = json!(3.0)
    });
    expect(
        "vehicle speed 1e39",
        BadValue,
        "bounding_boxes[1].speed",
        |v| v["bounding_boxes"][1]["speed"] = json!(1e39),
    );
    expect(
        "NaN obstacle centre",
        BadValue,
        "bounding_boxes[1].center",
        |v| {
            v["bounding_boxes"][1]["center"] = json!([null, null, 0.0]);
            v["bounding_boxes"][1]["location"] = json!([null, 1.0, 0.0]);
        },
    );
    expect("huge extent", BadValue, "bounding_boxes[2].extent", |v| {
        v["bounding_boxes"][2]["extent"] = json!([1e9, 1.0, 1.0])
    });
    expect(
        "null inside a list of numbers is typed",
        AnnoBadJson,
        "bounding_boxes[1].extent[1]",
        |v| v["bounding_boxes"][1]["extent"] = json!([1.0, "wide", 1.0]),
    );
    expect("bad sensors matrix", BadValue, "sensors.CAM_FRONT", |v| {
        v["sensors"]["CAM_FRONT"]["intrinsic"] = json!([[1.0, 0.0], [0.0, 1.0]]);
    });
}

#[test]
fn tensors_are_finite_and_in_range() {
    let dir = tempfile::tempdir().unwrap();
    let clip = write_clip(
        dir.path(),
        "clip",
        &ClipSpec {
            frames: 28,
            ..Default::default()
        },
    )
    .unwrap();
    // A waypoint 5 km away (a teleporting ego) is out of the documented range.
    edit(&clip, 6, |v| {
        v["x"] = json!(5000.0);
    });
    let ds = Dataset::open(dir.path(), cfg(false)).unwrap();
    let e = ds.get(1).unwrap_err();
    assert_eq!(e.skip_reason(), Some(SkipReason::BadValue), "{e}");
    assert!(
        matches!(&e, Error::Invalid { field, .. } if field == "waypoints"),
        "{e}"
    );
    // The other sample is fine and every tensor is finite.
    let s = ds.get(0).unwrap();
    assert!(s.state.iter().chain(&s.target_point).all(|v| v.is_finite()));
}

#[test]
fn configs_reject_non_finite_and_negative_values() {
    let dir = tempfile::tempdir().unwrap();
    for (text, needle) in [
        ("[bev]\nresolution = nan\n", "bev.resolution"),
        ("[bev]\nresolution = -0.25\n", "bev.resolution"),
        ("[bev]\ntarget_radius = inf\n", "bev.target_radius"),
        ("obstacle_radius = -1.0\n", "obstacle_radius"),
        ("obstacle_radius = inf\n", "obstacle_radius"),
        ("trigger_lookahead = nan\n", "trigger_lookahead"),
        ("max_obstacles = 0\n", "max_obstacles"),
        ("[image]\nheight = 0\n", "image size"),
        (
            "[augment]\nreads_per_iteration = 0.0\n",
            "reads_per_iteration",
        ),
        ("unknown_key = 1\n", "unknown"),
    ] {
        let p = dir.path().join("c.toml");
        std::fs::write(&p, text).unwrap();
        let e = DataConfig::from_toml_file(&p).unwrap_err().to_string();
        assert!(e.contains(needle) && e.contains("c.toml"), "{text:?}: {e}");
    }
    // The shipped default is valid and equal to the code's default.
    let shipped = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/data/default.toml"
    );
    assert_eq!(
        DataConfig::from_toml_file(Path::new(shipped)).unwrap(),
        DataConfig::default()
    );
    assert_eq!(
        DataConfig::default().image.image_path,
        bkd_data::ImagePath::Exact
    );
}

#[cfg(unix)]
#[test]
fn reader_structure() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let spec = ClipSpec {
        frames: 28,
        ..Default::default()
    };
    let a = write_clip(root, "A", &spec).unwrap();
    write_clip(root, "B", &spec).unwrap();
    // A symlink loop adds nothing.
    std::os::unix::fs::symlink(root, root.join("loop")).unwrap();
    let ds = Dataset::open(root, cfg(false)).unwrap();
    assert_eq!(ds.clips.len(), 2);
    assert_eq!(ds.len(), 4);
    // A JPEG path that is a folder: a counted skip, not an abort.
    let jpg = a.join("camera/rgb_front/00001.jpg");
    std::fs::remove_file(&jpg).unwrap();
    std::fs::create_dir(&jpg).unwrap();
    let r = ds.check_all().unwrap();
    assert_eq!(r.count(SkipReason::FileUnreadable), 1, "{r}");
    assert_eq!(
        ds.get(1).unwrap_err().skip_reason(),
        Some(SkipReason::FileUnreadable)
    );
    std::fs::remove_dir(&jpg).unwrap();
    // A camera image whose size differs from the others: strict index sees it.
    let small = bkd_data::fixtures::encode_jpeg(&vec![128u8; 80 * 45 * 3], 80, 45, 20).unwrap();
    std::fs::write(&jpg, small).unwrap();
    let e = Dataset::open(root, cfg(true))
        .unwrap()
        .check_all()
        .unwrap_err();
    assert_eq!(e.skip_reason(), Some(SkipReason::ImageCorrupt), "{e}");
    assert!(
        e.to_string().contains("00001.jpg") && e.to_string().contains("size"),
        "{e}"
    );
    // `anno` as a file and a garbage meta.json: counted clip skips.
    let c = root.join("C");
    std::fs::create_dir_all(&c).unwrap();
    std::fs::write(c.join("anno"), b"oops").unwrap();
    let d = write_clip(root, "D", &spec).unwrap();
    std::fs::write(d.join("meta.json"), b"{garbage").unwrap();
    let ds = Dataset::open(root, cfg(false)).unwrap();
    assert_eq!(
        ds.index_report.count(SkipReason::FileUnreadable),
        1,
        "{}",
        ds.index_report
    );
    assert_eq!(
        ds.index_report.count(SkipReason::MetaCorrupt),
        1,
        "{}",
        ds.index_report
    );
    assert_eq!(ds.clips.len(), 2);
    let e = Dataset::open(root, cfg(true)).unwrap_err();
    assert!(
        matches!(
            e.skip_reason(),
            Some(SkipReason::FileUnreadable | SkipReason::MetaCorrupt)
        ),
        "{e}"
    );
}

#[test]
fn list_files_that_are_not_lists() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    write_clip(
        root,
        "A",
        &ClipSpec {
            frames: 2,
            ..Default::default()
        },
    )
    .unwrap();
    let cfg = ImageConfig::default();
    // A README, a binary file, a list naming a missing clip: errors, not exit 0.
    let readme = root.join("README.md");
    std::fs::write(&readme, "# My data\nSome text about it.\n").unwrap();
    let e = bkd_data::cache::prepare(&readme, &cfg, &|_, _| {}).unwrap_err();
    assert!(matches!(e, Error::List { line: 2, .. }), "{e}");
    let bin = root.join("blob.bin");
    std::fs::write(&bin, [0xffu8, 0xfe, 0x00, 0x81, 0x12]).unwrap();
    let e = bkd_data::cache::prepare(&bin, &cfg, &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("not UTF-8"), "{e}");
    let list = root.join("clips.txt");
    std::fs::write(&list, "# clips\nA\nMissing\n").unwrap();
    let e = Dataset::open(&list, DataConfig::default()).unwrap_err();
    assert!(
        matches!(&e, Error::List { line: 3, .. }) && e.to_string().contains("Missing"),
        "{e}"
    );
    std::fs::write(&list, "A\n").unwrap();
    assert_eq!(
        bkd_data::clip::read_list(&list).unwrap(),
        vec![root.join("A")]
    );
}

//! Clips written by `bkd-sim` read back through `bkd-data`, the real reader,
//! with no skipped sample, and with waypoints that agree with an independent
//! reading of the annotations.

use bkd_data::{DataConfig, Dataset};

#[test]
fn sim_clips_read_back_without_skips() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (clips, frames) = (3, 40);
    bkd_tests::record_clips(dir.path(), clips, frames, 11)?;

    let cfg = DataConfig {
        strict: true,
        ..DataConfig::default()
    };
    let ds = Dataset::open(dir.path(), cfg)?;
    // The reference's index: N frames, last dropped (L = N - 1), samples
    // i < L - 25.
    assert_eq!(ds.len(), clips * (frames - 1 - 25));
    let report = ds.check_all()?;
    assert_eq!(report.skipped(), 0, "skips: {report:?}");

    let mut saw_obstacle = false;
    for k in 0..ds.len() {
        let s = ds.get(k)?;
        assert!(s.image.iter().all(|v| v.is_finite()));
        assert!(s.obstacles.len() <= 32);
        saw_obstacle |= !s.obstacles.is_empty();
        // Independent ego-frame transform of the future ego positions.
        let clip = dir.path().join(&s.id.clip);
        let (x0, y0, th) =
            bkd_tests::raw_pose(&clip.join(format!("anno/{:05}.json.gz", s.id.frame)))?;
        let psi = if th.is_nan() {
            0.0
        } else {
            th - std::f64::consts::FRAC_PI_2
        };
        for (t, wp) in s.waypoints.iter().enumerate() {
            let f = s.id.frame + 5 * (t + 1);
            let (x, y, _) = bkd_tests::raw_pose(&clip.join(format!("anno/{f:05}.json.gz")))?;
            let (dx, dy) = (x - x0, y - y0);
            let ex = psi.cos() * dx + psi.sin() * dy;
            let ey = -psi.sin() * dx + psi.cos() * dy;
            assert!(
                (wp[0] as f64 - ex).abs() < 1e-3 && (wp[1] as f64 - ey).abs() < 1e-3,
                "{} frame {}: waypoint {t} {wp:?} vs ({ex}, {ey})",
                s.id.clip,
                s.id.frame
            );
        }
        // The expert drives forward along its route.
        assert!(s.waypoints[3][0] >= s.waypoints[0][0] - 0.5);
        // Planning-state labels exist for every sample under both presets.
        for states in [
            bkd_buckets::spec::PlanningStates::bucketkd(),
            bkd_buckets::spec::PlanningStates::plankd(),
        ] {
            let labels = states.labels(std::slice::from_ref(&s.facts))?;
            assert_eq!(labels.size(), [1, states.len() as i64]);
        }
    }
    assert!(saw_obstacle, "no obstacle near the ego in any sample");
    Ok(())
}

#[test]
fn same_seed_same_clips() -> anyhow::Result<()> {
    let (a, b) = (tempfile::tempdir()?, tempfile::tempdir()?);
    bkd_tests::record_clips(a.path(), 1, 30, 3)?;
    bkd_tests::record_clips(b.path(), 1, 30, 3)?;
    let clips = bkd_data::clip::discover(a.path())?;
    assert_eq!(clips.len(), 1);
    let name = clips[0].file_name().unwrap();
    for f in [
        "anno/00029.json.gz",
        "camera/rgb_front/00017.jpg",
        "meta.json",
    ] {
        let x = std::fs::read(a.path().join(name).join(f))?;
        let y = std::fs::read(b.path().join(name).join(f))?;
        assert!(x == y, "{f} differs between two runs with one seed");
    }
    Ok(())
}

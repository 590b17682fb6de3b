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

/// The round trip of the camera convention: every vehicle and road-hazard
/// box of synthetic clips, projected by `bkd_data::camera::Camera` with the
/// clip's own `sensors` matrices (Bench2Drive's: CARLA-axis `world2cam`,
/// the (y, −z, x) swap, K), lands on the object in the clip's JPEG: the
/// projected box region differs from the ground/sky right beside it, far
/// more than the same region moved sideways by two box widths does. (That
/// this projection is the renderer's pixel for pixel is bkd-sim's
/// `sensors` test.)
#[test]
fn boxes_projected_with_the_clips_own_matrices_land_on_the_objects() -> anyhow::Result<()> {
    use bkd_data::camera::Camera;
    let dir = tempfile::tempdir()?;
    let (w, h) = (320usize, 180usize);
    bkd_sim::clip::generate(
        &bkd_sim::clip::GenConfig {
            out: dir.path().to_path_buf(),
            clips: 8,
            seed: 21,
            width: w as u32,
            height: h as u32,
            max_frames: Some(40),
        },
        &|_, _, _| {},
    )?;
    let mean =
        |img: &bkd_data::image::Rgb, u0: i64, v0: i64, u1: i64, v1: i64| -> Option<[f64; 3]> {
            if u0 < 0 || v0 < 0 || u1 > w as i64 || v1 > h as i64 || u1 <= u0 || v1 <= v0 {
                return None;
            }
            let mut s = [0f64; 3];
            for v in v0..v1 {
                for u in u0..u1 {
                    let o = (v as usize * w + u as usize) * 3;
                    for (acc, &px) in s.iter_mut().zip(&img.data[o..o + 3]) {
                        *acc += px as f64;
                    }
                }
            }
            let n = ((u1 - u0) * (v1 - v0)) as f64;
            Some(s.map(|x| x / n))
        };
    let diff = |a: [f64; 3], b: [f64; 3]| (0..3).map(|c| (a[c] - b[c]).abs()).sum::<f64>();
    let (mut hit, mut control, mut hazards) = (Vec::new(), Vec::new(), 0usize);
    for clip in bkd_data::clip::discover(dir.path())? {
        for f in (0..40).step_by(4) {
            let anno = clip.join(format!("anno/{f:05}.json.gz"));
            if !anno.exists() {
                continue;
            }
            let frame = bkd_data::anno::read_frame(&anno)?;
            let cam = Camera::from_entry("CAM_FRONT", &frame.sensors["CAM_FRONT"], &anno)?
                .expect("CAM_FRONT has an intrinsic");
            let jpg = clip.join(format!("camera/rgb_front/{f:05}.jpg"));
            let img = bkd_data::image::decode_jpeg(&std::fs::read(&jpg)?, &jpg, 8)?;
            // Projected rectangles (u0, v0, u1, v1, depth, is_hazard, is_target).
            let mut rects = Vec::new();
            for b in frame.bounding_boxes.iter().skip(1) {
                let hazard = bkd_data::scene::is_hazard(b);
                let target = b.class == "vehicle" || hazard;
                if !(target || b.class == "walker") || b.center.len() < 3 || b.extent.len() < 3 {
                    continue;
                }
                let yaw = b.rotation.get(2).copied().unwrap_or(0.0).to_radians();
                let (sy, cy) = yaw.sin_cos();
                let (c, e) = (&b.center, &b.extent);
                let mut uv = Vec::new();
                for (dx, dy, dz) in (0..8).map(|i| {
                    let s = |bit: usize| if i & bit == 0 { -1.0 } else { 1.0 };
                    (s(1) * e[0], s(2) * e[1], s(4) * e[2])
                }) {
                    let p = [
                        c[0] + dx * cy - dy * sy,
                        c[1] + dx * sy + dy * cy,
                        c[2] + dz,
                    ];
                    uv.push(cam.project_world(p));
                }
                let Some(uv) = uv.into_iter().collect::<Option<Vec<_>>>() else {
                    continue;
                };
                let mine = cam.project_world([c[0], c[1], c[2]]).unwrap();
                let us = uv.iter().map(|p| p.0);
                let vs = uv.iter().map(|p| p.1);
                let (u0, u1) = (
                    us.clone().fold(f64::MAX, f64::min),
                    us.fold(f64::MIN, f64::max),
                );
                let (v0, v1) = (
                    vs.clone().fold(f64::MAX, f64::min),
                    vs.fold(f64::MIN, f64::max),
                );
                rects.push((u0, v0, u1, v1, mine.2, hazard, target));
            }
            for (i, r) in rects.iter().enumerate() {
                let (u0, v0, u1, v1, d, hazard, target) = *r;
                let (bw, bh) = (u1 - u0, v1 - v0);
                if !target || bw < 6.0 || bh < 4.0 || !(2.0..40.0).contains(&d) {
                    continue;
                }
                // Unoccluded: no nearer box overlaps it.
                let occluded = rects.iter().enumerate().any(|(j, o)| {
                    j != i && o.4 < d && o.0 < u1 && o.2 > u0 && o.1 < v1 && o.3 > v0
                });
                if occluded {
                    continue;
                }
                let band = (bw / 3.0).max(3.0);
                let region = |du: f64| -> Option<f64> {
                    let (a, b) = (u0 + du, u1 + du);
                    // Inner half of the box against bands left and right of it.
                    let inner = mean(
                        &img,
                        (a + bw / 4.0) as i64,
                        (v0 + bh / 4.0) as i64,
                        (b - bw / 4.0) as i64,
                        (v1 - bh / 4.0) as i64,
                    )?;
                    let left = mean(&img, (a - band) as i64, v0 as i64, a as i64 - 1, v1 as i64)?;
                    let right = mean(
                        &img,
                        b as i64 + 2,
                        v0 as i64,
                        (b + band) as i64 + 1,
                        v1 as i64,
                    )?;
                    Some(diff(inner, left).min(diff(inner, right)))
                };
                let (Some(on), Some(off)) = (
                    region(0.0),
                    region(2.0 * bw + band).or_else(|| region(-2.0 * bw - band)),
                ) else {
                    continue;
                };
                hazards += hazard as usize;
                hit.push(on);
                control.push(off);
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    assert!(
        hit.len() >= 10,
        "only {} unoccluded boxes in view",
        hit.len()
    );
    let (m_hit, m_ctl) = (median(&mut hit), median(&mut control));
    assert!(
        m_hit > 30.0 && m_hit > 3.0 * m_ctl,
        "{} boxes: median contrast on the box {m_hit:.1}, moved aside {m_ctl:.1}",
        hit.len()
    );
    eprintln!(
        "{} boxes ({hazards} hazards): median contrast on the box {m_hit:.1}, moved aside {m_ctl:.1}",
        hit.len()
    );
    Ok(())
}

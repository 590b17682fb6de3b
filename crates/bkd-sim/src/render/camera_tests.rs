//! Tests of the camera rasteriser (`camera.rs`).

use super::super::bench::{BENCH_EGO_XY, BENCH_EGO_YAW, bench_scene};
use super::super::rig::{cam_at, focal_px, project};
use super::super::scene::{LightColor, TrafficLightGfx};
use super::*;
use std::f32::consts::FRAC_PI_2;

fn px(img: &RgbImage, u: f32, v: f32) -> [u8; 3] {
    img.get_pixel(u as u32, v as u32).0
}

fn cube(center: [f32; 3], half: f32, color: Rgb) -> Box3 {
    Box3 {
        center,
        half_extent: [half; 3],
        yaw: 0.3,
        color,
    }
}

#[test]
fn pitched_camera_ground_is_exact() {
    let scene = RenderScene {
        ground: vec![GroundPolygon {
            points: vec![[9.5, -0.5], [10.5, -0.5], [10.5, 0.5], [9.5, 0.5]],
            color: [0, 0, 230],
            layer: 0,
        }],
        ..Default::default()
    };
    let mut cam = cam_at(0.0, 0.0, 0.0);
    cam.pitch = -(1.6f32 / 10.0).atan();
    let img = render_camera(&scene, &cam, 400, 225);
    let c = px(&img, 200.0, 112.5);
    assert!(c[2] > 200 && c[0] < 20, "{c:?}");
}

#[test]
fn ground_polygon_under_a_pixel() {
    let scene = RenderScene {
        ground: vec![GroundPolygon {
            points: vec![[8.0, -2.0], [12.0, -2.0], [12.0, 2.0], [8.0, 2.0]],
            color: [220, 10, 10],
            layer: 1,
        }],
        ..Default::default()
    };
    let style = RenderStyle {
        ground_texture: 0.0,
        fog_distance_m: 0.0,
        ..Default::default()
    };
    let index = GroundIndex::new(&scene.ground);
    let cam = cam_at(0.0, 0.0, 0.0);
    let img = render_camera_indexed(&scene, &index, &cam, 400, 225, &style);
    let f = focal_px(400, 70.0);
    // The ground point 10 m ahead on the axis.
    assert_eq!(px(&img, 200.0, 112.5 + f * 0.16), [220, 10, 10]);
    // 10 m ahead, 4 m right: grass.
    assert_eq!(
        px(&img, 200.0 + f * 0.4, 112.5 + f * 0.16),
        style.base_ground
    );
    // Above the horizon: sky, bluer than the ground.
    let sky = px(&img, 200.0, 10.0);
    assert!(sky[2] > 150 && sky[2] > sky[1]);
}

#[test]
fn near_box_hides_far_box_in_either_order() {
    let cam = cam_at(0.0, 0.0, 0.0);
    let near = cube([10.0, 0.0, 1.6], 0.5, [0, 0, 250]);
    let far = cube([20.0, 0.0, 1.6], 2.0, [250, 0, 0]);
    for boxes in [
        vec![near.clone(), far.clone()],
        vec![far.clone(), near.clone()],
    ] {
        let scene = RenderScene {
            boxes,
            ..Default::default()
        };
        let img = render_camera(&scene, &cam, 400, 225);
        let c = px(&img, 200.0, 112.0);
        assert!(c[2] > 100 && c[0] < 30, "near box at centre: {c:?}");
        // Beside the near box, the far one shows.
        let c = px(&img, 200.0 + 0.08 * focal_px(400, 70.0) + 3.0, 112.0);
        assert!(c[0] > 100 && c[2] < 30, "far box beside: {c:?}");
    }
}

#[test]
fn boxes_behind_or_around_the_camera() {
    let cam = cam_at(0.0, 0.0, 0.0);
    let empty = render_camera(&RenderScene::default(), &cam, 200, 120);
    // Behind: nothing.
    let behind = RenderScene {
        boxes: vec![cube([-10.0, 0.0, 1.6], 1.0, [255, 0, 255])],
        ..Default::default()
    };
    assert_eq!(render_camera(&behind, &cam, 200, 120), empty);
    // Camera inside a box: only back faces, nothing drawn.
    let inside = RenderScene {
        boxes: vec![cube([0.5, 0.2, 1.5], 3.0, [255, 0, 255])],
        ..Default::default()
    };
    assert_eq!(render_camera(&inside, &cam, 200, 120), empty);
    // A wall 3 m to the right running from behind to ahead: it fills
    // part of the right half only, never the left half.
    let wall = RenderScene {
        boxes: vec![Box3 {
            center: [0.0, 3.0, 1.5],
            half_extent: [20.0, 0.2, 1.5],
            yaw: 0.0,
            color: [255, 0, 255],
        }],
        ..Default::default()
    };
    let img = render_camera(&wall, &cam, 200, 120);
    let magenta = |p: &image::Rgb<u8>| p.0[0] > 100 && p.0[1] < 60 && p.0[2] > 100;
    let (mut left, mut right) = (0, 0);
    for (x, _, p) in img.enumerate_pixels() {
        if magenta(p) {
            if x < 100 { left += 1 } else { right += 1 }
        }
    }
    assert_eq!(left, 0);
    assert!(right > 500, "{right}");
    // Near the right edge at mid-height, the wall is there.
    assert!(magenta(img.get_pixel(199, 60)));
}

#[test]
fn lamp_colour_visible_at_35_m() {
    let cam = cam_at(0.0, 0.0, 0.0);
    for (state, want) in [
        (LightColor::Red, [true, false, false]),
        (LightColor::Green, [false, true, false]),
        (LightColor::Yellow, [true, true, false]),
    ] {
        let light = TrafficLightGfx {
            position: [35.0, 4.0],
            yaw: std::f32::consts::PI,
            height: 4.5,
            color: state,
        };
        let scene = RenderScene {
            lights: vec![light.clone()],
            ..Default::default()
        };
        let img = render_camera(&scene, &cam, 400, 225);
        let bright = img.pixels().any(|p| {
            let c = p.0.map(|v| v > 180);
            let dark = p.0.map(|v| v < 110);
            (0..3).all(|k| if want[k] { c[k] } else { dark[k] })
        });
        assert!(bright, "{state:?} lamp not seen");
        // Seen 83° off axis, the lamp does not show.
        let side = RenderScene {
            lights: vec![TrafficLightGfx {
                yaw: -FRAC_PI_2,
                ..light.clone()
            }],
            ..Default::default()
        };
        let img = render_camera(&side, &cam, 400, 225);
        assert!(
            !img.pixels().any(|p| p.0.iter().any(|&v| v > 240)),
            "{state:?} seen from the side"
        );
        // Seen from behind (facing away), the lit lamp does not show.
        let back = RenderScene {
            lights: vec![TrafficLightGfx { yaw: 0.0, ..light }],
            ..Default::default()
        };
        let img = render_camera(&back, &cam, 400, 225);
        assert!(!img.pixels().any(|p| p.0[0] > 240 && p.0[2] < 60));
    }
}

#[test]
fn bench_scene_lead_car_centred_and_deterministic() {
    let scene = bench_scene();
    let [_, front, _] = bench2drive_rig(BENCH_EGO_XY, BENCH_EGO_YAW);
    let a = render_camera(&scene, &front, 400, 225);
    let b = Renderer::default().render(&scene, &front, 400, 225);
    assert_eq!(a.as_raw(), b.as_raw(), "deterministic, cached index equal");
    // The lead car (red) is 20 m ahead in the ego lane: centred.
    let lead = BENCH_EGO_XY[0] + 20.0;
    let uv = project(&front, 400, 225, [lead - 2.3, BENCH_EGO_XY[1], 0.45]).unwrap();
    assert!((uv[0] - 200.0).abs() < 1.0, "{uv:?}");
    let c = px(&a, uv[0], uv[1]);
    assert!(c[0] > 90 && c[0] > 2 * c[1] && c[0] > 2 * c[2], "{c:?}");
    // The same scene facing the other way differs.
    let back = bench2drive_rig(BENCH_EGO_XY, BENCH_EGO_YAW + 3.0)[1];
    assert_ne!(render_camera(&scene, &back, 400, 225).as_raw(), a.as_raw());
}

#[test]
fn bad_input_does_not_panic() {
    let scene = RenderScene {
        boxes: vec![
            cube([f32::NAN, 0.0, 0.0], 1.0, [1, 2, 3]),
            Box3 {
                center: [5.0, 0.0, 1.0],
                half_extent: [-1.0, 1.0, 1.0],
                yaw: 0.0,
                color: [1, 2, 3],
            },
        ],
        ..Default::default()
    };
    let mut cam = cam_at(0.0, 0.0, 0.0);
    assert_eq!(render_camera(&scene, &cam, 0, 10).len(), 0);
    cam.position[2] = -1.0;
    let _ = render_camera(&scene, &cam, 16, 9);
    cam.fov_deg = f32::NAN;
    cam.yaw = f32::NAN;
    let _ = render_camera(&bench_scene(), &cam, 16, 9);
}

/// A scene with boxes, lamps and ground, rendered in bands on one and on two
/// threads, gives the bytes of one pass over the whole image.
#[test]
fn bands_and_threads_give_the_single_pass_bytes() {
    let scene = bench_scene();
    let index = GroundIndex::new(&scene.ground);
    let style = RenderStyle::default();
    for (w, h) in [(400usize, 225usize), (37, 5), (16, 9), (3, 1)] {
        let cams = bench2drive_rig(BENCH_EGO_XY, BENCH_EGO_YAW);
        for cam in &cams {
            let mut whole = vec![0u8; w * h * 3];
            render_band(&scene, &index, cam, (w, h), (0, h), &style, &mut whole);
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let img = pool.install(|| {
                    render_camera_indexed(&scene, &index, cam, w as u32, h as u32, &style)
                });
                assert_eq!(img.as_raw(), &whole, "{w}x{h} on {threads} threads");
            }
        }
        assert!(w < 100 || whole_has_boxes(&scene, &index, &cams[1], w, h));
    }
}

fn whole_has_boxes(
    scene: &RenderScene,
    index: &GroundIndex,
    cam: &CameraPose,
    w: usize,
    h: usize,
) -> bool {
    // The bench scene's boxes show: the image differs from its ground alone.
    let ground_only = RenderScene {
        ground: scene.ground.clone(),
        ..Default::default()
    };
    let a = render_camera_indexed(
        scene,
        index,
        cam,
        w as u32,
        h as u32,
        &RenderStyle::default(),
    );
    let b = render_camera_indexed(
        &ground_only,
        index,
        cam,
        w as u32,
        h as u32,
        &RenderStyle::default(),
    );
    a.as_raw() != b.as_raw()
}

#[test]
fn floor_i32_is_floor_as_i32() {
    let mut vals = vec![
        0.0f32,
        -0.0,
        0.5,
        -0.5,
        1.0,
        -1.0,
        1.5,
        -1.5,
        2.999_999_8,
        -2.999_999_8,
        8_388_607.5,
        -8_388_607.5,
        16_777_217.0,
        2.147_483_6e9,
        -2.147_483_6e9,
        2.147_483_7e9,
        -2.147_483_7e9,
        3e9,
        -3e9,
        f32::MAX,
        f32::MIN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        f32::MIN_POSITIVE,
        -f32::MIN_POSITIVE,
    ];
    let mut x = 0x1234_5678u32;
    for _ in 0..100_000 {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        vals.push(f32::from_bits(x));
    }
    for v in vals {
        assert_eq!(floor_i32(v), v.floor() as i32, "{v:e}");
    }
}

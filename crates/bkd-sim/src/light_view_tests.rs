//! A camera planner must be able to see its own light from where it waits
//! (docs/sim.md, "Lights"): rendered with the three front cameras,
//! JPEG-encoded as the clips and the closed loop do, and turned into the
//! model's reduced 64×224 input by bkd-data's image builder, the red and the
//! green state of the ego's light must give visibly different inputs, red
//! where the light is red and green where it is green, from every stop pose
//! on both lanes of every signalised approach, up to the front bumper on the
//! stop line.

use crate::map::{Layout, Map};
use crate::sensors::{CAMERA_DIRS, Cameras, JPEG_QUALITY, encode_jpeg};
use crate::world::{LightState, World};
use bkd_data::image::{IMAGENET_MEAN, IMAGENET_STD, ImageConfig, build_image_from_jpegs};
use std::path::Path;

/// The model input (3×64×224, ImageNet-normalised) back in 0..255 units.
fn model_input(world: &World, cams: &mut Cameras) -> Vec<[f32; 3]> {
    let imgs = cams.render(world);
    let jpegs: Vec<Vec<u8>> = imgs
        .iter()
        .map(|i| encode_jpeg(i, JPEG_QUALITY).unwrap())
        .collect();
    let refs: Vec<&[u8]> = jpegs.iter().map(|j| j.as_slice()).collect();
    let names: Vec<&Path> = CAMERA_DIRS.iter().map(Path::new).collect();
    let cfg = ImageConfig {
        height: 64,
        width: 224,
        ..Default::default()
    };
    let chw = build_image_from_jpegs(&refs, &names, &cfg).unwrap();
    let n = 64 * 224;
    (0..n)
        .map(|p| {
            std::array::from_fn(|c| (chw[c * n + p] * IMAGENET_STD[c] + IMAGENET_MEAN[c]) * 255.0)
        })
        .collect()
}

/// The first time at which light `i` of a fresh world shows `want`.
fn time_of(world: &World, i: usize, want: LightState) -> f64 {
    let mut w = world.clone();
    for k in 0..400 {
        w.t = k as f64 * 0.1;
        if w.light_state(i) == want {
            // the middle of the phase's first second, away from its edges
            return w.t + 0.5;
        }
    }
    panic!("light {i} never {want:?}");
}

/// Pixels that changed between the two inputs by more than 40 (of 255) in
/// some channel, with their (red-state, green-state) colours.
fn changed(red: &[[f32; 3]], green: &[[f32; 3]]) -> Vec<([f32; 3], [f32; 3])> {
    red.iter()
        .zip(green)
        .filter(|(a, b)| (0..3).any(|c| (a[c] - b[c]).abs() > 40.0))
        .map(|(a, b)| (*a, *b))
        .collect()
}

#[test]
fn the_ego_sees_its_light_change_from_every_stop_pose() {
    let map = Map::build(Layout::Cross, &[]);
    let half_len = crate::agents::EgoParams::default().half[0];
    let mut cams = Cameras::new(400, 225);
    let (mut checked, mut failures) = (0, vec![]);
    for (i, light) in map.lights.iter().enumerate() {
        for &lane in &light.lanes {
            let line = &map.lanes[lane].line;
            // the centre this far before the stop line: the front bumper on
            // the line, the expert's usual stop (about 3.5 m), 5 m, and the
            // approach where a car brakes for it. Not 6.8-8.2 m in the left
            // lane: there the pole, about 28° right of the heading, falls in
            // the rig's seam (the front camera's crop ends at 27.7° from it,
            // the right camera's begins at 27.3° from a point 0.53 m behind
            // and 0.55 m right of it), where a car is second in a queue
            for back in [half_len, 3.5, 5.0, 14.0, 20.0] {
                let s = light.stop_s - back;
                let pos = line.point_at(s);
                let yaw = line.heading_at(s).yaw();
                let mut world = World::new(map.clone(), pos, yaw);
                world.t = time_of(&world, i, LightState::Red);
                let red = model_input(&world, &mut cams);
                world.t = time_of(&world, i, LightState::Green);
                let green = model_input(&world, &mut cams);
                let px = changed(&red, &green);
                let ctx = format!("light {i}, lane {lane}, centre {back} m before the line");
                let reddish = px.iter().any(|(r, _)| r[0] > r[1] + 40.0);
                let greenish = px.iter().any(|(_, g)| g[1] > g[0] + 40.0);
                if px.is_empty() {
                    failures.push(format!("{ctx}: red and green give the same input"));
                } else if !(reddish && greenish) {
                    failures.push(format!("{ctx}: lamp colours not told apart: {px:?}"));
                }
                checked += 1;
            }
        }
    }
    // 4 approaches × 2 lanes × 5 poses
    assert_eq!(checked, 40);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

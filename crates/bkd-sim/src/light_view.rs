//! Can a camera planner see its own traffic light? (docs/sim.md, "Lights").
//!
//! From a pose before a signalised stop line, the three front cameras are
//! rendered once with the ego's light red and once green, JPEG-encoded as
//! the clips and the closed loop do, and turned into the model's 64×224
//! input by bkd-data's image builder. The pose passes when the two inputs
//! differ and the difference shows the lamp's colour: some changed pixel
//! (by more than 40 of 255 in a channel) is red in the red state (R > G +
//! 40), and some is green in the green state (G > R + 40).
//! [`check_stop_poses`] does this for every lane of every signalised
//! approach of the cross junction; the unit test
//! `light_view_tests::the_ego_sees_its_light_change_from_every_stop_pose`
//! requires every pose to pass at 400×225, and the example `light_view`
//! counts the poses that fail at other camera sizes.

use crate::SimError;
use crate::agents::EgoParams;
use crate::map::{Layout, Map};
use crate::sensors::{CAMERA_DIRS, Cameras, JPEG_QUALITY, encode_jpeg};
use crate::world::{LightState, World};
use bkd_data::image::{IMAGENET_MEAN, IMAGENET_STD, ImageConfig, build_image_from_jpegs};
use std::path::Path;

/// Rows × columns of the model input the check builds.
pub const INPUT: (usize, usize) = (64, 224);

/// The model input (3×64×224, ImageNet-normalised) back in 0..255 units,
/// one `[R, G, B]` per pixel.
pub fn model_input(world: &World, cams: &mut Cameras) -> Result<Vec<[f32; 3]>, SimError> {
    let imgs = cams.render(world);
    let jpegs = imgs
        .iter()
        .map(|i| encode_jpeg(i, JPEG_QUALITY))
        .collect::<Result<Vec<_>, _>>()?;
    let refs: Vec<&[u8]> = jpegs.iter().map(|j| j.as_slice()).collect();
    let names: Vec<&Path> = CAMERA_DIRS.iter().map(Path::new).collect();
    let cfg = ImageConfig {
        height: INPUT.0,
        width: INPUT.1,
        ..Default::default()
    };
    let chw = build_image_from_jpegs(&refs, &names, &cfg).map_err(SimError::PolicyImage)?;
    let n = INPUT.0 * INPUT.1;
    Ok((0..n)
        .map(|p| {
            std::array::from_fn(|c| (chw[c * n + p] * IMAGENET_STD[c] + IMAGENET_MEAN[c]) * 255.0)
        })
        .collect())
}

/// The first time at which light `i` of a fresh world shows `want`, plus
/// half a second (the middle of the phase's first second, away from its
/// edges); `None` if it never does within 40 s.
fn time_of(world: &World, i: usize, want: LightState) -> Option<f64> {
    let mut w = world.clone();
    (0..400).find_map(|k| {
        w.t = k as f64 * 0.1;
        (w.light_state(i) == want).then_some(w.t + 0.5)
    })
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

/// One pose of [`check_stop_poses`] and its outcome.
#[derive(Debug, Clone)]
pub struct PoseCheck {
    /// Index of the light in the map.
    pub light: usize,
    /// The lane it controls that the ego stands in.
    pub lane: usize,
    /// The ego's centre this far before the stop line, metres.
    pub back_m: f64,
    /// `None` when the pose passes, else why it fails.
    pub failure: Option<String>,
}

/// The ego's centre with its front bumper on the stop line, metres before it.
pub fn bumper_on_line() -> f64 {
    EgoParams::default().half[0]
}

/// Checks every lane of every signalised approach of the cross junction,
/// the ego's centre `backs` metres before the stop line, cameras `width ×
/// height` (see the module docs). Errors only if a rendered camera cannot be
/// encoded or read back.
pub fn check_stop_poses(
    width: u32,
    height: u32,
    backs: &[f64],
) -> Result<Vec<PoseCheck>, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let mut cams = Cameras::new(width, height);
    let mut out = vec![];
    for (i, light) in map.lights.iter().enumerate() {
        // the light's phases do not depend on where the ego stands
        let first = &map.lanes[light.lanes[0]].line;
        let at_line = World::new(map.clone(), first.point_at(light.stop_s), 0.0);
        let times = (
            time_of(&at_line, i, LightState::Red),
            time_of(&at_line, i, LightState::Green),
        );
        for &lane in &light.lanes {
            let line = &map.lanes[lane].line;
            for &back in backs {
                let s = light.stop_s - back;
                let mut world = World::new(map.clone(), line.point_at(s), line.heading_at(s).yaw());
                let failure = match times {
                    (Some(tr), Some(tg)) => {
                        world.t = tr;
                        let red = model_input(&world, &mut cams)?;
                        world.t = tg;
                        let green = model_input(&world, &mut cams)?;
                        let px = changed(&red, &green);
                        let reddish = px.iter().any(|(r, _)| r[0] > r[1] + 40.0);
                        let greenish = px.iter().any(|(_, g)| g[1] > g[0] + 40.0);
                        if px.is_empty() {
                            Some("red and green give the same input".to_string())
                        } else if !(reddish && greenish) {
                            Some(format!("lamp colours not told apart: {px:?}"))
                        } else {
                            None
                        }
                    }
                    _ => Some("the light never shows red and green within 40 s".to_string()),
                };
                out.push(PoseCheck {
                    light: i,
                    lane,
                    back_m: back,
                    failure,
                });
            }
        }
    }
    Ok(out)
}

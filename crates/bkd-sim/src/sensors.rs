//! The three front cameras of Bench2Drive's rig (`reference/bench2drive.md`,
//! "Camera rig", via [`crate::render::camera::BENCH2DRIVE_RIG`]): rendering,
//! JPEG quality 20 encoding (as the dataset and the reference agent do),
//! and the per-camera annotation entries (location, rotation, intrinsic,
//! world2cam, cam2ego, fov, image size).
//!
//! Matrix conventions are the renderer's: `world2cam` maps world points to
//! OpenCV camera axes (x right, y down, z forward), so that `K·world2cam·p`
//! projects onto the written image; `cam2ego` maps those camera axes to the
//! ego frame (x forward, y right, z up).

use crate::SimError;
use crate::render::camera::{BENCH2DRIVE_RIG, Renderer, intrinsic, world2cam};
use crate::world::World;
use image::RgbImage;
use serde_json::{Value, json};

/// Bench2Drive's JPEG quality.
pub const JPEG_QUALITY: u8 = 20;

/// Names of the three cameras in (front_left, front, front_right) order.
pub const CAMERA_NAMES: [&str; 3] = ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"];
/// Their image folders under `camera/`.
pub const CAMERA_DIRS: [&str; 3] = ["rgb_front_left", "rgb_front", "rgb_front_right"];

/// Renders the three front cameras (keeps the ground index between frames).
#[derive(Debug, Clone, Default)]
pub struct Cameras {
    renderer: Renderer,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl Cameras {
    /// Cameras of `width × height` pixels.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            renderer: Renderer::default(),
            width,
            height,
        }
    }
    /// Renders (front_left, front, front_right).
    pub fn render(&mut self, world: &World) -> [RgbImage; 3] {
        let scene = world.render_scene(false);
        let xy = world.ego.pos.f32();
        let yaw = world.ego.yaw as f32;
        BENCH2DRIVE_RIG.map(|cam| {
            self.renderer
                .render(&scene, &cam.pose(xy, yaw), self.width, self.height)
        })
    }
}

/// Encodes an RGB image as a baseline JPEG at `quality`.
pub fn encode_jpeg(img: &RgbImage, quality: u8) -> Result<Vec<u8>, SimError> {
    let mut out = Vec::with_capacity((img.width() * img.height() / 8) as usize);
    let (w, h) = (img.width(), img.height());
    if w > u16::MAX as u32 || h > u16::MAX as u32 {
        return Err(SimError::Config(format!(
            "image {w}×{h} is too large for JPEG"
        )));
    }
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(
            img.as_raw(),
            w as u16,
            h as u16,
            jpeg_encoder::ColorType::Rgb,
        )
        .map_err(|e| SimError::Image {
            path: "<memory>".into(),
            detail: e.to_string(),
        })?;
    Ok(out)
}

/// Decodes a JPEG into RGB.
pub fn decode_jpeg(bytes: &[u8]) -> Result<RgbImage, SimError> {
    image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
        .map(|i| i.to_rgb8())
        .map_err(|e| SimError::Image {
            path: "<memory>".into(),
            detail: e.to_string(),
        })
}

/// JPEG-encodes at quality 20 and decodes again, as the reference TCP agent
/// does before using a camera frame.
pub fn jpeg_roundtrip(img: &RgbImage) -> Result<RgbImage, SimError> {
    decode_jpeg(&encode_jpeg(img, JPEG_QUALITY)?)
}

fn m4(m: [[f32; 4]; 4]) -> Value {
    json!(
        m.iter()
            .map(|r| r.iter().map(|&v| v as f64).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
}

/// The `sensors` object of an annotation: one entry per camera.
pub fn sensors_json(world: &World, width: u32, height: u32) -> Value {
    let xy = world.ego.pos.f32();
    let yaw = world.ego.yaw as f32;
    let mut map = serde_json::Map::new();
    for cam in BENCH2DRIVE_RIG {
        let pose = cam.pose(xy, yaw);
        let k = intrinsic(width, height, cam.fov_deg);
        map.insert(
            cam.name.to_string(),
            json!({
                "location": [pose.position[0] as f64, pose.position[1] as f64, pose.position[2] as f64],
                "rotation": [0.0, 0.0, (pose.yaw as f64).to_degrees()],
                "intrinsic": k.iter().map(|r| r.iter().map(|&v| v as f64).collect::<Vec<_>>()).collect::<Vec<_>>(),
                "world2cam": m4(world2cam(&pose)),
                "cam2ego": m4(cam.cam2ego()),
                "fov": cam.fov_deg as f64,
                "image_size_x": width,
                "image_size_y": height,
            }),
        );
    }
    Value::Object(map)
}

//! Per-frame scene extraction in the ego frame: obstacles for the SWD
//! safety kernel and the BEV raster (`reference/method.md`, M2: vehicles and
//! walkers within 25 m, at most 32, padded and masked; vehicle velocity
//! from speed and yaw, walker velocity from the position change across
//! frames) and the planning-state [`SceneFacts`] (M1).

use std::collections::HashMap;

use bkd_buckets::facts::SceneFacts;

use crate::anno::{BoundingBox, Frame};
use crate::geometry::EgoFrame;

/// Obstacle class: vehicle.
pub const CLASS_VEHICLE: i64 = 0;
/// Obstacle class: walker.
pub const CLASS_WALKER: i64 = 1;

/// One obstacle in the ego frame at the current time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// Centre `[x, y]`, metres (x forward, y right).
    pub pos: [f32; 2],
    /// Velocity `[vx, vy]`, m/s, world velocity in ego axes.
    pub vel: [f32; 2],
    /// Half-extents `[x, y]`, metres (along the obstacle's own axes).
    pub extent: [f32; 2],
    /// Yaw relative to the ego heading, radians.
    pub yaw: f32,
    /// [`CLASS_VEHICLE`] or [`CLASS_WALKER`].
    pub class: i64,
}

/// World `[x, y]` of a box: static vehicles use `center` when present
/// (their `location` is unreliable), others `location`. `None` when
/// missing or not finite.
pub fn box_world_xy(b: &BoundingBox) -> Option<[f64; 2]> {
    let is_static = b.state.as_ref().is_some_and(|s| s.is_static());
    let v = if is_static && b.center.len() >= 2 {
        &b.center
    } else {
        &b.location
    };
    (v.len() >= 2 && v[0].is_finite() && v[1].is_finite()).then(|| [v[0], v[1]])
}

fn is_vehicle(b: &BoundingBox) -> bool {
    b.class == "vehicle"
}
fn is_walker(b: &BoundingBox) -> bool {
    b.class == "walker"
}

/// The non-ego boxes: every box but element 0 (the ego in Bench2Drive) and
/// any of class `ego_vehicle`.
fn others(f: &Frame) -> impl Iterator<Item = &BoundingBox> {
    f.bounding_boxes
        .iter()
        .enumerate()
        .filter(|(i, b)| *i != 0 && b.class != "ego_vehicle")
        .map(|(_, b)| b)
}

/// Walker world positions by id, from a frame's boxes (for velocities).
pub fn walker_positions(boxes: &[BoundingBox]) -> HashMap<String, [f64; 2]> {
    boxes
        .iter()
        .filter(|b| is_walker(b))
        .filter_map(|b| Some((b.id.clone()?, box_world_xy(b)?)))
        .collect()
}

/// All vehicles and walkers of the frame in the ego frame (unsorted, no
/// radius limit). `prev_walkers`: walker world positions of the previous
/// frame (10 Hz), `None` when unknown (frame 0) → zero walker velocity.
pub fn all_obstacles(
    f: &Frame,
    ego: &EgoFrame,
    prev_walkers: Option<&HashMap<String, [f64; 2]>>,
) -> Vec<Obstacle> {
    let mut out = Vec::new();
    for b in others(f) {
        let class = if is_vehicle(b) {
            CLASS_VEHICLE
        } else if is_walker(b) {
            CLASS_WALKER
        } else {
            continue;
        };
        let Some(p) = box_world_xy(b) else { continue };
        let yaw_deg = b.rotation.get(2).copied().filter(|v| v.is_finite());
        let yaw = yaw_deg.unwrap_or(0.0).to_radians();
        let world_v = if class == CLASS_VEHICLE {
            match (b.speed.filter(|s| s.is_finite()), yaw_deg) {
                (Some(s), Some(_)) => [s * yaw.cos(), s * yaw.sin()],
                _ => [0.0, 0.0],
            }
        } else {
            match (prev_walkers, b.id.as_ref()) {
                (Some(prev), Some(id)) => match prev.get(id) {
                    Some(q) => [(p[0] - q[0]) * 10.0, (p[1] - q[1]) * 10.0],
                    None => [0.0, 0.0],
                },
                _ => [0.0, 0.0],
            }
        };
        let v = ego.rotate(world_v);
        let ext = |i: usize| {
            b.extent
                .get(i)
                .copied()
                .filter(|v| v.is_finite())
                .unwrap_or(if class == CLASS_WALKER { 0.3 } else { 1.0 })
                .abs() as f32
        };
        out.push(Obstacle {
            pos: ego.to_ego_f32(p),
            vel: [v[0] as f32, v[1] as f32],
            extent: [ext(0), ext(1)],
            yaw: ego.relative_yaw(yaw) as f32,
            class,
        });
    }
    out
}

/// The nearest `max` obstacles within `radius` metres of the ego, nearest
/// first (ties keep annotation order).
pub fn nearest_obstacles(all: &[Obstacle], radius: f32, max: usize) -> Vec<Obstacle> {
    let mut v: Vec<(f32, Obstacle)> = all
        .iter()
        .map(|o| (o.pos[0].hypot(o.pos[1]), *o))
        .filter(|(d, _)| *d <= radius)
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    v.into_iter().take(max).map(|(_, o)| o).collect()
}

/// Fills [`SceneFacts`] from the current frame. `target` is the ego-frame
/// target point.
pub fn scene_facts(f: &Frame, ego: &EgoFrame, target: [f32; 2]) -> SceneFacts {
    let mut vehicles = Vec::new();
    let mut walkers = Vec::new();
    let mut light: Option<(f64, _)> = None;
    let mut stop_sign = false;
    for b in others(f) {
        if is_vehicle(b) || is_walker(b) {
            if let Some(p) = box_world_xy(b) {
                let q = ego.to_ego_f32(p);
                if is_vehicle(b) {
                    vehicles.push(q);
                } else {
                    walkers.push(q);
                }
            }
        } else if b.class == "traffic_light" && b.affects_ego == Some(true) {
            let d = box_world_xy(b)
                .map(|p| {
                    let q = ego.to_ego(p);
                    q[0].hypot(q[1])
                })
                .or(b.distance)
                .unwrap_or(f64::INFINITY);
            let state = b
                .state
                .as_ref()
                .and_then(|s| s.light_state())
                .unwrap_or(bkd_buckets::facts::LightState::Unknown);
            if light.is_none_or(|(dl, _)| d < dl) {
                light = Some((d, state));
            }
        } else if b.class == "traffic_sign"
            && b.affects_ego == Some(true)
            && b.type_id
                .as_ref()
                .is_some_and(|t| t.to_ascii_lowercase().contains("stop"))
        {
            stop_sign = true;
        }
    }
    let [throttle, steer, brake] = f.controls();
    SceneFacts {
        vehicles,
        walkers,
        traffic_light: light.map(|(_, s)| s),
        stop_sign,
        junction: f.junction,
        command_near: f.command_near.unwrap_or(-1),
        next_command: f.next_command,
        target_distance: target[0].hypot(target[1]),
        throttle,
        steer,
        brake,
        speed: f.speed_or_zero() as f32,
    }
}

/// BEV raster options (`reference/method.md`, M2). Defaults: 180×180 at 0.25 m/px.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BevConfig {
    /// Raster side in pixels (default 180).
    pub size: usize,
    /// Metres per pixel (default 0.25).
    pub resolution: f32,
    /// Radius of the target disk on the route channel, metres (default 1.0).
    pub target_radius: f32,
}

impl Default for BevConfig {
    fn default() -> Self {
        BevConfig {
            size: 180,
            resolution: 0.25,
            target_radius: 1.0,
        }
    }
}

/// Number of BEV channels: vehicles, walkers, ego, route/target, x, y.
pub const BEV_CHANNELS: usize = 6;

impl BevConfig {
    /// Ego-frame `(x, y)` of pixel `(r, c)`'s centre:
    /// `x = (S/2 − r − 0.5)·res` (forward is up), `y = (c − S/2 + 0.5)·res`.
    pub fn pixel_centre(&self, r: usize, c: usize) -> (f32, f32) {
        let h = self.size as f32 / 2.0;
        (
            (h - r as f32 - 0.5) * self.resolution,
            (c as f32 - h + 0.5) * self.resolution,
        )
    }

    /// Fractional `(row, col)` of an ego-frame point (inverse of [`Self::pixel_centre`]).
    pub fn to_pixel(&self, x: f32, y: f32) -> (f32, f32) {
        let h = self.size as f32 / 2.0;
        (h - x / self.resolution - 0.5, y / self.resolution + h - 0.5)
    }
}

/// Fills oriented rectangle (centre `p`, half-extents `e`, yaw) with 1 in a
/// channel plane.
fn fill_box(plane: &mut [f32], cfg: &BevConfig, p: [f32; 2], e: [f32; 2], yaw: f32) {
    let s = cfg.size;
    let (sn, cs) = yaw.sin_cos();
    let rad = e[0].hypot(e[1]);
    let (r0, c0) = cfg.to_pixel(p[0] + rad, p[1] - rad);
    let (r1, c1) = cfg.to_pixel(p[0] - rad, p[1] + rad);
    let clampi = |v: f32| v.floor().max(0.0).min(s as f32 - 1.0) as usize;
    if r0 > s as f32 || c0 > s as f32 || r1 < -1.0 || c1 < -1.0 {
        return;
    }
    for r in clampi(r0)..=clampi(r1 + 1.0) {
        for c in clampi(c0)..=clampi(c1 + 1.0) {
            let (x, y) = cfg.pixel_centre(r, c);
            let (dx, dy) = (x - p[0], y - p[1]);
            let u = dx * cs + dy * sn;
            let v = -dx * sn + dy * cs;
            if u.abs() <= e[0] && v.abs() <= e[1] {
                plane[r * s + c] = 1.0;
            }
        }
    }
}

/// The BEV raster B̃, `6 × S × S` row-major: channels [0 vehicles, 1 walkers,
/// 2 ego, 3 route/target, 4 x metres, 5 y metres]. Boxes are filled
/// oriented rectangles (value 1); the route channel holds the segment from
/// the ego to the target (pixels whose centre is within half a pixel
/// diagonal of it) plus a disk of `target_radius` at the target.
pub fn bev_raster(
    cfg: &BevConfig,
    obstacles: &[Obstacle],
    ego_extent: [f32; 2],
    target: [f32; 2],
) -> Vec<f32> {
    let s = cfg.size;
    let plane = s * s;
    let mut out = vec![0f32; BEV_CHANNELS * plane];
    for o in obstacles {
        let ch = if o.class == CLASS_WALKER { 1 } else { 0 };
        fill_box(
            &mut out[ch * plane..(ch + 1) * plane],
            cfg,
            o.pos,
            o.extent,
            o.yaw,
        );
    }
    fill_box(
        &mut out[2 * plane..3 * plane],
        cfg,
        [0.0, 0.0],
        ego_extent,
        0.0,
    );
    let half_diag = cfg.resolution * std::f32::consts::FRAC_1_SQRT_2;
    let len2 = target[0] * target[0] + target[1] * target[1];
    let route = &mut out[3 * plane..4 * plane];
    for r in 0..s {
        for c in 0..s {
            let (x, y) = cfg.pixel_centre(r, c);
            let t = if len2 > 0.0 {
                ((x * target[0] + y * target[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (qx, qy) = (x - t * target[0], y - t * target[1]);
            let on_seg = qx.hypot(qy) <= half_diag;
            let in_disk = (x - target[0]).hypot(y - target[1]) <= cfg.target_radius;
            if on_seg || in_disk {
                route[r * s + c] = 1.0;
            }
        }
    }
    for r in 0..s {
        for c in 0..s {
            let (x, y) = cfg.pixel_centre(r, c);
            out[4 * plane + r * s + c] = x;
            out[5 * plane + r * s + c] = y;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_centres() {
        let c = BevConfig::default();
        assert_eq!(c.pixel_centre(0, 0), (22.375, -22.375));
        assert_eq!(c.pixel_centre(89, 90), (0.125, 0.125));
        let (r, cc) = c.to_pixel(0.125, 0.125);
        assert!((r - 89.0).abs() < 1e-5 && (cc - 90.0).abs() < 1e-5);
    }

    #[test]
    fn raster_boxes_route_coords() {
        let cfg = BevConfig::default();
        let car = Obstacle {
            pos: [10.0, 0.0],
            vel: [0.0; 2],
            extent: [2.0, 1.0],
            yaw: 0.0,
            class: CLASS_VEHICLE,
        };
        let walker = Obstacle {
            pos: [0.0, 5.0],
            extent: [0.3, 0.3],
            class: CLASS_WALKER,
            ..car
        };
        let b = bev_raster(&cfg, &[car, walker], [2.4, 1.0], [15.0, 0.0]);
        let p = 180 * 180;
        let at = |ch: usize, x: f32, y: f32| {
            let (r, c) = cfg.to_pixel(x, y);
            b[ch * p + r.round() as usize * 180 + c.round() as usize]
        };
        // Car: 4 m × 2 m box → 16 × 8 px = 128 px.
        let n: f32 = b[..p].iter().sum();
        assert_eq!(n, 128.0);
        assert_eq!(at(0, 10.0, 0.0), 1.0);
        assert_eq!(at(0, 10.0, 1.5), 0.0);
        assert_eq!(at(1, 0.0, 5.0), 1.0);
        assert_eq!(at(2, 0.0, 0.0), 1.0);
        assert_eq!(at(3, 7.0, 0.0), 1.0);
        assert_eq!(at(3, 15.0, 0.9), 1.0);
        assert_eq!(at(3, 7.0, 2.0), 0.0);
        assert_eq!(b[4 * p], 22.375);
        assert_eq!(b[5 * p], -22.375);
        // Rotated 90°: the long side now spans y.
        let rot = Obstacle {
            yaw: std::f32::consts::FRAC_PI_2,
            ..car
        };
        let b = bev_raster(&cfg, &[rot], [2.4, 1.0], [15.0, 0.0]);
        let at = |x: f32, y: f32| {
            let (r, c) = cfg.to_pixel(x, y);
            b[r.round() as usize * 180 + c.round() as usize]
        };
        assert_eq!(at(10.0, 1.5), 1.0);
        assert_eq!(at(11.5, 0.0), 0.0);
    }

    #[test]
    fn nearest_and_radius() {
        let mk = |x: f32| Obstacle {
            pos: [x, 0.0],
            vel: [0.0; 2],
            extent: [1.0; 2],
            yaw: 0.0,
            class: 0,
        };
        let all: Vec<_> = [30.0, 3.0, -10.0, 24.9, 1.0]
            .iter()
            .map(|&x| mk(x))
            .collect();
        let n = nearest_obstacles(&all, 25.0, 3);
        let xs: Vec<f32> = n.iter().map(|o| o.pos[0]).collect();
        assert_eq!(xs, vec![1.0, 3.0, -10.0]);
    }
}

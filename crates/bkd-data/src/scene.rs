//! Per-frame scene extraction in the ego frame: obstacles for the SWD
//! safety kernel and the BEV raster (docs/method.md, "SWD inputs": obstacles
//! within 25 m, at most 32, padded and masked; vehicle velocity from speed
//! and yaw, walker velocity from the position change across frames; road
//! hazards as static obstacles, docs/data.md "(d) Road hazards") and the
//! planning-state [`SceneFacts`] (M1), with the stop-sign and light facts
//! derived from trigger volumes where the `affects_ego` flag misses them.

use std::collections::HashMap;
use std::path::Path;

use bkd_buckets::facts::{LightState, SceneFacts};

use crate::anno::{BoundingBox, Frame, MAX_EXTENT, MAX_SPEED};
use crate::error::{Error, Result, SkipReason};
use crate::geometry::EgoFrame;

/// Obstacle class: vehicle (dynamic or parked).
pub const CLASS_VEHICLE: i64 = 0;
/// Obstacle class: walker.
pub const CLASS_WALKER: i64 = 1;
/// Obstacle class: static road hazard (cone, warning trailer, accident
/// warning, debris: a `traffic_sign` box with a `static.prop.*` type id).
pub const CLASS_STATIC: i64 = 2;

/// One obstacle in the ego frame at the current time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// Centre `[x, y]`, metres (x forward, y right).
    pub pos: [f32; 2],
    /// Velocity `[vx, vy]`, m/s, world velocity in ego axes (0 for static).
    pub vel: [f32; 2],
    /// Half-extents `[x, y]`, metres (along the obstacle's own axes).
    pub extent: [f32; 2],
    /// Yaw relative to the ego heading, radians.
    pub yaw: f32,
    /// [`CLASS_VEHICLE`], [`CLASS_WALKER`] or [`CLASS_STATIC`].
    pub class: i64,
}

/// World `[x, y]` of a box from its `center`, else (second value `true`,
/// a counted fallback) its `location`; `None` when neither is finite.
pub fn world_xy(center: &[f64], location: &[f64]) -> Option<([f64; 2], bool)> {
    let ok = |v: &[f64]| v.len() >= 2 && v[0].is_finite() && v[1].is_finite();
    if ok(center) {
        Some(([center[0], center[1]], false))
    } else if ok(location) {
        Some(([location[0], location[1]], true))
    } else {
        None
    }
}

/// World `[x, y]` of a box ([`world_xy`] of its `center` / `location`).
pub fn box_world_xy(b: &BoundingBox) -> Option<[f64; 2]> {
    world_xy(&b.center, &b.location).map(|(p, _)| p)
}

fn is_vehicle(b: &BoundingBox) -> bool {
    b.class == "vehicle"
}
fn is_walker(b: &BoundingBox) -> bool {
    b.class == "walker"
}

/// A road hazard: a `traffic_sign` box whose `type_id` starts with
/// `static.prop.` (the collector files cones, warning trailers, accident
/// warnings and debris under `traffic_sign`; real signs are `traffic.*`).
pub fn is_hazard(b: &BoundingBox) -> bool {
    b.class == "traffic_sign"
        && b.type_id
            .as_deref()
            .is_some_and(|t| t.trim().to_ascii_lowercase().starts_with("static.prop."))
}

/// The obstacle class of a box, `None` for boxes that are not obstacles.
pub fn obstacle_class(b: &BoundingBox) -> Option<i64> {
    if is_vehicle(b) {
        Some(CLASS_VEHICLE)
    } else if is_walker(b) {
        Some(CLASS_WALKER)
    } else if is_hazard(b) {
        Some(CLASS_STATIC)
    } else {
        None
    }
}

/// The non-ego boxes with their index in `bounding_boxes`: every box but
/// element 0 (the ego in Bench2Drive) and any of class `ego_vehicle`.
fn others(f: &Frame) -> impl Iterator<Item = (usize, &BoundingBox)> {
    f.bounding_boxes
        .iter()
        .enumerate()
        .filter(|(i, b)| *i != 0 && b.class != "ego_vehicle")
}

/// All obstacles of a frame in the ego frame (unsorted, no radius limit),
/// and how many boxes were placed by `location` for lack of a finite
/// `center`. `prev_walkers`: walker world positions of the previous frame
/// (10 Hz), `None` when unknown (frame 0) → zero walker velocity.
///
/// An obstacle box with no finite position, a non-finite or out-of-range
/// extent (> [`MAX_EXTENT`]), yaw or vehicle speed (> [`MAX_SPEED`]) is a
/// `bad_value` error naming `bounding_boxes[k].<field>` of `path`: the
/// sample is skipped rather than built without the obstacle.
pub fn all_obstacles(
    f: &Frame,
    ego: &EgoFrame,
    prev_walkers: Option<&HashMap<String, [f64; 2]>>,
    path: &Path,
) -> Result<(Vec<Obstacle>, usize)> {
    let mut out = Vec::new();
    let mut fallbacks = 0;
    let bad = |k: usize, field: &str, d: String| {
        Error::invalid(
            SkipReason::BadValue,
            path,
            format!("bounding_boxes[{k}].{field}"),
            d,
        )
    };
    for (k, b) in others(f) {
        let Some(class) = obstacle_class(b) else {
            continue;
        };
        let (p, fell_back) = world_xy(&b.center, &b.location)
            .ok_or_else(|| bad(k, "center", "no finite center or location".into()))?;
        fallbacks += fell_back as usize;
        let yaw_deg = match b.rotation.get(2) {
            Some(y) if y.is_finite() => *y,
            Some(y) => return Err(bad(k, "rotation", format!("yaw {y} is not finite"))),
            None => 0.0,
        };
        let yaw = yaw_deg.to_radians();
        let world_v = match class {
            CLASS_VEHICLE => match b.speed {
                Some(s) if s.is_finite() && s.abs() <= MAX_SPEED => [s * yaw.cos(), s * yaw.sin()],
                Some(s) if !s.is_nan() => {
                    return Err(bad(k, "speed", format!("{s} is not in ±{MAX_SPEED} m/s")));
                }
                _ => [0.0, 0.0],
            },
            CLASS_WALKER => match (prev_walkers, b.id.as_ref()) {
                (Some(prev), Some(id)) => match prev.get(id) {
                    Some(q) => [(p[0] - q[0]) * 10.0, (p[1] - q[1]) * 10.0],
                    None => [0.0, 0.0],
                },
                _ => [0.0, 0.0],
            },
            _ => [0.0, 0.0],
        };
        let v = ego.rotate(world_v);
        let speed = v[0].hypot(v[1]);
        if !speed.is_finite() || speed > MAX_SPEED {
            return Err(bad(
                k,
                "center",
                format!(
                    "velocity {:?} m/s (position change across frames) is out of range",
                    world_v
                ),
            ));
        }
        let default_ext = match class {
            CLASS_WALKER => 0.3,
            CLASS_STATIC => 0.3,
            _ => 1.0,
        };
        let mut ext = [0f32; 2];
        for (j, e) in ext.iter_mut().enumerate() {
            *e = match b.extent.get(j) {
                Some(v) if v.is_finite() && v.abs() <= MAX_EXTENT => v.abs() as f32,
                Some(v) => {
                    return Err(bad(k, "extent", format!("{v} is not in ±{MAX_EXTENT} m")));
                }
                None => default_ext,
            };
        }
        out.push(Obstacle {
            pos: ego.to_ego_f32(p),
            vel: [v[0] as f32, v[1] as f32],
            extent: ext,
            yaw: ego.relative_yaw(yaw) as f32,
            class,
        });
    }
    Ok((out, fallbacks))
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

/// The trigger-volume test (docs/data.md, "Derived stop sign / light"):
/// `true` when a point of the ego's path — its position and the points
/// ahead along its heading every 0.5 m up to `lookahead` metres — lies
/// inside the box's trigger volume (centre `trigger_volume_location`,
/// oriented by `trigger_volume_rotation`'s yaw, half sizes
/// `trigger_volume_extent` × `multiplier`). `None` when the box has no
/// finite trigger volume.
pub fn ego_in_trigger(
    b: &BoundingBox,
    ego: &EgoFrame,
    lookahead: f64,
    multiplier: f64,
) -> Option<bool> {
    let loc = &b.trigger_volume_location;
    let ext = &b.trigger_volume_extent;
    if loc.len() < 2 || ext.len() < 2 || !loc[..2].iter().chain(&ext[..2]).all(|v| v.is_finite()) {
        return None;
    }
    let yaw = b
        .trigger_volume_rotation
        .get(2)
        .copied()
        .filter(|v| v.is_finite())
        .unwrap_or(0.0)
        .to_radians();
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = ego.psi.sin_cos();
    let steps = (lookahead.max(0.0) / 0.5).floor() as usize;
    Some((0..=steps).any(|k| {
        let s = k as f64 * 0.5;
        let (px, py) = (ego.origin[0] + s * cp, ego.origin[1] + s * sp);
        let (dx, dy) = (px - loc[0], py - loc[1]);
        let u = dx * cy + dy * sy;
        let v = -dx * sy + dy * cy;
        u.abs() <= multiplier * ext[0].abs() && v.abs() <= multiplier * ext[1].abs()
    }))
}

/// Options of the derived stop-sign / light facts (docs/data.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerRule {
    /// Path length ahead of the ego tested against trigger volumes, metres.
    pub lookahead: f64,
    /// Trigger extent multiplier for stop signs (leaderboard's `RunningStopTest`: 1.2).
    pub stop_multiplier: f64,
    /// Trigger extent multiplier for lights (the collector's: 1.5).
    pub light_multiplier: f64,
}

impl Default for TriggerRule {
    fn default() -> Self {
        TriggerRule {
            lookahead: 4.0,
            stop_multiplier: 1.2,
            light_multiplier: 1.5,
        }
    }
}

/// What [`scene_facts`] found besides the facts: whether the trigger-volume
/// test contradicted the flags.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FlagCheck {
    /// A stop sign's trigger volume holds the ego's path but no stop sign
    /// carries `affects_ego: true`.
    pub stop_disagrees: bool,
    /// A light's trigger volume holds the ego's path but that light does
    /// not carry `affects_ego: true` (none does, or another one does).
    pub light_disagrees: bool,
}

/// Fills [`SceneFacts`] from the current frame. `target` is the ego-frame
/// target point; `controls` the decision made at this frame (the next
/// frame's recorded control, docs/data.md "(c) Control timing").
///
/// Traffic light: the flagged light (`affects_ego: true`, nearest if
/// several), else the nearest light whose trigger volume holds the ego's
/// path ([`ego_in_trigger`]). Stop sign: a `traffic.stop*` sign flagged
/// `affects_ego`, or one whose trigger volume holds the ego's path.
pub fn scene_facts(
    f: &Frame,
    ego: &EgoFrame,
    target: [f32; 2],
    controls: [f32; 3],
    rule: &TriggerRule,
) -> (SceneFacts, FlagCheck) {
    let mut vehicles = Vec::new();
    let mut walkers = Vec::new();
    let mut flagged_light: Option<(f64, LightState)> = None;
    let mut derived_light: Option<(f64, LightState, bool)> = None;
    let mut flag_stop = false;
    let mut derived_stop = false;
    let dist = |b: &BoundingBox| {
        let p = if b.trigger_volume_location.len() >= 2
            && b.trigger_volume_location[..2].iter().all(|v| v.is_finite())
        {
            Some([b.trigger_volume_location[0], b.trigger_volume_location[1]])
        } else {
            box_world_xy(b)
        };
        p.map(|p| {
            let q = ego.to_ego(p);
            q[0].hypot(q[1])
        })
        .or(b.distance)
        .unwrap_or(f64::INFINITY)
    };
    for (_, b) in others(f) {
        if is_vehicle(b) || is_walker(b) {
            if let Some(p) = box_world_xy(b) {
                let q = ego.to_ego_f32(p);
                if is_vehicle(b) {
                    vehicles.push(q);
                } else {
                    walkers.push(q);
                }
            }
        } else if b.class == "traffic_light" {
            let state = b
                .state
                .as_ref()
                .and_then(|s| s.light_state())
                .unwrap_or(LightState::Unknown);
            let d = dist(b);
            let flagged = b.affects_ego == Some(true);
            if flagged && flagged_light.is_none_or(|(dl, _)| d < dl) {
                flagged_light = Some((d, state));
            }
            if ego_in_trigger(b, ego, rule.lookahead, rule.light_multiplier) == Some(true)
                && derived_light.is_none_or(|(dl, _, _)| d < dl)
            {
                derived_light = Some((d, state, flagged));
            }
        } else if b.class == "traffic_sign"
            && b.type_id
                .as_ref()
                .is_some_and(|t| t.to_ascii_lowercase().contains("traffic.stop"))
        {
            flag_stop |= b.affects_ego == Some(true);
            derived_stop |=
                ego_in_trigger(b, ego, rule.lookahead, rule.stop_multiplier) == Some(true);
        }
    }
    let check = FlagCheck {
        stop_disagrees: derived_stop && !flag_stop,
        light_disagrees: derived_light.is_some_and(|(_, _, flagged)| !flagged),
    };
    let light = flagged_light
        .map(|(_, s)| s)
        .or(derived_light.map(|(_, s, _)| s));
    let [throttle, steer, brake] = controls;
    (
        SceneFacts {
            vehicles,
            walkers,
            traffic_light: light,
            stop_sign: flag_stop || derived_stop,
            junction: f.junction,
            command_near: f.command_near.unwrap_or(-1),
            next_command: f.next_command,
            target_distance: target[0].hypot(target[1]),
            throttle,
            steer,
            brake,
            speed: f.speed_or_zero() as f32,
        },
        check,
    )
}

/// BEV raster options (docs/method.md, "Waypoint attention"). Defaults: 180×180 at 0.25 m/px.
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

/// Number of BEV channels: vehicles (and static hazards), walkers, ego,
/// route/target, x, y.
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

/// The BEV raster B̃, `6 × S × S` row-major: channels [0 vehicles and
/// static hazards, 1 walkers, 2 ego, 3 route/target, 4 x metres, 5 y metres]. Boxes are filled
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

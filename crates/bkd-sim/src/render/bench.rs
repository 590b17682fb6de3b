//! A representative scene for benchmarking and eyeballing the renderer: a
//! four-way junction of two-lane-each-way roads (lanes 3.5 m, right-hand
//! traffic, CARLA's frame: x east, y south), sidewalks, lane markings, stop
//! lines and zebra crossings on every arm, 16 cars, 10 walkers, 4 traffic
//! lights (east–west red, north–south green), 8 buildings and 8 trees.
//!
//! The ego ([`BENCH_EGO_XY`], [`BENCH_EGO_YAW`]) drives east in the inner
//! eastbound lane, 34 m before the junction centre, with a red car 20 m
//! ahead in its lane.

use std::f32::consts::{FRAC_PI_2, PI};

use super::scene::{Box3, GroundPolygon, LightColor, RenderScene, Rgb, TrafficLightGfx};
use super::shapes::{vehicle_boxes, walker_boxes};

/// The bench ego's position (world metres): the inner eastbound lane.
pub const BENCH_EGO_XY: [f32; 2] = [-34.0, 1.75];
/// The bench ego's heading: east.
pub const BENCH_EGO_YAW: f32 = 0.0;

/// Asphalt.
pub const ASPHALT: Rgb = [72, 72, 76];
/// Sidewalk concrete.
pub const SIDEWALK: Rgb = [150, 146, 138];
/// White road paint.
pub const PAINT_WHITE: Rgb = [228, 228, 222];
/// Yellow road paint.
pub const PAINT_YELLOW: Rgb = [226, 186, 40];

/// Ground layers used by the bench scene (and suggested for the world).
pub mod layer {
    /// Sidewalks.
    pub const SIDEWALK: u8 = 1;
    /// Road surface.
    pub const ROAD: u8 = 2;
    /// Markings, crosswalks, stop lines.
    pub const MARKING: u8 = 3;
}

const ROAD_HALF: f32 = 7.0;
const ARM_END: f32 = 80.0;
const WALK_W: f32 = 3.0;
const STOP_X: f32 = -11.6;

fn rect(x0: f32, y0: f32, x1: f32, y1: f32, color: Rgb, layer: u8) -> GroundPolygon {
    GroundPolygon {
        points: vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]],
        color,
        layer,
    }
}

/// Rotates by `k` quarter turns (x → −y, y → x per turn), exactly.
fn quarter(p: [f32; 2], k: usize) -> [f32; 2] {
    (0..k % 4).fold(p, |[x, y], _| [-y, x])
}

/// Markings of the west arm (traffic approaching eastbound on y > 0).
fn west_arm_markings() -> Vec<GroundPolygon> {
    let m = layer::MARKING;
    let mut g = vec![
        // Double yellow centre line.
        rect(-ARM_END, -0.25, STOP_X, -0.13, PAINT_YELLOW, m),
        rect(-ARM_END, 0.13, STOP_X, 0.25, PAINT_YELLOW, m),
        // Solid edge lines.
        rect(-ARM_END, -6.85, STOP_X, -6.7, PAINT_WHITE, m),
        rect(-ARM_END, 6.7, STOP_X, 6.85, PAINT_WHITE, m),
        // Stop line across the approaching lanes.
        rect(STOP_X, 0.3, STOP_X + 0.4, 6.7, PAINT_WHITE, m),
    ];
    // Dashed lane dividers: 3 m paint, 6 m gap.
    let mut x = -ARM_END;
    while x + 3.0 < STOP_X - 2.0 {
        for y in [-3.5f32, 3.5] {
            g.push(rect(x, y - 0.075, x + 3.0, y + 0.075, PAINT_WHITE, m));
        }
        x += 9.0;
    }
    // Zebra crossing: bars along the traffic direction.
    let mut y = -6.5;
    while y + 0.5 <= 6.5 {
        g.push(rect(-10.8, y, -7.8, y + 0.5, PAINT_WHITE, m));
        y += 1.0;
    }
    g
}

fn push_car(boxes: &mut Vec<Box3>, xy: [f32; 2], yaw: f32, color: Rgb) {
    boxes.extend(vehicle_boxes(xy, yaw, [2.3, 1.0, 0.75], color));
}

/// Builds the bench scene (see the module doc). Deterministic.
pub fn bench_scene() -> RenderScene {
    let mut ground = Vec::new();
    // Sidewalk L's at the four corners.
    for (sx, sy) in [(1.0f32, 1.0f32), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
        let (a, b, e) = (ROAD_HALF, ROAD_HALF + WALK_W, ARM_END);
        let pts = [[a, a], [e, a], [e, b], [b, b], [b, e], [a, e]];
        ground.push(GroundPolygon {
            points: pts.iter().map(|p| [sx * p[0], sy * p[1]]).collect(),
            color: SIDEWALK,
            layer: layer::SIDEWALK,
        });
    }
    // The cross of roads.
    ground.push(rect(
        -ARM_END,
        -ROAD_HALF,
        ARM_END,
        ROAD_HALF,
        ASPHALT,
        layer::ROAD,
    ));
    ground.push(rect(
        -ROAD_HALF,
        -ARM_END,
        ROAD_HALF,
        ARM_END,
        ASPHALT,
        layer::ROAD,
    ));
    let west = west_arm_markings();
    for k in 0..4 {
        for g in &west {
            ground.push(GroundPolygon {
                points: g.points.iter().map(|&p| quarter(p, k)).collect(),
                ..g.clone()
            });
        }
    }

    let mut boxes = Vec::new();
    // Cars: (x, y, yaw, colour). Eastbound y > 0, westbound y < 0,
    // northbound x > 0, southbound x < 0.
    let cars: [(f32, f32, f32, Rgb); 16] = [
        (-14.0, 1.75, 0.0, [186, 22, 20]), // the lead car, 20 m ahead
        (-21.0, 5.25, 0.0, [30, 60, 150]),
        (-46.0, 5.25, 0.0, [220, 220, 215]),
        (30.0, 1.75, 0.0, [40, 40, 44]),
        (47.0, 5.25, 0.0, [120, 120, 128]),
        (-26.0, -1.75, PI, [200, 200, 196]),
        (-52.0, -5.25, PI, [20, 90, 60]),
        (14.5, -1.75, PI, [230, 200, 40]),
        (24.0, -5.25, PI, [100, 30, 120]),
        (1.75, 2.0, -FRAC_PI_2, [210, 110, 30]),
        (5.25, 21.0, -FRAC_PI_2, [60, 120, 190]),
        (1.75, 33.0, -FRAC_PI_2, [150, 150, 150]),
        (-1.75, -5.0, FRAC_PI_2, [25, 25, 30]),
        (-5.25, -26.0, FRAC_PI_2, [170, 40, 60]),
        (-1.75, -41.0, FRAC_PI_2, [235, 235, 235]),
        (-5.25, 40.0, FRAC_PI_2, [90, 70, 50]),
    ];
    for (x, y, yaw, c) in cars {
        push_car(&mut boxes, [x, y], yaw, c);
    }
    // Walkers on the sidewalks, one on the north crosswalk.
    let walkers: [(f32, f32, f32, Rgb); 10] = [
        (-20.0, 8.5, 0.0, [40, 60, 140]),
        (-30.0, 9.2, PI, [140, 40, 40]),
        (15.0, 8.5, 0.0, [30, 30, 30]),
        (20.0, -8.5, PI, [200, 180, 60]),
        (-9.0, 20.0, FRAC_PI_2, [60, 140, 60]),
        (9.0, -30.0, -FRAC_PI_2, [160, 80, 160]),
        (8.5, 15.0, FRAC_PI_2, [220, 220, 220]),
        (-3.0, -9.3, 0.0, [230, 90, 20]),
        (-8.5, -12.0, -FRAC_PI_2, [20, 120, 140]),
        (40.0, 9.0, PI, [120, 60, 30]),
    ];
    for (x, y, yaw, c) in walkers {
        boxes.extend(walker_boxes([x, y], yaw, [0.2, 0.25, 0.88], c));
    }
    // Buildings behind the sidewalks, two per corner block.
    let palette: [Rgb; 4] = [
        [196, 178, 150],
        [150, 150, 156],
        [150, 84, 64],
        [170, 186, 196],
    ];
    for (q, (sx, sy)) in [(1.0f32, 1.0f32), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
        .into_iter()
        .enumerate()
    {
        let h = [6.0, 9.0, 12.0, 15.0][q];
        boxes.push(Box3 {
            center: [sx * 36.0, sy * 20.0, 0.5 * h],
            half_extent: [15.0, 6.0, 0.5 * h],
            yaw: 0.0,
            color: palette[q],
        });
        let h2 = h * 0.7 + 3.0;
        boxes.push(Box3 {
            center: [sx * 20.0, sy * 44.0, 0.5 * h2],
            half_extent: [6.0, 12.0, 0.5 * h2],
            yaw: 0.0,
            color: palette[(q + 1) % 4],
        });
    }
    // Trees between sidewalks and buildings.
    for (x, y) in [
        (-60.0f32, 11.5f32),
        (-45.0, 11.5),
        (-25.0, 11.5),
        (25.0, 11.5),
        (45.0, 11.5),
        (-50.0, -11.5),
        (-30.0, -11.5),
        (30.0, -11.5),
    ] {
        boxes.push(Box3 {
            center: [x, y, 1.25],
            half_extent: [0.15, 0.15, 1.25],
            yaw: 0.0,
            color: [96, 70, 44],
        });
        boxes.push(Box3 {
            center: [x, y, 3.6],
            half_extent: [1.3, 1.3, 1.2],
            yaw: 0.5,
            color: [52, 110, 48],
        });
    }

    // One light per approach, on the far right corner, facing the traffic.
    let lights = (0..4)
        .map(|k| TrafficLightGfx {
            position: quarter([ROAD_HALF + 1.5, ROAD_HALF + 1.5], k),
            yaw: PI + k as f32 * FRAC_PI_2,
            height: 4.5,
            color: if k % 2 == 0 {
                LightColor::Red
            } else {
                LightColor::Green
            },
        })
        .collect();
    RenderScene {
        ground,
        boxes,
        lights,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_scene_has_the_advertised_content() {
        let s = bench_scene();
        assert_eq!(s.lights.len(), 4);
        // 16 cars and 10 walkers, two boxes each, + 8 buildings + 16 tree boxes.
        assert_eq!(s.boxes.len(), 32 + 20 + 8 + 16);
        assert!(s.ground.len() > 50);
        // The ego's light (west approach) is red and faces west.
        assert_eq!(s.lights[0].color, LightColor::Red);
        assert!(s.lights[0].position[0] > 0.0 && s.lights[0].position[1] > 0.0);
        assert_eq!(quarter([1.0, 2.0], 1), [-2.0, 1.0]);
    }
}

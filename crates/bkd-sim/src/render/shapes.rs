//! Box compositions for things the world draws often: a car (body + cabin),
//! a walker (body + head), and a traffic light expanded into a pole, a head
//! and three lamps. All in CARLA's world frame (see [`super::scene`]).

use super::scene::{Box3, LightColor, Rgb, TrafficLightGfx};

/// Colour of a car's windows.
pub const GLASS: Rgb = [38, 44, 54];
/// Colour of a walker's head.
pub const SKIN: Rgb = [205, 160, 125];
/// Colour of a traffic-light pole and head.
pub const LIGHT_HOUSING: Rgb = [32, 34, 36];

/// Half-width and half-depth of a traffic-light pole, metres.
pub const POLE_HALF_M: f32 = 0.09;
/// Half sizes of a traffic-light head (forward, right, up), metres: a head
/// 0.6 m wide and 1.44 m tall, larger than CARLA's so that a lamp stays a
/// few pixels wide at 40 m in a 400-pixel-wide image.
pub const HEAD_HALF_M: [f32; 3] = [0.16, 0.3, 0.72];
/// Radius of a lamp, metres.
pub const LAMP_RADIUS_M: f32 = 0.22;
/// Vertical distance between lamp centres, metres.
pub const LAMP_SPACING_M: f32 = 0.46;

/// A car as two boxes: a body of the full footprint and the lower 55 % of the
/// height, and a darker, narrower cabin on top, set back a little so that
/// front and rear read differently.
///
/// `half_extent` is the car's (half length, half width, half height), metres;
/// the car stands on the ground.
pub fn vehicle_boxes(
    center_xy: [f32; 2],
    yaw: f32,
    half_extent: [f32; 3],
    color: Rgb,
) -> [Box3; 2] {
    let [hl, hw, hh] = half_extent;
    let (s, c) = yaw.sin_cos();
    let body_h = 0.55 * hh;
    let cabin_h = hh - body_h;
    let back = -0.12 * hl;
    [
        Box3 {
            center: [center_xy[0], center_xy[1], body_h],
            half_extent: [hl, hw, body_h],
            yaw,
            color,
        },
        Box3 {
            center: [
                center_xy[0] + back * c,
                center_xy[1] + back * s,
                2.0 * body_h + cabin_h,
            ],
            half_extent: [0.55 * hl, 0.9 * hw, cabin_h],
            yaw,
            color: GLASS,
        },
    ]
}

/// A walker as two boxes: clothing from the ground to 85 % of the height and
/// a head on top. `half_extent` is (half depth, half width, half height).
pub fn walker_boxes(center_xy: [f32; 2], yaw: f32, half_extent: [f32; 3], color: Rgb) -> [Box3; 2] {
    let [hd, hw, hh] = half_extent;
    let body_h = 0.85 * hh;
    let head_h = hh - body_h;
    [
        Box3 {
            center: [center_xy[0], center_xy[1], body_h],
            half_extent: [hd, hw, body_h],
            yaw,
            color,
        },
        Box3 {
            center: [center_xy[0], center_xy[1], 2.0 * body_h + head_h],
            half_extent: [head_h.min(hd), head_h.min(hw), head_h],
            yaw,
            color: SKIN,
        },
    ]
}

/// One lamp of a traffic-light head: a disc facing `facing`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lamp {
    /// Centre, world metres.
    pub center: [f32; 3],
    /// Unit direction the lamp faces, in the ground plane.
    pub facing: [f32; 2],
    /// Radius, metres.
    pub radius: f32,
    /// Colour shown (bright when lit, dim otherwise).
    pub color: Rgb,
    /// Whether this lamp is the lit one.
    pub lit: bool,
}

/// A traffic light expanded into drawable parts.
#[derive(Debug, Clone, PartialEq)]
pub struct LightParts {
    /// The pole, from the ground to the top of the head.
    pub pole: Box3,
    /// The head (housing), mounted on the side of the pole that faces traffic.
    pub head: Box3,
    /// Red (top), yellow (middle), green (bottom).
    pub lamps: [Lamp; 3],
}

/// Bright colour of a lit lamp.
pub fn lamp_lit_color(c: LightColor) -> Rgb {
    match c {
        LightColor::Red => [255, 36, 24],
        LightColor::Yellow => [255, 196, 0],
        LightColor::Green => [30, 255, 90],
        LightColor::Off => [50, 50, 50],
    }
}

/// Expands a traffic light into a pole, a head and three lamps.
pub fn light_parts(light: &TrafficLightGfx) -> LightParts {
    let (s, c) = light.yaw.sin_cos();
    let [px, py] = light.position;
    let top = light.height + HEAD_HALF_M[2];
    let pole = Box3 {
        center: [px, py, 0.5 * top],
        half_extent: [POLE_HALF_M, POLE_HALF_M, 0.5 * top],
        yaw: light.yaw,
        color: LIGHT_HOUSING,
    };
    let off = POLE_HALF_M + HEAD_HALF_M[0];
    let hc = [px + off * c, py + off * s, light.height];
    let head = Box3 {
        center: hc,
        half_extent: HEAD_HALF_M,
        yaw: light.yaw,
        color: LIGHT_HOUSING,
    };
    let front = HEAD_HALF_M[0] + 0.02;
    let lamp = |k: usize, which: LightColor, dim: Rgb| {
        let lit = light.color == which;
        Lamp {
            center: [
                hc[0] + front * c,
                hc[1] + front * s,
                hc[2] + LAMP_SPACING_M * (1.0 - k as f32),
            ],
            facing: [c, s],
            radius: LAMP_RADIUS_M,
            color: if lit { lamp_lit_color(which) } else { dim },
            lit,
        }
    };
    LightParts {
        pole,
        head,
        lamps: [
            lamp(0, LightColor::Red, [70, 22, 20]),
            lamp(1, LightColor::Yellow, [70, 58, 16]),
            lamp(2, LightColor::Green, [18, 64, 30]),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn car_parts_stand_on_the_ground() {
        let [body, cabin] = vehicle_boxes([1.0, 2.0], 0.0, [2.3, 1.0, 0.75], [200, 0, 0]);
        assert!((body.center[2] - body.half_extent[2]).abs() < 1e-6);
        let top = cabin.center[2] + cabin.half_extent[2];
        assert!((top - 1.5).abs() < 1e-5);
        assert!(cabin.center[0] < body.center[0], "cabin set back");
    }

    #[test]
    fn light_head_faces_yaw_and_lamp_order() {
        let l = TrafficLightGfx {
            position: [0.0, 0.0],
            yaw: std::f32::consts::PI,
            height: 4.0,
            color: LightColor::Green,
        };
        let p = light_parts(&l);
        assert!(p.head.center[0] < 0.0, "head on the west side, facing west");
        assert!(p.lamps[0].center[2] > p.lamps[2].center[2]);
        assert!(p.lamps[2].lit && !p.lamps[0].lit);
        assert!(p.lamps[0].center[0] < p.head.center[0]);
    }
}

//! What the renderer draws, in CARLA's left-handed world frame: x east,
//! y south, z up, metres; yaw in radians from +x toward +y (clockwise seen
//! from above), so a heading `yaw` points along `(cos yaw, sin yaw)` and the
//! right-hand side of that heading is `(−sin yaw, cos yaw)`.

/// An RGB colour.
pub type Rgb = [u8; 3];

/// A flat, convex or concave simple polygon lying on the ground plane.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundPolygon {
    /// Corners `(x, y)` in order (either winding), world metres.
    pub points: Vec<[f32; 2]>,
    /// Colour.
    pub color: Rgb,
    /// Drawing layer: higher layers are painted over lower ones (road over
    /// grass, markings over road). Geometrically all lie at z = 0.
    pub layer: u8,
}

/// An oriented, shaded 3-D box (a vehicle, a pedestrian, a pole).
#[derive(Debug, Clone, PartialEq)]
pub struct Box3 {
    /// Centre `(x, y, z)`, world metres (z of the box centre, so a box on the
    /// ground has `z = half_extent[2]`).
    pub center: [f32; 3],
    /// Half sizes along the box's own forward, right and up axes, metres.
    pub half_extent: [f32; 3],
    /// Heading, radians (see the module doc).
    pub yaw: f32,
    /// Base colour; faces are shaded by their orientation.
    pub color: Rgb,
}

/// The colour a traffic-light head shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LightColor {
    /// Red.
    Red,
    /// Yellow.
    Yellow,
    /// Green.
    Green,
    /// Dark (off).
    Off,
}

/// A traffic light: a pole with a head facing the traffic it controls.
#[derive(Debug, Clone, PartialEq)]
pub struct TrafficLightGfx {
    /// Foot of the pole `(x, y)`, world metres.
    pub position: [f32; 2],
    /// Direction the lamp faces (toward the approaching traffic), radians.
    pub yaw: f32,
    /// Height of the head's centre above ground, metres.
    pub height: f32,
    /// What it shows.
    pub color: LightColor,
}

/// Everything visible at one instant.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RenderScene {
    /// Ground polygons (grass/sidewalk/road/markings/crosswalks/stop lines).
    pub ground: Vec<GroundPolygon>,
    /// Boxes (vehicles, walkers, parked cars, poles, buildings).
    pub boxes: Vec<Box3>,
    /// Traffic lights.
    pub lights: Vec<TrafficLightGfx>,
}

/// A pinhole camera in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Optical centre `(x, y, z)`, world metres.
    pub position: [f32; 3],
    /// Heading of the optical axis, radians (see the module doc).
    pub yaw: f32,
    /// Pitch, radians, positive looking up.
    pub pitch: f32,
    /// Horizontal field of view, degrees (Bench2Drive's cameras: 70).
    pub fov_deg: f32,
}

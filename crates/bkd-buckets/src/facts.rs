//! Scene facts: the plain numbers a planning-state rule reads. `bkd-data`
//! fills one per sample from the annotation of its current frame; the
//! labelling rules of this crate turn them into class labels. Everything is
//! in the ego frame at the current time (metres, x forward, y right).

use serde::{Deserialize, Serialize};

/// State of a traffic light (CARLA's enum: Red 0, Yellow 1, Green 2, Off 3,
/// Unknown 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LightState {
    /// Red (CARLA 0).
    Red,
    /// Yellow (CARLA 1).
    Yellow,
    /// Green (CARLA 2).
    Green,
    /// Off (CARLA 3).
    Off,
    /// Unknown (CARLA 4).
    Unknown,
}

/// The ego's relation to a junction, where the data states it explicitly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JunctionState {
    /// Not at a junction.
    No,
    /// Approaching one.
    Approaching,
    /// Inside one.
    InJunction,
}

/// What one frame says about the scene, for the planning-state rules.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SceneFacts {
    /// Centres of the other vehicles (dynamic and static; not the ego), ego
    /// frame, metres. All annotated ones (the data covers ~100 m).
    pub vehicles: Vec<[f32; 2]>,
    /// Centres of the walkers, ego frame, metres.
    pub walkers: Vec<[f32; 2]>,
    /// State of the nearest traffic light with `affects_ego`; `None` if no
    /// light affects the ego.
    pub traffic_light: Option<LightState>,
    /// A stop sign affects the ego (a `traffic_sign` whose `type_id`
    /// contains "stop" with `affects_ego`).
    pub stop_sign: bool,
    /// The data's explicit junction field, when it has one.
    pub junction: Option<JunctionState>,
    /// `command_near` (CARLA RoadOption value).
    pub command_near: i64,
    /// `next_command` (CARLA RoadOption value), the command fed to TCP.
    pub next_command: i64,
    /// Distance from the ego to the target point, metres.
    pub target_distance: f32,
    /// Expert throttle in [0, 1].
    pub throttle: f32,
    /// Expert steer in [−1, 1].
    pub steer: f32,
    /// Expert brake in [0, 1].
    pub brake: f32,
    /// Ego speed, m/s.
    pub speed: f32,
}

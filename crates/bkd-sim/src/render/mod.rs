//! Camera and top-down rendering of the synthetic world.
//!
//! The world hands the renderer a [`scene::RenderScene`] (flat ground
//! polygons, shaded boxes, traffic lights) in CARLA's world frame; the
//! renderer knows nothing of agents or rules.

pub mod scene;

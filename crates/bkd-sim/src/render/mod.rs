//! Camera and top-down rendering of the synthetic world.
//!
//! The world hands the renderer a [`scene::RenderScene`] (flat ground
//! polygons, shaded boxes, traffic lights) in CARLA's world frame
//! (`World::render_scene`, in `world_scene.rs`, the one file here that
//! knows the world); the rest of the renderer knows nothing of agents or
//! rules.
//!
//! * [`rig`]: the camera model (pose → `world2cam`, intrinsics, the
//!   projection of a point) and Bench2Drive's three-camera rig.
//! * [`camera`]: the pinhole rasteriser ([`camera::render_camera`],
//!   [`camera::Renderer`]).
//! * [`ground`]: the spatial index over ground polygons.
//! * [`shapes`]: cars, walkers and traffic lights as boxes.
//! * [`topdown`]: a top-down PNG of a route for people.
//! * [`bench`](mod@bench): a representative junction scene, [`bench_scene`].

pub mod bench;
pub mod camera;
pub mod error;
mod font;
pub mod ground;
pub mod rig;
pub mod scene;
pub mod shapes;
pub mod topdown;
mod world_scene;

pub use bench::bench_scene;
pub use error::RenderError;

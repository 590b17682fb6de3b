//! Camera and top-down rendering of the synthetic world.
//!
//! The world hands the renderer a [`scene::RenderScene`] (flat ground
//! polygons, shaded boxes, traffic lights) in CARLA's world frame; the
//! renderer knows nothing of agents or rules.
//!
//! * [`camera`]: the pinhole rasteriser ([`camera::render_camera`],
//!   [`camera::Renderer`]), the Bench2Drive rig and its matrices.
//! * [`ground`]: the spatial index over ground polygons.
//! * [`shapes`]: cars, walkers and traffic lights as boxes.
//! * [`topdown`]: a top-down PNG of a route for people.
//! * [`bench`](mod@bench): a representative junction scene, [`bench_scene`].

pub mod bench;
pub mod camera;
pub mod error;
mod font;
pub mod ground;
pub mod scene;
pub mod shapes;
pub mod topdown;

pub use bench::bench_scene;
pub use error::RenderError;

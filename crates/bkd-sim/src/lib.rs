//! `bkd-sim`: a small synthetic driving world, a stand-in for CARLA (not a
//! replacement): it records expert drives as Bench2Drive-layout clips and
//! scores planners closed loop with Bench2Drive's metrics
//! (`reference/bench2drive.md`).

pub mod render;

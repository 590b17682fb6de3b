//! TCP's input and output layout, defined once for every crate
//! (`docs/models.md`; the Bench2Drive TCP reference, `TCP/data.py` and
//! `TCP/model.py`).
//!
//! The measurement vector is
//! `state = [speed / SPEED_SCALE, target_x, target_y, command one-hot(6)]`
//! ([`STATE_DIM`] = 9 values, indices [`STATE_SPEED`], [`STATE_TARGET`],
//! [`STATE_COMMAND`]); the speed branch predicts `speed / SPEED_SCALE` as
//! well. The expert-feature heads regress the [`FEATURE_DIM`] = 1536-d
//! feature of Bench2Drive's Think2Drive expert.

use std::ops::Range;

/// Speed normalisation of the reference: `state[0] = speed / 12` (m/s).
pub const SPEED_SCALE: f32 = 12.0;

/// Length of the measurement vector.
pub const STATE_DIM: usize = 9;

/// Index of `speed / SPEED_SCALE` in the state.
pub const STATE_SPEED: usize = 0;

/// Indices of the ego-frame target point (x forward, y right; metres).
pub const STATE_TARGET: Range<usize> = 1..3;

/// Indices of the command one-hot.
pub const STATE_COMMAND: Range<usize> = 3..9;

/// Number of commands in the one-hot (CARLA RoadOptions 1..6).
pub const NUM_COMMANDS: usize = 6;

/// Length of the expert feature (Think2Drive's), fixed by the data.
pub const FEATURE_DIM: usize = 1536;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_consistent() {
        assert_eq!(STATE_COMMAND.len(), NUM_COMMANDS);
        assert_eq!(STATE_COMMAND.end, STATE_DIM);
        assert_eq!(STATE_TARGET.start, STATE_SPEED + 1);
        assert_eq!(STATE_TARGET.end, STATE_COMMAND.start);
    }
}

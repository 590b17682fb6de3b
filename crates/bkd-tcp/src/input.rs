//! TCP's measurement input (docs/models.md, "TCP inputs"):
//! `state = [speed / 12, target_x, target_y, command one-hot(6)]`, and
//! [`TcpInput`], what one TCP pass reads.

pub use bkd_core::tcp_io::{SPEED_SCALE, STATE_DIM};
use tch::Tensor;

/// Index 0..6 of a CARLA RoadOption value in TCP's command one-hot.
///
/// RoadOption: VOID −1, LEFT 1, RIGHT 2, STRAIGHT 3, LANEFOLLOW 4,
/// CHANGELANELEFT 5, CHANGELANERIGHT 6. As the reference does, a negative
/// value becomes LANEFOLLOW (4); then 1 is subtracted. Values 0 and > 6 do
/// not exist in CARLA and give `None`.
pub fn command_index(command: i64) -> Option<usize> {
    let c = if command < 0 { 4 } else { command };
    (1..=6).contains(&c).then(|| (c - 1) as usize)
}

/// The 9-d state: `[speed/12, target_x, target_y, one-hot(command)]`.
///
/// `speed` in m/s; `target` is the ego-frame target point in metres (x
/// forward, y right), not normalised. `None` for an invalid command.
pub fn state_vector(speed: f32, target: [f32; 2], command: i64) -> Option<[f32; STATE_DIM]> {
    let idx = command_index(command)?;
    let mut s = [0f32; STATE_DIM];
    s[0] = speed / SPEED_SCALE;
    s[1] = target[0];
    s[2] = target[1];
    s[3 + idx] = 1.0;
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_mapping_matches_reference() {
        assert_eq!(command_index(-1), Some(3)); // VOID -> LANEFOLLOW
        assert_eq!(command_index(1), Some(0));
        assert_eq!(command_index(4), Some(3));
        assert_eq!(command_index(6), Some(5));
        assert_eq!(command_index(0), None);
        assert_eq!(command_index(7), None);
    }

    #[test]
    fn state_layout() {
        let s = state_vector(6.0, [10.0, -2.0], 2).unwrap();
        assert_eq!(s, [0.5, 10.0, -2.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    }
}

/// What one TCP pass reads. `B` is the batch.
#[derive(Debug)]
pub struct TcpInput {
    /// B×3×H×W, ImageNet-normalised.
    pub image: Tensor,
    /// B×9 measurement vector ([`bkd_core::tcp_io`]).
    pub state: Tensor,
    /// B×2 ego-frame target point, metres.
    pub target_point: Tensor,
}

impl TcpInput {
    /// The batch size B.
    pub fn len(&self) -> usize {
        self.image.size().first().copied().unwrap_or(0) as usize
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

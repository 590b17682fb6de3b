//! The discrete action table of Bench2Drive's TCP (upstream's
//! `Discrete_Actions_DICT`, Bench2DriveZoo `tcp/admlp`, `TCP/model.py`): 39
//! (throttle, steer, brake, reverse) entries.
//! The control branch predicts logits over these; its action is the argmax.

/// One discrete action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action {
    /// Throttle in [0, 1].
    pub throttle: f32,
    /// Steer in [−1, 1] (positive = right).
    pub steer: f32,
    /// Brake in [0, 1].
    pub brake: f32,
    /// Reverse gear.
    pub reverse: bool,
}

/// Number of discrete actions.
pub const NUM_ACTIONS: usize = 39;

const fn a(throttle: f32, steer: f32, brake: f32, reverse: bool) -> Action {
    Action {
        throttle,
        steer,
        brake,
        reverse,
    }
}

/// The table, index → action.
pub const ACTION_TABLE: [Action; NUM_ACTIONS] = [
    a(0.0, 0.0, 1.0, false),
    // 1–9: throttle 0.7
    a(0.7, -0.5, 0.0, false),
    a(0.7, -0.3, 0.0, false),
    a(0.7, -0.2, 0.0, false),
    a(0.7, -0.1, 0.0, false),
    a(0.7, 0.0, 0.0, false),
    a(0.7, 0.1, 0.0, false),
    a(0.7, 0.2, 0.0, false),
    a(0.7, 0.3, 0.0, false),
    a(0.7, 0.5, 0.0, false),
    // 10–20: throttle 0.3
    a(0.3, -0.7, 0.0, false),
    a(0.3, -0.5, 0.0, false),
    a(0.3, -0.3, 0.0, false),
    a(0.3, -0.2, 0.0, false),
    a(0.3, -0.1, 0.0, false),
    a(0.3, 0.0, 0.0, false),
    a(0.3, 0.1, 0.0, false),
    a(0.3, 0.2, 0.0, false),
    a(0.3, 0.3, 0.0, false),
    a(0.3, 0.5, 0.0, false),
    a(0.3, 0.7, 0.0, false),
    // 21–24: coasting, steering left
    a(0.0, -1.0, 0.0, false),
    a(0.0, -0.6, 0.0, false),
    a(0.0, -0.3, 0.0, false),
    a(0.0, -0.1, 0.0, false),
    // 25: full throttle
    a(1.0, 0.0, 0.0, false),
    // 26–29: coasting, steering right
    a(0.0, 0.1, 0.0, false),
    a(0.0, 0.3, 0.0, false),
    a(0.0, 0.6, 0.0, false),
    a(0.0, 1.0, 0.0, false),
    // 30–38: reverse at throttle 0.5
    a(0.5, -0.5, 0.0, true),
    a(0.5, -0.3, 0.0, true),
    a(0.5, -0.2, 0.0, true),
    a(0.5, -0.1, 0.0, true),
    a(0.5, 0.0, 0.0, true),
    a(0.5, 0.1, 0.0, true),
    a(0.5, 0.2, 0.0, true),
    a(0.5, 0.3, 0.0, true),
    a(0.5, 0.5, 0.0, true),
];

/// The table entry nearest to a recorded control: among entries with the
/// same `reverse` flag, the one with the smallest squared Euclidean distance
/// over (throttle, steer, brake); ties go to the lower index. Used as the
/// action label where the data has no expert assessment.
pub fn nearest_action(throttle: f32, steer: f32, brake: f32, reverse: bool) -> usize {
    let d = |x: &Action| {
        (x.throttle - throttle).powi(2) + (x.steer - steer).powi(2) + (x.brake - brake).powi(2)
    };
    let mut best = (usize::MAX, f32::INFINITY);
    for (i, x) in ACTION_TABLE.iter().enumerate() {
        if x.reverse == reverse && d(x) < best.1 {
            best = (i, d(x));
        }
    }
    best.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_shape() {
        assert_eq!(ACTION_TABLE.iter().filter(|x| x.reverse).count(), 9);
        assert_eq!(ACTION_TABLE[0], a(0.0, 0.0, 1.0, false));
        assert_eq!(ACTION_TABLE[25], a(1.0, 0.0, 0.0, false));
        assert_eq!(ACTION_TABLE[14].steer, -0.1);
        assert_eq!(ACTION_TABLE[38].steer, 0.5);
    }

    #[test]
    fn nearest_entries() {
        assert_eq!(nearest_action(0.0, 0.0, 1.0, false), 0);
        assert_eq!(nearest_action(0.68, 0.02, 0.0, false), 5);
        assert_eq!(nearest_action(0.3, 0.69, 0.0, false), 20);
        assert_eq!(nearest_action(0.5, 0.0, 0.0, true), 34);
    }
}

//! Traffic signals: the states and cycle of a signalised junction, and the
//! lights the ego's approach switches ([`SignalTrigger`]); re-exported by
//! [`crate::world`].

use crate::agents::Trigger;
use crate::world::World;

/// A traffic-light state (CARLA enum values in [`LightState::carla`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LightState {
    /// Red (0).
    Red,
    /// Yellow (1).
    Yellow,
    /// Green (2).
    Green,
}

impl LightState {
    /// CARLA's `TrafficLightState` integer: Red 0, Yellow 1, Green 2.
    pub fn carla(self) -> i64 {
        match self {
            LightState::Red => 0,
            LightState::Yellow => 1,
            LightState::Green => 2,
        }
    }
}

/// The cycle of a signalised junction: group 0 (east–west) is green in
/// `[0, g)`, yellow in `[g, g+y)`; after an all-red `r`, group 1 runs the
/// same; period `2(g+y+r)`; local time `t + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalTiming {
    /// Phase offset, seconds.
    pub offset: f64,
    /// Green, seconds.
    pub green: f64,
    /// Yellow, seconds.
    pub yellow: f64,
    /// All red, seconds.
    pub all_red: f64,
}

impl SignalTiming {
    /// The state of a phase group at time `t`.
    pub fn state(&self, group: u8, t: f64) -> LightState {
        let half = self.green + self.yellow + self.all_red;
        let tau = (t + self.offset).rem_euclid(2.0 * half) - if group == 0 { 0.0 } else { half };
        let tau = tau.rem_euclid(2.0 * half);
        if tau < self.green {
            LightState::Green
        } else if tau < self.green + self.yellow {
            LightState::Yellow
        } else {
            LightState::Red
        }
    }
}

/// A light that the ego turns: when `trigger` fires while phase group
/// `group` of junction `node` is green, the junction's cycle is shifted so
/// that the group turns yellow at once (red [`SignalTiming::yellow`] s
/// later), as Bench2Drive's signalised scenarios switch the ego's light as
/// it arrives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalTrigger {
    /// The junction node.
    pub node: usize,
    /// The ego's phase group.
    pub group: u8,
    /// What sets it off.
    pub trigger: Trigger,
    /// True once it has fired.
    pub fired: bool,
}

impl World {
    pub(crate) fn step_signal_triggers(&mut self) {
        let ego = self.ego;
        for k in 0..self.signal_triggers.len() {
            let st = self.signal_triggers[k];
            if self.triggers_frozen || st.fired || !st.trigger.fires(ego.pos, ego.yaw, ego.speed) {
                continue;
            }
            self.signal_triggers[k].fired = true;
            let Some(Some(tm)) = self.timing.get(st.node).copied() else {
                continue;
            };
            if tm.state(st.group, self.t) != LightState::Green {
                continue;
            }
            let half = tm.green + tm.yellow + tm.all_red;
            let offset = (tm.green + st.group as f64 * half - self.t).rem_euclid(2.0 * half);
            self.timing[st.node] = Some(SignalTiming { offset, ..tm });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signal_cycle() {
        let tm = SignalTiming {
            offset: 0.0,
            green: 10.0,
            yellow: 3.0,
            all_red: 2.0,
        };
        assert_eq!(tm.state(0, 5.0), LightState::Green);
        assert_eq!(tm.state(0, 11.0), LightState::Yellow);
        assert_eq!(tm.state(1, 5.0), LightState::Red);
        assert_eq!(tm.state(1, 16.0), LightState::Green);
        assert_eq!(tm.state(0, 16.0), LightState::Red);
        assert_eq!(tm.state(0, 30.0), LightState::Green);
    }
}

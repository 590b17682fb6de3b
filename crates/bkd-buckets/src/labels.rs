//! Planning-state labels from scene facts (docs/method.md, "Planning states", table):
//! one rule function per variable, and [`PlanningStates::labels`], the B×M
//! label tensor the VIB loss reads (`crate::loss::vib_loss`).
//!
//! Conventions (ego frame, metres): "within r" is `‖centre‖ ≤ r`
//! (Euclidean, centre of the box); CARLA RoadOption values: LEFT 1, RIGHT 2,
//! STRAIGHT 3, LANEFOLLOW 4, CHANGELANELEFT 5, CHANGELANERIGHT 6.

use tch::Tensor;

use crate::facts::{JunctionState, LightState, SceneFacts};
use crate::spec::{AtEdge, BucketSpec, Corridor, PlanningStates, Variable};
use crate::{Error, Result};

/// RoadOption values that mean a junction manoeuvre: LEFT, RIGHT, STRAIGHT.
pub const JUNCTION_COMMANDS: [i64; 3] = [1, 2, 3];
/// RoadOption CHANGELANELEFT.
pub const CHANGE_LANE_LEFT: i64 = 5;
/// RoadOption CHANGELANERIGHT.
pub const CHANGE_LANE_RIGHT: i64 = 6;

/// Bucket index of `value`: the number of edges it has passed. With
/// [`AtEdge::Upper`] `value ≥ e` passes `e`; with [`AtEdge::Lower`] only
/// `value > e` does. `edges` must be increasing.
///
/// Value and edges are compared in f32, the precision of the scene facts,
/// so that an edge written `0.35` is exactly where a fact of `0.35f32` sits
/// (in f64, `0.35f32` is 0.3499999940…, below the edge).
pub fn bucket(value: f64, edges: &[f64], at_edge: AtEdge) -> i64 {
    let v = value as f32;
    edges
        .iter()
        .filter(|&&e| match at_edge {
            AtEdge::Upper => v >= e as f32,
            AtEdge::Lower => v > e as f32,
        })
        .count() as i64
}

/// A distance parameter rounded to the facts' f32 precision (see [`bucket`]).
fn f32_precision(x: f64) -> f64 {
    f64::from(x as f32)
}

/// Number of points whose distance from the ego is at most `radius`.
pub fn count_within(points: &[[f32; 2]], radius: f64) -> usize {
    points.iter().filter(|p| within(p, radius)).count()
}

fn within(p: &[f32; 2], radius: f64) -> bool {
    let (x, y) = (f64::from(p[0]), f64::from(p[1]));
    let r = f32_precision(radius);
    x * x + y * y <= r * r
}

/// Whether a point lies in the driving corridor (strict: `x_min < x < x_max`,
/// `|y| < half_width`).
pub fn in_corridor(p: &[f32; 2], c: &Corridor) -> bool {
    let (x, y) = (f64::from(p[0]), f64::from(p[1]));
    f32_precision(c.x_min) < x
        && x < f32_precision(c.x_max)
        && y.abs() < f32_precision(c.half_width)
}

/// Pedestrians (BucketKD): 0 none (no walker within `radius`), 1
/// crosswalk-involved (at least one walker within `radius` is inside the
/// corridor), 2 roadside (walkers within `radius`, none in the corridor).
/// A walker in the corridor but beyond `radius` does not count.
pub fn pedestrian_zone_class(walkers: &[[f32; 2]], radius: f64, corridor: &Corridor) -> i64 {
    let mut near = walkers.iter().filter(|p| within(p, radius)).peekable();
    if near.peek().is_none() {
        return 0;
    }
    if near.any(|p| in_corridor(p, corridor)) {
        1
    } else {
        2
    }
}

/// Traffic light (BucketKD): 0 absent, 1 red, 2 yellow, 3 green. A light
/// that affects the ego but is Off or Unknown shows no signal and counts as
/// absent.
pub fn light_class(light: Option<LightState>) -> i64 {
    match light {
        Some(LightState::Red) => 1,
        Some(LightState::Yellow) => 2,
        Some(LightState::Green) => 3,
        Some(LightState::Off | LightState::Unknown) | None => 0,
    }
}

/// Traffic light (PlanKD): 0 none affecting the ego, 1 affecting and not
/// red (yellow, green, off, unknown), 2 red.
pub fn light_red_class(light: Option<LightState>) -> i64 {
    match light {
        None => 0,
        Some(LightState::Red) => 2,
        Some(_) => 1,
    }
}

/// Junction: 0 no, 1 approaching, 2 in-junction. The data's explicit
/// junction field when present; otherwise in-junction if `command_near` is
/// LEFT/RIGHT/STRAIGHT, approaching if `next_command` is one of those and
/// `target_distance ≤ approach_distance`, else no.
pub fn junction_class(f: &SceneFacts, approach_distance: f64) -> i64 {
    match f.junction {
        Some(JunctionState::No) => 0,
        Some(JunctionState::Approaching) => 1,
        Some(JunctionState::InJunction) => 2,
        None if JUNCTION_COMMANDS.contains(&f.command_near) => 2,
        None if JUNCTION_COMMANDS.contains(&f.next_command)
            && f.target_distance <= approach_distance as f32 =>
        {
            1
        }
        None => 0,
    }
}

/// In junction (PlanKD): 1 when [`junction_class`] says in-junction (the
/// approach distance plays no part), else 0.
pub fn in_junction_class(f: &SceneFacts) -> i64 {
    i64::from(junction_class(f, 0.0) == 2)
}

/// Stop sign: 1 when one affects the ego, else 0.
pub fn stop_sign_class(f: &SceneFacts) -> i64 {
    i64::from(f.stop_sign)
}

/// Lane-change intent: 0 none, 1 left (CHANGELANELEFT, 5), 2 right
/// (CHANGELANERIGHT, 6), read from `next_command`: the command TCP is fed
/// (its intent), whereas `command_near` is the route point the ego is
/// already at.
pub fn lane_change_class(next_command: i64) -> i64 {
    match next_command {
        CHANGE_LANE_LEFT => 1,
        CHANGE_LANE_RIGHT => 2,
        _ => 0,
    }
}

fn finite(sample: usize, field: &'static str, v: f32) -> Result<f64> {
    if v.is_finite() {
        Ok(f64::from(v))
    } else {
        Err(Error::BadFacts {
            sample,
            field,
            detail: format!("{v} is not finite"),
        })
    }
}

fn finite_points(sample: usize, field: &'static str, pts: &[[f32; 2]]) -> Result<()> {
    match pts
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        None => Ok(()),
        Some(i) => Err(Error::BadFacts {
            sample,
            field,
            detail: format!("point {i} = {:?} is not finite", pts[i]),
        }),
    }
}

/// The scalar a continuous variable reads (`None` for categorical ones).
/// `sample` only names the sample in errors.
pub fn continuous_value(
    variable: Variable,
    f: &SceneFacts,
    radius: f64,
    sample: usize,
) -> Result<Option<f64>> {
    Ok(Some(match variable {
        Variable::VehicleCount => {
            finite_points(sample, "vehicles", &f.vehicles)?;
            count_within(&f.vehicles, radius) as f64
        }
        Variable::WalkerCount => {
            finite_points(sample, "walkers", &f.walkers)?;
            count_within(&f.walkers, radius) as f64
        }
        Variable::Brake => finite(sample, "brake", f.brake)?,
        Variable::Throttle => finite(sample, "throttle", f.throttle)?,
        Variable::AbsSteer => finite(sample, "steer", f.steer)?.abs(),
        Variable::Speed => finite(sample, "speed", f.speed)?,
        _ => return Ok(None),
    }))
}

impl BucketSpec {
    /// This state's class for one sample (the spec must be valid; see
    /// [`BucketSpec::validate`]). `sample` only names the sample in errors.
    pub fn label(&self, f: &SceneFacts, sample: usize) -> Result<i64> {
        let radius = self.radius_or_default();
        if let Some(v) = continuous_value(self.variable, f, radius, sample)? {
            let edges = self.edges.as_deref().unwrap_or(&[]);
            return Ok(bucket(v, edges, self.at_edge.unwrap_or_default()));
        }
        Ok(match self.variable {
            Variable::PedestrianZone => {
                finite_points(sample, "walkers", &f.walkers)?;
                pedestrian_zone_class(&f.walkers, radius, &self.corridor_or_default())
            }
            Variable::Light => light_class(f.traffic_light),
            Variable::LightRed => light_red_class(f.traffic_light),
            Variable::Junction => {
                if f.junction.is_none() && JUNCTION_COMMANDS.contains(&f.next_command) {
                    finite(sample, "target_distance", f.target_distance)?;
                }
                junction_class(f, self.approach_or_default())
            }
            Variable::InJunction => in_junction_class(f),
            Variable::StopSign => stop_sign_class(f),
            Variable::LaneChange => lane_change_class(f.next_command),
            // Continuous variables returned above.
            _ => 0,
        })
    }
}

impl PlanningStates {
    /// Labels of every sample, row-major B×M (`out[b·M + m]`).
    pub fn label_rows(&self, facts: &[SceneFacts]) -> Result<Vec<i64>> {
        self.validate(&format!("planning states '{}'", self.name))?;
        let mut out = Vec::with_capacity(facts.len() * self.len());
        for (i, f) in facts.iter().enumerate() {
            for s in &self.states {
                out.push(s.label(f, i)?);
            }
        }
        Ok(out)
    }

    /// The B×M label tensor (i64, CPU; move it to the model's device):
    /// column m is state m's class index in `0..group_sizes()[m]`.
    pub fn labels(&self, facts: &[SceneFacts]) -> Result<Tensor> {
        let rows = self.label_rows(facts)?;
        Ok(Tensor::from_slice(&rows).view([facts.len() as i64, self.len() as i64]))
    }

    /// Per state, how many samples fall in each class (for reports and for
    /// checking fitted edges).
    pub fn class_counts(&self, facts: &[SceneFacts]) -> Result<Vec<Vec<usize>>> {
        let rows = self.label_rows(facts)?;
        let m = self.len();
        let mut counts: Vec<Vec<usize>> = self
            .states
            .iter()
            .map(|s| vec![0; s.num_classes()])
            .collect();
        for (k, &l) in rows.iter().enumerate() {
            if let Some(c) = counts[k % m].get_mut(l as usize) {
                *c += 1;
            }
        }
        Ok(counts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn facts() -> SceneFacts {
        SceneFacts {
            command_near: 4,
            next_command: 4,
            target_distance: 50.0,
            ..SceneFacts::default()
        }
    }

    /// Label of the state named `name` in `set` for `f`.
    fn lab(set: &PlanningStates, name: &str, f: &SceneFacts) -> i64 {
        let s = set.states.iter().find(|s| s.name == name).unwrap();
        s.label(f, 0).unwrap()
    }

    #[test]
    fn bucket_boundaries_both_sides() {
        let e = [0.05, 0.5];
        assert_eq!(bucket(0.0, &e, AtEdge::Upper), 0);
        assert_eq!(bucket(0.049, &e, AtEdge::Upper), 0);
        assert_eq!(bucket(0.05, &e, AtEdge::Upper), 1);
        assert_eq!(bucket(0.4999, &e, AtEdge::Upper), 1);
        assert_eq!(bucket(0.5, &e, AtEdge::Upper), 2);
        assert_eq!(bucket(0.05, &e, AtEdge::Lower), 0);
        assert_eq!(bucket(0.5, &e, AtEdge::Lower), 1);
        assert_eq!(bucket(0.51, &e, AtEdge::Lower), 2);
    }

    #[test]
    fn bucketkd_vehicles_every_class_and_radius_boundary() {
        let b = PlanningStates::bucketkd();
        let mut f = facts();
        // Far vehicles (beyond 20 m) do not count; one exactly at 20 m does.
        f.vehicles = vec![[30.0, 0.0], [0.0, -20.5]];
        assert_eq!(lab(&b, "nearby_vehicles", &f), 0);
        f.vehicles.push([12.0, 16.0]); // ‖·‖ = 20 exactly
        assert_eq!(lab(&b, "nearby_vehicles", &f), 1);
        f.vehicles.push([-5.0, 1.0]);
        assert_eq!(lab(&b, "nearby_vehicles", &f), 2);
        f.vehicles.push([1.0, 1.0]);
        assert_eq!(lab(&b, "nearby_vehicles", &f), 2); // 3 → few
        f.vehicles.push([2.0, 1.0]);
        assert_eq!(lab(&b, "nearby_vehicles", &f), 3); // 4 → many
        f.vehicles.extend([[3.0, 0.0]; 5]);
        assert_eq!(lab(&b, "nearby_vehicles", &f), 3);
    }

    #[test]
    fn bucketkd_pedestrians_corridor_rule() {
        let b = PlanningStates::bucketkd();
        let mut f = facts();
        assert_eq!(lab(&b, "pedestrians", &f), 0);
        f.walkers = vec![[25.0, 0.0]]; // beyond 20 m
        assert_eq!(lab(&b, "pedestrians", &f), 0);
        f.walkers = vec![[5.0, 3.5]]; // |y| = 3.5 is outside the corridor
        assert_eq!(lab(&b, "pedestrians", &f), 2);
        f.walkers = vec![[0.0, 1.0]]; // x = 0 is outside (0 < x)
        assert_eq!(lab(&b, "pedestrians", &f), 2);
        f.walkers = vec![[-3.0, 0.0]]; // behind: roadside
        assert_eq!(lab(&b, "pedestrians", &f), 2);
        f.walkers.push([10.0, -3.4]); // in the corridor
        assert_eq!(lab(&b, "pedestrians", &f), 1);
        // In the corridor but beyond the radius: not counted.
        f.walkers = vec![[19.9, 3.4]];
        assert_eq!(lab(&b, "pedestrians", &f), 0);
    }

    #[test]
    fn lights_both_presets() {
        let (b, p) = (PlanningStates::bucketkd(), PlanningStates::plankd());
        let mut f = facts();
        let cases = [
            (None, 0, 0),
            (Some(LightState::Red), 1, 2),
            (Some(LightState::Yellow), 2, 1),
            (Some(LightState::Green), 3, 1),
            (Some(LightState::Off), 0, 1),
            (Some(LightState::Unknown), 0, 1),
        ];
        for (l, want_b, want_p) in cases {
            f.traffic_light = l;
            assert_eq!(lab(&b, "traffic_light", &f), want_b, "{l:?}");
            assert_eq!(lab(&p, "traffic_light", &f), want_p, "{l:?}");
        }
    }

    #[test]
    fn junction_explicit_then_command_rule() {
        let (b, p) = (PlanningStates::bucketkd(), PlanningStates::plankd());
        let mut f = facts();
        assert_eq!(lab(&b, "junction", &f), 0);
        f.next_command = 1; // LEFT ahead, target 50 m away: not yet
        assert_eq!(lab(&b, "junction", &f), 0);
        f.target_distance = 30.0; // exactly 30 m: approaching
        assert_eq!(lab(&b, "junction", &f), 1);
        assert_eq!(lab(&p, "junction", &f), 0);
        f.command_near = 3; // STRAIGHT at the ego: in junction
        assert_eq!(lab(&b, "junction", &f), 2);
        assert_eq!(lab(&p, "junction", &f), 1);
        // The explicit field wins over the commands.
        f.junction = Some(JunctionState::No);
        assert_eq!(lab(&b, "junction", &f), 0);
        assert_eq!(lab(&p, "junction", &f), 0);
        f.junction = Some(JunctionState::Approaching);
        assert_eq!(lab(&b, "junction", &f), 1);
        f.junction = Some(JunctionState::InJunction);
        assert_eq!(lab(&b, "junction", &f), 2);
        assert_eq!(lab(&p, "junction", &f), 1);
    }

    #[test]
    fn bucketkd_controls_and_lane_change() {
        let b = PlanningStates::bucketkd();
        let mut f = facts();
        for (v, want) in [
            (0.0, 0),
            (0.0499, 0),
            (0.05, 1),
            (0.49, 1),
            (0.5, 2),
            (1.0, 2),
        ] {
            f.brake = v;
            assert_eq!(lab(&b, "brake", &f), want, "brake {v}");
        }
        for (v, want) in [(0.0, 0), (0.0999, 0), (0.1, 1), (0.5, 2), (0.75, 2)] {
            f.throttle = v;
            assert_eq!(lab(&b, "throttle", &f), want, "throttle {v}");
        }
        for (v, want) in [
            (0.0, 0),
            (-0.09, 0),
            (0.1, 1),
            (-0.2, 1),
            (0.35, 2),
            (-1.0, 2),
        ] {
            f.steer = v;
            assert_eq!(lab(&b, "steer", &f), want, "steer {v}");
        }
        for (c, want) in [(4, 0), (1, 0), (-1, 0), (5, 1), (6, 2)] {
            f.next_command = c;
            assert_eq!(lab(&b, "lane_change", &f), want, "command {c}");
        }
        // command_near plays no part in the lane-change state.
        f.next_command = 4;
        f.command_near = 5;
        assert_eq!(lab(&b, "lane_change", &f), 0);
    }

    #[test]
    fn plankd_binary_states_and_boundaries() {
        let p = PlanningStates::plankd();
        let mut f = facts();
        assert_eq!(lab(&p, "vehicle", &f), 0);
        f.vehicles = vec![[20.0, 0.0]];
        assert_eq!(lab(&p, "vehicle", &f), 1);
        assert_eq!(lab(&p, "pedestrian", &f), 0);
        f.walkers = vec![[-1.0, 19.0]];
        assert_eq!(lab(&p, "pedestrian", &f), 1);
        assert_eq!(lab(&p, "stop_sign", &f), 0);
        f.stop_sign = true;
        assert_eq!(lab(&p, "stop_sign", &f), 1);
        for (v, want) in [(0.0, 0), (0.001, 1), (1.0, 1)] {
            f.brake = v;
            assert_eq!(lab(&p, "brake", &f), want, "brake {v}");
        }
        for (v, want) in [(0.1, 0), (-0.1, 0), (0.1001, 1), (-0.5, 1)] {
            f.steer = v;
            assert_eq!(lab(&p, "steer", &f), want, "steer {v}");
        }
        for (v, want) in [(0.1, 0), (0.11, 1)] {
            f.throttle = v;
            assert_eq!(lab(&p, "throttle", &f), want, "throttle {v}");
        }
    }

    #[test]
    fn label_tensor_layout_and_bad_facts() {
        let b = PlanningStates::bucketkd();
        let mut f1 = facts();
        f1.vehicles = vec![[1.0, 0.0]];
        f1.traffic_light = Some(LightState::Green);
        f1.brake = 0.7;
        f1.next_command = 6;
        let t = b.labels(&[facts(), f1.clone()]).unwrap();
        assert_eq!(t.size(), vec![2, 8]);
        assert_eq!(t.kind(), tch::Kind::Int64);
        let rows: Vec<i64> = Vec::try_from(t.view([-1])).unwrap();
        assert_eq!(rows, vec![0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 3, 0, 2, 0, 0, 2]);
        let counts = b.class_counts(&[facts(), f1.clone()]).unwrap();
        assert_eq!(counts[0], vec![1, 1, 0, 0]);
        assert_eq!(b.labels(&[]).unwrap().size(), vec![0, 8]);
        f1.throttle = f32::NAN;
        let e = b.labels(&[facts(), f1]).unwrap_err().to_string();
        assert!(e.contains("sample 1") && e.contains("throttle"), "{e}");
    }
}

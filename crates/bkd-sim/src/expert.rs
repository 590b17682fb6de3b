//! The privileged rule-based expert (a stand-in for Think2Drive): pure
//! pursuit on the route, IDM car following against anything in its path
//! corridor (vehicles, parked cars, pedestrians and their short-term
//! prediction), stopping for red / stoppable yellow lights, and gap
//! acceptance at junctions (it waits at the junction entry while a
//! predicted conflict with crossing or oncoming traffic exists). The route
//! runs through blocked lanes as Bench2Drive's does (no lane-change
//! command around a parked car, an accident or a work zone): the expert
//! sees the blocked stretch ahead and passes it in the lane to its left
//! ([`Expert`]'s detour), once that lane is clear of traffic beside and
//! behind it, and returns to its lane after it.
//!
//! Pure pursuit: `δ = atan(2 L sin α / L_d)`; IDM as in [`crate::world::idm`].

use crate::agents::Control;
use crate::geom::{Polyline, V2, wrap_angle};
use crate::map::LaneKind;
use crate::route::Route;
use crate::world::{EGO_ID, World};

/// Expert parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertParams {
    /// Cruise speed, m/s.
    pub cruise: f64,
    /// Lateral acceleration limit in curves, m/s².
    pub lat_accel: f64,
    /// IDM maximum acceleration, m/s².
    pub a_max: f64,
    /// IDM comfortable deceleration, m/s².
    pub b: f64,
    /// IDM standstill gap, metres.
    pub s0: f64,
    /// IDM time headway, seconds.
    pub headway: f64,
    /// Junction gap acceptance considers vehicles within this distance of
    /// the ego, metres.
    pub conflict_range: f64,
}

impl Default for ExpertParams {
    fn default() -> Self {
        Self {
            cruise: 8.0,
            lat_accel: 2.0,
            a_max: 2.5,
            b: 3.0,
            s0: 3.0,
            headway: 1.4,
            conflict_range: 90.0,
        }
    }
}

/// The expert's decision for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertOutput {
    /// The control.
    pub control: Control,
    /// True when it brakes for a hazard (light, vehicle, pedestrian, conflict).
    pub should_brake: bool,
}

/// The expert driver; keeps its progress along the route.
#[derive(Debug, Clone)]
pub struct Expert {
    /// Parameters.
    pub params: ExpertParams,
    s: f64,
    detour: Option<Detour>,
}

/// A pass around a blocked stretch of the route: the path's lateral offset
/// ramps (smoothstep) from 0 at route arc length `a` to `offset` at `b`,
/// holds to `c` and ramps back to 0 at `d` (negative offsets are to the
/// left).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Detour {
    a: f64,
    b: f64,
    c: f64,
    d: f64,
    offset: f64,
}

impl Detour {
    fn lateral(&self, s: f64) -> f64 {
        let ramp = |u: f64| {
            let u = u.clamp(0.0, 1.0);
            3.0 * u * u - 2.0 * u * u * u
        };
        if s <= self.a || s >= self.d {
            0.0
        } else if s < self.b {
            self.offset * ramp((s - self.a) / (self.b - self.a).max(1e-6))
        } else if s <= self.c {
            self.offset
        } else {
            self.offset * (1.0 - ramp((s - self.c) / (self.d - self.c).max(1e-6)))
        }
    }
}

/// How far ahead the expert looks for a blocked stretch, metres.
const DETOUR_LOOK: f64 = 70.0;
/// Length of the detour's lateral ramps, metres (the route's lane change
/// is 20 m too).
const DETOUR_RAMP: f64 = 20.0;

impl Default for Expert {
    fn default() -> Self {
        Self::new(ExpertParams::default())
    }
}

impl Expert {
    /// A new expert.
    pub fn new(params: ExpertParams) -> Self {
        Self {
            params,
            s: 0.0,
            detour: None,
        }
    }

    /// Forgets progress (new route).
    pub fn reset(&mut self) {
        self.s = 0.0;
        self.detour = None;
    }

    /// True while a detour around a blocked stretch is planned or under way.
    pub fn detouring(&self) -> bool {
        self.detour.is_some()
    }

    /// The route point at arc length `s`, shifted by the detour.
    fn path_point(&self, route: &Route, s: f64) -> V2 {
        let p = route.path.point_at(s);
        match &self.detour {
            Some(d) if s > d.a && s < d.d => p + route.path.heading_at(s).right() * d.lateral(s),
            _ => p,
        }
    }

    /// The blocked stretch ahead: route arc lengths of the first and last
    /// static obstacle (parked vehicle, prop) within the ego's corridor in
    /// the next [`DETOUR_LOOK`] m, obstacles less than 20 m apart forming
    /// one stretch.
    fn blocked_stretch(w: &World, route: &Route, s: f64) -> Option<(f64, f64)> {
        let corridor = w.ego_params.half[1] + 0.5;
        let mut hits: Vec<(f64, f64)> = vec![];
        let boxes = (w.parked.iter().map(|p| p.obb)).chain(w.props.iter().map(|p| p.obb));
        for obb in boxes {
            let mut span: Option<(f64, f64)> = None;
            for c in std::iter::once(obb.c).chain(obb.corners()) {
                let pr = route.path.project_window(c, s, s + DETOUR_LOOK);
                if pr.s > s && pr.lateral.abs() < corridor && pr.dist < corridor + 0.01 {
                    span = Some(span.map_or((pr.s, pr.s), |(a, b)| (a.min(pr.s), b.max(pr.s))));
                }
            }
            hits.extend(span);
        }
        hits.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut it = hits.into_iter();
        let (a, mut b) = it.next()?;
        for (h0, h1) in it {
            if h0 > b + 20.0 {
                break;
            }
            b = b.max(h1);
        }
        Some((a, b))
    }

    /// Plans (and commits to) a detour to the left around a blocked
    /// stretch once it is near and the lane to the left is clear of
    /// vehicles beside and up to 30 m behind the ego.
    fn plan_detour(&mut self, w: &World, route: &Route) {
        let s = self.s;
        if let Some(d) = self.detour {
            if s > d.d {
                self.detour = None;
            }
            return;
        }
        let Some((s0, s1)) = Self::blocked_stretch(w, route, s) else {
            return;
        };
        let half_len = w.ego_params.half[0];
        let b = s0 - half_len - 2.0;
        let a = b - DETOUR_RAMP;
        if s < a - 10.0 {
            return;
        }
        // only into a lane of the same direction to the left
        let p0 = route.path.point_at(s0);
        let Some((lane, _)) = w.map.road_lane_at(p0) else {
            return;
        };
        if w.map.lanes[lane].left.is_none() {
            return;
        }
        let offset = -crate::map::LANE_WIDTH;
        let c = s1 + half_len + 3.0;
        let clear = w.vehicles.iter().all(|v| {
            let (p, _) = w.vehicle_pose(v);
            let pr = route.path.project_window(p, s - 40.0, c + 10.0);
            let in_left = (pr.lateral - offset).abs() < 2.2 && pr.dist < 5.0;
            !(in_left && pr.s > s - 30.0 && pr.s < s + 8.0)
        });
        if !clear {
            return;
        }
        let a = a.max(s);
        self.detour = Some(Detour {
            a,
            b: b.max(a + 8.0),
            c,
            d: c + DETOUR_RAMP,
            offset,
        });
    }

    fn idm(&self, v: f64, v0: f64, gap: Option<(f64, f64)>) -> f64 {
        let p = &self.params;
        let free = 1.0 - (v / v0.max(0.1)).powi(4);
        match gap {
            None => p.a_max * free,
            Some((s, dv)) => {
                let ss = p.s0 + (v * p.headway + v * dv / (2.0 * (p.a_max * p.b).sqrt())).max(0.0);
                p.a_max * (free.min(1.0) - (ss / s.max(0.1)).powi(2))
            }
        }
    }

    /// The ego's predicted arc length `t` seconds ahead when it (re)starts.
    fn ego_s_at(s: f64, v: f64, t: f64, v_go: f64) -> f64 {
        let a = 2.0;
        let t_acc = ((v_go - v) / a).max(0.0);
        if t <= t_acc {
            s + v * t + 0.5 * a * t * t
        } else {
            s + v * t_acc + 0.5 * a * t_acc * t_acc + v_go * (t - t_acc)
        }
    }

    /// True when some vehicle is predicted to meet the ego on its path
    /// through the next junction within 6 s.
    fn junction_conflict(&self, w: &World, route: &Route, s_ego: f64) -> bool {
        let ego_fwd = V2::from_yaw(w.ego.yaw);
        let v = w.ego.speed;
        let paths: Vec<(Polyline, f64, V2)> = w
            .vehicles
            .iter()
            .filter_map(|nv| {
                let (p, yaw) = w.vehicle_pose(nv);
                let rel = p - w.ego.pos;
                // same-direction traffic behind us is not a junction conflict
                if V2::from_yaw(yaw).dot(ego_fwd) > 0.9 && rel.dot(ego_fwd) < 0.0 {
                    return None;
                }
                if rel.norm() > self.params.conflict_range {
                    return None;
                }
                Some((w.vehicle_path(nv, 70.0), nv.speed, p))
            })
            .collect();
        let mut t = 0.0;
        while t <= 6.0 {
            let se = Self::ego_s_at(s_ego, v, t, 6.0).min(route.length());
            let pe = route.path.point_at(se);
            for (path, sp, _) in &paths {
                for dt in [-1.0, -0.5, 0.0, 0.5, 1.0] {
                    let tt: f64 = t + dt;
                    if tt < 0.0 {
                        continue;
                    }
                    let pn = path.point_at((sp * tt).min(path.length()));
                    if pn.dist(pe) < 4.5 {
                        return true;
                    }
                }
            }
            t += 0.25;
        }
        false
    }

    /// One decision with full access to the world.
    pub fn act(&mut self, w: &World, route: &Route) -> ExpertOutput {
        let p = self.params;
        let ego = w.ego;
        let half_len = w.ego_params.half[0];
        let pr = route
            .path
            .project_window(ego.pos, self.s - 5.0, self.s + 25.0);
        self.s = pr.s.max(self.s - 1.0);
        self.plan_detour(w, route);
        let s = self.s;
        let v = ego.speed;
        // --- steering: pure pursuit
        let ld = (2.5 + 0.6 * v).clamp(3.5, 10.0);
        // past the goal the route's last segment is extended straight
        // (Polyline::point_at extrapolates): the expert drives through the
        // goal, as a Bench2Drive route simply ends when it is reached
        let target = self.path_point(route, s + ld);
        let alpha = wrap_angle((target - ego.pos).yaw() - ego.yaw);
        let delta = (2.0 * w.ego_params.wheelbase * alpha.sin() / ld).atan();
        let steer = (delta / w.ego_params.max_steer_deg.to_radians()).clamp(-1.0, 1.0);
        // --- speed limit from curvature ahead
        let i0 = s.max(0.0) as usize;
        let i1 = ((s + 6.0 + v * 2.0) as usize).min(route.curvature.len().saturating_sub(1));
        let kappa = route
            .curvature
            .get(i0..=i1.max(i0))
            .map_or(0.0, |c| c.iter().cloned().fold(0.0, f64::max));
        let v0 = if kappa > 1e-3 {
            (p.lat_accel / kappa).sqrt().min(p.cruise)
        } else {
            p.cruise
        }
        .max(3.0);
        let mut a = self.idm(v, v0, None);
        let mut hazard = false;
        // remaining path as a polyline from the ego
        let horizon = 45.0;
        // where the ego is off its path (a controller's tracking error, or
        // mid-detour) the corridor starts at the ego and rejoins the path
        // over 12 m, so that hazards are judged where the ego will drive
        let e0 = (ego.pos - self.path_point(route, s)).dot(route.path.heading_at(s).right());
        let ahead = if self.detour.is_some() || e0.abs() > 0.3 {
            let mut pts = vec![ego.pos];
            let mut k = s.ceil();
            while k < s + horizon + 3.0 {
                let fade = (1.0 - (k - s) / 12.0).max(0.0);
                pts.push(
                    self.path_point(route, k) + route.path.heading_at(k).right() * (e0 * fade),
                );
                k += 1.0;
            }
            Polyline::new(pts)
        } else {
            sub_path(&route.path, s, s + horizon, ego.pos)
        };
        // leaders in the corridor (vehicles, parked, walkers)
        if let Some((d, vl)) = w.leader_on_path(&ahead, EGO_ID, w.ego_params.half[1] + 0.5, horizon)
        {
            let gap = (d - half_len).max(0.1);
            let al = self.idm(v, v0, Some((gap, v - vl.max(0.0))));
            if al < a {
                a = al;
                hazard |= al < -0.5;
            }
        }
        // walkers about to enter the corridor
        for wk in &w.walkers {
            if wk.speed <= 0.0 {
                continue;
            }
            for k in 1..=5 {
                let q = wk.pos() + wk.velocity() * (0.5 * k as f64);
                let pq = ahead.project(q);
                if pq.s > 0.05 && pq.s < 35.0 && pq.dist < w.ego_params.half[1] + 1.2 {
                    let gap = (pq.s - half_len - 0.5).max(0.1);
                    let al = self.idm(v, v0, Some((gap, v)));
                    if al < a {
                        a = al;
                        hazard = true;
                    }
                    break;
                }
            }
        }
        // red / yellow lights: stop 1 m before the stop line
        if let Some(g) = w.red_light_gap(&ahead, v, horizon) {
            let gap = (g - half_len - 1.0).max(0.0) + p.s0;
            if g > half_len - 0.5 {
                let al = self.idm(v, v0, Some((gap, v)));
                if al < a {
                    a = al;
                    hazard |= al < -0.2 || v < 0.5;
                }
            }
        }
        // junction gap acceptance: hold before the junction entry
        if let Some((j0, _)) = route.next_junction(s) {
            let entry = j0 - 1.0;
            let front = s + half_len;
            if front < entry + 0.5 && entry - front < 20.0 {
                let lanes_turn = route
                    .lanes
                    .iter()
                    .any(|&l| matches!(w.map.lanes[l].kind, LaneKind::Junction { .. }));
                if lanes_turn && self.junction_conflict(w, route, s) {
                    let gap = (entry - front).max(0.0) + p.s0;
                    let al = self.idm(v, v0, Some((gap, v)));
                    if al < a {
                        a = al;
                        hazard = true;
                    }
                }
            }
        }
        let a = a.max(-w.ego_params.max_brake);
        // invert the ego's longitudinal model
        let ep = &w.ego_params;
        let drag = if v > 0.0 {
            ep.rolling + ep.drag * v * v
        } else {
            0.0
        };
        let (throttle, brake) = if a + drag >= 0.0 {
            (((a + drag) / ep.max_accel).clamp(0.0, 1.0), 0.0)
        } else {
            (0.0, ((-a - drag) / ep.max_brake).clamp(0.0, 1.0))
        };
        let (throttle, brake) = if v < 0.05 && a < 0.05 {
            (0.0, 1.0)
        } else {
            (throttle, brake)
        };
        ExpertOutput {
            control: Control {
                throttle,
                steer,
                brake,
            },
            should_brake: hazard,
        }
    }
}

/// The part of `path` between arc lengths `s0` and `s1`, starting at `from`
/// (beyond the end of `path` its last segment continues straight).
fn sub_path(path: &Polyline, s0: f64, s1: f64, from: V2) -> Polyline {
    let mut pts = vec![from];
    let first = path.point_at(s0);
    if first.dist(from) > 0.3 {
        pts.push(first);
    }
    for (i, &q) in path.pts.iter().enumerate() {
        if path.cum[i] > s0 + 0.3 && path.cum[i] < s1 {
            pts.push(q);
        }
    }
    // past the end of `path` this extends its last segment straight
    pts.push(path.point_at(s1 + 3.0));
    Polyline::new(pts)
}

//! Bench2Drive's closed-loop metrics (leaderboard 2.0 criteria,
//! `docs/sim.md`, "Closed loop"): route completion on
//! the route densified at 1 m, one penalty factor per infraction event,
//! route score `RC × Π factors`, and the aggregate driving score,
//! infraction score, success rate and per-km rates.

use crate::geom::V2;
use crate::route::Route;
use crate::world::{ContactKind, World};
use serde::{Deserialize, Serialize};

/// Kinds of route events.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// Collision with a pedestrian (× 0.50).
    CollisionPedestrian,
    /// Collision with a vehicle (× 0.60).
    CollisionVehicle,
    /// Collision with static layout (× 0.65).
    CollisionStatic,
    /// Red light run (× 0.70).
    RedLight,
    /// Stop sign run (× 0.80; the synthetic towns have no stop signs).
    StopSign,
    /// Scenario timeout (× 0.70).
    ScenarioTimeout,
    /// Driving outside the route lanes (× (1 − % outside / 100)).
    OutsideRouteLanes,
    /// More than 30 m off the route: ends the route.
    RouteDeviation,
    /// Below 0.1 m/s for 60 s: ends the route.
    AgentBlocked,
    /// Out of time: ends the route.
    RouteTimeout,
    /// The policy failed (error or non-finite control): route scores 0.
    PolicyError,
}

impl EventKind {
    /// The penalty factor of one event (`OutsideRouteLanes` is per percent,
    /// see [`Event::factor`]).
    pub fn factor(self) -> f64 {
        match self {
            EventKind::CollisionPedestrian => 0.5,
            EventKind::CollisionVehicle => 0.6,
            EventKind::CollisionStatic => 0.65,
            EventKind::RedLight => 0.7,
            EventKind::StopSign => 0.8,
            EventKind::ScenarioTimeout => 0.7,
            _ => 1.0,
        }
    }
    /// True for collisions.
    pub fn is_collision(self) -> bool {
        matches!(
            self,
            EventKind::CollisionPedestrian
                | EventKind::CollisionVehicle
                | EventKind::CollisionStatic
        )
    }
    /// True for traffic-rule violations counted in the infraction rate.
    pub fn is_rule_violation(self) -> bool {
        matches!(
            self,
            EventKind::RedLight | EventKind::StopSign | EventKind::OutsideRouteLanes
        )
    }
}

/// One event on a route.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Kind.
    pub kind: EventKind,
    /// Frame (step) it happened at.
    pub frame: u64,
    /// Ego position then.
    pub x: f64,
    /// Ego position then.
    pub y: f64,
    /// Other actor id, if any.
    pub actor: Option<u32>,
    /// For `OutsideRouteLanes`: percent of the route driven outside.
    pub value: Option<f64>,
    /// Free text.
    pub detail: String,
}

impl Event {
    /// This event's penalty factor.
    pub fn factor(&self) -> f64 {
        match self.kind {
            EventKind::OutsideRouteLanes => 1.0 - self.value.unwrap_or(0.0) / 100.0,
            k => k.factor(),
        }
    }
}

/// Why a route ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// Reached the goal.
    Completed,
    /// Route deviation.
    RouteDeviation,
    /// Agent blocked.
    AgentBlocked,
    /// Route timeout.
    RouteTimeout,
    /// Policy error.
    PolicyError,
    /// Frame budget of a clip recording reached.
    FrameLimit,
}

/// Thresholds of the criteria.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Criteria {
    /// Route deviation distance, metres (30).
    pub deviation_m: f64,
    /// Blocked speed, m/s (0.1).
    pub blocked_speed: f64,
    /// Blocked time, seconds (60).
    pub blocked_s: f64,
    /// Route timeout: `timeout_base + timeout_per_m × length` seconds.
    pub timeout_base: f64,
    /// See `timeout_base`.
    pub timeout_per_m: f64,
    /// Time in the scenario zone before a scenario timeout, seconds.
    pub scenario_timeout_s: f64,
    /// Completion window: how many route points ahead are checked per step.
    pub window: usize,
    /// Bench2Drive's `CollisionTest.COLLISION_RADIUS`: while the ego is
    /// within this many metres of the last counted collision, a new contact
    /// is not counted (5 m).
    pub collision_radius_m: f64,
    /// `CollisionTest.MAX_ID_TIME`: a contact with the actor of the last
    /// counted collision is not counted until this many seconds after it (5 s).
    pub collision_id_time_s: f64,
    /// `CollisionTest.EPSILON`: a contact while the ego is slower than this
    /// (m/s) is not its fault and not counted (0.1).
    pub collision_min_speed: f64,
}

impl Default for Criteria {
    fn default() -> Self {
        Self {
            deviation_m: 30.0,
            blocked_speed: 0.1,
            blocked_s: 60.0,
            timeout_base: 60.0,
            timeout_per_m: 1.0,
            scenario_timeout_s: 60.0,
            window: 3,
            collision_radius_m: 5.0,
            collision_id_time_s: 5.0,
            collision_min_speed: 0.1,
        }
    }
}

/// Watches one route being driven and records its events.
#[derive(Debug, Clone)]
pub struct RouteMonitor {
    crit: Criteria,
    pts: Vec<V2>,
    dirs: Vec<V2>,
    accum_pct: Vec<f64>,
    length: f64,
    index: usize,
    /// Route completion so far, percent.
    pub completion: f64,
    /// Events so far.
    pub events: Vec<Event>,
    last_pos: V2,
    /// The last counted collision's actor (none for static layout) and time.
    collision_id: Option<((u8, u32), f64)>,
    /// The ego position at the last counted collision, until it is more
    /// than `collision_radius_m` away.
    collision_location: Option<V2>,
    blocked_since: Option<f64>,
    zone: (f64, f64),
    zone_time: f64,
    zone_fired: bool,
    prev_pos: V2,
    /// Distance driven outside the route lanes, metres.
    pub outside_distance: f64,
}

fn contact_code(k: ContactKind) -> u8 {
    match k {
        ContactKind::Vehicle => 0,
        ContactKind::Walker => 1,
        ContactKind::Static => 2,
        ContactKind::Prop => 3,
    }
}

impl RouteMonitor {
    /// A monitor for `route` (its 1 m points), with scenario zone `zone`
    /// (arc-length span).
    pub fn new(route: &Route, zone: (f64, f64), crit: Criteria, start: V2) -> Self {
        let pts = route.path.pts.clone();
        let n = pts.len();
        let dirs: Vec<V2> = (0..n)
            .map(|i| route.path.heading_at(route.path.cum[i]))
            .collect();
        let length = route.length().max(1e-6);
        let accum_pct = route.path.cum.iter().map(|c| c / length * 100.0).collect();
        Self {
            crit,
            pts,
            dirs,
            accum_pct,
            length,
            index: 0,
            completion: 0.0,
            events: vec![],
            last_pos: start,
            collision_id: None,
            collision_location: None,
            blocked_since: None,
            zone,
            zone_time: 0.0,
            zone_fired: false,
            prev_pos: start,
            outside_distance: 0.0,
        }
    }

    /// The route timeout for this route, seconds.
    pub fn timeout_s(&self) -> f64 {
        self.crit.timeout_base + self.crit.timeout_per_m * self.length
    }

    fn push(
        &mut self,
        kind: EventKind,
        w: &World,
        actor: Option<u32>,
        value: Option<f64>,
        detail: String,
    ) {
        self.events.push(Event {
            kind,
            frame: w.frame,
            x: w.ego.pos.x,
            y: w.ego.pos.y,
            actor,
            value,
            detail,
        });
    }

    /// Updates the criteria after a world step; `Some` ends the route.
    pub fn update(&mut self, w: &World) -> Option<EndReason> {
        let pos = w.ego.pos;
        // route completion (RouteCompletionTest)
        let hi = (self.index + self.crit.window).min(self.pts.len() - 1);
        for i in self.index..=hi {
            if (pos - self.pts[i]).dot(self.dirs[i]) > 0.0 {
                self.index = i;
                self.completion = self.accum_pct[i];
            }
        }
        if self.completion > 99.0 && pos.dist(*self.pts.last().unwrap_or(&pos)) < 10.0 {
            self.completion = 100.0;
        }
        // collisions, filtered as Bench2Drive's CollisionTest does
        let t = w.t;
        if self
            .collision_location
            .is_some_and(|l| l.dist(pos) > self.crit.collision_radius_m)
        {
            self.collision_location = None;
        }
        if self
            .collision_id
            .is_some_and(|(_, t0)| t - t0 > self.crit.collision_id_time_s)
        {
            self.collision_id = None;
        }
        for &(k, id) in &w.contacts {
            let key = (contact_code(k), id);
            if self.collision_id.is_some_and(|(c, _)| c == key)
                || self.collision_location.is_some()
                || w.ego.speed < self.crit.collision_min_speed
            {
                continue;
            }
            self.collision_location = Some(pos);
            // static layout is CARLA's actor 0: it never becomes the last id
            if k != ContactKind::Static {
                self.collision_id = Some((key, t));
            }
            let kind = match k {
                ContactKind::Vehicle => EventKind::CollisionVehicle,
                ContactKind::Walker => EventKind::CollisionPedestrian,
                ContactKind::Static | ContactKind::Prop => EventKind::CollisionStatic,
            };
            self.push(kind, w, Some(id), None, format!("contact with actor {id}"));
        }
        // red lights: the ego centre crossing a red stop line, heading with it
        for (i, l) in w.map.lights.iter().enumerate() {
            if w.light_state(i) != crate::world::LightState::Red {
                continue;
            }
            let rn = l.heading.right();
            let a0 = (self.prev_pos - l.stop_center).dot(l.heading);
            let a1 = (pos - l.stop_center).dot(l.heading);
            let lat = (pos - l.stop_center).dot(rn);
            if a0 < 0.0
                && a1 >= 0.0
                && lat.abs() <= crate::map::ROAD_HALF / 2.0 + 0.5
                && V2::from_yaw(w.ego.yaw).dot(l.heading) > 0.5
            {
                self.push(
                    EventKind::RedLight,
                    w,
                    Some(crate::world::LIGHT_ID_BASE + i as u32),
                    None,
                    format!("ran red light {i}"),
                );
            }
        }
        // outside route lanes: off the carriageway, or in a lane of the other direction
        let step = pos.dist(self.prev_pos);
        let heading = V2::from_yaw(w.ego.yaw);
        let outside = if !w.map.on_road(pos) {
            true
        } else if w.map.in_junction(pos).is_some() {
            false
        } else {
            match w.map.road_lane_at(pos) {
                Some((l, pr)) => w.map.lanes[l].line.heading_at(pr.s).dot(heading) < 0.0,
                None => true,
            }
        };
        if outside {
            self.outside_distance += step;
        }
        self.prev_pos = pos;
        // scenario timeout
        let s = self
            .pts
            .get(self.index)
            .map_or(0.0, |_| self.accum_pct[self.index] / 100.0 * self.length);
        if s >= self.zone.0 && s <= self.zone.1 {
            self.zone_time += w.dt;
            if self.zone_time > self.crit.scenario_timeout_s && !self.zone_fired {
                self.zone_fired = true;
                self.push(
                    EventKind::ScenarioTimeout,
                    w,
                    None,
                    None,
                    "scenario not passed in time".into(),
                );
            }
        }
        // route deviation
        let dmin = self.pts[self.index.saturating_sub(5)..(self.index + 60).min(self.pts.len())]
            .iter()
            .map(|p| p.dist(pos))
            .fold(f64::INFINITY, f64::min);
        if dmin > self.crit.deviation_m {
            self.push(
                EventKind::RouteDeviation,
                w,
                None,
                None,
                format!("{dmin:.1} m off the route"),
            );
            return Some(EndReason::RouteDeviation);
        }
        if self.completion >= 100.0 {
            return Some(EndReason::Completed);
        }
        // blocked
        if w.ego.speed < self.crit.blocked_speed {
            let t0 = *self.blocked_since.get_or_insert(t);
            if t - t0 >= self.crit.blocked_s - 1e-9 {
                self.push(
                    EventKind::AgentBlocked,
                    w,
                    None,
                    None,
                    format!("stopped for {:.0} s", t - t0),
                );
                return Some(EndReason::AgentBlocked);
            }
        } else {
            self.blocked_since = None;
        }
        if t >= self.timeout_s() - 1e-9 {
            self.push(
                EventKind::RouteTimeout,
                w,
                None,
                None,
                format!("{:.0} s", t),
            );
            return Some(EndReason::RouteTimeout);
        }
        self.last_pos = pos;
        None
    }

    /// Closes the route: adds the outside-lanes event (if any distance was
    /// driven outside) and returns `(completion %, penalty)`.
    pub fn finish(&mut self, w: &World) -> (f64, f64) {
        if self.outside_distance > 0.0 {
            let pct = (self.outside_distance / self.length * 100.0).min(100.0);
            self.push(
                EventKind::OutsideRouteLanes,
                w,
                None,
                Some(pct),
                format!(
                    "{:.1} m of {:.1} m outside",
                    self.outside_distance, self.length
                ),
            );
        }
        (self.completion, self.penalty())
    }

    /// Product of the penalty factors so far.
    pub fn penalty(&self) -> f64 {
        self.events.iter().map(Event::factor).product()
    }
}

/// One route's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteResult {
    /// Route number.
    pub id: usize,
    /// Scenario type name.
    pub scenario: String,
    /// Instance seed.
    pub seed: u64,
    /// Route length, metres.
    pub length_m: f64,
    /// Route completion, percent.
    pub route_completion: f64,
    /// Product of penalty factors.
    pub infraction_penalty: f64,
    /// `RC × penalty` (0 for a failed route).
    pub score: f64,
    /// Completed with no infraction.
    pub success: bool,
    /// Why it ended.
    pub end_reason: EndReason,
    /// Events.
    pub events: Vec<Event>,
    /// Steps driven.
    pub frames: u64,
    /// Distance driven outside the route lanes, metres.
    pub outside_m: f64,
    /// Error text for a failed route.
    pub error: Option<String>,
}

impl RouteResult {
    /// Builds a result from a finished monitor.
    #[allow(clippy::too_many_arguments)] // one plain field per argument
    pub fn new(
        id: usize,
        scenario: &str,
        seed: u64,
        length_m: f64,
        rc: f64,
        penalty: f64,
        end: EndReason,
        mon: &RouteMonitor,
        frames: u64,
    ) -> Self {
        let infractions = mon
            .events
            .iter()
            .any(|e| e.kind.factor() < 1.0 || e.kind == EventKind::OutsideRouteLanes);
        RouteResult {
            id,
            scenario: scenario.to_string(),
            seed,
            length_m,
            route_completion: rc,
            infraction_penalty: penalty,
            score: rc * penalty,
            success: rc >= 100.0 && !infractions && end == EndReason::Completed,
            end_reason: end,
            events: mon.events.clone(),
            frames,
            outside_m: mon.outside_distance,
            error: None,
        }
    }

    /// The one-line progress report of route `done` of `total`, as `bkd
    /// eval` and `bkd sim eval` print it: id, scenario, RC, penalty, score,
    /// end reason, ` [resumed]` when the route file was reused, and the
    /// error of a failed route.
    pub fn progress_line(&self, done: usize, total: usize, resumed: bool) -> String {
        format!(
            "route {done}/{total} #{} {}: RC {:.1} penalty {:.3} score {:.1} ({:?}){}{}",
            self.id,
            self.scenario,
            self.route_completion,
            self.infraction_penalty,
            self.score,
            self.end_reason,
            if resumed { " [resumed]" } else { "" },
            self.error
                .as_ref()
                .map(|e| format!(" error: {e}"))
                .unwrap_or_default()
        )
    }

    /// A route that failed to run: score 0.
    pub fn failed(id: usize, scenario: &str, seed: u64, length_m: f64, reason: String) -> Self {
        RouteResult {
            id,
            scenario: scenario.to_string(),
            seed,
            length_m,
            route_completion: 0.0,
            infraction_penalty: 1.0,
            score: 0.0,
            success: false,
            end_reason: EndReason::PolicyError,
            events: vec![],
            frames: 0,
            outside_m: 0.0,
            error: Some(reason),
        }
    }
}

/// Aggregate metrics over a route set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Mean route score (routes that did not run count 0).
    pub driving_score: f64,
    /// Mean route completion, percent.
    pub route_completion: f64,
    /// Mean penalty factor.
    pub infraction_score: f64,
    /// Percent of routes completed with no infraction.
    pub success_rate: f64,
    /// Collisions of any kind per km driven.
    pub collisions_per_km: f64,
    /// Red-light, stop and outside-lanes infractions per km driven.
    pub infractions_per_km: f64,
    /// Km driven: Σ route length × RC.
    pub km_driven: f64,
    /// Routes in the set.
    pub routes_total: usize,
    /// Routes that ran.
    pub routes_run: usize,
}

impl Summary {
    /// The headline metrics on one line (DS, RC, IS, success, rates).
    pub fn one_line(&self) -> String {
        format!(
            "DS {:.2}  RC {:.2}  IS {:.3}  success {:.1}%  collisions/km {:.3}  infractions/km {:.3}",
            self.driving_score,
            self.route_completion,
            self.infraction_score,
            self.success_rate,
            self.collisions_per_km,
            self.infractions_per_km
        )
    }
}

/// Aggregates route results over a set of `total` routes.
pub fn summarise(results: &[RouteResult], total: usize) -> Summary {
    let n = total.max(1) as f64;
    let km: f64 = results
        .iter()
        .map(|r| r.length_m * r.route_completion / 100.0)
        .sum::<f64>()
        / 1000.0;
    let count = |f: fn(EventKind) -> bool| {
        results
            .iter()
            .flat_map(|r| &r.events)
            .filter(|e| f(e.kind))
            .count() as f64
    };
    let per_km = |c: f64| if km > 0.0 { c / km } else { 0.0 };
    let ran = results.len();
    Summary {
        driving_score: results.iter().map(|r| r.score).sum::<f64>() / n,
        route_completion: results.iter().map(|r| r.route_completion).sum::<f64>() / n,
        // Routes that did not run count 0 here too (divided by `total`).
        infraction_score: results.iter().map(|r| r.infraction_penalty).sum::<f64>() / n,
        success_rate: results.iter().filter(|r| r.success).count() as f64 / n * 100.0,
        collisions_per_km: per_km(count(EventKind::is_collision)),
        infractions_per_km: per_km(count(EventKind::is_rule_violation)),
        km_driven: km,
        routes_total: total,
        routes_run: ran,
    }
}

#[cfg(test)]
mod progress_tests {
    use super::*;

    #[test]
    fn the_progress_line_names_the_end_the_reuse_and_the_error() {
        let r = RouteResult::failed(4, "TJunctionMerge", 9, 120.0, "no weights".into());
        assert_eq!(
            r.progress_line(2, 27, false),
            "route 2/27 #4 TJunctionMerge: RC 0.0 penalty 1.000 score 0.0 (PolicyError) error: no weights"
        );
        let ok = RouteResult {
            error: None,
            route_completion: 100.0,
            infraction_penalty: 0.6,
            score: 60.0,
            end_reason: EndReason::Completed,
            ..r
        };
        assert_eq!(
            ok.progress_line(27, 27, true),
            "route 27/27 #4 TJunctionMerge: RC 100.0 penalty 0.600 score 60.0 (Completed) [resumed]"
        );
    }
}

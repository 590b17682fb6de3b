//! Routes: a lane sequence (with optional lane changes) densified at 1 m,
//! a RoadOption per point, and the sparse plans a CARLA route planner
//! hands to an agent (`docs/sim.md`, "Scenarios and routes": LEFT 1, RIGHT 2,
//! STRAIGHT 3, LANEFOLLOW 4, CHANGELANELEFT 5, CHANGELANERIGHT 6), plus the
//! leaderboard agents' `RoutePlanner(min_distance, max_distance)` that
//! yields the near / far command points.

use crate::geom::{Polyline, V2};
use crate::map::{LaneKind, Map, Turn};

/// RoadOption LANEFOLLOW.
pub const LANEFOLLOW: i64 = 4;
/// RoadOption CHANGELANELEFT.
pub const CHANGELANELEFT: i64 = 5;
/// RoadOption CHANGELANERIGHT.
pub const CHANGELANERIGHT: i64 = 6;
/// Length of a lane change on a route, metres.
pub const LANE_CHANGE_LEN: f64 = 20.0;

/// A lane change on a route: leave `lane` at arc length `s` toward the
/// left (or right) neighbour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneChange {
    /// The lane being left.
    pub lane: usize,
    /// Where the change starts on it, metres.
    pub s: f64,
    /// True for a change to the left.
    pub left: bool,
}

/// A route through the map.
#[derive(Debug, Clone)]
pub struct Route {
    /// The path densified at 1 m.
    pub path: Polyline,
    /// RoadOption of every path point.
    pub options: Vec<i64>,
    /// The sparse global plan (option changes, junction ends, every 50 m, goal).
    pub plan: Vec<(V2, i64)>,
    /// A denser plan (also every 10 m) for the near command.
    pub plan_near: Vec<(V2, i64)>,
    /// Arc-length spans `[s0, s1]` of the path inside junction boxes.
    pub junction_spans: Vec<(f64, f64)>,
    /// Curvature magnitude per path point, 1/m.
    pub curvature: Vec<f64>,
    /// Lanes the route uses.
    pub lanes: Vec<usize>,
}

struct Piece {
    lane: usize,
    s0: f64,
    s1: f64,
    change: Option<i64>,
}

fn option_of(map: &Map, lane: usize) -> i64 {
    match map.lanes[lane].kind {
        LaneKind::Junction { turn, .. } => turn.road_option(),
        LaneKind::Road { .. } => LANEFOLLOW,
    }
}

impl Route {
    /// Follows lanes from `start_lane` at `start_s` for `length` metres,
    /// taking `turns` at successive junctions (straight when exhausted) and
    /// the given lane changes. Errors when the map ends first.
    pub fn follow(
        map: &Map,
        start_lane: usize,
        start_s: f64,
        turns: &[Turn],
        changes: &[LaneChange],
        length: f64,
    ) -> Result<Route, crate::SimError> {
        let mut pieces = vec![];
        let (mut lane, mut s, mut acc, mut k) = (start_lane, start_s, 0.0, 0usize);
        let mut guard = 0;
        loop {
            guard += 1;
            if guard > 64 {
                return Err(crate::SimError::Route("route does not terminate".into()));
            }
            let len = map.lanes[lane].line.length();
            if let Some(ch) = changes
                .iter()
                .find(|c| c.lane == lane && c.s >= s && c.s < len)
            {
                let target = if ch.left {
                    map.lanes[lane].left
                } else {
                    map.lanes[lane].right
                };
                let Some(target) = target else {
                    return Err(crate::SimError::Route(format!(
                        "lane {lane} has no neighbour for a lane change"
                    )));
                };
                pieces.push(Piece {
                    lane,
                    s0: s,
                    s1: ch.s,
                    change: Some(if ch.left {
                        CHANGELANELEFT
                    } else {
                        CHANGELANERIGHT
                    }),
                });
                acc += ch.s - s + LANE_CHANGE_LEN;
                lane = target;
                s = ch.s + LANE_CHANGE_LEN;
                continue;
            }
            let remaining = length - acc;
            if len - s >= remaining {
                pieces.push(Piece {
                    lane,
                    s0: s,
                    s1: s + remaining,
                    change: None,
                });
                break;
            }
            pieces.push(Piece {
                lane,
                s0: s,
                s1: len,
                change: None,
            });
            acc += len - s;
            let next = match map.lanes[lane].kind {
                LaneKind::Junction { .. } => map.lanes[lane].succ.first().copied(),
                LaneKind::Road { .. } => {
                    let t = turns.get(k).copied().unwrap_or(Turn::Straight);
                    k += 1;
                    map.successor_with(lane, t)
                }
            };
            match next {
                Some(n) => {
                    lane = n;
                    s = 0.0;
                }
                None => {
                    return Err(crate::SimError::Route(format!(
                        "the map ends {acc:.0} m into a {length:.0} m route"
                    )));
                }
            }
        }
        // raw samples
        let mut raw: Vec<(V2, i64)> = vec![];
        let mut lanes = vec![];
        for (i, p) in pieces.iter().enumerate() {
            lanes.push(p.lane);
            let line = &map.lanes[p.lane].line;
            let opt = option_of(map, p.lane);
            let n = ((p.s1 - p.s0) / 0.5).ceil().max(1.0) as usize;
            for j in 0..=n {
                let s = p.s0 + (p.s1 - p.s0) * j as f64 / n as f64;
                raw.push((line.point_at(s), opt));
            }
            if let (Some(opt), Some(next)) = (p.change, pieces.get(i + 1)) {
                let nl = &map.lanes[next.lane].line;
                let m = (LANE_CHANGE_LEN / 0.5) as usize;
                for j in 1..m {
                    let u = j as f64 / m as f64;
                    let w = 3.0 * u * u - 2.0 * u * u * u;
                    let s = p.s1 + LANE_CHANGE_LEN * u;
                    raw.push((line.point_at(s).lerp(nl.point_at(s), w), opt));
                }
            }
        }
        let rawline = Polyline::new(raw.iter().map(|r| r.0).collect());
        // options aligned with the de-duplicated raw line
        let mut raw_opts = Vec::with_capacity(rawline.pts.len());
        {
            let mut j = 0;
            for &p in &rawline.pts {
                while j + 1 < raw.len() && raw[j].0.dist(p) > 1e-6 {
                    j += 1;
                }
                raw_opts.push(raw[j].1);
            }
        }
        let total = rawline.length();
        let n = total.floor() as usize;
        let mut pts = Vec::with_capacity(n + 2);
        let mut options = Vec::with_capacity(n + 2);
        let mut j = 0;
        for i in 0..=n {
            let s = i as f64;
            pts.push(rawline.point_at(s));
            while j + 1 < rawline.cum.len() && rawline.cum[j + 1] <= s {
                j += 1;
            }
            options.push(raw_opts[j]);
        }
        if total - n as f64 > 0.05 {
            pts.push(rawline.point_at(total));
            options.push(*raw_opts.last().unwrap_or(&LANEFOLLOW));
        }
        let path = Polyline::new(pts);
        let options = options[..path.pts.len()].to_vec();
        Ok(Self::finish(map, path, options, lanes))
    }

    fn finish(map: &Map, path: Polyline, options: Vec<i64>, lanes: Vec<usize>) -> Route {
        let n = path.pts.len();
        let mut plan = vec![];
        let mut near = vec![];
        let mut last_far = 0.0;
        let mut last_near = 0.0;
        for i in 0..n {
            let s = path.cum[i];
            let key = i == 0
                || i == n - 1
                || options[i] != options[i - 1]
                || (i + 1 < n && options[i] != LANEFOLLOW && options[i + 1] != options[i]);
            if key || s - last_far >= 50.0 {
                plan.push((path.pts[i], options[i]));
                last_far = s;
            }
            if key || s - last_near >= 10.0 {
                near.push((path.pts[i], options[i]));
                last_near = s;
            }
        }
        let mut spans = vec![];
        let mut open: Option<f64> = None;
        for i in 0..n {
            let inj = map.in_junction(path.pts[i]).is_some();
            match (inj, open) {
                (true, None) => open = Some(path.cum[i]),
                (false, Some(s0)) => {
                    spans.push((s0, path.cum[i]));
                    open = None;
                }
                _ => {}
            }
        }
        if let Some(s0) = open {
            spans.push((s0, path.length()));
        }
        let mut curvature = vec![0.0; n];
        for (i, k) in curvature.iter_mut().enumerate() {
            let (a, b) = (i.saturating_sub(2), (i + 2).min(n - 1));
            if b > a + 1 {
                let h0 = path.heading_at(path.cum[a]);
                let h1 = path.heading_at(path.cum[b - 1]);
                let dpsi = crate::geom::wrap_angle(h1.yaw() - h0.yaw()).abs();
                *k = dpsi / (path.cum[b - 1] - path.cum[a]).max(0.5);
            }
        }
        Route {
            path,
            options,
            plan,
            plan_near: near,
            junction_spans: spans,
            curvature,
            lanes,
        }
    }

    /// Length, metres.
    pub fn length(&self) -> f64 {
        self.path.length()
    }

    /// The goal.
    pub fn goal(&self) -> V2 {
        *self.path.pts.last().unwrap_or(&V2::default())
    }

    /// First junction span starting at or after arc length `s` (or containing it).
    pub fn next_junction(&self, s: f64) -> Option<(f64, f64)> {
        self.junction_spans.iter().copied().find(|&(_, s1)| s1 > s)
    }
}

/// The leaderboard agents' route planner: pops plan points within
/// `min_distance` (looking no further than `max_distance` along the plan)
/// and returns the next one.
#[derive(Debug, Clone)]
pub struct RoutePlanner {
    route: std::collections::VecDeque<(V2, i64)>,
    min_distance: f64,
    max_distance: f64,
}

impl RoutePlanner {
    /// A planner over `plan`.
    pub fn new(plan: &[(V2, i64)], min_distance: f64, max_distance: f64) -> Self {
        Self {
            route: plan.iter().copied().collect(),
            min_distance,
            max_distance,
        }
    }
    /// The current command point for an ego at `pos`.
    pub fn run_step(&mut self, pos: V2) -> (V2, i64) {
        if self.route.len() <= 1 {
            return self.route.front().copied().unwrap_or((pos, LANEFOLLOW));
        }
        let mut to_pop = 0;
        let mut farthest = f64::NEG_INFINITY;
        let mut cum = 0.0;
        for i in 1..self.route.len() {
            if cum > self.max_distance {
                break;
            }
            cum += self.route[i].0.dist(self.route[i - 1].0);
            let d = self.route[i].0.dist(pos);
            if d <= self.min_distance && d > farthest {
                farthest = d;
                to_pop = i;
            }
        }
        for _ in 0..to_pop {
            if self.route.len() > 2 {
                self.route.pop_front();
            }
        }
        self.route[1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::Layout;

    #[test]
    fn left_turn_route_commands() {
        let m = Map::build(Layout::Cross, &[]);
        let l = m.road_lane(0, 0, 0).unwrap();
        let r = Route::follow(&m, l, 100.0, &[Turn::Left], &[], 150.0).unwrap();
        assert!((r.length() - 150.0).abs() < 0.5, "{}", r.length());
        assert!(r.options.contains(&1) && r.options[0] == LANEFOLLOW);
        assert!(r.plan.iter().any(|p| p.1 == 1));
        assert_eq!(r.junction_spans.len(), 1);
        // ends heading north (−y)
        assert!(r.path.heading_at(r.length()).y < -0.9);
        let mut rp = RoutePlanner::new(&r.plan, 4.0, 50.0);
        let (_, c) = rp.run_step(r.path.pts[0]);
        assert_eq!(
            c, LANEFOLLOW,
            "88 m before the junction the next plan point is 50 m ahead"
        );
        let mut c = 0;
        for p in &r.path.pts[..60] {
            c = rp.run_step(*p).1;
        }
        assert_eq!(c, 1, "the next far command before the junction is LEFT");
    }

    #[test]
    fn lane_change_route() {
        let m = Map::build(Layout::Cross, &[]);
        let l = m.road_lane(0, 0, 1).unwrap();
        let ch = LaneChange {
            lane: l,
            s: 50.0,
            left: true,
        };
        let r = Route::follow(&m, l, 20.0, &[], &[ch], 100.0).unwrap();
        assert!(r.options.contains(&CHANGELANELEFT));
        let end = r.goal();
        assert!(
            (end.y - 1.75).abs() < 1e-6,
            "ends in the inner lane: {end:?}"
        );
    }
}

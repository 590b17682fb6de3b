//! The road network of the synthetic world: straight two-way roads with
//! 3.5 m lanes, 4-way and T junctions, sidewalks, crosswalks, stop lines and
//! signalised approaches, plus a lane graph (lanes as polylines with
//! successors through junctions). A small stand-in for a CARLA town.
//!
//! Frame: CARLA's left-handed world frame (x east, y south); vehicles keep
//! to the right. Lane index 0 is the innermost (leftmost) lane of a
//! direction.

use crate::geom::{Polyline, V2, bezier};
use crate::render::scene::{Box3, GroundPolygon, Rgb};
use rand::{Rng, SeedableRng};

/// Lane width, metres.
pub const LANE_WIDTH: f64 = 3.5;
/// Lanes per direction on every road.
pub const LANES_PER_DIR: usize = 2;
/// Half width of the carriageway (both directions), metres.
pub const ROAD_HALF: f64 = LANE_WIDTH * LANES_PER_DIR as f64;
/// Sidewalk width, metres.
pub const SIDEWALK: f64 = 3.0;
/// Half size of a junction box (where approach lanes end), metres.
pub const JUNCTION_HALF: f64 = 12.0;
/// Distance of the stop line before the end of an approach lane, metres.
pub const STOP_BACK: f64 = 5.0;
/// Distance of a traffic light's pole before the junction box, metres: the
/// pole stands at the near corner of the junction, [`STOP_BACK`] − 0.5 m
/// beyond the stop line, so that a car waiting at the line still has the
/// lamps in its cameras' view (`docs/sim.md`, "Lights").
pub const LIGHT_POLE_BACK: f64 = 0.5;
/// Height of a traffic light's head (the middle lamp), metres; the lamps
/// are 0.46 m apart, so their centres span 2.74–3.66 m, and the housing
/// reaches 3.92 m.
pub const LIGHT_HEAD_HEIGHT: f64 = 3.2;

/// A manoeuvre through a junction (CARLA RoadOption values).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Turn {
    /// LEFT (1).
    Left,
    /// RIGHT (2).
    Right,
    /// STRAIGHT (3).
    Straight,
}

impl Turn {
    /// The CARLA RoadOption value.
    pub fn road_option(self) -> i64 {
        match self {
            Turn::Left => 1,
            Turn::Right => 2,
            Turn::Straight => 3,
        }
    }
}

/// What a lane belongs to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LaneKind {
    /// A lane of a road.
    Road {
        /// Road index.
        road: usize,
        /// True when travelling from the road's node `a` to node `b`.
        forward: bool,
        /// 0 = innermost (leftmost) lane.
        index: usize,
    },
    /// A connector through a junction.
    Junction {
        /// Junction (node) index.
        node: usize,
        /// The manoeuvre.
        turn: Turn,
    },
}

/// A lane: a centre polyline with successors.
#[derive(Debug, Clone)]
pub struct Lane {
    /// Index in [`Map::lanes`].
    pub id: usize,
    /// Centre line in the direction of travel.
    pub line: Polyline,
    /// Lanes that continue this one.
    pub succ: Vec<usize>,
    /// Road or junction.
    pub kind: LaneKind,
    /// Same-direction neighbour on the left (toward the centre line).
    pub left: Option<usize>,
    /// Same-direction neighbour on the right.
    pub right: Option<usize>,
    /// Node the lane starts at (junction or map end).
    pub from_node: usize,
    /// Node the lane leads to.
    pub to_node: usize,
}

/// A map node: a junction (degree ≥ 3) or a dead end at the map border.
#[derive(Debug, Clone)]
pub struct Node {
    /// Position.
    pub pos: V2,
    /// Roads meeting here.
    pub roads: Vec<usize>,
    /// True when the junction has traffic lights.
    pub signalised: bool,
}

impl Node {
    /// True for a junction.
    pub fn is_junction(&self) -> bool {
        self.roads.len() >= 3
    }
}

/// A straight two-way road between two nodes.
#[derive(Debug, Clone)]
pub struct Road {
    /// Start node.
    pub a: usize,
    /// End node.
    pub b: usize,
    /// Unit direction a → b.
    pub dir: V2,
}

/// A signalised approach: its stop line and its light.
#[derive(Debug, Clone)]
pub struct TrafficLight {
    /// Index in [`Map::lights`] (also the annotation id offset).
    pub id: usize,
    /// Junction node.
    pub node: usize,
    /// Phase group (0: east–west approaches, 1: north–south).
    pub group: u8,
    /// The incoming lanes it controls.
    pub lanes: Vec<usize>,
    /// Direction of travel of the controlled traffic.
    pub heading: V2,
    /// Centre of the stop line.
    pub stop_center: V2,
    /// Arc length of the stop line on each controlled lane.
    pub stop_s: f64,
    /// Pole foot.
    pub pole: V2,
}

/// A crosswalk across a road.
#[derive(Debug, Clone, Copy)]
pub struct Crosswalk {
    /// Centre.
    pub center: V2,
    /// Road direction.
    pub dir: V2,
    /// Half length along the road, metres.
    pub half_along: f64,
}

/// Map layouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// A 4-way signalised junction at the origin, arms of 200 m.
    Cross,
    /// A T junction at the origin (main road east–west, stem to the south),
    /// not signalised.
    Tee,
}

impl Layout {
    /// The CARLA-like town name used in clip folder names.
    pub fn town(self) -> &'static str {
        match self {
            Layout::Cross => "Town01",
            Layout::Tee => "Town02",
        }
    }
}

/// A static obstacle (building, pole) that counts as "static layout".
#[derive(Debug, Clone, Copy)]
pub struct StaticBox {
    /// Footprint.
    pub obb: crate::geom::Obb,
    /// Height, metres.
    pub height: f64,
    /// Colour.
    pub color: Rgb,
}

/// The road network.
#[derive(Debug, Clone)]
pub struct Map {
    /// Which layout.
    pub layout: Layout,
    /// Nodes.
    pub nodes: Vec<Node>,
    /// Roads.
    pub roads: Vec<Road>,
    /// Lanes (road lanes and junction connectors).
    pub lanes: Vec<Lane>,
    /// Traffic lights, one per signalised approach.
    pub lights: Vec<TrafficLight>,
    /// Crosswalks.
    pub crosswalks: Vec<Crosswalk>,
    /// Buildings and poles.
    pub statics: Vec<StaticBox>,
    /// Ground polygons for the renderer.
    pub ground: Vec<GroundPolygon>,
}

const GRASS: Rgb = [86, 120, 70];
const WALK: Rgb = [170, 168, 160];
pub(crate) const ASPHALT: Rgb = [70, 70, 74];
pub(crate) const WHITE: Rgb = [230, 230, 230];
const YELLOW: Rgb = [220, 190, 60];

fn rect(c0: V2, c1: V2, half_w: f64) -> Vec<[f32; 2]> {
    let d = (c1 - c0).unit();
    let r = d.right() * half_w;
    vec![
        (c0 - r).f32(),
        (c1 - r).f32(),
        (c1 + r).f32(),
        (c0 + r).f32(),
    ]
}

fn poly(points: Vec<[f32; 2]>, color: Rgb, layer: u8) -> GroundPolygon {
    GroundPolygon {
        points,
        color,
        layer,
    }
}

/// The node/road graph of a layout: nodes (a junction where three or more
/// roads meet, signalised in the four-way layout) and straight two-way
/// roads between them, 200 m arms around the centre junction at the origin.
fn layout_graph(layout: Layout) -> (Vec<Node>, Vec<Road>) {
    let arm = 200.0;
    let (pos, edges): (Vec<V2>, Vec<(usize, usize)>) = match layout {
        Layout::Cross => (
            vec![
                V2::new(0.0, 0.0),
                V2::new(-arm, 0.0),
                V2::new(arm, 0.0),
                V2::new(0.0, -arm),
                V2::new(0.0, arm),
            ],
            vec![(1, 0), (0, 2), (3, 0), (0, 4)],
        ),
        Layout::Tee => (
            vec![
                V2::new(0.0, 0.0),
                V2::new(-arm, 0.0),
                V2::new(arm, 0.0),
                V2::new(0.0, arm),
            ],
            vec![(1, 0), (0, 2), (3, 0)],
        ),
    };
    let mut nodes: Vec<Node> = pos
        .iter()
        .map(|&p| Node {
            pos: p,
            roads: vec![],
            signalised: false,
        })
        .collect();
    let mut roads = vec![];
    for (i, &(a, b)) in edges.iter().enumerate() {
        roads.push(Road {
            a,
            b,
            dir: (pos[b] - pos[a]).unit(),
        });
        nodes[a].roads.push(i);
        nodes[b].roads.push(i);
    }
    for n in nodes.iter_mut() {
        n.signalised = layout == Layout::Cross && n.roads.len() >= 3;
    }
    (nodes, roads)
}

/// The road lanes, [`LANES_PER_DIR`] per direction on each road, forward
/// (a → b) lanes first, each trimmed back from a junction by
/// [`JUNCTION_HALF`] and linked to its left/right neighbours of the same
/// direction. Lane `index` 0 is nearest the centre line.
fn road_lanes(nodes: &[Node], roads: &[Road]) -> Vec<Lane> {
    let trim = |n: usize| {
        if nodes[n].roads.len() >= 3 {
            JUNCTION_HALF
        } else {
            0.0
        }
    };
    let mut lanes: Vec<Lane> = vec![];
    for (ri, r) in roads.iter().enumerate() {
        let p0 = nodes[r.a].pos + r.dir * trim(r.a);
        let p1 = nodes[r.b].pos - r.dir * trim(r.b);
        let rn = r.dir.right();
        let first = lanes.len();
        for forward in [true, false] {
            for index in 0..LANES_PER_DIR {
                let off = (index as f64 + 0.5) * LANE_WIDTH;
                let (pts, from, to) = if forward {
                    (vec![p0 + rn * off, p1 + rn * off], r.a, r.b)
                } else {
                    (vec![p1 - rn * off, p0 - rn * off], r.b, r.a)
                };
                let id = lanes.len();
                lanes.push(Lane {
                    id,
                    line: Polyline::new(pts),
                    succ: vec![],
                    kind: LaneKind::Road {
                        road: ri,
                        forward,
                        index,
                    },
                    left: None,
                    right: None,
                    from_node: from,
                    to_node: to,
                });
            }
        }
        for k in 0..2 * LANES_PER_DIR {
            let id = first + k;
            let idx = k % LANES_PER_DIR;
            if idx > 0 {
                lanes[id].left = Some(id - 1);
            }
            if idx + 1 < LANES_PER_DIR {
                lanes[id].right = Some(id + 1);
            }
        }
    }
    lanes
}

/// Appends a connector lane through each junction for every allowed
/// movement between an incoming and an outgoing road lane
/// ([`junction_turn`]): a straight segment, or a cubic Bézier for a turn;
/// the incoming lane gets the connector as a successor, the connector the
/// outgoing lane.
fn add_junction_connectors(nodes: &[Node], lanes: &mut Vec<Lane>) {
    let n_road_lanes = lanes.len();
    for (ni, node) in nodes.iter().enumerate() {
        if !node.is_junction() {
            continue;
        }
        for li in 0..n_road_lanes {
            if lanes[li].to_node != ni {
                continue;
            }
            for lo in 0..n_road_lanes {
                if lanes[lo].from_node != ni {
                    continue;
                }
                let (
                    LaneKind::Road {
                        road: ri,
                        index: ii,
                        ..
                    },
                    LaneKind::Road {
                        road: ro,
                        index: io,
                        ..
                    },
                ) = (lanes[li].kind, lanes[lo].kind)
                else {
                    continue;
                };
                if ri == ro {
                    continue;
                }
                let hin = lanes[li].line.heading_at(lanes[li].line.length());
                let hout = lanes[lo].line.heading_at(0.0);
                let Some(turn) = junction_turn(hin, hout, ii, io) else {
                    continue;
                };
                let p0 = *lanes[li].line.pts.last().unwrap_or(&V2::default());
                let p3 = lanes[lo].line.pts[0];
                let pts = if turn == Turn::Straight {
                    vec![p0, p3]
                } else {
                    let k = p0.dist(p3) * 0.39;
                    bezier(p0, p0 + hin * k, p3 - hout * k, p3, 24)
                };
                let id = lanes.len();
                lanes.push(Lane {
                    id,
                    line: Polyline::new(pts),
                    succ: vec![lo],
                    kind: LaneKind::Junction { node: ni, turn },
                    left: None,
                    right: None,
                    from_node: ni,
                    to_node: ni,
                });
                lanes[li].succ.push(id);
            }
        }
    }
}

/// The movement from a lane ending with heading `hin` in lane `ii` into a
/// lane starting with heading `hout` in lane `io` (lane indices from the
/// centre line): straight on between lanes of the same index, right turns
/// from the outermost lane into the outermost, left turns from the innermost
/// into the innermost; anything else is not a movement (`None`).
fn junction_turn(hin: V2, hout: V2, ii: usize, io: usize) -> Option<Turn> {
    let (d, c) = (hin.dot(hout), hin.cross(hout));
    let last = LANES_PER_DIR - 1;
    if d > 0.7 && ii == io {
        Some(Turn::Straight)
    } else if c > 0.7 && ii == last && io == last {
        Some(Turn::Right)
    } else if c < -0.7 && ii == 0 && io == 0 {
        Some(Turn::Left)
    } else {
        None
    }
}

/// One traffic light per incoming road of each signalised junction: it
/// governs that road's incoming lanes (of `road_lanes`, the road lanes
/// only), with a stop line [`STOP_BACK`] m before the junction and its pole
/// [`LIGHT_POLE_BACK`] m before it, 1 m outside the road's right edge;
/// group 0 (east–west) and group 1 (north–south) alternate.
fn traffic_lights(nodes: &[Node], road_lanes: &[Lane]) -> Vec<TrafficLight> {
    let mut lights = vec![];
    for (ni, node) in nodes.iter().enumerate() {
        if !node.signalised {
            continue;
        }
        for &ri in &node.roads {
            let incoming: Vec<usize> = (0..road_lanes.len())
                .filter(|&l| {
                    matches!(road_lanes[l].kind, LaneKind::Road { road, .. } if road == ri)
                        && road_lanes[l].to_node == ni
                })
                .collect();
            let Some(&l0) = incoming.first() else {
                continue;
            };
            let line = &road_lanes[l0].line;
            let heading = line.heading_at(line.length());
            let stop_s = line.length() - STOP_BACK;
            let along = node.pos - heading * (JUNCTION_HALF + STOP_BACK);
            let corner = node.pos - heading * (JUNCTION_HALF + LIGHT_POLE_BACK);
            let rn = heading.right();
            lights.push(TrafficLight {
                id: lights.len(),
                node: ni,
                group: if heading.x.abs() > 0.5 { 0 } else { 1 },
                lanes: incoming,
                heading,
                stop_center: along + rn * (ROAD_HALF / 2.0),
                stop_s,
                pole: corner + rn * (ROAD_HALF + 1.0),
            });
        }
    }
    lights
}

/// The crosswalks: one on every junction arm, just outside the junction,
/// plus the mid-block ones at `(road, distance from node a)`.
fn crosswalks(nodes: &[Node], roads: &[Road], midblock: &[(usize, f64)]) -> Vec<Crosswalk> {
    let mut crosswalks = vec![];
    for (ni, node) in nodes.iter().enumerate().filter(|(_, n)| n.is_junction()) {
        for &ri in &node.roads {
            let r = &roads[ri];
            let out = if r.a == ni { r.dir } else { r.dir * -1.0 };
            crosswalks.push(Crosswalk {
                center: node.pos + out * (JUNCTION_HALF + 2.25),
                dir: r.dir,
                half_along: 1.75,
            });
        }
    }
    for &(ri, d) in midblock {
        if let Some(r) = roads.get(ri) {
            crosswalks.push(Crosswalk {
                center: nodes[r.a].pos + r.dir * d,
                dir: r.dir,
                half_along: 2.0,
            });
        }
    }
    crosswalks
}

impl Map {
    /// Builds a layout; `midblock` adds crosswalks at `(road, distance from
    /// node a)` (metres). The steps, in order: the node/road graph
    /// (`layout_graph`), the road lanes (`road_lanes`), the junction
    /// connectors between them (`add_junction_connectors`), a traffic light
    /// per arm of a signalised junction (`traffic_lights`), the crosswalks
    /// (`crosswalks`), then the static boxes and ground polygons drawn from
    /// all of that (`Map::make_statics`, `Map::make_ground`).
    pub fn build(layout: Layout, midblock: &[(usize, f64)]) -> Map {
        let (nodes, roads) = layout_graph(layout);
        let mut lanes = road_lanes(&nodes, &roads);
        let n_road_lanes = lanes.len();
        add_junction_connectors(&nodes, &mut lanes);
        let lights = traffic_lights(&nodes, &lanes[..n_road_lanes]);
        let crosswalks = crosswalks(&nodes, &roads, midblock);
        let mut map = Map {
            layout,
            nodes,
            roads,
            lanes,
            lights,
            crosswalks,
            statics: vec![],
            ground: vec![],
        };
        map.statics = map.make_statics();
        map.ground = map.make_ground();
        map
    }

    fn make_statics(&self) -> Vec<StaticBox> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(match self.layout {
            Layout::Cross => 11,
            Layout::Tee => 12,
        });
        let mut out = vec![];
        for l in &self.lights {
            out.push(StaticBox {
                obb: crate::geom::Obb {
                    c: l.pole,
                    yaw: 0.0,
                    half: [0.15, 0.15],
                },
                height: LIGHT_HEAD_HEIGHT + crate::render::shapes::HEAD_HALF_M[2] as f64,
                color: [60, 60, 60],
            });
        }
        // building rows beyond the sidewalks
        for r in &self.roads {
            let (pa, pb) = (self.nodes[r.a].pos, self.nodes[r.b].pos);
            let len = pa.dist(pb);
            for side in [-1.0, 1.0] {
                let mut s = if self.nodes[r.a].is_junction() {
                    JUNCTION_HALF + 10.0
                } else {
                    0.0
                };
                let end = if self.nodes[r.b].is_junction() {
                    len - JUNCTION_HALF - 10.0
                } else {
                    len
                };
                while s < end {
                    let l = rng.gen_range(8.0..16.0f64).min(end - s);
                    let depth = rng.gen_range(6.0..12.0);
                    if l > 3.0 {
                        let off = ROAD_HALF + SIDEWALK + 3.0 + depth / 2.0;
                        let c = pa + r.dir * (s + l / 2.0) + r.dir.right() * (side * off);
                        let g = rng.gen_range(90..200u8);
                        out.push(StaticBox {
                            obb: crate::geom::Obb {
                                c,
                                yaw: r.dir.yaw(),
                                half: [l / 2.0, depth / 2.0],
                            },
                            height: rng.gen_range(4.0..14.0),
                            color: [g, (g as u16 * 9 / 10) as u8, (g as u16 * 8 / 10) as u8],
                        });
                    }
                    s += l + rng.gen_range(2.0..6.0);
                }
            }
        }
        out
    }

    fn make_ground(&self) -> Vec<GroundPolygon> {
        let mut g = vec![];
        let (mut lo, mut hi) = (V2::new(f64::MAX, f64::MAX), V2::new(f64::MIN, f64::MIN));
        for n in &self.nodes {
            lo = V2::new(lo.x.min(n.pos.x), lo.y.min(n.pos.y));
            hi = V2::new(hi.x.max(n.pos.x), hi.y.max(n.pos.y));
        }
        let m = 60.0;
        g.push(poly(
            vec![
                V2::new(lo.x - m, lo.y - m).f32(),
                V2::new(hi.x + m, lo.y - m).f32(),
                V2::new(hi.x + m, hi.y + m).f32(),
                V2::new(lo.x - m, hi.y + m).f32(),
            ],
            GRASS,
            0,
        ));
        for r in &self.roads {
            let (pa, pb) = (self.nodes[r.a].pos, self.nodes[r.b].pos);
            g.push(poly(rect(pa, pb, ROAD_HALF + SIDEWALK), WALK, 1));
            g.push(poly(rect(pa, pb, ROAD_HALF), ASPHALT, 2));
        }
        for n in self.nodes.iter().filter(|n| n.is_junction()) {
            let h = JUNCTION_HALF - 2.0;
            g.push(poly(
                rect(n.pos - V2::new(h, 0.0), n.pos + V2::new(h, 0.0), h),
                ASPHALT,
                2,
            ));
        }
        // markings
        for r in &self.roads {
            let trim = |n: usize| {
                if self.nodes[n].is_junction() {
                    JUNCTION_HALF + 4.5
                } else {
                    0.0
                }
            };
            let p0 = self.nodes[r.a].pos + r.dir * trim(r.a);
            let p1 = self.nodes[r.b].pos - r.dir * trim(r.b);
            let rn = r.dir.right();
            for side in [-0.15, 0.15] {
                g.push(poly(rect(p0 + rn * side, p1 + rn * side, 0.06), YELLOW, 3));
            }
            let len = p0.dist(p1);
            for side in [-1.0, 1.0] {
                let mut s = 0.0;
                while s + 3.0 < len {
                    let c = rn * (side * LANE_WIDTH);
                    g.push(poly(
                        rect(p0 + r.dir * s + c, p0 + r.dir * (s + 3.0) + c, 0.07),
                        WHITE,
                        3,
                    ));
                    s += 9.0;
                }
            }
        }
        for l in &self.lights {
            let rn = l.heading.right();
            let c = l.stop_center;
            g.push(poly(
                rect(c - rn * (ROAD_HALF / 2.0), c + rn * (ROAD_HALF / 2.0), 0.2),
                WHITE,
                3,
            ));
        }
        for cw in &self.crosswalks {
            let rn = cw.dir.right();
            let mut t = -ROAD_HALF + 0.5;
            while t < ROAD_HALF {
                let c = cw.center + rn * t;
                g.push(poly(
                    rect(c - cw.dir * cw.half_along, c + cw.dir * cw.half_along, 0.25),
                    WHITE,
                    3,
                ));
                t += 1.0;
            }
        }
        g
    }

    /// The static boxes as renderer boxes.
    pub fn static_boxes(&self) -> Vec<Box3> {
        self.statics
            .iter()
            .filter(|s| s.obb.half[0] > 0.5)
            .map(|s| Box3 {
                center: [s.obb.c.x as f32, s.obb.c.y as f32, (s.height / 2.0) as f32],
                half_extent: [
                    s.obb.half[0] as f32,
                    s.obb.half[1] as f32,
                    (s.height / 2.0) as f32,
                ],
                yaw: s.obb.yaw as f32,
                color: s.color,
            })
            .collect()
    }

    /// The lane of `road` going toward node `to`, lane `index`.
    pub fn road_lane(&self, road: usize, to: usize, index: usize) -> Option<usize> {
        self.lanes.iter().position(|l| {
            matches!(l.kind, LaneKind::Road { road: r, index: i, .. } if r == road && i == index)
                && l.to_node == to
        })
    }

    /// The road between two nodes.
    pub fn road_between(&self, a: usize, b: usize) -> Option<usize> {
        self.roads
            .iter()
            .position(|r| (r.a == a && r.b == b) || (r.a == b && r.b == a))
    }

    /// The successor of `lane` taking `turn` (the lane itself for a connector).
    pub fn successor_with(&self, lane: usize, turn: Turn) -> Option<usize> {
        self.lanes[lane].succ.iter().copied().find(
            |&s| matches!(self.lanes[s].kind, LaneKind::Junction { turn: t, .. } if t == turn),
        )
    }

    /// True when `p` is inside a junction box.
    pub fn in_junction(&self, p: V2) -> Option<usize> {
        self.nodes.iter().position(|n| {
            n.is_junction()
                && (p.x - n.pos.x).abs() <= JUNCTION_HALF + 1e-6
                && (p.y - n.pos.y).abs() <= JUNCTION_HALF + 1e-6
        })
    }

    /// The road lane whose surface contains `p`, with its projection.
    pub fn road_lane_at(&self, p: V2) -> Option<(usize, crate::geom::Projection)> {
        let mut best: Option<(usize, crate::geom::Projection)> = None;
        for l in &self.lanes {
            if !matches!(l.kind, LaneKind::Road { .. }) {
                continue;
            }
            let pr = l.line.project(p);
            let len = l.line.length();
            // the foot may sit on a lane end (the ends touch the junction box)
            let _ = len;
            if pr.lateral.abs() <= LANE_WIDTH / 2.0
                && pr.dist <= LANE_WIDTH / 2.0 + 1e-6
                && best.as_ref().is_none_or(|b| pr.dist < b.1.dist)
            {
                best = Some((l.id, pr));
            }
        }
        best
    }

    /// True when `p` lies on the carriageway (lanes or junction box).
    pub fn on_road(&self, p: V2) -> bool {
        if let Some(n) = self.in_junction(p) {
            let d = p - self.nodes[n].pos;
            // the box corners beyond the widened junction square are kerb
            return d.x.abs() <= JUNCTION_HALF - 2.0 && d.y.abs() <= JUNCTION_HALF - 2.0
                || d.x.abs() <= ROAD_HALF
                || d.y.abs() <= ROAD_HALF;
        }
        self.road_lane_at(p).is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_lane_graph() {
        let m = Map::build(Layout::Cross, &[]);
        assert_eq!(m.lights.len(), 4);
        // west arm, eastbound, right lane
        let l = m.road_lane(0, 0, 1).unwrap();
        let line = &m.lanes[l].line;
        assert!(
            (line.pts[0].y - 5.25).abs() < 1e-9,
            "right lane of an eastbound road is south (+y)"
        );
        let r = m.successor_with(l, Turn::Right).unwrap();
        let out = m.lanes[r].succ[0];
        // a right turn from heading east goes south
        assert!(m.lanes[out].line.heading_at(0.0).y > 0.9);
        assert!(m.successor_with(l, Turn::Left).is_none());
        let l0 = m.road_lane(0, 0, 0).unwrap();
        let lt = m.successor_with(l0, Turn::Left).unwrap();
        assert!(m.lanes[m.lanes[lt].succ[0]].line.heading_at(0.0).y < -0.9);
        assert!(m.on_road(V2::new(-50.0, 3.0)) && !m.on_road(V2::new(-50.0, 8.0)));
    }
}

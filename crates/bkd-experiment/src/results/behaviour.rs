//! How each cell drives, read back from its files: start from stop on the
//! validation clips (`eval.json`) and how its closed-loop routes ended
//! (bkd-sim's `results.json`), and that section of `results.md`.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::CellRecord;

/// The parts of a cell's `eval.json` ([`bkd_eval::EvalReport`]) that the
/// report reads back; other fields are ignored.
#[derive(Debug, Deserialize)]
pub(super) struct EvalView {
    pub(super) open_loop: Option<OpenLoopView>,
}

#[derive(Debug, Deserialize)]
pub(super) struct OpenLoopView {
    pub(super) all: L2View,
    #[serde(default)]
    start_from_stop: Option<StopView>,
}

#[derive(Debug, Deserialize)]
pub(super) struct L2View {
    pub(super) l2: Vec<f64>,
}

#[derive(Debug, Deserialize)]
struct StopView {
    start_frames: usize,
    #[serde(with = "bkd_distill::json_f64")]
    start_recall: f64,
    hold_frames: usize,
    #[serde(with = "bkd_distill::json_f64")]
    hold_rate: f64,
}

pub(super) fn eval_view(eval_json: &Path) -> Option<EvalView> {
    let text = std::fs::read_to_string(eval_json).ok()?;
    serde_json::from_str(&text).ok()
}

/// How one cell drives (`docs/evaluation.md`, "Start from stop"; bkd-sim's
/// route results): read back from its `eval.json` and its closed loop's
/// `results.json`; a part whose file is missing or unreadable is `None`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Behaviour {
    /// The cell id.
    pub cell: String,
    /// Stopped validation frames whose expert moves off, and the share on
    /// which the model also moves off (0–1).
    pub start: Option<(usize, f64)>,
    /// Stopped validation frames whose expert stays, and the share on which
    /// the model also stays (0–1).
    pub hold: Option<(usize, f64)>,
    /// The closed loop's routes by how they ended.
    pub routes: Option<RouteEnds>,
    /// The same per scenario type (read from the same file; summed per row
    /// by [`type_ends`], and written to `results.json` there).
    #[serde(skip)]
    pub routes_by_type: Option<BTreeMap<String, RouteEnds>>,
}

/// A closed loop's routes by how they ended, and its infraction counts.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RouteEnds {
    /// Routes driven.
    pub routes: usize,
    /// Reached the goal.
    pub completed: usize,
    /// Ended "agent blocked" (below 0.1 m/s for 60 s).
    pub blocked: usize,
    /// Ended in a route time-out.
    pub timed_out: usize,
    /// Ended otherwise (route deviation, policy error).
    pub other: usize,
    /// Red lights run.
    pub red_lights: usize,
    /// Scenario time-outs (over 60 s in a scenario's zone).
    pub scenario_timeouts: usize,
    /// Counted collisions of any kind.
    pub collisions: usize,
    /// Simulation steps driven over all routes (20 Hz).
    pub frames: u64,
}

impl RouteEnds {
    /// Counts `res`'s routes.
    pub fn of(res: &bkd_sim::eval::EvalResults) -> Self {
        let mut e = RouteEnds::default();
        for r in &res.routes {
            e.add(r);
        }
        e
    }

    /// Counts `res`'s routes per scenario type.
    pub fn by_type(res: &bkd_sim::eval::EvalResults) -> BTreeMap<String, RouteEnds> {
        let mut m: BTreeMap<String, RouteEnds> = BTreeMap::new();
        for r in &res.routes {
            m.entry(r.scenario.clone()).or_default().add(r);
        }
        m
    }

    /// Adds one route.
    fn add(&mut self, r: &bkd_sim::metrics::RouteResult) {
        use bkd_sim::metrics::{EndReason, EventKind};
        self.routes += 1;
        self.frames += r.frames;
        match r.end_reason {
            EndReason::Completed => self.completed += 1,
            EndReason::AgentBlocked => self.blocked += 1,
            EndReason::RouteTimeout => self.timed_out += 1,
            _ => self.other += 1,
        }
        for ev in &r.events {
            match ev.kind {
                EventKind::RedLight => self.red_lights += 1,
                EventKind::ScenarioTimeout => self.scenario_timeouts += 1,
                k if k.is_collision() => self.collisions += 1,
                _ => {}
            }
        }
    }

    /// Sums `other` into `self`.
    fn merge(&mut self, o: &RouteEnds) {
        self.routes += o.routes;
        self.completed += o.completed;
        self.blocked += o.blocked;
        self.timed_out += o.timed_out;
        self.other += o.other;
        self.red_lights += o.red_lights;
        self.scenario_timeouts += o.scenario_timeouts;
        self.collisions += o.collisions;
        self.frames += o.frames;
    }
}

/// One model's routes per scenario type, summed over its cells (seeds).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TypeEnds {
    /// The row's label (`results.md`'s model column).
    pub model: String,
    /// Cells whose closed loop was read.
    pub cells: usize,
    /// By scenario type.
    pub by_type: BTreeMap<String, RouteEnds>,
}

/// Every row's [`TypeEnds`], summed from its cells' [`Behaviour`]s (rows
/// whose cells have no readable closed loop are left out), in row order.
pub fn type_ends(behaviour: &[Behaviour], rows: &[super::Row]) -> Vec<TypeEnds> {
    rows.iter()
        .filter_map(|row| {
            let mut by_type: BTreeMap<String, RouteEnds> = BTreeMap::new();
            let mut cells = 0;
            for m in behaviour
                .iter()
                .filter(|b| row.cells.contains(&b.cell))
                .filter_map(|b| b.routes_by_type.as_ref())
            {
                cells += 1;
                for (t, e) in m {
                    by_type.entry(t.clone()).or_default().merge(e);
                }
            }
            (cells > 0).then(|| TypeEnds {
                model: super::label(row),
                cells,
                by_type,
            })
        })
        .collect()
}

/// The "How each model drives, by scenario type" section: per type and
/// model, routes completed · ended blocked · collisions, summed over the
/// seeds, with the blind floor and the oracle ceiling beside them when
/// they were driven. Empty when no model was driven.
pub(super) fn type_ends_markdown(
    t: &[TypeEnds],
    floors: Option<&crate::references::Floors>,
) -> String {
    if t.is_empty() {
        return String::new();
    }
    let mut cols: Vec<(String, &BTreeMap<String, RouteEnds>, usize)> = Vec::new();
    if let Some(f) = floors {
        cols.push(("blind floor".into(), &f.floor_ends, 1));
    }
    for x in t {
        let seeds = if x.cells == 1 {
            String::new()
        } else {
            format!(" ({} seeds)", x.cells)
        };
        cols.push((format!("{}{seeds}", x.model), &x.by_type, x.cells));
    }
    if let Some(f) = floors {
        cols.push(("oracle ceiling".into(), &f.ceiling_ends, 1));
    }
    let types: std::collections::BTreeSet<&String> =
        cols.iter().flat_map(|(_, m, _)| m.keys()).collect();
    let mut s = String::from(
        "\n## How each model drives, by scenario type\n\nPer scenario type: routes **completed · ended blocked · counted collisions**, summed over the seeds (the route count per type after each type's name, for one seed). The floor and the ceiling are the privileged references on the same routes.\n\n| type |",
    );
    for (name, _, _) in &cols {
        s.push_str(&format!(" {name} |"));
    }
    s.push_str(&format!("\n|---|{}\n", "---|".repeat(cols.len())));
    for ty in types {
        let per_seed = cols
            .iter()
            .find_map(|(_, m, cells)| m.get(ty).map(|e| e.routes / (*cells).max(1)))
            .unwrap_or(0);
        s.push_str(&format!("| {ty} ({per_seed}) |"));
        for (_, m, _) in &cols {
            s.push_str(&m.get(ty).map_or(" - |".into(), |e| {
                format!(" {} · {} · {} |", e.completed, e.blocked, e.collisions)
            }));
        }
        s.push('\n');
    }
    s
}

/// Each evaluated cell's [`Behaviour`], in plan order.
pub fn behaviours(out: &Path, records: &[CellRecord]) -> Vec<Behaviour> {
    records
        .iter()
        .filter(|r| r.metrics.is_some())
        .filter_map(|r| {
            let eval = out.join(r.eval.as_deref()?);
            let stop = eval_view(&eval.join("eval.json"))
                .and_then(|v| v.open_loop)
                .and_then(|o| o.start_from_stop);
            let res = std::fs::read_to_string(eval.join("closed_loop").join("results.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<bkd_sim::eval::EvalResults>(&t).ok());
            Some(Behaviour {
                cell: r.id.clone(),
                start: stop.as_ref().map(|s| (s.start_frames, s.start_recall)),
                hold: stop.as_ref().map(|s| (s.hold_frames, s.hold_rate)),
                routes: res.as_ref().map(RouteEnds::of),
                routes_by_type: res.as_ref().map(RouteEnds::by_type),
            })
        })
        .collect()
}

/// `share` (0–1) as a percentage with its frame count, `-` where there is
/// none.
fn share(x: Option<(usize, f64)>) -> String {
    match x {
        Some((n, v)) if n > 0 && v.is_finite() => format!("{:.1} % of {n}", 100.0 * v),
        Some((0, _)) => "no frames".into(),
        _ => "-".into(),
    }
}

/// The "How each cell drives" section.
pub(super) fn behaviour_markdown(b: &[Behaviour]) -> String {
    let mut s = String::from(
        "\n## How each cell drives\n\nOpen loop on the validation clips, on the frames where the ego is stopped: the share on which the model's trajectory moves off when the expert's does, and stays when the expert's stays (the controller's rule: desired speed at or above its brake speed; `docs/evaluation.md`, \"Start from stop\"). Closed loop: how the routes ended, red lights run, scenario time-outs (over 60 s in a scenario's zone), counted collisions, and the simulation steps driven (20 Hz; a blocked route runs to its time-out).\n\n| cell | stopped, expert moves off: moves | stopped, expert stays: stays | completed | blocked | route time-out | other end | red lights | scenario time-outs | collisions | steps |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for x in b {
        let r = x.routes.as_ref();
        let n = |f: fn(&RouteEnds) -> usize| r.map_or("-".into(), |r| f(r).to_string());
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            x.cell,
            share(x.start),
            share(x.hold),
            n(|r| r.completed),
            n(|r| r.blocked),
            n(|r| r.timed_out),
            n(|r| r.other),
            n(|r| r.red_lights),
            n(|r| r.scenario_timeouts),
            n(|r| r.collisions),
            r.map_or("-".into(), |r| r.frames.to_string()),
        ));
    }
    s
}

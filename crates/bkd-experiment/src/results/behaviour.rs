//! How each cell drives, read back from its files: start from stop on the
//! validation clips (`eval.json`) and how its closed-loop routes ended
//! (bkd-sim's `results.json`), and that section of `results.md`.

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
        use bkd_sim::metrics::{EndReason, EventKind};
        let mut e = RouteEnds::default();
        for r in &res.routes {
            e.routes += 1;
            e.frames += r.frames;
            match r.end_reason {
                EndReason::Completed => e.completed += 1,
                EndReason::AgentBlocked => e.blocked += 1,
                EndReason::RouteTimeout => e.timed_out += 1,
                _ => e.other += 1,
            }
            for ev in &r.events {
                match ev.kind {
                    EventKind::RedLight => e.red_lights += 1,
                    EventKind::ScenarioTimeout => e.scenario_timeouts += 1,
                    k if k.is_collision() => e.collisions += 1,
                    _ => {}
                }
            }
        }
        e
    }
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
            let routes = std::fs::read_to_string(eval.join("closed_loop").join("results.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<bkd_sim::eval::EvalResults>(&t).ok())
                .map(|res| RouteEnds::of(&res));
            Some(Behaviour {
                cell: r.id.clone(),
                start: stop.as_ref().map(|s| (s.start_frames, s.start_recall)),
                hold: stop.as_ref().map(|s| (s.hold_frames, s.hold_rate)),
                routes,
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

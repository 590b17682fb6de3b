//! "Adaptive buckets" (docs/method.md, "Adaptive buckets"; the paper's "adaptive
//! intervals"): fitting the edges of continuous planning states to the
//! distribution of a training set, so that the non-trivial classes are
//! balanced. The fitted set is written as planning-states TOML
//! ([`PlanningStates::save`]) and reused by the run.
//!
//! What [`fit_edges`] does, per state:
//! - categorical states, and continuous states with one edge (binary), are
//!   left as they are;
//! - for a continuous state with K ≥ 3 classes the **first edge is kept**:
//!   it is the threshold of the trivial class ("none", "straight", …);
//! - the samples past the first edge (the non-trivial values, n of them,
//!   with distinct values u_1 < … < u_m) are split into K − 1 classes of
//!   equal mass: for j = 1 … K − 2 the j-th new edge is a cut between two
//!   consecutive distinct values u_{i−1} | u_i, placed at their midpoint,
//!   chosen so that the number of non-trivial values below it is nearest to
//!   j·n/(K − 1) (ties: the lower cut), strictly after the previous cut and
//!   leaving enough distinct values for the cuts still to come. Cuts only
//!   fall between distinct values, so tied values (counts!) always stay in
//!   one class, and a midpoint edge puts every training value on the same
//!   side whatever `at_edge` says;
//! - when there are fewer than K − 1 distinct non-trivial values the classes
//!   cannot all be filled: the state keeps its edges, and the report says so.

use crate::Result;
use crate::facts::SceneFacts;
use crate::labels::{bucket, continuous_value};
use crate::spec::{PlanningStates, VariableKind};

/// What [`fit_edges`] did to one state.
#[derive(Debug, Clone, PartialEq)]
pub enum FitOutcome {
    /// Edges fitted (the first one kept).
    Fitted,
    /// Left as it was, and why.
    Kept(String),
}

/// Per-state report of [`fit_edges`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitReport {
    /// The state's name.
    pub state: String,
    /// Fitted or kept.
    pub outcome: FitOutcome,
    /// The state's edges after fitting (`None` for categorical states).
    pub edges: Option<Vec<f64>>,
    /// Training samples per class with the resulting edges.
    pub class_counts: Vec<usize>,
}

/// Edges for the non-trivial values `v` (sorted ascending), `k_rest` =
/// K − 1 classes wanted among them; `None` if too few distinct values.
pub fn balanced_cuts(sorted: &[f64], k_rest: usize) -> Option<Vec<f64>> {
    let n = sorted.len();
    let mut distinct: Vec<f64> = Vec::new();
    let mut below: Vec<usize> = Vec::new(); // values strictly below distinct[i]
    for (i, &v) in sorted.iter().enumerate() {
        if distinct.last() != Some(&v) {
            distinct.push(v);
            below.push(i);
        }
    }
    let m = distinct.len();
    let cuts_needed = k_rest.saturating_sub(1);
    if k_rest < 1 || m < k_rest {
        return None;
    }
    let mut edges = Vec::with_capacity(cuts_needed);
    let mut prev = 0; // index into distinct of the previous cut (cut before distinct[i])
    for j in 1..=cuts_needed {
        let target = j as f64 * n as f64 / k_rest as f64;
        let last_allowed = m - (cuts_needed - j) - 1;
        let best = (prev + 1..=last_allowed).min_by(|&a, &b| {
            let da = (below[a] as f64 - target).abs();
            let db = (below[b] as f64 - target).abs();
            da.total_cmp(&db).then(a.cmp(&b))
        })?;
        edges.push(0.5 * (distinct[best - 1] + distinct[best]));
        prev = best;
    }
    Some(edges)
}

/// Fit the edges of every continuous state with K ≥ 3 classes to `facts`
/// (see the module header); returns the fitted set (with `fitted_on` = the
/// number of samples) and one report per state.
pub fn fit_edges(
    states: &PlanningStates,
    facts: &[SceneFacts],
) -> Result<(PlanningStates, Vec<FitReport>)> {
    states.validate(&format!("planning states '{}'", states.name))?;
    let mut out = states.clone();
    out.fitted_on = Some(facts.len() as u64);
    let mut outcomes = Vec::with_capacity(out.len());
    for spec in &mut out.states {
        if spec.variable.kind() != VariableKind::Continuous {
            outcomes.push(FitOutcome::Kept("categorical".into()));
            continue;
        }
        let edges = spec.edges.clone().unwrap_or_default();
        if edges.len() < 2 {
            outcomes.push(FitOutcome::Kept(
                "binary: only the trivial threshold".into(),
            ));
            continue;
        }
        let at_edge = spec.at_edge.unwrap_or_default();
        let radius = spec.radius_or_default();
        let mut rest = Vec::new();
        for (i, f) in facts.iter().enumerate() {
            if let Some(v) = continuous_value(spec.variable, f, radius, i)?
                && bucket(v, &edges[..1], at_edge) > 0
            {
                rest.push(v);
            }
        }
        rest.sort_by(f64::total_cmp);
        match balanced_cuts(&rest, edges.len()) {
            Some(cuts) => {
                let mut new = vec![edges[0]];
                new.extend(cuts);
                spec.edges = Some(new);
                outcomes.push(FitOutcome::Fitted);
            }
            None => outcomes.push(FitOutcome::Kept(format!(
                "{} distinct non-trivial values in the data, {} needed",
                rest.windows(2).filter(|w| w[0] != w[1]).count() + usize::from(!rest.is_empty()),
                edges.len()
            ))),
        }
    }
    let counts = out.class_counts(facts)?;
    let reports = out
        .states
        .iter()
        .zip(outcomes)
        .zip(counts)
        .map(|((spec, outcome), class_counts)| FitReport {
            state: spec.name.clone(),
            outcome,
            edges: spec.edges.clone(),
            class_counts,
        })
        .collect();
    Ok((out, reports))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{BucketSpec, Variable};

    fn with_brake(v: f32) -> SceneFacts {
        SceneFacts {
            brake: v,
            ..SceneFacts::default()
        }
    }

    #[test]
    fn cuts_on_a_known_uniform_distribution() {
        // 60 distinct values 0.10, 0.11, …, 0.69 into 2 classes: the cut
        // with 30 below is between 0.39 and 0.40.
        let v: Vec<f64> = (0..60).map(|k| 0.1 + 0.01 * k as f64).collect();
        let e = balanced_cuts(&v, 2).unwrap();
        assert_eq!(e.len(), 1);
        assert!((e[0] - 0.395).abs() < 1e-9, "{e:?}");
    }

    #[test]
    fn brake_fit_keeps_trivial_threshold_and_balances_the_rest() {
        // 40 samples with no brake, 60 spread over 0.10 … 0.69.
        let mut facts: Vec<SceneFacts> = (0..40).map(|_| with_brake(0.0)).collect();
        facts.extend((0..60).map(|k| with_brake(0.1 + 0.01 * k as f32)));
        let (fitted, rep) = fit_edges(&PlanningStates::bucketkd(), &facts).unwrap();
        let brake = rep.iter().find(|r| r.state == "brake").unwrap();
        assert_eq!(brake.outcome, FitOutcome::Fitted);
        let e = brake.edges.clone().unwrap();
        assert_eq!(e[0], 0.05);
        assert!((e[1] - 0.395).abs() < 1e-6, "{e:?}");
        assert_eq!(brake.class_counts, vec![40, 30, 30]);
        assert_eq!(fitted.fitted_on, Some(100));
        // Categorical and binary states are untouched.
        let tl = rep.iter().find(|r| r.state == "traffic_light").unwrap();
        assert_eq!(tl.outcome, FitOutcome::Kept("categorical".into()));
        let p = fit_edges(&PlanningStates::plankd(), &facts).unwrap().0;
        assert_eq!(p.states, PlanningStates::plankd().states);
    }

    #[test]
    fn vehicle_count_fit_with_ties() {
        // Counts within 20 m: 0×10, 1×20, 2×5, 3×5, 5×10, 8×10. Non-trivial
        // n = 50 into 3 classes (targets 16.7 and 33.3 below): the cut
        // before 2 has 20 below, the cut before 5 has 30 → edges 1.5 and 4.
        let mut facts = Vec::new();
        for (count, times) in [(0, 10), (1, 20), (2, 5), (3, 5), (5, 10), (8, 10)] {
            for _ in 0..times {
                facts.push(SceneFacts {
                    vehicles: vec![[1.0, 0.0]; count],
                    ..SceneFacts::default()
                });
            }
        }
        let (fitted, rep) = fit_edges(&PlanningStates::bucketkd(), &facts).unwrap();
        let r = &rep[0];
        assert_eq!(r.state, "nearby_vehicles");
        assert_eq!(r.edges.as_deref(), Some(&[1.0, 1.5, 4.0][..]));
        assert_eq!(r.class_counts, vec![10, 20, 10, 20]);
        // The fitted set round-trips through TOML and labels the same.
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("fitted_states.toml");
        fitted.save(&f).unwrap();
        let back = PlanningStates::load(&f).unwrap();
        assert_eq!(back, fitted);
        assert_eq!(
            back.label_rows(&facts).unwrap(),
            fitted.label_rows(&facts).unwrap()
        );
        assert!(
            std::fs::read_to_string(&f)
                .unwrap()
                .contains("fitted_on = 60")
        );
    }

    #[test]
    fn too_few_distinct_values_keep_the_edges() {
        // Brake only ever 0 or 1: one distinct non-trivial value for 2 classes.
        let facts: Vec<SceneFacts> = [0.0, 1.0, 1.0, 0.0].map(with_brake).to_vec();
        let (fitted, rep) = fit_edges(&PlanningStates::bucketkd(), &facts).unwrap();
        let brake = rep.iter().find(|r| r.state == "brake").unwrap();
        assert!(matches!(brake.outcome, FitOutcome::Kept(_)), "{brake:?}");
        assert_eq!(brake.edges.as_deref(), Some(&[0.05, 0.5][..]));
        assert_eq!(fitted.states[4], PlanningStates::bucketkd().states[4]);
        // A speed state with 4 classes on 3 distinct moving speeds: cuts fill.
        let s = PlanningStates {
            name: "s".into(),
            fitted_on: None,
            states: vec![BucketSpec::edges(
                "speed",
                Variable::Speed,
                &["stop", "a", "b", "c"],
                &[0.5, 5.0, 10.0],
            )],
        };
        let facts: Vec<SceneFacts> = [0.0, 2.0, 4.0, 6.0]
            .map(|v| SceneFacts {
                speed: v,
                ..SceneFacts::default()
            })
            .to_vec();
        let (f2, r2) = fit_edges(&s, &facts).unwrap();
        assert_eq!(r2[0].outcome, FitOutcome::Fitted);
        assert_eq!(f2.states[0].edges.as_deref(), Some(&[0.5, 3.0, 5.0][..]));
        assert_eq!(r2[0].class_counts, vec![1, 1, 1, 1]);
    }
}

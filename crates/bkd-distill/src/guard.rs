//! The non-finite guard (`docs/training.md`, "NaN guard"): a step whose
//! loss or gradients hold a NaN or ∞ is skipped (no optimiser update),
//! counted and logged with the term that went non-finite; K skips in a row
//! stop the run with an error naming the term.
//!
//! The loop calls [`NanGuard::check`] after `backward`, with the objective's
//! parts and [`crate::optim::Optimizer::grads_finite`]; on
//! [`Decision::Skip`] it zeroes the gradients and does not step.

use std::collections::BTreeMap;

use crate::objective::ObjectivePart;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Guard settings (TOML table `[guard]`).
///
/// ```text
/// max_in_a_row = 5   # K: this many skipped steps in a row stop the run
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardConfig {
    /// K, consecutive non-finite steps that stop the run (default 5, ≥ 1).
    pub max_in_a_row: usize,
}

impl Default for GuardConfig {
    fn default() -> Self {
        GuardConfig { max_in_a_row: 5 }
    }
}

impl GuardConfig {
    /// Checks `max_in_a_row ≥ 1`.
    pub fn validate(&self) -> Result<()> {
        if self.max_in_a_row == 0 {
            return Err(Error::config("guard.max_in_a_row", "must be >= 1"));
        }
        Ok(())
    }
}

/// What to do with a step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decision {
    /// Everything is finite: update.
    Step,
    /// Skip the update; `term` is the first non-finite objective term (in
    /// the objective's order, `total` only when every term is finite but
    /// their weighted sum is not), or `grad` when the loss is finite but a
    /// gradient is not.
    Skip {
        /// The offending term.
        term: String,
    },
}

/// The guard's counters, saved in the run state so a resumed run keeps
/// counting where it stopped.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardState {
    /// Skipped steps in the whole run.
    pub total: usize,
    /// Skipped steps since the last update.
    pub in_a_row: usize,
    /// Skips by offending term.
    pub by_term: BTreeMap<String, usize>,
}

/// The guard: settings and counters.
#[derive(Debug, Clone)]
pub struct NanGuard {
    cfg: GuardConfig,
    state: GuardState,
}

/// The first non-finite term of `parts` (`total` last), if any.
pub fn non_finite_term(parts: &[ObjectivePart]) -> Option<&'static str> {
    parts
        .iter()
        .filter(|p| p.name != "total")
        .chain(parts.iter().filter(|p| p.name == "total"))
        .find(|p| !p.value.is_finite())
        .map(|p| p.name)
}

impl NanGuard {
    /// A guard with zero counts.
    pub fn new(cfg: GuardConfig) -> Self {
        NanGuard {
            cfg,
            state: GuardState::default(),
        }
    }

    /// A guard continuing from saved counters (resume).
    pub fn with_state(cfg: GuardConfig, state: GuardState) -> Self {
        NanGuard { cfg, state }
    }

    /// The counters.
    pub fn state(&self) -> &GuardState {
        &self.state
    }

    /// Decides a step from the objective's parts and whether every gradient
    /// is finite, and updates the counters. Errors
    /// ([`Error::NonFiniteSteps`]) when this skip is the K-th in a row.
    pub fn check(&mut self, parts: &[ObjectivePart], grads_finite: bool) -> Result<Decision> {
        let term = match non_finite_term(parts) {
            Some(t) => t.to_string(),
            None if !grads_finite => "grad".to_string(),
            None => {
                self.state.in_a_row = 0;
                return Ok(Decision::Step);
            }
        };
        self.state.total += 1;
        self.state.in_a_row += 1;
        *self.state.by_term.entry(term.clone()).or_default() += 1;
        if self.state.in_a_row >= self.cfg.max_in_a_row {
            return Err(Error::NonFiniteSteps {
                term,
                in_a_row: self.state.in_a_row,
                limit: self.cfg.max_in_a_row,
                total: self.state.total,
            });
        }
        Ok(Decision::Skip { term })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parts(vals: &[(&'static str, f64)]) -> Vec<ObjectivePart> {
        vals.iter()
            .map(|&(name, value)| ObjectivePart {
                name,
                weight: 1.0,
                value,
            })
            .collect()
    }

    #[test]
    fn steps_skips_and_names_the_term() {
        let mut g = NanGuard::new(GuardConfig::default());
        let ok = parts(&[("total", 3.0), ("l_w", 1.0), ("l_task", 2.0)]);
        assert_eq!(g.check(&ok, true).unwrap(), Decision::Step);
        let bad = parts(&[
            ("total", f64::NAN),
            ("l_w", 1.0),
            ("l_ib", f64::INFINITY),
            ("l_task", f64::NAN),
        ]);
        assert_eq!(
            g.check(&bad, true).unwrap(),
            Decision::Skip {
                term: "l_ib".into()
            }
        );
        assert_eq!(
            g.check(&ok, false).unwrap(),
            Decision::Skip {
                term: "grad".into()
            }
        );
        // Finite terms whose sum overflowed.
        let sum = parts(&[("total", f64::INFINITY), ("l_w", 1e308), ("l_task", 1e308)]);
        assert_eq!(
            g.check(&sum, true).unwrap(),
            Decision::Skip {
                term: "total".into()
            }
        );
        assert_eq!(g.state().total, 3);
        assert_eq!(g.state().in_a_row, 3);
        assert_eq!(g.check(&ok, true).unwrap(), Decision::Step);
        assert_eq!(g.state().in_a_row, 0);
        assert_eq!(g.state().total, 3);
        assert_eq!(g.state().by_term["grad"], 1);
    }

    #[test]
    fn k_in_a_row_stop_with_the_term() {
        let mut g = NanGuard::new(GuardConfig { max_in_a_row: 3 });
        let bad = parts(&[("total", f64::NAN), ("l_rank", f64::NAN)]);
        let ok = parts(&[("total", 1.0), ("l_rank", 1.0)]);
        g.check(&bad, true).unwrap();
        g.check(&bad, true).unwrap();
        g.check(&ok, true).unwrap();
        g.check(&bad, true).unwrap();
        g.check(&bad, true).unwrap();
        let e = g.check(&bad, true).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("'l_rank'") && msg.contains("3 steps in a row"),
            "{msg}"
        );
        assert!(msg.contains("5 skipped in total"), "{msg}");
    }

    #[test]
    fn resumes_counting() {
        let st = GuardState {
            total: 7,
            in_a_row: 1,
            by_term: BTreeMap::from([("l_w".to_string(), 7)]),
        };
        let mut g = NanGuard::with_state(GuardConfig { max_in_a_row: 2 }, st);
        let bad = parts(&[("total", f64::NAN), ("l_w", f64::NAN)]);
        assert!(g.check(&bad, true).is_err());
        assert!(GuardConfig { max_in_a_row: 0 }.validate().is_err());
        let c: GuardConfig = toml::from_str("max_in_a_row = 9").unwrap();
        assert_eq!(c.max_in_a_row, 9);
        assert!(toml::from_str::<GuardConfig>("max = 9").is_err());
    }
}

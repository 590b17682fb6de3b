//! Learning-rate schedules (`docs/training.md`, "Schedules"). The rate is a
//! pure function of the base rate, the epoch, the global update step and
//! the run's total number of update steps, so a resumed run needs no
//! schedule state beyond its [`crate::state::TrainState`].
//!
//! - `step` (the reference's `StepLR(optimizer, 30, 0.5)`, stepped once per
//!   epoch): `η_e = η · γ^⌊e / step_epochs⌋` for epoch `e` (0-based).
//! - `cosine`: linear warm-up over `warmup_steps` updates, then a cosine
//!   from η down to `min_lr` at the last update:
//!   `η_s = η · (s + 1) / W` for `s < W`, else
//!   `η_s = m + (η − m) · ½ (1 + cos(π · min(1, (s − W) / max(1, S − 1 − W))))`
//!   with `s` the 0-based update step, `S` the total updates, `m = min_lr`.
//! - `constant`: `η`.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

fn default_step_epochs() -> usize {
    30
}
fn default_gamma() -> f64 {
    0.5
}

/// A learning-rate schedule (TOML table `[schedule]`, tagged by `kind`).
///
/// ```text
/// kind = "step"        # step_epochs = 30, gamma = 0.5 (the reference)
/// kind = "cosine"      # warmup_steps = 0, min_lr = 0.0
/// kind = "constant"
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum ScheduleConfig {
    /// PyTorch `StepLR`, stepped once per epoch.
    Step {
        /// Epochs between decays (default 30).
        #[serde(default = "default_step_epochs")]
        step_epochs: usize,
        /// Decay factor γ (default 0.5).
        #[serde(default = "default_gamma")]
        gamma: f64,
    },
    /// Linear warm-up then cosine decay, per update step.
    Cosine {
        /// Updates of linear warm-up (default 0).
        #[serde(default)]
        warmup_steps: u64,
        /// Rate at the last update (default 0).
        #[serde(default)]
        min_lr: f64,
    },
    /// The base rate throughout.
    Constant,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig::Step {
            step_epochs: default_step_epochs(),
            gamma: default_gamma(),
        }
    }
}

impl ScheduleConfig {
    /// Checks ranges against the base rate: `step_epochs ≥ 1`, `γ` finite
    /// and > 0, `0 ≤ min_lr ≤ base_lr`.
    pub fn validate(&self, base_lr: f64) -> Result<()> {
        match *self {
            ScheduleConfig::Step { step_epochs, gamma } => {
                if step_epochs == 0 {
                    return Err(Error::config("schedule.step_epochs", "must be >= 1"));
                }
                if !(gamma.is_finite() && gamma > 0.0) {
                    return Err(Error::config(
                        "schedule.gamma",
                        format!("must be finite and > 0, got {gamma}"),
                    ));
                }
            }
            ScheduleConfig::Cosine { min_lr, .. } => {
                if !(min_lr.is_finite() && (0.0..=base_lr).contains(&min_lr)) {
                    return Err(Error::config(
                        "schedule.min_lr",
                        format!("must be in [0, lr = {base_lr}], got {min_lr}"),
                    ));
                }
            }
            ScheduleConfig::Constant => {}
        }
        Ok(())
    }

    /// The learning rate for the update at 0-based `global_step` in 0-based
    /// `epoch` of a run of `total_steps` updates (see the module docs).
    pub fn lr(&self, base_lr: f64, epoch: usize, global_step: u64, total_steps: u64) -> f64 {
        match *self {
            ScheduleConfig::Step { step_epochs, gamma } => {
                // Closed form of StepLR's chained `lr *= gamma` (identical
                // for γ = 0.5, a power of two).
                let decays = (epoch / step_epochs.max(1)) as i32;
                base_lr * gamma.powi(decays)
            }
            ScheduleConfig::Cosine {
                warmup_steps,
                min_lr,
            } => {
                if global_step < warmup_steps {
                    return base_lr * (global_step + 1) as f64 / warmup_steps as f64;
                }
                let span = total_steps
                    .saturating_sub(1)
                    .saturating_sub(warmup_steps)
                    .max(1);
                let p = ((global_step - warmup_steps) as f64 / span as f64).min(1.0);
                min_lr + (base_lr - min_lr) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
            }
            ScheduleConfig::Constant => base_lr,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs().max(1e-12)
    }

    #[test]
    fn step_lr_halves_every_30_epochs() {
        let s = ScheduleConfig::default();
        // StepLR(30, 0.5) from 1e-4: epochs 0–29 1e-4, 30–59 5e-5, 60 2.5e-5.
        for (e, want) in [
            (0, 1e-4),
            (29, 1e-4),
            (30, 5e-5),
            (59, 5e-5),
            (60, 2.5e-5),
            (95, 1.25e-5),
        ] {
            assert!(close(s.lr(1e-4, e, 12345, 0), want), "epoch {e}");
        }
        let s = ScheduleConfig::Step {
            step_epochs: 2,
            gamma: 0.1,
        };
        assert!(close(s.lr(1.0, 5, 0, 0), 1e-2));
    }

    #[test]
    fn cosine_warms_up_then_decays_to_min() {
        let s = ScheduleConfig::Cosine {
            warmup_steps: 4,
            min_lr: 0.1,
        };
        // Warm-up: 0.25, 0.5, 0.75, 1.0 of η = 1.
        for (k, want) in [(0, 0.25), (1, 0.5), (2, 0.75), (3, 1.0)] {
            assert!(close(s.lr(1.0, 0, k, 13), want), "step {k}");
        }
        // Cosine over steps 4..=12 (span 8): step 4 → 1, step 8 (half) →
        // 0.1 + 0.9·0.5 = 0.55, step 6 (quarter) → 0.1 + 0.9·(1 + √½)/2,
        // step 12 (last) → 0.1, beyond → 0.1.
        assert!(close(s.lr(1.0, 0, 4, 13), 1.0));
        assert!(close(s.lr(1.0, 0, 8, 13), 0.55));
        let q = 0.1 + 0.9 * (1.0 + std::f64::consts::FRAC_1_SQRT_2) / 2.0;
        assert!(close(s.lr(1.0, 0, 6, 13), q));
        assert!(close(s.lr(1.0, 0, 12, 13), 0.1));
        assert!(close(s.lr(1.0, 0, 50, 13), 0.1));
        // No warm-up: starts at η.
        let s = ScheduleConfig::Cosine {
            warmup_steps: 0,
            min_lr: 0.0,
        };
        assert!(close(s.lr(2.0, 0, 0, 3), 2.0));
        assert!(close(s.lr(2.0, 0, 1, 3), 1.0));
        assert!(s.lr(2.0, 0, 2, 3).abs() < 1e-15);
    }

    #[test]
    fn constant_and_toml() {
        assert_eq!(ScheduleConfig::Constant.lr(3e-4, 99, 99, 100), 3e-4);
        let s: ScheduleConfig = toml::from_str("kind = \"step\"").unwrap();
        assert_eq!(s, ScheduleConfig::default());
        let s: ScheduleConfig = toml::from_str("kind = \"cosine\"\nwarmup_steps = 10").unwrap();
        assert_eq!(
            s,
            ScheduleConfig::Cosine {
                warmup_steps: 10,
                min_lr: 0.0
            }
        );
        let s: ScheduleConfig = toml::from_str("kind = \"constant\"").unwrap();
        assert_eq!(s, ScheduleConfig::Constant);
        assert!(toml::from_str::<ScheduleConfig>("kind = \"step\"\nwarmup_steps = 3").is_err());
        assert!(toml::from_str::<ScheduleConfig>("kind = \"linear\"").is_err());
        let back = toml::to_string(&ScheduleConfig::default()).unwrap();
        assert_eq!(
            toml::from_str::<ScheduleConfig>(&back).unwrap(),
            ScheduleConfig::default()
        );
    }

    #[test]
    fn validate_names_fields() {
        let e = ScheduleConfig::Step {
            step_epochs: 0,
            gamma: 0.5,
        }
        .validate(1e-4)
        .unwrap_err();
        assert!(e.to_string().contains("schedule.step_epochs"));
        let e = ScheduleConfig::Cosine {
            warmup_steps: 0,
            min_lr: 1.0,
        }
        .validate(1e-4)
        .unwrap_err();
        assert!(e.to_string().contains("schedule.min_lr"));
        ScheduleConfig::default().validate(1e-4).unwrap();
    }
}

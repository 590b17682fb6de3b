//! How the step reads the parts of the method that the paper leaves open
//! and PlanKD's code answers otherwise (docs/method.md, "Objective as
//! implemented"): the `[kd.m1]` and `[kd.m2]` tables of a run config.
//!
//! Every default is the *literal* reading, the one this project used
//! before issue 35 (so old configs and results keep their meaning); the
//! other values are the alternatives a validation comparison chooses
//! between (`configs/experiments/cpu-small-kd-val.toml`).
//!
//! TOML (all optional; defaults shown):
//! ```text
//! [kd.m1]
//! ib_on_student = false        # PlanKD's code: true
//! l_z_trains_encoder = false   # PlanKD's code: true
//! l_z_distance = "l1"          # or "relative_l1"
//! [kd.m2]
//! attention_trained_by = "all_terms"   # or "rank_and_entropy" (paper §IV-C)
//! ```

use bkd_buckets::loss::ZDistance;
use serde::{Deserialize, Serialize};

/// M1's gradient routing and distance (`[kd.m1]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct M1Reading {
    /// `L_IB` is the VIB loss on the detached teacher tap *plus* the VIB
    /// loss on the detached student tap, so the IB learns to read the
    /// student's features too (PlanKD's code: `IB_loss_t + IB_loss_s` in
    /// `PlanKD.forward`). Default false: the teacher tap only.
    pub ib_on_student: bool,
    /// `L_z`'s gradient also reaches the IB encoder's parameters, through
    /// fresh encoder passes on both taps (PlanKD's code: `z_real`, `z_fake`
    /// from `IB.forward_encoder`, whose parameters sit in the main
    /// optimiser). Default false: the encoder runs with detached parameters
    /// on the student's tap and `z^T` is detached, so `L_z` moves the
    /// student only.
    pub l_z_trains_encoder: bool,
    /// The distance of `L_z` (default `l1`, Eq. 3 and PlanKD's code).
    pub l_z_distance: ZDistance,
}

impl M1Reading {
    /// PlanKD's code (`interfuser/plankd.py`, `PlanKD.forward`): the IB
    /// learns on both taps, `L_z` trains the encoder too, plain L1.
    pub fn plankd() -> Self {
        M1Reading {
            ib_on_student: true,
            l_z_trains_encoder: true,
            l_z_distance: ZDistance::L1,
        }
    }
}

/// Which terms train the waypoint attention `a` (`[kd.m2]
/// attention_trained_by`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttentionTraining {
    /// `L_w`, `L_w*`, `L_rank` and `L_e` (the gradients of Eq. 12 as
    /// printed, and PlanKD's code). Per sample the minimiser of
    /// `Σ aᵢ(eᵢᵀ + eᵢ*) + α_e Σ aᵢ log aᵢ` is `aᵢ ∝ exp(−(eᵢᵀ + eᵢ*)/α_e)`:
    /// the attention moves to the waypoint the student already fits best.
    /// Default.
    #[default]
    AllTerms,
    /// `L_rank` and `L_e` only: `a` is detached inside `L_w` and `L_w*`
    /// (the paper, §IV-C: the attention is learned "by minimizing
    /// L_rank"), so the imitation terms weight the student's errors
    /// without pulling `a` toward the smallest one.
    RankAndEntropy,
}

/// M2's gradient routing (`[kd.m2]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct M2Reading {
    /// Which terms train the attention (default `all_terms`).
    pub attention_trained_by: AttentionTraining,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_defaults_and_names() {
        let m1: M1Reading = toml::from_str("").unwrap();
        assert_eq!(m1, M1Reading::default());
        assert!(!m1.ib_on_student && !m1.l_z_trains_encoder);
        let m1: M1Reading = toml::from_str(
            "ib_on_student = true\nl_z_trains_encoder = true\nl_z_distance = \"relative_l1\"",
        )
        .unwrap();
        assert!(m1.ib_on_student && m1.l_z_trains_encoder);
        assert_eq!(m1.l_z_distance, ZDistance::RelativeL1);
        let e = toml::from_str::<M1Reading>("l_z_distance = \"l2\"").unwrap_err();
        assert!(e.to_string().contains("l2"), "{e}");
        assert!(toml::from_str::<M1Reading>("ib_student = true").is_err());
        let m2: M2Reading = toml::from_str("attention_trained_by = \"rank_and_entropy\"").unwrap();
        assert_eq!(m2.attention_trained_by, AttentionTraining::RankAndEntropy);
        assert_eq!(
            M2Reading::default().attention_trained_by,
            AttentionTraining::AllTerms
        );
    }
}

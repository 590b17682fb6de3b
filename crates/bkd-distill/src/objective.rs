//! The composite distillation objective and its variants
//! (docs/method.md, "Objective and variants"; paper §Optimization, Eq. (12)):
//!
//! `L = L_w + L_w* + L_IB + α_z L_z + α_r L_rank + α_e L_e + L_task`,
//! α_z = 0.1, α_r = 0.1, α_e = 0.005 (PlanKD's values). Every other term
//! has a weight too ([`ObjectiveWeights`], default 1), and an optional
//! uniform waypoint floor `α_floor L_floor` (default off) sits beside the
//! attention-weighted `L_w*` (docs/method.md, "Objective as implemented"). `L_IB` is the
//! minimised form (the paper's `−L_IB`); `L_task` is the student's TCP
//! objective *without* its waypoint term (which `L_w*` replaces), except for
//! the `none` variant, where `L = L_task` and the caller computes `L_task`
//! *with* its waypoint term ([`VariantSpec::task_waypoint_term`]).
//!
//! | variant | M1 (`L_IB`, `L_z`) | M2 (`L_rank`, `L_e`) | `L_w`, `L_w*` | states | ψ | margin |
//! |---|---|---|---|---|---|---|
//! | `none` | – | – | – | – | – | – |
//! | `plankd` | ✓ | ✓ | ✓ | `plankd` | `distance` | 0.1 |
//! | `bucketkd` | ✓ | ✓ | ✓ | `bucketkd` | `ttc` | 0 |
//! | `bucketkd-m1` | ✓ | – (a_i = 1/T) | ✓ | `bucketkd` | – | – |
//! | `bucketkd-m2` | – | ✓ | ✓ | – | `ttc` | 0 |

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use bkd_buckets::spec::StatePreset;
use bkd_swd::config::KernelKind;

use crate::error::{Error, Result};

/// Which distillation recipe a run uses (one config switch, docs/method.md,
/// "Objective and variants"). Config / CLI
/// names: `none`, `plankd`, `bucketkd`, `bucketkd-m1`, `bucketkd-m2`,
/// spelled once, in [`Variant::name`]: serde, [`FromStr`], [`fmt::Display`]
/// and the unknown-name error all go through it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(into = "&'static str", try_from = "String")]
pub enum Variant {
    /// The student trained alone on expert labels (`L = L_task` with its
    /// waypoint term).
    None,
    /// PlanKD: binary planning states, distance-only ψ, margin 0.1.
    Plankd,
    /// BucketKD: bucket planning states (M1) and TTC-based ψ (M2).
    Bucketkd,
    /// Ablation: M1 only; uniform attention a_i = 1/T, no `L_rank`, `L_e`.
    BucketkdM1,
    /// Ablation: M2 only; no `L_IB`, `L_z`.
    BucketkdM2,
}

/// What a [`Variant`] uses, for the distillation engine to build the right
/// modules and compute the right terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VariantSpec {
    /// M1 (BPFD): the IB module, `L_IB` and `L_z`.
    pub m1: bool,
    /// M2 (SWD): the learned waypoint attention, `L_rank` and `L_e`.
    pub m2: bool,
    /// A teacher is used: `L_w` (vs the teacher) and `L_w*` (vs the expert).
    pub distill: bool,
    /// `L_w` and `L_w*` use a_i = 1/T instead of a learned attention.
    pub uniform_attention: bool,
    /// The planning-state preset of M1 (`None` without M1).
    pub states: Option<StatePreset>,
    /// The safety kernel of M2 (`None` without M2).
    pub psi_kernel: Option<KernelKind>,
    /// The ranking margin m.
    pub margin: Option<f64>,
    /// `L_task` includes the waypoint L1 (only when no `L_w*` replaces it).
    pub task_waypoint_term: bool,
}

impl Variant {
    /// Every variant, in table order.
    pub const ALL: [Variant; 5] = [
        Variant::None,
        Variant::Plankd,
        Variant::Bucketkd,
        Variant::BucketkdM1,
        Variant::BucketkdM2,
    ];

    /// The config / CLI name (`none`, `plankd`, `bucketkd`, `bucketkd-m1`,
    /// `bucketkd-m2`).
    pub fn name(self) -> &'static str {
        match self {
            Variant::None => "none",
            Variant::Plankd => "plankd",
            Variant::Bucketkd => "bucketkd",
            Variant::BucketkdM1 => "bucketkd-m1",
            Variant::BucketkdM2 => "bucketkd-m2",
        }
    }

    /// What the variant uses (docs/method.md's table, "Objective and variants").
    pub fn spec(self) -> VariantSpec {
        let off = VariantSpec {
            m1: false,
            m2: false,
            distill: false,
            uniform_attention: false,
            states: None,
            psi_kernel: None,
            margin: None,
            task_waypoint_term: true,
        };
        let full = VariantSpec {
            m1: true,
            m2: true,
            distill: true,
            task_waypoint_term: false,
            states: Some(StatePreset::Bucketkd),
            psi_kernel: Some(KernelKind::Ttc),
            margin: Some(0.0),
            ..off
        };
        match self {
            Variant::None => off,
            Variant::Plankd => VariantSpec {
                states: Some(StatePreset::Plankd),
                psi_kernel: Some(KernelKind::Distance),
                margin: Some(0.1),
                ..full
            },
            Variant::Bucketkd => full,
            Variant::BucketkdM1 => VariantSpec {
                m2: false,
                uniform_attention: true,
                psi_kernel: None,
                margin: None,
                ..full
            },
            Variant::BucketkdM2 => VariantSpec {
                m1: false,
                states: None,
                ..full
            },
        }
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Variant {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        Variant::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| Error::UnknownVariant {
                given: s.to_string(),
                known: variant_names(),
            })
    }
}

impl TryFrom<String> for Variant {
    type Error = Error;

    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl From<Variant> for &'static str {
    fn from(v: Variant) -> &'static str {
        v.name()
    }
}

/// Every [`Variant::name`], as `a, b, … or e` (for messages).
pub fn variant_names() -> String {
    let n: Vec<&str> = Variant::ALL.iter().map(|v| v.name()).collect();
    match n.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
        _ => n.join(""),
    }
}

/// The weights of the objective's terms.
///
/// α_z, α_r, α_e are Eq. 12's; the others are this project's switches
/// (docs/method.md, "Objective and variants"), 1 for every printed term so
/// that the defaults are Eq. 12 as printed, and 0 for the waypoint floor,
/// which is not in the paper.
///
/// TOML (all optional; defaults shown):
/// ```text
/// alpha_z = 0.1        # L_z (Eq. 3)
/// alpha_r = 0.1        # L_rank (Eq. 9)
/// alpha_e = 0.005      # L_e (Eq. 11)
/// alpha_w = 1.0        # L_w (Eq. 10, against the teacher)
/// alpha_w_star = 1.0   # L_w* (Eq. 10's form against the expert)
/// alpha_ib = 1.0       # L_IB (Eq. 2's bound; trains the IB only)
/// alpha_task = 1.0     # L_task (TCP's objective without its waypoint term)
/// alpha_floor = 0.0    # L_floor: uniform waypoint L1 to the expert (0 = off)
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectiveWeights {
    /// α_z, the weight of `L_z` (default 0.1).
    pub alpha_z: f64,
    /// α_r, the weight of `L_rank` (default 0.1).
    pub alpha_r: f64,
    /// α_e, the weight of `L_e` (default 0.005).
    pub alpha_e: f64,
    /// The weight of `L_w` (default 1, Eq. 12).
    pub alpha_w: f64,
    /// The weight of `L_w*` (default 1, Eq. 12).
    pub alpha_w_star: f64,
    /// The weight of `L_IB` (default 1, Eq. 12). Its gradient reaches only
    /// the IB module, so it changes the IB's step size, never the student.
    pub alpha_ib: f64,
    /// The weight of `L_task` (default 1). 0 switches the task terms off
    /// (the transfer tests distil with the KD terms alone).
    pub alpha_task: f64,
    /// The weight of `L_floor`, a uniform (1/T) waypoint L1 to the expert
    /// beside the attention-weighted `L_w*` (default 0 = off, Eq. 12 as
    /// printed). Distillation variants only.
    pub alpha_floor: f64,
}

impl Default for ObjectiveWeights {
    fn default() -> Self {
        Self {
            alpha_z: 0.1,
            alpha_r: 0.1,
            alpha_e: 0.005,
            alpha_w: 1.0,
            alpha_w_star: 1.0,
            alpha_ib: 1.0,
            alpha_task: 1.0,
            alpha_floor: 0.0,
        }
    }
}

impl ObjectiveWeights {
    /// Checks that every weight is finite and ≥ 0.
    pub fn validate(&self) -> Result<()> {
        for (field, value) in [
            ("alpha_z", self.alpha_z),
            ("alpha_r", self.alpha_r),
            ("alpha_e", self.alpha_e),
            ("alpha_w", self.alpha_w),
            ("alpha_w_star", self.alpha_w_star),
            ("alpha_ib", self.alpha_ib),
            ("alpha_task", self.alpha_task),
            ("alpha_floor", self.alpha_floor),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(Error::BadWeight { field, value });
            }
        }
        Ok(())
    }
}

/// The loss terms of one step, each a scalar tensor, `None` when not computed.
#[derive(Debug, Default)]
pub struct KdTerms {
    /// `L_w`, attention-weighted L1 to the teacher's waypoints.
    pub l_w: Option<Tensor>,
    /// `L_w*`, attention-weighted L1 to the expert's waypoints.
    pub l_w_star: Option<Tensor>,
    /// `L_IB`, the minimised variational IB loss (M1).
    pub l_ib: Option<Tensor>,
    /// `L_z = mean |z^T − z^S|` (M1).
    pub l_z: Option<Tensor>,
    /// `L_rank`, the ranking loss (M2).
    pub l_rank: Option<Tensor>,
    /// `L_e`, the attention's negative entropy (M2).
    pub l_e: Option<Tensor>,
    /// `L_task`, the student's TCP objective (without its waypoint term
    /// except for `none`).
    pub l_task: Option<Tensor>,
    /// `L_floor`, the uniform waypoint L1 to the expert
    /// (`mean_b (1/T) Σ_i |w_i^S − w_i^*|`); given exactly when the variant
    /// distils and `alpha_floor > 0`.
    pub l_floor: Option<Tensor>,
}

/// One named term of an [`Objective`], for logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectivePart {
    /// The term (`l_w`, `l_w_star`, `l_ib`, `l_z`, `l_rank`, `l_e`, `l_task`,
    /// `l_floor`).
    pub name: &'static str,
    /// Its weight in the total (1 or α).
    pub weight: f64,
    /// Its unweighted value.
    pub value: f64,
}

/// The assembled objective.
#[derive(Debug)]
pub struct Objective {
    /// `L`, the scalar to call `backward` on.
    pub total: Tensor,
    terms: Vec<(&'static str, f64, Tensor)>,
    weighted: Vec<(&'static str, Tensor)>,
}

impl Objective {
    /// The value of `L` and of every used term, read back in one transfer
    /// (a device sync: call it after `backward`, not before, on CUDA).
    /// The first part is `total` (weight 1).
    pub fn parts(&self) -> Result<Vec<ObjectivePart>> {
        let mut scalars: Vec<Tensor> = vec![self.total.detach().to_kind(Kind::Double)];
        scalars.extend(self.terms.iter().map(|(_, _, t)| t.to_kind(Kind::Double)));
        let values =
            Vec::<f64>::try_from(Tensor::f_stack(&scalars, 0)?.f_to_device(tch::Device::Cpu)?)?;
        let mut names = vec![("total", 1.0)];
        names.extend(self.terms.iter().map(|(n, w, _)| (*n, *w)));
        Ok(names
            .into_iter()
            .zip(values)
            .map(|((name, weight), value)| ObjectivePart {
                name,
                weight,
                value,
            })
            .collect())
    }

    /// Every used term *weighted* as it enters `total`, with its graph
    /// (for per-term gradients, `bkd_distill::grad_norms`), in the order of
    /// [`Objective::parts`] (without `total`). Weight-0 terms are included.
    pub fn weighted_terms(&self) -> &[(&'static str, Tensor)] {
        &self.weighted
    }
}

/// Assembles `L = α_w L_w + α_w* L_w* + α_IB L_IB + α_z L_z + α_r L_rank +
/// α_e L_e + α_task L_task + α_floor L_floor` from the terms the variant
/// uses (Eq. 12 with the default weights, where α_w = α_w* = α_IB = α_task
/// = 1 and α_floor = 0).
///
/// Errors ([`Error::ObjectiveTerm`]) when a term the variant needs is
/// missing or a term it must not use is given (`l_floor` is needed exactly
/// when the variant distils and `alpha_floor > 0`) (e.g. `L_rank` for
/// `bucketkd-m1`, `L_IB` for `bucketkd-m2`, anything but `L_task` for
/// `none`); [`bkd_core::Error::BadLossInput`] when a term is not a scalar;
/// [`Error::BadWeight`] for a negative or non-finite weight.
pub fn objective(
    variant: Variant,
    weights: &ObjectiveWeights,
    terms: &KdTerms,
) -> Result<Objective> {
    weights.validate()?;
    let spec = variant.spec();
    let floor = spec.distill && weights.alpha_floor > 0.0;
    let table: [(&'static str, f64, bool, &Option<Tensor>); 8] = [
        ("l_w", weights.alpha_w, spec.distill, &terms.l_w),
        (
            "l_w_star",
            weights.alpha_w_star,
            spec.distill,
            &terms.l_w_star,
        ),
        ("l_ib", weights.alpha_ib, spec.m1, &terms.l_ib),
        ("l_z", weights.alpha_z, spec.m1, &terms.l_z),
        ("l_rank", weights.alpha_r, spec.m2, &terms.l_rank),
        ("l_e", weights.alpha_e, spec.m2, &terms.l_e),
        ("l_task", weights.alpha_task, true, &terms.l_task),
        ("l_floor", weights.alpha_floor, floor, &terms.l_floor),
    ];
    let mut used = Vec::new();
    let mut weighted_terms = Vec::new();
    let mut total: Option<Tensor> = None;
    for (term, weight, needed, value) in table {
        match (needed, value) {
            (true, None) => {
                return Err(Error::ObjectiveTerm {
                    variant: variant.name(),
                    term,
                    problem: "is required but missing",
                });
            }
            (false, Some(_)) => {
                return Err(Error::ObjectiveTerm {
                    variant: variant.name(),
                    term,
                    problem: "must not be given",
                });
            }
            (false, None) => {}
            (true, Some(t)) => {
                if t.numel() != 1 {
                    return Err(bkd_core::Error::BadLossInput {
                        term,
                        detail: format!("expected a scalar, got shape {:?}", t.size()),
                    }
                    .into());
                }
                let t = t.f_reshape([])?;
                let weighted = if weight == 1.0 {
                    t.shallow_clone()
                } else {
                    t.f_mul_scalar(weight)?
                };
                total = Some(match total {
                    None => weighted.shallow_clone(),
                    Some(acc) => acc.f_add(&weighted)?,
                });
                used.push((term, weight, t.detach()));
                weighted_terms.push((term, weighted));
            }
        }
    }
    // l_task is always required, so `total` is set here.
    let total = total.ok_or(Error::ObjectiveTerm {
        variant: variant.name(),
        term: "l_task",
        problem: "is required but missing",
    })?;
    Ok(Objective {
        total,
        terms: used,
        weighted: weighted_terms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(x: f32) -> Option<Tensor> {
        Some(Tensor::from(x).set_requires_grad(true))
    }

    fn all_terms() -> KdTerms {
        KdTerms {
            l_w: s(1.0),
            l_w_star: s(2.0),
            l_ib: s(3.0),
            l_z: s(4.0),
            l_rank: s(5.0),
            l_e: s(-6.0),
            l_task: s(7.0),
            l_floor: None,
        }
    }

    fn total(v: Variant, t: &KdTerms) -> f64 {
        objective(v, &ObjectiveWeights::default(), t)
            .unwrap()
            .total
            .double_value(&[])
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn names_round_trip() {
        for v in Variant::ALL {
            assert_eq!(v.name().parse::<Variant>().unwrap(), v);
            assert_eq!(v.to_string(), v.name());
            #[derive(Deserialize)]
            struct W {
                v: Variant,
            }
            let w: W = toml::from_str(&format!("v = \"{}\"", v.name())).unwrap();
            assert_eq!(w.v, v);
        }
        let e = "bucketkd_m1".parse::<Variant>().unwrap_err();
        assert!(e.to_string().contains("bucketkd_m1"));
        assert!(
            e.to_string()
                .ends_with("use none, plankd, bucketkd, bucketkd-m1 or bucketkd-m2"),
            "{e}"
        );
        // serde goes through the same names (and the same error).
        #[derive(Debug, Deserialize, Serialize)]
        struct W {
            v: Variant,
        }
        let t = toml::to_string(&W {
            v: Variant::BucketkdM1,
        })
        .unwrap();
        assert_eq!(t.trim(), "v = \"bucketkd-m1\"");
        let e = toml::from_str::<W>("v = \"bucketkd_m2\"").unwrap_err();
        assert!(
            e.to_string().contains("unknown variant 'bucketkd_m2'"),
            "{e}"
        );
    }

    #[test]
    fn specs_follow_method_table() {
        let p = Variant::Plankd.spec();
        assert_eq!(
            (p.states, p.psi_kernel, p.margin),
            (
                Some(StatePreset::Plankd),
                Some(KernelKind::Distance),
                Some(0.1)
            )
        );
        let b = Variant::Bucketkd.spec();
        assert_eq!(
            (b.states, b.psi_kernel, b.margin),
            (
                Some(StatePreset::Bucketkd),
                Some(KernelKind::Ttc),
                Some(0.0)
            )
        );
        assert!(b.m1 && b.m2 && !b.uniform_attention && !b.task_waypoint_term);
        let m1 = Variant::BucketkdM1.spec();
        assert!(m1.m1 && !m1.m2 && m1.uniform_attention && m1.psi_kernel.is_none());
        let m2 = Variant::BucketkdM2.spec();
        assert!(!m2.m1 && m2.m2 && m2.states.is_none() && m2.psi_kernel == Some(KernelKind::Ttc));
        let n = Variant::None.spec();
        assert!(!n.distill && n.task_waypoint_term);
    }

    #[test]
    fn assembles_terms_per_variant() {
        // Full: 1 + 2 + 3 + 0.1·4 + 0.1·5 + 0.005·(−6) + 7.
        let full = 1.0 + 2.0 + 3.0 + 0.4 + 0.5 - 0.03 + 7.0;
        assert!(close(total(Variant::Bucketkd, &all_terms()), full));
        assert!(close(total(Variant::Plankd, &all_terms()), full));
        let m1 = KdTerms {
            l_rank: None,
            l_e: None,
            ..all_terms()
        };
        assert!(close(
            total(Variant::BucketkdM1, &m1),
            1.0 + 2.0 + 3.0 + 0.4 + 7.0
        ));
        let m2 = KdTerms {
            l_ib: None,
            l_z: None,
            ..all_terms()
        };
        assert!(close(
            total(Variant::BucketkdM2, &m2),
            1.0 + 2.0 + 0.5 - 0.03 + 7.0
        ));
        let none = KdTerms {
            l_task: s(7.0),
            ..Default::default()
        };
        assert!(close(total(Variant::None, &none), 7.0));
        // Custom weights.
        let w = ObjectiveWeights {
            alpha_z: 1.0,
            alpha_r: 0.0,
            alpha_e: 1.0,
            ..Default::default()
        };
        let o = objective(Variant::Bucketkd, &w, &all_terms()).unwrap();
        assert!(close(
            o.total.double_value(&[]),
            1.0 + 2.0 + 3.0 + 4.0 - 6.0 + 7.0
        ));
    }

    #[test]
    fn parts_and_gradients() {
        let t = all_terms();
        let o = objective(Variant::Bucketkd, &ObjectiveWeights::default(), &t).unwrap();
        let parts = o.parts().unwrap();
        let names: Vec<_> = parts.iter().map(|p| p.name).collect();
        assert_eq!(
            names,
            [
                "total", "l_w", "l_w_star", "l_ib", "l_z", "l_rank", "l_e", "l_task"
            ]
        );
        assert_eq!(parts[4].weight, 0.1);
        assert!(close(parts[4].value, 4.0));
        assert!(close(parts[0].value, o.total.double_value(&[])));
        o.total.backward();
        let g = |x: &Option<Tensor>| x.as_ref().unwrap().grad().double_value(&[]);
        assert!(close(g(&t.l_z), 0.1) && close(g(&t.l_e), 0.005) && close(g(&t.l_w), 1.0));
    }

    #[test]
    fn extra_weights_and_the_floor() {
        // Task off, floor on: the floor is required, L_task weighs 0.
        let w = ObjectiveWeights {
            alpha_task: 0.0,
            alpha_floor: 0.5,
            alpha_w_star: 2.0,
            ..Default::default()
        };
        let e = objective(Variant::Bucketkd, &w, &all_terms())
            .unwrap_err()
            .to_string();
        assert!(e.contains("l_floor") && e.contains("missing"), "{e}");
        let t = KdTerms {
            l_floor: s(8.0),
            ..all_terms()
        };
        let o = objective(Variant::Bucketkd, &w, &t).unwrap();
        let want = 1.0 + 4.0 + 3.0 + 0.4 + 0.5 - 0.03 + 0.0 + 4.0;
        assert!(close(o.total.double_value(&[]), want));
        let names: Vec<_> = o.weighted_terms().iter().map(|(n, _)| *n).collect();
        assert_eq!(
            names,
            [
                "l_w", "l_w_star", "l_ib", "l_z", "l_rank", "l_e", "l_task", "l_floor"
            ]
        );
        // Weighted terms carry the weight and the graph.
        let (_, ws) = &o.weighted_terms()[1];
        assert!(close(ws.double_value(&[]), 4.0) && ws.requires_grad());
        // `none` never takes the floor, whatever its weight.
        let none = KdTerms {
            l_task: s(7.0),
            ..Default::default()
        };
        assert!(objective(Variant::None, &w, &none).is_ok());
        let bad = ObjectiveWeights {
            alpha_floor: f64::NAN,
            ..Default::default()
        };
        let e = objective(Variant::None, &bad, &none)
            .unwrap_err()
            .to_string();
        assert!(e.contains("alpha_floor"), "{e}");
    }

    #[test]
    fn rejects_missing_and_forbidden() {
        let w = ObjectiveWeights::default();
        let missing = KdTerms {
            l_rank: None,
            ..all_terms()
        };
        let e = objective(Variant::Bucketkd, &w, &missing)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("l_rank") && e.contains("missing") && e.contains("bucketkd"),
            "{e}"
        );
        let e = objective(Variant::BucketkdM1, &w, &all_terms())
            .unwrap_err()
            .to_string();
        assert!(e.contains("l_rank") && e.contains("must not"), "{e}");
        let m2 = KdTerms {
            l_z: None,
            ..all_terms()
        };
        let e = objective(Variant::BucketkdM2, &w, &m2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("l_ib") && e.contains("must not"), "{e}");
        let e = objective(Variant::None, &w, &all_terms())
            .unwrap_err()
            .to_string();
        assert!(e.contains("l_w") && e.contains("must not"), "{e}");
        let e = objective(Variant::None, &w, &KdTerms::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("l_task") && e.contains("missing"), "{e}");
        let bad = KdTerms {
            l_task: Some(Tensor::zeros([2], (Kind::Float, tch::Device::Cpu))),
            ..Default::default()
        };
        assert!(objective(Variant::None, &w, &bad).is_err());
        let neg = ObjectiveWeights { alpha_e: -1.0, ..w };
        let e = objective(Variant::Bucketkd, &neg, &all_terms())
            .unwrap_err()
            .to_string();
        assert!(e.contains("alpha_e"), "{e}");
    }

    #[test]
    fn weights_toml() {
        let w: ObjectiveWeights = toml::from_str("alpha_r = 0.5").unwrap();
        assert_eq!(
            w,
            ObjectiveWeights {
                alpha_r: 0.5,
                ..Default::default()
            }
        );
        assert!(toml::from_str::<ObjectiveWeights>("alpha_x = 0.5").is_err());
    }
}

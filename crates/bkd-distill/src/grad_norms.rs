//! Per-term gradient norms (docs/method.md, "Gradient shares"): for every
//! weighted term of the objective, the L2 norm of its gradient on four
//! parameter sets: the student's backbone (`student.perception.…`, the
//! ResNet), the student's heads (every other student parameter), the IB
//! module (`kd.ib.…`) and the waypoint attention (`kd.swd.…`).
//!
//! Each term's gradient is taken with `torch.autograd.grad` semantics
//! (`Tensor::run_backward` with the parameters as inputs and the graph
//! kept): the gradients come back as new tensors and are *not* added to the
//! parameters' `.grad`, no random number is drawn, and the step's own
//! `backward` afterwards sees the graph unchanged, so a run that measures
//! takes bit-identical steps to one that does not. Call
//! [`term_grad_norms`] after the forward and before the step's `backward`
//! (which frees the graph).

use std::collections::BTreeMap;

use crate::objective::Objective;
use tch::{Kind, Tensor};

use crate::error::Result;

/// The parameter sets a norm is reported on, in log order.
pub const SETS: [&str; 4] = ["backbone", "heads", "ib", "attention"];

/// The set of a parameter named as `Distiller::parameters` names it.
pub fn set_of(name: &str) -> &'static str {
    if name.starts_with("student.perception.") {
        "backbone"
    } else if name.starts_with("kd.ib.") {
        "ib"
    } else if name.starts_with("kd.swd.") {
        "attention"
    } else {
        "heads"
    }
}

/// Per term (`l_w`, `l_z`, …, the names of `Objective::parts`), per set
/// ([`SETS`], only the sets that have parameters), the L2 norm of the
/// weighted term's gradient. A term with no path to a set has norm 0 there.
pub type TermGradNorms = BTreeMap<String, BTreeMap<String, f64>>;

/// The per-term gradient norms of `objective` on `params` (named as
/// `Distiller::parameters`); see the module header for what is and is not
/// touched. One device sync per term.
pub fn term_grad_norms(
    objective: &Objective,
    params: &[(String, Tensor)],
) -> Result<TermGradNorms> {
    let inputs: Vec<&Tensor> = params.iter().map(|(_, t)| t).collect();
    let sets: Vec<&'static str> = params.iter().map(|(n, _)| set_of(n)).collect();
    let present: Vec<&'static str> = SETS.iter().copied().filter(|s| sets.contains(s)).collect();
    let mut out = TermGradNorms::new();
    for (name, term) in objective.weighted_terms() {
        let mut norms: BTreeMap<String, f64> =
            present.iter().map(|s| (s.to_string(), 0.0)).collect();
        if term.requires_grad() && !inputs.is_empty() {
            let grads = Tensor::f_run_backward(&[term], &inputs, true, false)?;
            let mut sq: BTreeMap<&str, Vec<Tensor>> = BTreeMap::new();
            for (g, set) in grads.iter().zip(&sets) {
                if g.defined() {
                    sq.entry(set)
                        .or_default()
                        .push(g.f_to_kind(Kind::Double)?.f_square()?.f_sum(Kind::Double)?);
                }
            }
            for (set, parts) in sq {
                let total = Tensor::f_stack(&parts, 0)?.f_sum(Kind::Double)?;
                norms.insert(set.to_string(), total.f_double_value(&[])?.sqrt());
            }
        }
        out.insert(name.to_string(), norms);
    }
    Ok(out)
}

/// [`term_grad_norms`] on the steps `every` selects (`step % every == 0`;
/// `every = 0`: never), `None` on the others.
pub fn if_due(
    every: u64,
    step: u64,
    objective: &Objective,
    params: &[(String, Tensor)],
) -> Result<Option<TermGradNorms>> {
    if every == 0 || !step.is_multiple_of(every) {
        return Ok(None);
    }
    term_grad_norms(objective, params).map(Some)
}

/// Each term's share of the summed norms on one set:
/// `‖∇ term‖ / Σ_terms ‖∇ term‖` on `set` (0 where the sum is 0). Shares
/// of norms, not of a decomposition: the gradients of different terms can
/// point in different directions.
pub fn shares(norms: &TermGradNorms, set: &str) -> BTreeMap<String, f64> {
    let total: f64 = norms.values().filter_map(|m| m.get(set)).sum();
    norms
        .iter()
        .map(|(t, m)| {
            let v = m.get(set).copied().unwrap_or(0.0);
            (t.clone(), if total > 0.0 { v / total } else { 0.0 })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objective::{KdTerms, ObjectiveWeights, Variant, objective};

    #[test]
    fn norms_per_term_and_set_without_touching_grad() {
        let bb = Tensor::from_slice(&[1.0f32, 2.0]).set_requires_grad(true);
        let head = Tensor::from_slice(&[3.0f32]).set_requires_grad(true);
        let params = vec![
            ("student.perception.w".to_string(), bb.shallow_clone()),
            ("student.head.w".to_string(), head.shallow_clone()),
        ];
        // l_task = 3·Σ bb + head²; l_floor is not used by `none`.
        let terms = KdTerms {
            l_task: Some(bb.sum(Kind::Float) * 3.0 + head.square().sum(Kind::Float)),
            ..KdTerms::default()
        };
        let w = ObjectiveWeights {
            alpha_task: 0.5,
            ..Default::default()
        };
        let o = objective(Variant::None, &w, &terms).unwrap();
        let n = term_grad_norms(&o, &params).unwrap();
        // Weighted by 0.5: ∇bb = (1.5, 1.5), ∇head = 0.5·2·3 = 3.
        let t = &n["l_task"];
        assert!((t["backbone"] - (2.0f64 * 1.5 * 1.5).sqrt()).abs() < 1e-6);
        assert!((t["heads"] - 3.0).abs() < 1e-6);
        assert!(!t.contains_key("ib"), "no IB parameters given");
        // Nothing accumulated; the real backward still works afterwards.
        assert!(!bb.grad().defined());
        o.total.backward();
        assert!((bb.grad().double_value(&[0]) - 1.5).abs() < 1e-6);
        let s = shares(&n, "heads");
        assert!((s["l_task"] - 1.0).abs() < 1e-12);
        assert_eq!(set_of("kd.ib.encoder.0.weight"), "ib");
        assert_eq!(set_of("kd.swd.w_q.weight"), "attention");
        assert_eq!(set_of("student.join_traj.0.weight"), "heads");
    }
}

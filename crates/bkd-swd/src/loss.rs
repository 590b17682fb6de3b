//! The M2 (SWD) loss terms of BucketKD (docs/method.md, "SWD
//! losses"; paper Eqs. (9), (10), (11) for `L_rank`, `L_w`, `L_e`):
//!
//! - [`attention_weighted_l1`]: `L_w = Σ_i a_i |w_i^S − w_i^T|` and
//!   `L_w* = Σ_i a_i |w_i^S − w_i^*|` (L1 averaged over x, y; mean over batch);
//! - [`ranking_loss`]: `L_rank`, the pairwise hinge that orders the
//!   attention weights like the safety kernel ψ;
//! - [`attention_neg_entropy`]: `L_e = Σ_i a_i log a_i` (the *negative*
//!   entropy; minimising it spreads the attention).
//!
//! Shapes: attention `a` and ψ are `B×T`; waypoints `B×T×2`.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use bkd_core::{Error, Result};

fn bad(term: &'static str, detail: String) -> Error {
    Error::BadLossInput { term, detail }
}

fn check_bt(term: &'static str, name: &str, t: &Tensor) -> Result<(i64, i64)> {
    match t.size().as_slice() {
        &[b, n] => Ok((b, n)),
        s => Err(bad(term, format!("{name}: expected B×T, got {s:?}"))),
    }
}

/// The attention-weighted L1 imitation loss
/// `mean_b Σ_i a_i · ½(|x_i − x_i^ref| + |y_i − y_i^ref|)`.
///
/// `a`: `B×T` attention; `w_pred`: `B×T×2` student waypoints; `w_ref`:
/// `B×T×2` reference waypoints — the teacher's for `L_w`, the expert's for
/// `L_w*`. `w_ref` is a target: it is detached here, so `L_w` never sends
/// gradient into the teacher. Gradient flows into `w_pred` and `a`.
pub fn attention_weighted_l1(a: &Tensor, w_pred: &Tensor, w_ref: &Tensor) -> Result<Tensor> {
    const TERM: &str = "l_w";
    let (b, t) = check_bt(TERM, "attention", a)?;
    for (name, w) in [("w_pred", w_pred), ("w_ref", w_ref)] {
        if w.size() != [b, t, 2] {
            return Err(bad(
                TERM,
                format!("{name}: expected {b}×{t}×2, got {:?}", w.size()),
            ));
        }
    }
    let per_wp = (w_pred - w_ref.detach()).abs().mean_dim(-1, false, None); // B×T
    Ok((a * per_wp).sum_dim_intlist(-1, false, None).mean(None))
}

/// What the ranking loss does with pairs of equal ψ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ties {
    /// As printed: `r_ij = −1` when `ψ_i = ψ_j`, in both orders, so the pair
    /// contributes `max(0, a_i − a_j + m) + max(0, a_j − a_i + m)`, pulling
    /// tied waypoints toward equal weights (default).
    #[default]
    Printed,
    /// Pairs with `ψ_i = ψ_j` are left out of the loss and of its mean.
    Ignore,
}

/// The pairwise ranking loss `L_rank`.
///
/// `r_ij = 1` if `ψ_i > ψ_j` else −1;
/// `L_rank = mean over ordered pairs (i, j), i ≠ j, and batch of
/// max(0, −r_ij (a_i − a_j) + m)`.
///
/// The diagonal `i = j` is excluded: there `a_i − a_j = 0`, so its term is
/// the constant `m` with no gradient, and including it would only shift and
/// rescale the value (the paper's double sum over all i, j includes it;
/// docs/method.md, "SWD losses", takes a mean over pairs). The mean is over the T(T−1)
/// ordered pairs of every sample; with [`Ties::Ignore`] over the pairs kept
/// in the whole batch (0 if none is). ψ only decides `r_ij` and receives no
/// gradient. `a`, `psi`: `B×T`; `margin` ≥ 0 (0 in the paper, 0.1 in PlanKD).
pub fn ranking_loss(a: &Tensor, psi: &Tensor, margin: f64, ties: Ties) -> Result<Tensor> {
    const TERM: &str = "l_rank";
    let (b, t) = check_bt(TERM, "attention", a)?;
    if psi.size() != [b, t] {
        return Err(bad(
            TERM,
            format!("psi: expected {b}×{t}, got {:?}", psi.size()),
        ));
    }
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(bad(
            TERM,
            format!("margin must be finite and >= 0, got {margin}"),
        ));
    }
    let psi = psi.detach().to_device(a.device());
    let (psi_i, psi_j) = (psi.unsqueeze(2), psi.unsqueeze(1)); // B×T×1, B×1×T
    let greater = psi_i.gt_tensor(&psi_j); // B×T×T: ψ_i > ψ_j
    let r = Tensor::where_scalar(&greater, 1.0, -1.0).to_kind(a.kind());
    let diff = a.unsqueeze(2) - a.unsqueeze(1); // a_i − a_j
    let hinge = (-(r * diff) + margin).clamp_min(0.0);
    let off_diag = Tensor::eye(t, (Kind::Bool, a.device()))
        .logical_not()
        .unsqueeze(0);
    let keep = match ties {
        Ties::Printed => off_diag.expand([b, t, t], false),
        Ties::Ignore => off_diag.logical_and(&psi_i.ne_tensor(&psi_j)),
    };
    let kept = hinge.where_scalarother(&keep, 0.0).sum(a.kind());
    // `kept` is 0 when no pair is kept; dividing by max(count, 1) gives 0
    // then, without reading the count back (no device sync).
    let count = keep.sum(a.kind()).clamp_min(1.0);
    Ok(kept / count)
}

/// `L_e = mean_b Σ_i a_i log a_i`, the **negative** entropy of the
/// attention (≤ 0; −ln T for uniform attention, 0 for one-hot).
/// Minimising it (`+α_e L_e` in the objective) spreads the attention.
/// `a`: `B×T`. `log` is taken of `max(a, 1e-12)` so that a weight that
/// underflowed to 0 gives a finite gradient.
pub fn attention_neg_entropy(a: &Tensor) -> Result<Tensor> {
    check_bt("l_e", "attention", a)?;
    Ok((a * a.clamp_min(1e-12).log())
        .sum_dim_intlist(-1, false, None)
        .mean(None))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(t: &Tensor) -> f64 {
        t.double_value(&[])
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn weighted_l1_by_hand() {
        // a = [0.25, 0.75]; |Δ| per waypoint = mean(|1|,|3|) = 2, mean(|0|,|2|) = 1.
        let a = Tensor::from_slice(&[0.25f32, 0.75]).reshape([1, 2]);
        let s = Tensor::from_slice(&[1.0f32, 3.0, 5.0, 2.0]).reshape([1, 2, 2]);
        let r = Tensor::from_slice(&[0.0f32, 0.0, 5.0, 4.0]).reshape([1, 2, 2]);
        let l = attention_weighted_l1(&a, &s, &r).unwrap();
        assert!(close(v(&l), 0.25 * 2.0 + 0.75 * 1.0));
        // Batch mean: a second sample with zero error halves it.
        let a2 = Tensor::cat(&[&a, &a], 0);
        let s2 = Tensor::cat(&[&s, &r], 0);
        let r2 = Tensor::cat(&[&r, &r], 0);
        assert!(close(
            v(&attention_weighted_l1(&a2, &s2, &r2).unwrap()),
            1.25 / 2.0
        ));
        assert!(attention_weighted_l1(&a, &s, &r.reshape([2, 2])).is_err());
    }

    #[test]
    fn l_w_sends_no_gradient_to_teacher() {
        let a = Tensor::from_slice(&[0.5f32, 0.5])
            .reshape([1, 2])
            .set_requires_grad(true);
        let s = Tensor::from_slice(&[1.0f32, 3.0, 5.0, 2.0])
            .reshape([1, 2, 2])
            .set_requires_grad(true);
        let teacher = Tensor::from_slice(&[0.0f32, 0.0, 5.0, 4.0])
            .reshape([1, 2, 2])
            .set_requires_grad(true);
        attention_weighted_l1(&a, &s, &teacher).unwrap().backward();
        assert!(
            !teacher.grad().defined(),
            "teacher waypoints got a gradient"
        );
        // Student: a_i · sign(Δ) / 2 → [0.25, 0.25, 0 (|0| subgradient), −0.25].
        let g = Vec::<f32>::try_from(s.grad().flatten(0, -1)).unwrap();
        assert_eq!(g, vec![0.25, 0.25, 0.0, -0.25]);
        // Attention: the per-waypoint L1 (2, 1).
        assert_eq!(
            Vec::<f32>::try_from(a.grad().flatten(0, -1)).unwrap(),
            vec![2.0, 1.0]
        );
    }

    /// a = [0.5, 0.3, 0.2], ψ = [1, 2, 2]: waypoints 2 and 3 tie and the
    /// attention is ordered against ψ. Ordered pairs (i, j), i ≠ j:
    /// (1,2) r=−1: a1−a2+m = 0.2+m; (1,3) r=−1: 0.3+m; (2,1) r=1: a1−a2+m =
    /// 0.2+m; (3,1) r=1: 0.3+m; ties (2,3): a2−a3+m = 0.1+m, (3,2): −0.1+m.
    #[test]
    fn ranking_by_hand() {
        let a = Tensor::from_slice(&[0.5f32, 0.3, 0.2]).reshape([1, 3]);
        let psi = Tensor::from_slice(&[1.0f32, 2.0, 2.0]).reshape([1, 3]);
        let l = |m, ties| v(&ranking_loss(&a, &psi, m, ties).unwrap());
        assert!(
            close(l(0.0, Ties::Printed), 1.1 / 6.0),
            "{}",
            l(0.0, Ties::Printed)
        );
        assert!(close(l(0.0, Ties::Ignore), 1.0 / 4.0));
        assert!(
            close(l(0.1, Ties::Printed), 1.6 / 6.0),
            "{}",
            l(0.1, Ties::Printed)
        );
        assert!(close(l(0.1, Ties::Ignore), 1.4 / 4.0));
        // Attention ordered like ψ (no ties): zero loss at m = 0, and with
        // m = 0.1 only the pairs closer than the margin count.
        let a = Tensor::from_slice(&[0.1f32, 0.35, 0.55]).reshape([1, 3]);
        let psi = Tensor::from_slice(&[1.0f32, 2.0, 3.0]).reshape([1, 3]);
        assert!(close(
            v(&ranking_loss(&a, &psi, 0.0, Ties::Printed).unwrap()),
            0.0
        ));
        // Pairs (i>j in ψ) have −(a_i − a_j) + m: (2,1) −0.15, (3,1) −0.35,
        // (3,2) −0.1 → 0; reversed pairs (r = −1): a_i − a_j + m:
        // (1,2) −0.15, (1,3) −0.35, (2,3) −0.1 → 0. All clamp to 0.
        assert!(close(
            v(&ranking_loss(&a, &psi, 0.1, Ties::Printed).unwrap()),
            0.0
        ));
        // 0.3: (2,1),(1,2): 0.05 each; (3,2),(2,3): 0.1 each; others 0 → 0.3/6.
        assert!(close(
            v(&ranking_loss(&a, &psi, 0.3, Ties::Printed).unwrap()),
            0.3 / 6.0
        ));
    }

    #[test]
    fn ranking_all_tied_and_gradient() {
        let a = Tensor::from_slice(&[0.6f32, 0.4])
            .reshape([1, 2])
            .set_requires_grad(true);
        let psi = Tensor::zeros([1, 2], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        // Ignore with every pair tied: nothing left, zero loss, still differentiable.
        let l = ranking_loss(&a, &psi, 0.0, Ties::Ignore).unwrap();
        assert_eq!(v(&l), 0.0);
        // Printed ties pull the weights together: d/da = [+1, −1] / 2 pairs.
        let l = ranking_loss(&a, &psi, 0.0, Ties::Printed).unwrap();
        assert!(close(v(&l), 0.2 / 2.0));
        l.backward();
        assert_eq!(
            Vec::<f32>::try_from(a.grad().flatten(0, -1)).unwrap(),
            vec![0.5, -0.5]
        );
        assert!(!psi.grad().defined());
        assert!(ranking_loss(&a, &psi, -0.1, Ties::Printed).is_err());
        assert!(ranking_loss(&a, &psi.reshape([2, 1]), 0.0, Ties::Printed).is_err());
    }

    #[test]
    fn neg_entropy_uniform_and_peaked() {
        let u = Tensor::full([2, 4], 0.25, (Kind::Float, tch::Device::Cpu));
        assert!(close(
            v(&attention_neg_entropy(&u).unwrap()),
            -(4.0f64).ln()
        ));
        let p = Tensor::from_slice(&[0.97f32, 0.01, 0.01, 0.01]).reshape([1, 4]);
        let want = 0.97 * 0.97f64.ln() + 3.0 * 0.01 * 0.01f64.ln();
        let got = v(&attention_neg_entropy(&p).unwrap());
        assert!(close(got, want), "{got} {want}");
        assert!(got > -(4.0f64).ln());
        // A hard zero gives 0 · log(1e-12) = 0 and a finite gradient.
        let h = Tensor::from_slice(&[1.0f32, 0.0])
            .reshape([1, 2])
            .set_requires_grad(true);
        let l = attention_neg_entropy(&h).unwrap();
        assert_eq!(v(&l), 0.0);
        l.backward();
        assert!(
            Vec::<f32>::try_from(h.grad().flatten(0, -1))
                .unwrap()
                .iter()
                .all(|g| g.is_finite())
        );
    }
}

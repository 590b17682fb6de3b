//! The M1 (BPFD) losses of BucketKD (docs/method.md, "M1
//! losses"; the paper's Eq. (2) and the `L_z` equation, Eq. (3)):
//!
//! - [`vib_loss`]: the variational bound of the IB objective in the form to
//!   *minimise*, in bits:
//!   `L_IB = Σ_m CE_m / ln 2 + β · KL(N(μ, σ²) ‖ N(0, I)) / ln 2`, β = 1e-3,
//!   `KL = −½ Σ_d (1 + 2 log σ − μ² − σ²)`, averaged over the batch. (The
//!   paper writes `−L_IB` with `L_IB` the bound to maximise; this is its
//!   negative, which is what the objective adds.)
//! - [`l_z`]: `L_z = mean |z^T − z^S|`, with `z^T` detached so that the
//!   gradient reaches the student only;
//! - [`l_z_with`]: the same with a choice of distance ([`ZDistance`]: the
//!   printed L1 or an L1 relative to the teacher code's scale) and of
//!   whether `z^T` is detached (PlanKD's code does not detach it: its
//!   `z_g_loss` also trains the IB encoder).
//!
//! Plain functions of tensors, beside the IB module ([`crate::ib`]) they train.

use std::f64::consts::LN_2;

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use bkd_core::{Error, Result};

/// The distance of `L_z` between the teacher's and the student's IB codes
/// (`[kd.m1] l_z_distance`; docs/method.md, "M1 losses").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZDistance {
    /// `mean |z^T − z^S|` over batch and latent dimensions (Eq. 3 averaged;
    /// PlanKD's `torch.abs(z_real - z_fake).mean()`). Default.
    #[default]
    L1,
    /// `mean |z^T − z^S| / (mean |z^T| + 1e-6)`, the denominator detached:
    /// the printed L1 measured in units of the teacher code's own scale, so
    /// that its size (and its gradient) does not depend on how large the
    /// encoder happens to make the codes.
    RelativeL1,
}

/// β of `L_IB` (docs/method.md, "M1 losses"): weight of the KL (compression) term.
pub const IB_BETA: f64 = 1e-3;

/// Floor on σ inside `log σ`, so that a σ that underflowed to 0 gives a
/// large finite KL instead of infinity. σ = softplus(raw − 5) is never
/// this small in practice.
pub const SIGMA_FLOOR: f64 = 1e-12;

/// The parts of [`vib_loss`], each a scalar tensor (log them with
/// `.double_value(&[])`).
#[derive(Debug)]
pub struct VibLoss {
    /// `Σ_m ce_bits[m] + β · kl_bits`: the term the objective adds (bits).
    pub total: Tensor,
    /// Per planning state `m`: the batch-mean cross-entropy of its logit
    /// group against its labels, in bits (nats / ln 2).
    pub ce_bits: Vec<Tensor>,
    /// Batch-mean `KL(N(μ, σ²) ‖ N(0, I))` in bits, *not* multiplied by β.
    pub kl_bits: Tensor,
}

/// Batch-mean KL divergence of the diagonal Gaussian `N(μ, σ²)` from
/// `N(0, I)`, in nats: `mean_b −½ Σ_d (1 + 2 log σ − μ² − σ²)`.
///
/// `mu`, `sigma`: B×D (σ > 0; floored at [`SIGMA_FLOOR`] inside the log).
pub fn gaussian_kl(mu: &Tensor, sigma: &Tensor) -> Result<Tensor> {
    let (ms, ss) = (mu.size(), sigma.size());
    if ms.len() != 2 || ms != ss {
        return Err(Error::BadLossInput {
            term: "vib.kl",
            detail: format!("mu and sigma must both be B×D; got {ms:?} and {ss:?}"),
        });
    }
    let log_sigma = sigma.clamp_min(SIGMA_FLOOR).log();
    let per_dim = log_sigma * 2.0 + 1.0 - mu.square() - sigma.square();
    Ok(per_dim
        .sum_dim_intlist(1, false, Kind::Float)
        .mean(Kind::Float)
        * -0.5)
}

/// The VIB loss `L_IB` of M1 in bits (see the module header).
///
/// - `mu`, `sigma`: B×D, the IB encoder's posterior (D = 256 by default).
/// - `logits`: one B×K_m tensor per planning state m (the decoder's logit
///   groups, unnormalised).
/// - `labels`: B×M integer (i64) class indices, column m for state m
///   (`bkd_buckets::PlanningStates::labels`); moved to the logits' device
///   when it is elsewhere.
/// - `beta`: weight of the KL term ([`IB_BETA`] = 1e-3 by default).
///
/// `CE_m` is the batch mean of `−log softmax(logits_m)[label]`.
pub fn vib_loss(
    mu: &Tensor,
    sigma: &Tensor,
    logits: &[Tensor],
    labels: &Tensor,
    beta: f64,
) -> Result<VibLoss> {
    let bad = |detail: String| Error::BadLossInput {
        term: "vib",
        detail,
    };
    let b = *mu.size().first().unwrap_or(&0);
    let ls = labels.size();
    if ls.len() != 2 || ls[0] != b || ls[1] != logits.len() as i64 {
        return Err(bad(format!(
            "labels must be B×M = {b}×{} (one column per logit group); got {ls:?}",
            logits.len()
        )));
    }
    if labels.kind() != Kind::Int64 {
        return Err(bad(format!("labels must be i64, got {:?}", labels.kind())));
    }
    if !beta.is_finite() || beta < 0.0 {
        return Err(bad(format!("beta must be finite and >= 0, got {beta}")));
    }
    let labels = labels.to_device(mu.device());
    let mut ce_bits = Vec::with_capacity(logits.len());
    for (m, lg) in logits.iter().enumerate() {
        let s = lg.size();
        if s.len() != 2 || s[0] != b || s[1] < 1 {
            return Err(bad(format!(
                "logit group {m} must be B×K = {b}×K; got {s:?}"
            )));
        }
        let y = labels.select(1, m as i64);
        let ce = lg.f_log_softmax(-1, Kind::Float)?.f_nll_loss(
            &y,
            None::<Tensor>,
            tch::Reduction::Mean,
            -100,
        )?;
        ce_bits.push(ce / LN_2);
    }
    let kl_bits = gaussian_kl(mu, sigma)? / LN_2;
    let mut total = &kl_bits * beta;
    for ce in &ce_bits {
        total += ce;
    }
    Ok(VibLoss {
        total,
        ce_bits,
        kl_bits,
    })
}

/// `L_z = mean |z^T − z^S|` over batch and latent dimensions (the paper's
/// `L_z`, L1 between the IB codes of teacher and student features).
///
/// `z_teacher` is detached here, so gradient flows only into `z_student`;
/// to keep it away from the IB encoder's parameters too, compute `z_student`
/// with `bkd_buckets::InformationBottleneck::encode_student`, which uses
/// detached parameters. Both B×D (same shape).
pub fn l_z(z_teacher: &Tensor, z_student: &Tensor) -> Result<Tensor> {
    let (ts, ss) = (z_teacher.size(), z_student.size());
    if ts != ss || ts.is_empty() {
        return Err(Error::BadLossInput {
            term: "l_z",
            detail: format!("z^T and z^S must have one shape; got {ts:?} and {ss:?}"),
        });
    }
    Ok((z_teacher.detach() - z_student).abs().mean(Kind::Float))
}

/// `L_z` with a choice of distance and of gradient routing: `distance`
/// ([`ZDistance`]); `detach_teacher = true` detaches `z^T` ([`l_z`]'s
/// routing), `false` lets the gradient reach whatever computed `z^T` (the
/// IB encoder's parameters in PlanKD's code; never the frozen teacher,
/// whose tap carries no graph). Both B×D (same shape).
pub fn l_z_with(
    z_teacher: &Tensor,
    z_student: &Tensor,
    distance: ZDistance,
    detach_teacher: bool,
) -> Result<Tensor> {
    let (ts, ss) = (z_teacher.size(), z_student.size());
    if ts != ss || ts.is_empty() {
        return Err(Error::BadLossInput {
            term: "l_z",
            detail: format!("z^T and z^S must have one shape; got {ts:?} and {ss:?}"),
        });
    }
    let zt = if detach_teacher {
        z_teacher.detach()
    } else {
        z_teacher.shallow_clone()
    };
    let l1 = (&zt - z_student).abs().mean(Kind::Float);
    Ok(match distance {
        ZDistance::L1 => l1,
        ZDistance::RelativeL1 => {
            let scale = z_teacher.detach().abs().mean(Kind::Float) + 1e-6;
            l1 / scale
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn l_z_with_distances_and_routing() {
        let zt = t2(&[1.0, -1.0, 0.5, 2.0], 2, 2).set_requires_grad(true);
        let zs = t2(&[0.0, 0.0, 1.0, 2.5], 2, 2).set_requires_grad(true);
        // L1 as l_z: 0.75; relative: 0.75 / mean|zt| = 0.75 / 1.125.
        let l = l_z_with(&zt, &zs, ZDistance::L1, true).unwrap();
        close(l.double_value(&[]), 0.75);
        let r = l_z_with(&zt, &zs, ZDistance::RelativeL1, true).unwrap();
        close(r.double_value(&[]), 0.75 / (1.125 + 1e-6));
        r.backward();
        assert!(!zt.grad().defined());
        // Not detached: the teacher side gets the opposite gradient.
        let l = l_z_with(&zt, &zs, ZDistance::L1, false).unwrap();
        l.backward();
        let g = zt.grad();
        assert!(g.defined());
        close(g.view([-1]).double_value(&[0]), 0.25);
        assert!(l_z_with(&zt, &zs.view([4]), ZDistance::L1, true).is_err());
        let d: ZDistance = serde_json::from_str("\"relative_l1\"").unwrap();
        assert_eq!(d, ZDistance::RelativeL1);
    }

    fn t2(v: &[f32], r: i64, c: i64) -> Tensor {
        Tensor::from_slice(v).view([r, c])
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }

    #[test]
    fn kl_matches_closed_form_by_hand() {
        // Sample 0: μ = (0, 1), σ = (1, 0.5); sample 1: μ = (2, 0), σ = (2, 1).
        // Per-dim ½(μ² + σ² − 1 − 2 ln σ):
        //   (0,1):0 ; (1,0.5): ½(1 + 0.25 − 1 + 2 ln 2) = 0.125 + ln 2
        //   (2,2): ½(4 + 4 − 1 − 2 ln 2) = 3.5 − ln 2 ; (0,1): 0
        // Sum per sample: 0.125 + ln 2 and 3.5 − ln 2; batch mean = 1.8125.
        let mu = t2(&[0.0, 1.0, 2.0, 0.0], 2, 2);
        let sigma = t2(&[1.0, 0.5, 2.0, 1.0], 2, 2);
        let kl = gaussian_kl(&mu, &sigma).unwrap().double_value(&[]);
        close(kl, 1.8125);
        // The standard normal has zero KL.
        let z = gaussian_kl(
            &Tensor::zeros([3, 4], tch::kind::FLOAT_CPU),
            &Tensor::ones([3, 4], tch::kind::FLOAT_CPU),
        )
        .unwrap()
        .double_value(&[]);
        close(z, 0.0);
    }

    #[test]
    fn kl_with_sigma_from_softplus_of_raw_minus_5() {
        // raw = 5 → σ = softplus(0) = ln 2. μ = 0, one dimension:
        // KL = ½(σ² − 1 − 2 ln σ).
        let raw = Tensor::from_slice(&[5.0f32]).view([1, 1]);
        let sigma = (raw - 5.0).softplus();
        let s = 2f64.ln();
        close(sigma.double_value(&[0, 0]), s);
        let kl = gaussian_kl(&Tensor::zeros([1, 1], tch::kind::FLOAT_CPU), &sigma)
            .unwrap()
            .double_value(&[]);
        close(kl, 0.5 * (s * s - 1.0 - 2.0 * s.ln()));
    }

    #[test]
    fn vib_loss_in_bits_by_hand() {
        // Two states, batch of 2.
        // State 0 (2 classes), logits all zero → CE = ln 2 nats = 1 bit.
        // State 1 (4 classes): sample 0 logits (ln 3, 0, 0, 0), label 0 →
        //   p = 3/6 → CE = ln 2; sample 1 the same logits, label 1 → p = 1/6
        //   → CE = ln 6. Mean (ln 2 + ln 6)/2 nats = (1 + log2 6)/2 bits.
        let l0 = Tensor::zeros([2, 2], tch::kind::FLOAT_CPU);
        let a = 3f32.ln();
        let l1 = t2(&[a, 0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0], 2, 4);
        let labels = Tensor::from_slice(&[1i64, 0, 0, 1]).view([2, 2]);
        let mu = t2(&[0.0, 1.0, 2.0, 0.0], 2, 2);
        let sigma = t2(&[1.0, 0.5, 2.0, 1.0], 2, 2);
        let out = vib_loss(&mu, &sigma, &[l0, l1], &labels, IB_BETA).unwrap();
        close(out.ce_bits[0].double_value(&[]), 1.0);
        let ce1 = (1.0 + 6f64.log2()) / 2.0;
        close(out.ce_bits[1].double_value(&[]), ce1);
        let kl_bits = 1.8125 / LN_2;
        close(out.kl_bits.double_value(&[]), kl_bits);
        close(out.total.double_value(&[]), 1.0 + ce1 + 1e-3 * kl_bits);
    }

    #[test]
    fn vib_loss_rejects_mismatched_inputs() {
        let mu = Tensor::zeros([2, 3], tch::kind::FLOAT_CPU);
        let sigma = Tensor::ones([2, 3], tch::kind::FLOAT_CPU);
        let lg = Tensor::zeros([2, 2], tch::kind::FLOAT_CPU);
        let labels = Tensor::zeros([2, 2], (Kind::Int64, tch::Device::Cpu));
        // Two label columns but one logit group.
        assert!(vib_loss(&mu, &sigma, std::slice::from_ref(&lg), &labels, IB_BETA).is_err());
        // Float labels.
        let fl = Tensor::zeros([2, 1], tch::kind::FLOAT_CPU);
        assert!(vib_loss(&mu, &sigma, std::slice::from_ref(&lg), &fl, IB_BETA).is_err());
        // σ of another shape.
        let s2 = Tensor::ones([2, 4], tch::kind::FLOAT_CPU);
        let l1 = labels.narrow(1, 0, 1);
        assert!(vib_loss(&mu, &s2, std::slice::from_ref(&lg), &l1, IB_BETA).is_err());
        assert!(vib_loss(&mu, &sigma, std::slice::from_ref(&lg), &l1, IB_BETA).is_ok());
    }

    #[test]
    fn l_z_value_and_gradient_to_student_only() {
        let zt = t2(&[1.0, -1.0, 0.5, 2.0], 2, 2).set_requires_grad(true);
        let zs = t2(&[0.0, 0.0, 1.0, 2.5], 2, 2).set_requires_grad(true);
        let l = l_z(&zt, &zs).unwrap();
        // |1| + |−1| + |−0.5| + |−0.5| = 3 → mean 0.75.
        close(l.double_value(&[]), 0.75);
        l.backward();
        assert!(!zt.grad().defined(), "teacher code must get no gradient");
        let g = zs.grad();
        assert!(g.defined());
        // d/dzs mean|zt − zs| = −sign(zt − zs)/4.
        let want = [-0.25, 0.25, 0.25, 0.25];
        for (i, w) in want.iter().enumerate() {
            close(g.view([-1]).double_value(&[i as i64]), *w);
        }
        assert!(l_z(&zt, &zs.view([4])).is_err());
    }
}

//! The safety kernel ψ of BucketKD's SWD module (docs/method.md,
//! "Safety kernel"; paper Eqs. (5)–(8) for ψ_i, κ^prox_ij, κ^ttc_ij and
//! TTC_ij), as batched tensor ops.
//!
//! Conventions (what the data loader produces): waypoints `B×T×2` in the
//! ego frame at the current time (metres, x forward, y right); obstacles
//! `pos` `B×J×2` (m), `vel` `B×J×2` (m/s, ego frame), `mask` `B×J` (1 valid,
//! 0 padding). Pairwise quantities are `B×T×J`; ψ is `B×T`.
//!
//! An infinite TTC (obstacle not closing in) is never put through `exp` or a
//! division: every step selects with `where`, and the unselected branch is
//! fed a harmless finite value, so neither the value nor the gradient of ψ
//! contains NaN. Padded obstacles are zeroed before any arithmetic and
//! masked out of every sum, so non-finite padding does not leak in either.

use tch::{Kind, Tensor};

use crate::config::{ClosingSpeed, KernelKind, Pairing, SafetyKernelConfig};
use crate::error::{Error, Result};

/// The obstacles of a batch, borrowed.
#[derive(Debug, Clone, Copy)]
pub struct Obstacles<'a> {
    /// Positions `B×J×2`, ego frame, metres.
    pub pos: &'a Tensor,
    /// Velocities `B×J×2`, ego frame, m/s.
    pub vel: &'a Tensor,
    /// Validity `B×J`: 1 for a real obstacle, 0 for padding (any numeric or
    /// bool kind; > 0.5 counts as valid).
    pub mask: &'a Tensor,
}

/// Pairwise geometry between every waypoint and every obstacle.
#[derive(Debug)]
pub struct PairGeometry {
    /// `‖p_i − p_j‖`, `B×T×J`, metres.
    pub distance: Tensor,
    /// `s_ij` by the configured [`ClosingSpeed`], `B×T×J` (m/s for
    /// `standard`, m for `as_printed`). Positive: closing in.
    pub closing_speed: Tensor,
    /// Obstacle validity broadcast to `B×T×J` (bool).
    pub valid: Tensor,
}

/// A time to collision, with its infinite entries marked.
#[derive(Debug)]
pub struct Ttc {
    /// `TTC_ij`, `B×T×J`, seconds; `+∞` where `s_ij ≤ 0`. Do not feed this
    /// to `exp` directly; use [`ttc_kernel`].
    pub value: Tensor,
    /// `B×T×J` bool: true where `s_ij > 0` (TTC finite).
    pub finite: Tensor,
}

/// Every intermediate of ψ, for tests and logging.
#[derive(Debug)]
pub struct SafetyTerms {
    /// The geometry the kernels were computed from.
    pub geometry: PairGeometry,
    /// The time to collision.
    pub ttc: Ttc,
    /// `κ^prox_ij`, `B×T×J`, zero for padded obstacles.
    pub prox: Tensor,
    /// `κ^ttc_ij`, `B×T×J`, zero for padded obstacles and infinite TTC.
    pub ttc_kernel: Tensor,
    /// ψ_i, `B×T`.
    pub psi: Tensor,
}

fn shape_err(name: &'static str, expected: &str, t: &Tensor) -> Error {
    Error::Shape {
        name,
        expected: expected.to_string(),
        got: t.size(),
    }
}

fn check_waypoints(waypoints: &Tensor) -> Result<(i64, i64)> {
    match waypoints.size().as_slice() {
        &[b, t, 2] => Ok((b, t)),
        _ => Err(shape_err("waypoints", "B×T×2", waypoints)),
    }
}

/// Waypoint velocities `v_i = (w_i − w_{i−1}) / Δt`, with `w_0` the ego's
/// position (the origin of the ego frame): `B×T×2` → `B×T×2`, m/s.
pub fn waypoint_velocities(waypoints: &Tensor, dt: f64) -> Result<Tensor> {
    let (b, t) = check_waypoints(waypoints)?;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(Error::Config {
            field: "dt",
            message: format!("must be finite and > 0, got {dt}"),
        });
    }
    if t == 0 {
        return Ok(waypoints.zeros_like());
    }
    let origin = Tensor::zeros([b, 1, 2], (waypoints.kind(), waypoints.device()));
    let prev = Tensor::f_cat(&[origin, waypoints.f_narrow(1, 0, t - 1)?], 1)?;
    Ok(waypoints.f_sub(&prev)?.f_div_scalar(dt)?)
}

/// The closing speed `s_ij` from relative positions `p_j − p_i` and relative
/// velocities `v_j − v_i` (both `…×2`), `…×2` → `…`.
///
/// `standard`: `s = −(p_j − p_i)ᵀ(v_j − v_i) / (‖p_j − p_i‖ + ε)` (m/s, the
/// rate at which the distance shrinks); `as_printed`: the paper's
/// `s = −(p_j − p_i)ᵀ(v_j − v_i) / (‖v_j − v_i‖ + ε)` (a length).
pub fn closing_speed(rel_pos: &Tensor, rel_vel: &Tensor, mode: ClosingSpeed, eps: f64) -> Tensor {
    let dot = (rel_pos * rel_vel).sum_dim_intlist(-1, false, None);
    let denom = match mode {
        ClosingSpeed::Standard => rel_pos.norm_scalaropt_dim(2, -1, false),
        ClosingSpeed::AsPrinted => rel_vel.norm_scalaropt_dim(2, -1, false),
    };
    -dot / (denom + eps)
}

/// Distances and closing speeds of every (waypoint, obstacle) pair.
///
/// `waypoints` `B×T×2` are the positions `p_i`; their velocities come from
/// [`waypoint_velocities`] with `cfg.dt`. Padded obstacles are set to the
/// origin with zero velocity before any arithmetic (their entries are
/// masked out downstream).
pub fn pair_geometry(
    waypoints: &Tensor,
    obstacles: Obstacles<'_>,
    cfg: &SafetyKernelConfig,
) -> Result<PairGeometry> {
    let (b, _t) = check_waypoints(waypoints)?;
    let j = match obstacles.pos.size().as_slice() {
        &[ob, j, 2] if ob == b => j,
        _ => {
            return Err(shape_err(
                "obstacle_pos",
                &format!("{b}×J×2"),
                obstacles.pos,
            ));
        }
    };
    if obstacles.vel.size() != [b, j, 2] {
        return Err(shape_err(
            "obstacle_vel",
            &format!("{b}×{j}×2"),
            obstacles.vel,
        ));
    }
    if obstacles.mask.size() != [b, j] {
        return Err(shape_err(
            "obstacle_mask",
            &format!("{b}×{j}"),
            obstacles.mask,
        ));
    }
    let (kind, device) = (waypoints.kind(), waypoints.device());
    let valid_bj = obstacles
        .mask
        .f_to_kind(Kind::Float)?
        .f_to_device(device)?
        .f_gt(0.5)?; // B×J
    let valid3 = valid_bj.unsqueeze(-1); // B×J×1
    let p_j = obstacles
        .pos
        .f_to_kind(kind)?
        .f_to_device(device)?
        .f_where_scalarother(&valid3, 0.0)?
        .unsqueeze(1); // B×1×J×2
    let v_j = obstacles
        .vel
        .f_to_kind(kind)?
        .f_to_device(device)?
        .f_where_scalarother(&valid3, 0.0)?
        .unsqueeze(1);
    let v_w = waypoint_velocities(waypoints, cfg.dt)?;
    let p_i = waypoints.unsqueeze(2); // B×T×1×2
    let v_i = v_w.unsqueeze(2);
    let rel_pos = p_j - &p_i; // B×T×J×2
    let rel_vel = v_j - &v_i;
    let distance = rel_pos.norm_scalaropt_dim(2, -1, false);
    let s = closing_speed(&rel_pos, &rel_vel, cfg.closing_speed, cfg.eps);
    let valid = valid_bj.unsqueeze(1).expand_as(&distance);
    Ok(PairGeometry {
        distance,
        closing_speed: s,
        valid,
    })
}

/// `TTC_ij = ‖p_i − p_j‖ / (s_ij + ε)` where `s_ij > 0`, else `+∞`.
///
/// The division is only ever done on a safe denominator (1 where `s ≤ 0`),
/// so no entry's gradient is infinite or NaN.
pub fn time_to_collision(distance: &Tensor, closing_speed: &Tensor, eps: f64) -> Ttc {
    let finite = closing_speed.gt(0.0);
    let s_safe = closing_speed.where_scalarother(&finite, 1.0);
    let raw = distance / (s_safe + eps);
    let value = raw.where_scalarother(&finite, f64::INFINITY);
    Ttc { value, finite }
}

/// `κ^prox_ij = exp(−‖p_i − p_j‖² / (2σ²))` of distances (m), same shape.
pub fn proximity_kernel(distance: &Tensor, sigma: f64) -> Tensor {
    (-(distance * distance) / (2.0 * sigma * sigma)).exp()
}

/// `κ^ttc_ij = exp(−(TTC_ij / τ)^β)`, and exactly 0 where TTC is infinite.
pub fn ttc_kernel(ttc: &Ttc, tau: f64, beta: f64) -> Tensor {
    // The infinite entries are replaced by 1 s (a finite, positive value, so
    // that pow's gradient is finite for any β > 0) and then discarded.
    let safe = ttc.value.where_scalarother(&ttc.finite, 1.0);
    let k = (-(safe / tau).pow_tensor_scalar(beta)).exp();
    k.where_scalarother(&ttc.finite, 0.0)
}

/// ψ with every intermediate (see [`safety_kernel`]).
pub fn safety_terms(
    waypoints: &Tensor,
    obstacles: Obstacles<'_>,
    cfg: &SafetyKernelConfig,
) -> Result<SafetyTerms> {
    cfg.validate()?;
    let geometry = pair_geometry(waypoints, obstacles, cfg)?;
    let ttc = time_to_collision(&geometry.distance, &geometry.closing_speed, cfg.eps);
    let prox =
        proximity_kernel(&geometry.distance, cfg.sigma).where_scalarother(&geometry.valid, 0.0);
    let kttc = ttc_kernel(&ttc, cfg.tau, cfg.beta).where_scalarother(&geometry.valid, 0.0);
    let sum_j = |t: &Tensor| t.sum_dim_intlist(-1, false, None);
    let psi = match (cfg.kernel, cfg.pairing) {
        (KernelKind::Distance, _) => sum_j(&prox),
        (KernelKind::Ttc, Pairing::ProductOfSums) => sum_j(&prox) * sum_j(&kttc),
        (KernelKind::Ttc, Pairing::PerObstacle) => sum_j(&(&prox * &kttc)),
    };
    Ok(SafetyTerms {
        geometry,
        ttc,
        prox,
        ttc_kernel: kttc,
        psi,
    })
}

/// The safety kernel ψ_i of every waypoint, `B×T`.
///
/// BucketKD (`kernel = "ttc"`): `ψ_i = (Σ_j κ^prox_ij)(Σ_j κ^ttc_ij)`
/// (`product_of_sums`) or `Σ_j κ^prox_ij κ^ttc_ij` (`per_obstacle`); PlanKD
/// (`kernel = "distance"`): `ψ_i = Σ_j κ^prox_ij`. Padded obstacles
/// contribute nothing. The distillation engine passes the expert waypoints
/// (the same ones `f_w` sees).
pub fn safety_kernel(
    waypoints: &Tensor,
    obstacles: Obstacles<'_>,
    cfg: &SafetyKernelConfig,
) -> Result<Tensor> {
    Ok(safety_terms(waypoints, obstacles, cfg)?.psi)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t3(v: &[f32], b: i64, n: i64) -> Tensor {
        Tensor::from_slice(v).reshape([b, n, 2])
    }

    fn ones_mask(b: i64, j: i64) -> Tensor {
        Tensor::ones([b, j], (Kind::Float, tch::Device::Cpu))
    }

    fn f(t: &Tensor) -> Vec<f64> {
        Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-4 * (1.0 + b.abs())
    }

    /// One stationary waypoint pinned at the origin: w_1 = 0 gives v_1 = 0.
    fn origin_wp() -> Tensor {
        t3(&[0.0, 0.0], 1, 1)
    }

    #[test]
    fn velocities_from_origin() {
        let w = t3(&[1.0, 0.0, 3.0, 1.0], 1, 2);
        let v = waypoint_velocities(&w, 0.5).unwrap();
        assert_eq!(f(&v), vec![2.0, 0.0, 4.0, 2.0]);
        assert!(waypoint_velocities(&w, 0.0).is_err());
        assert!(
            waypoint_velocities(&Tensor::zeros([2, 3], (Kind::Float, tch::Device::Cpu)), 0.5)
                .is_err()
        );
    }

    /// Three obstacles 10 m ahead: approaching at 5 m/s, receding at 5 m/s,
    /// and moving sideways (parallel offset: perpendicular to the line of
    /// sight, so the distance does not shrink).
    #[test]
    fn approaching_receding_parallel() {
        let cfg = SafetyKernelConfig::default();
        let pos = t3(&[10.0, 0.0, 10.0, 0.0, 10.0, 0.0], 1, 3);
        let vel = t3(&[-5.0, 0.0, 5.0, 0.0, 0.0, 3.0], 1, 3);
        let mask = ones_mask(1, 3);
        let obs = Obstacles {
            pos: &pos,
            vel: &vel,
            mask: &mask,
        };
        let terms = safety_terms(&origin_wp(), obs, &cfg).unwrap();
        let s = f(&terms.geometry.closing_speed);
        // (p_j − p_i)ᵀ(v_j − v_i) = −50, +50, 0; divided by ‖p_j − p_i‖ = 10.
        assert!(
            close(s[0], 5.0) && close(s[1], -5.0) && s[2].abs() < 1e-6,
            "{s:?}"
        );
        let ttc = f(&terms.ttc.value);
        assert!(close(ttc[0], 2.0), "{ttc:?}"); // 10 m / 5 m/s
        assert!(ttc[1].is_infinite() && ttc[2].is_infinite());
        let k = f(&terms.ttc_kernel);
        assert!(close(k[0], (-1.0f64).exp())); // exp(−(2/2)²)
        assert_eq!(k[1], 0.0);
        assert_eq!(k[2], 0.0);
        let prox = f(&terms.prox);
        let p = (-100.0f64 / 18.0).exp();
        assert!(prox.iter().all(|&x| close(x, p)));
        // ψ = (Σ κ^prox)(Σ κ^ttc) = 3p · e^{-1}; per-obstacle: p · e^{-1}.
        assert!(close(f(&terms.psi)[0], 3.0 * p * (-1.0f64).exp()));
        let per = SafetyKernelConfig {
            pairing: Pairing::PerObstacle,
            ..cfg
        };
        let psi = f(&safety_kernel(&origin_wp(), obs, &per).unwrap());
        assert!(close(psi[0], p * (-1.0f64).exp()));
        // PlanKD: distance only.
        let psi = f(&safety_kernel(&origin_wp(), obs, &SafetyKernelConfig::plankd()).unwrap());
        assert!(close(psi[0], 3.0 * p));
    }

    #[test]
    fn infinite_ttc_gives_zero_kernel() {
        let d = Tensor::from_slice(&[4.0f32, 4.0, 4.0]);
        let s = Tensor::from_slice(&[-1.0f32, 0.0, 2.0]);
        let ttc = time_to_collision(&d, &s, 1e-6);
        let v = f(&ttc.value);
        assert!(v[0].is_infinite() && v[1].is_infinite() && close(v[2], 2.0));
        let k = f(&ttc_kernel(&ttc, 2.0, 2.0));
        assert_eq!(&k[..2], &[0.0, 0.0]);
        assert!(close(k[2], (-1.0f64).exp()));
    }

    /// Doubling every speed halves the standard TTC and leaves the printed
    /// one unchanged: the printed "closing speed" is a length.
    #[test]
    fn printed_closing_speed_is_speed_free() {
        let pos = t3(&[10.0, 0.0], 1, 1);
        let slow = t3(&[-5.0, 0.0], 1, 1);
        let fast = t3(&[-10.0, 0.0], 1, 1);
        let mask = ones_mask(1, 1);
        let ttc = |vel: &Tensor, mode| {
            let cfg = SafetyKernelConfig {
                closing_speed: mode,
                ..Default::default()
            };
            let obs = Obstacles {
                pos: &pos,
                vel,
                mask: &mask,
            };
            f(&safety_terms(&origin_wp(), obs, &cfg).unwrap().ttc.value)[0]
        };
        let (s1, s2) = (
            ttc(&slow, ClosingSpeed::Standard),
            ttc(&fast, ClosingSpeed::Standard),
        );
        assert!(close(s1, 2.0) && close(s2, 1.0), "{s1} {s2}");
        let (p1, p2) = (
            ttc(&slow, ClosingSpeed::AsPrinted),
            ttc(&fast, ClosingSpeed::AsPrinted),
        );
        // printed s = 50 / 5 = 10 (m), 100 / 10 = 10; "TTC" = 10 / 10 = 1 both times.
        assert!(close(p1, 1.0) && close(p2, 1.0), "{p1} {p2}");
    }

    /// A waypoint near a fast-approaching obstacle ranks above one near a
    /// far or receding obstacle.
    #[test]
    fn psi_orders_risk() {
        let cfg = SafetyKernelConfig::default();
        // Two samples, two stationary-ish waypoints each (w_1 = 0, w_2 = 0).
        let wp = Tensor::zeros([2, 2, 2], (Kind::Float, tch::Device::Cpu));
        // Sample 0: obstacle 4 m ahead closing at 8 m/s. Sample 1: same
        // position, receding at 8 m/s, plus one 20 m ahead closing at 8 m/s.
        let pos = t3(&[4.0, 0.0, 0.0, 0.0, 4.0, 0.0, 20.0, 0.0], 2, 2);
        let vel = t3(&[-8.0, 0.0, 0.0, 0.0, 8.0, 0.0, -8.0, 0.0], 2, 2);
        let mask = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 1.0]).reshape([2, 2]);
        let psi = f(&safety_kernel(
            &wp,
            Obstacles {
                pos: &pos,
                vel: &vel,
                mask: &mask,
            },
            &cfg,
        )
        .unwrap());
        // Sample 0: κ^prox = e^{-16/18}, TTC = 0.5 s, κ^ttc = e^{-1/16}.
        let want0 = (-16.0f64 / 18.0).exp() * (-1.0f64 / 16.0).exp();
        assert!(close(psi[0], want0), "{psi:?}");
        // Sample 1 (product of sums, as printed): the near receding obstacle
        // still lends its proximity to the far approaching one's TTC
        // (2.5 s): ψ = (e^{-16/18} + e^{-400/18}) · e^{-1.5625}.
        let want1 = ((-16.0f64 / 18.0).exp() + (-400.0f64 / 18.0).exp()) * (-1.5625f64).exp();
        assert!(close(psi[2], want1), "{psi:?}");
        assert!(psi[0] > 4.0 * psi[2], "{psi:?}");
        // Per-obstacle pairing separates them far more sharply.
        let per = SafetyKernelConfig {
            pairing: Pairing::PerObstacle,
            ..cfg
        };
        let psi = f(&safety_kernel(
            &wp,
            Obstacles {
                pos: &pos,
                vel: &vel,
                mask: &mask,
            },
            &per,
        )
        .unwrap());
        assert!(psi[0] > 10.0 * psi[2], "{psi:?}");
    }

    #[test]
    fn masked_obstacles_ignored() {
        let cfg = SafetyKernelConfig::default();
        let wp = t3(&[1.0, 0.0, 2.0, 0.5], 1, 2);
        let pos1 = t3(&[6.0, 1.0], 1, 1);
        let vel1 = t3(&[-3.0, 0.0], 1, 1);
        let one = ones_mask(1, 1);
        let alone = f(&safety_kernel(
            &wp,
            Obstacles {
                pos: &pos1,
                vel: &vel1,
                mask: &one,
            },
            &cfg,
        )
        .unwrap());
        // Add a padded obstacle sitting right on the waypoints, closing fast,
        // with a NaN velocity: it must change nothing.
        let pos2 = t3(&[6.0, 1.0, 1.0, 0.0], 1, 2);
        let vel2 = t3(&[-3.0, 0.0, f32::NAN, -20.0], 1, 2);
        let mask2 = Tensor::from_slice(&[1.0f32, 0.0]).reshape([1, 2]);
        let with = f(&safety_kernel(
            &wp,
            Obstacles {
                pos: &pos2,
                vel: &vel2,
                mask: &mask2,
            },
            &cfg,
        )
        .unwrap());
        assert_eq!(alone.len(), 2);
        for (a, b) in alone.iter().zip(&with) {
            assert!(close(*a, *b), "{alone:?} vs {with:?}");
        }
        assert!(alone.iter().all(|&x| x > 0.0));
        // No obstacles at all: ψ = 0.
        let none = Tensor::zeros([1, 0, 2], (Kind::Float, tch::Device::Cpu));
        let m0 = Tensor::zeros([1, 0], (Kind::Float, tch::Device::Cpu));
        let psi = f(&safety_kernel(
            &wp,
            Obstacles {
                pos: &none,
                vel: &none,
                mask: &m0,
            },
            &cfg,
        )
        .unwrap());
        assert_eq!(psi, vec![0.0, 0.0]);
    }

    #[test]
    fn no_nan_with_infinite_ttc() {
        for cfg in [
            SafetyKernelConfig::default(),
            SafetyKernelConfig {
                closing_speed: ClosingSpeed::AsPrinted,
                beta: 0.5,
                ..Default::default()
            },
            SafetyKernelConfig {
                pairing: Pairing::PerObstacle,
                ..Default::default()
            },
        ] {
            // Waypoint exactly on one obstacle (zero distance), one receding,
            // one with zero relative velocity, one padded.
            let wp = t3(&[2.0, 0.0], 1, 1).set_requires_grad(true); // v = 4 m/s forward
            let pos = t3(&[2.0, 0.0, 8.0, 0.0, 5.0, 5.0, 3.0, 0.0], 1, 4).set_requires_grad(true);
            let vel = t3(&[4.0, 0.0, 9.0, 0.0, 4.0, 0.0, -1.0, 0.0], 1, 4).set_requires_grad(true);
            let mask = Tensor::from_slice(&[1.0f32, 1.0, 1.0, 0.0]).reshape([1, 4]);
            let terms = safety_terms(
                &wp,
                Obstacles {
                    pos: &pos,
                    vel: &vel,
                    mask: &mask,
                },
                &cfg,
            )
            .unwrap();
            assert!(f(&terms.ttc.value).iter().take(3).all(|x| x.is_infinite()));
            let psi = &terms.psi;
            assert!(f(psi).iter().all(|x| x.is_finite()));
            (psi.sum(Kind::Float) + terms.prox.sum(Kind::Float)).backward();
            for g in [wp.grad(), pos.grad(), vel.grad()] {
                assert!(f(&g).iter().all(|x| x.is_finite()), "{cfg:?}: {g}");
            }
        }
    }

    #[test]
    fn shapes_are_checked() {
        let cfg = SafetyKernelConfig::default();
        let wp = Tensor::zeros([2, 4, 2], (Kind::Float, tch::Device::Cpu));
        let pos = Tensor::zeros([2, 3, 2], (Kind::Float, tch::Device::Cpu));
        let bad = Tensor::zeros([2, 3], (Kind::Float, tch::Device::Cpu));
        let e = safety_kernel(
            &wp,
            Obstacles {
                pos: &pos,
                vel: &bad,
                mask: &bad,
            },
            &cfg,
        )
        .unwrap_err();
        assert!(e.to_string().contains("obstacle_vel"), "{e}");
        let e = safety_kernel(
            &wp,
            Obstacles {
                pos: &pos,
                vel: &pos,
                mask: &pos,
            },
            &cfg,
        )
        .unwrap_err();
        assert!(e.to_string().contains("obstacle_mask"), "{e}");
        let psi = safety_kernel(
            &wp,
            Obstacles {
                pos: &pos,
                vel: &pos,
                mask: &bad,
            },
            &cfg,
        )
        .unwrap();
        assert_eq!(psi.size(), vec![2, 4]);
    }
}

//! Configuration of the safety kernel ψ (docs/method.md,
//! "Safety kernel"; paper Eqs. (5)–(8) for ψ_i, κ^prox, κ^ttc and TTC).
//!
//! Every constant of the kernel is a field with the default named in
//! docs/method.md, "Safety kernel"; the two places where it departs from the paper (the
//! closing-speed denominator and the pairing of the two sums) are enums so
//! that both forms can be compared.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which closing speed `s_ij` enters `TTC_ij = ‖p_i − p_j‖ / (s_ij + ε)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClosingSpeed {
    /// `s = −(p_j − p_i)ᵀ(v_j − v_i) / (‖p_j − p_i‖ + ε)`, in m/s: the rate at
    /// which the distance shrinks (docs/method.md's default).
    #[default]
    Standard,
    /// The paper's printed `s = −(p_j − p_i)ᵀ(v_j − v_i) / (‖v_j − v_i‖ + ε)`,
    /// which is a length (m), so that the resulting "TTC" does not change
    /// when every speed is scaled.
    AsPrinted,
}

/// How the proximity and TTC kernels are combined over obstacles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pairing {
    /// `ψ_i = (Σ_j κ^prox_ij) · (Σ_j κ^ttc_ij)`, as printed (default).
    #[default]
    ProductOfSums,
    /// `ψ_i = Σ_j κ^prox_ij · κ^ttc_ij`: proximity and TTC of the same obstacle.
    PerObstacle,
}

/// Which safety kernel ψ is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KernelKind {
    /// BucketKD: proximity and time to collision, combined by [`Pairing`].
    #[default]
    Ttc,
    /// PlanKD: `ψ_i = Σ_j κ^prox_ij` (distance only).
    Distance,
}

/// Constants and choices of the safety kernel ψ.
///
/// TOML example (all fields optional; these are the defaults):
/// ```text
/// kernel = "ttc"             # or "distance" (PlanKD)
/// closing_speed = "standard" # or "as_printed"
/// pairing = "product_of_sums" # or "per_obstacle"
/// sigma = 3.0                # m
/// tau = 2.0                  # s
/// beta = 2.0
/// eps = 1e-6
/// dt = 0.5                   # s between waypoints
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyKernelConfig {
    /// BucketKD's TTC kernel (default) or PlanKD's distance-only kernel.
    pub kernel: KernelKind,
    /// The closing-speed form (default `standard`).
    pub closing_speed: ClosingSpeed,
    /// How κ^prox and κ^ttc are combined (default `product_of_sums`).
    pub pairing: Pairing,
    /// σ of `κ^prox = exp(−‖p_i − p_j‖² / (2σ²))`, metres (default 3.0).
    pub sigma: f64,
    /// τ of `κ^ttc = exp(−(TTC / τ)^β)`, seconds (default 2.0).
    pub tau: f64,
    /// β of `κ^ttc`, the sharpness of its decay (default 2.0).
    pub beta: f64,
    /// ε in the TTC and closing-speed denominators (default 1e-6).
    pub eps: f64,
    /// Δt between consecutive waypoints, seconds, for
    /// `v_i = (w_i − w_{i−1}) / Δt` (default 0.5).
    pub dt: f64,
}

impl Default for SafetyKernelConfig {
    fn default() -> Self {
        Self::bucketkd()
    }
}

impl SafetyKernelConfig {
    /// BucketKD's kernel: TTC with the standard closing speed, product of sums.
    pub fn bucketkd() -> Self {
        Self {
            kernel: KernelKind::Ttc,
            closing_speed: ClosingSpeed::Standard,
            pairing: Pairing::ProductOfSums,
            sigma: 3.0,
            tau: 2.0,
            beta: 2.0,
            eps: 1e-6,
            dt: 0.5,
        }
    }

    /// PlanKD's kernel: `ψ_i = Σ_j κ^prox_ij`, σ = 3 m.
    pub fn plankd() -> Self {
        Self {
            kernel: KernelKind::Distance,
            ..Self::bucketkd()
        }
    }

    /// The defaults of a kernel kind (the one a distillation variant names,
    /// `bkd_distill::objective::VariantSpec::psi_kernel`).
    pub fn for_kernel(kernel: KernelKind) -> Self {
        match kernel {
            KernelKind::Ttc => Self::bucketkd(),
            KernelKind::Distance => Self::plankd(),
        }
    }

    /// Checks every constant: σ, τ, β, Δt finite and > 0; ε finite and ≥ 0.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("sigma", self.sigma),
            ("tau", self.tau),
            ("beta", self.beta),
            ("dt", self.dt),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::Config {
                    field,
                    message: format!("must be finite and > 0, got {v}"),
                });
            }
        }
        if !(self.eps.is_finite() && self.eps >= 0.0) {
            return Err(Error::Config {
                field: "eps",
                message: format!("must be finite and >= 0, got {}", self.eps),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_method_md() {
        let c = SafetyKernelConfig::default();
        assert_eq!(c.kernel, KernelKind::Ttc);
        assert_eq!(c.closing_speed, ClosingSpeed::Standard);
        assert_eq!(c.pairing, Pairing::ProductOfSums);
        assert_eq!(
            (c.sigma, c.tau, c.beta, c.eps, c.dt),
            (3.0, 2.0, 2.0, 1e-6, 0.5)
        );
        assert_eq!(SafetyKernelConfig::plankd().kernel, KernelKind::Distance);
    }

    #[test]
    fn toml_names_and_unknown_fields() {
        let c: SafetyKernelConfig = toml::from_str(
            "kernel = \"distance\"\nclosing_speed = \"as_printed\"\npairing = \"per_obstacle\"\nsigma = 2.5",
        )
        .unwrap();
        assert_eq!(c.kernel, KernelKind::Distance);
        assert_eq!(c.closing_speed, ClosingSpeed::AsPrinted);
        assert_eq!(c.pairing, Pairing::PerObstacle);
        assert_eq!(c.sigma, 2.5);
        assert_eq!(c.tau, 2.0);
        assert!(toml::from_str::<SafetyKernelConfig>("sigmaa = 1.0").is_err());
        assert!(toml::from_str::<SafetyKernelConfig>("pairing = \"sum\"").is_err());
        let c: SafetyKernelConfig = toml::from_str("").unwrap();
        assert_eq!(c, SafetyKernelConfig::bucketkd());
    }

    #[test]
    fn validate_names_the_field() {
        let c = SafetyKernelConfig {
            tau: 0.0,
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("tau"), "{e}");
        let c = SafetyKernelConfig {
            eps: -1.0,
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("eps"));
        assert!(SafetyKernelConfig::default().validate().is_ok());
    }
}

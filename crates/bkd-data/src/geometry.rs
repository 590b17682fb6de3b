//! The ego frame (docs/data.md, "The ego frame"): ψ = theta − π/2
//! (NaN theta → 0), a world point p becomes `R·(p − ego)` with
//! `R = [[cos ψ, sin ψ], [−sin ψ, cos ψ]]`: metres, x forward, y right.

/// The current frame's world → ego transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoFrame {
    /// Ego world position `[x, y]`, metres.
    pub origin: [f64; 2],
    /// ψ = theta − π/2, radians (the ego's world yaw).
    pub psi: f64,
}

impl EgoFrame {
    /// From the ego position and the compass `theta` (NaN → 0 first, as the
    /// reference replaces NaN theta with 0 before subtracting π/2).
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        let theta = if theta.is_finite() { theta } else { 0.0 };
        EgoFrame {
            origin: [x, y],
            psi: theta - std::f64::consts::FRAC_PI_2,
        }
    }

    /// Rotates a world vector into ego axes: `R·v`.
    pub fn rotate(&self, v: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.psi.sin_cos();
        [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
    }

    /// A world point in the ego frame: `R·(p − ego)`.
    pub fn to_ego(&self, p: [f64; 2]) -> [f64; 2] {
        self.rotate([p[0] - self.origin[0], p[1] - self.origin[1]])
    }

    /// [`Self::to_ego`] as `f32`.
    pub fn to_ego_f32(&self, p: [f64; 2]) -> [f32; 2] {
        let q = self.to_ego(p);
        [q[0] as f32, q[1] as f32]
    }

    /// A world yaw (radians) relative to the ego's heading.
    pub fn relative_yaw(&self, yaw: f64) -> f64 {
        yaw - self.psi
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: [f64; 2], b: [f64; 2]) {
        assert!(
            (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9,
            "{a:?} vs {b:?}"
        );
    }

    #[test]
    fn hand_worked() {
        // theta = π/2 → ψ = 0: world axes are ego axes, only translation.
        let f = EgoFrame::new(10.0, 20.0, FRAC_PI_2);
        close(f.to_ego([13.0, 18.0]), [3.0, -2.0]);
        // theta = π → ψ = π/2: the ego faces world +y (south). A point 5 m
        // further south is 5 m ahead; a point 1 m west (−x) is on the right
        // (facing south in a left-handed frame, west is to the right).
        let f = EgoFrame::new(0.0, 0.0, PI);
        close(f.to_ego([0.0, 5.0]), [5.0, 0.0]);
        close(f.to_ego([-1.0, 0.0]), [0.0, 1.0]);
        // theta = 0 → ψ = −π/2: the ego faces world −y (north, the compass).
        let f = EgoFrame::new(1.0, 1.0, 0.0);
        close(f.to_ego([1.0, -3.0]), [4.0, 0.0]);
        close(f.to_ego([3.0, 1.0]), [0.0, 2.0]);
        // A general angle: ψ = 0.3, p − ego = (2, 1).
        let f = EgoFrame::new(0.0, 0.0, 0.3 + FRAC_PI_2);
        let (s, c) = 0.3f64.sin_cos();
        close(f.to_ego([2.0, 1.0]), [2.0 * c + s, -2.0 * s + c]);
    }

    #[test]
    fn nan_theta_is_zero() {
        let a = EgoFrame::new(1.0, 2.0, f64::NAN);
        let b = EgoFrame::new(1.0, 2.0, 0.0);
        assert_eq!(a, b);
        close(a.to_ego([1.0, -1.0]), [3.0, 0.0]);
    }

    #[test]
    fn heading_maps_to_forward() {
        let f = EgoFrame::new(0.0, 0.0, 1.234);
        let v = f.rotate([f.psi.cos(), f.psi.sin()]);
        close(v, [1.0, 0.0]);
        assert!((f.relative_yaw(f.psi)).abs() < 1e-12);
    }
}

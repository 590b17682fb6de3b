//! Plane geometry in CARLA's left-handed world frame (x east, y south,
//! yaw clockwise from +x seen from above, `docs/sim.md`):
//! 2-D vectors, polylines with arc length, oriented boxes.

use std::ops::{Add, Mul, Sub};

/// A 2-D point or vector, metres.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct V2 {
    /// East.
    pub x: f64,
    /// South.
    pub y: f64,
}

impl V2 {
    /// A vector from its coordinates.
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    /// The unit heading of a yaw (radians).
    pub fn from_yaw(yaw: f64) -> Self {
        Self::new(yaw.cos(), yaw.sin())
    }
    /// Dot product.
    pub fn dot(self, o: V2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// `self.x·o.y − self.y·o.x`: positive when `o` is to the right of
    /// `self` in this (left-handed) frame.
    pub fn cross(self, o: V2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    /// Length.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    /// Distance to another point.
    pub fn dist(self, o: V2) -> f64 {
        (self - o).norm()
    }
    /// Unit vector (zero stays zero).
    pub fn unit(self) -> V2 {
        let n = self.norm();
        if n > 1e-12 {
            self * (1.0 / n)
        } else {
            V2::default()
        }
    }
    /// The right-hand normal of a heading: `(−y, x)`.
    pub fn right(self) -> V2 {
        V2::new(-self.y, self.x)
    }
    /// Yaw of this vector, radians.
    pub fn yaw(self) -> f64 {
        self.y.atan2(self.x)
    }
    /// Linear interpolation.
    pub fn lerp(self, o: V2, t: f64) -> V2 {
        self + (o - self) * t
    }
    /// As `[f32; 2]`.
    pub fn f32(self) -> [f32; 2] {
        [self.x as f32, self.y as f32]
    }
}

impl Add for V2 {
    type Output = V2;
    fn add(self, o: V2) -> V2 {
        V2::new(self.x + o.x, self.y + o.y)
    }
}
impl Sub for V2 {
    type Output = V2;
    fn sub(self, o: V2) -> V2 {
        V2::new(self.x - o.x, self.y - o.y)
    }
}
impl Mul<f64> for V2 {
    type Output = V2;
    fn mul(self, k: f64) -> V2 {
        V2::new(self.x * k, self.y * k)
    }
}

/// Wraps an angle to `(−π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// A polyline with cumulative arc length.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Polyline {
    /// The vertices.
    pub pts: Vec<V2>,
    /// `cum[i]` = arc length from `pts[0]` to `pts[i]`.
    pub cum: Vec<f64>,
}

/// Where a point lies relative to a polyline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the foot point, metres (clamped to the polyline).
    pub s: f64,
    /// Signed lateral offset, metres, positive to the right of travel.
    pub lateral: f64,
    /// Distance from the point to the foot point.
    pub dist: f64,
}

impl Polyline {
    /// Builds a polyline (consecutive duplicate points are dropped).
    pub fn new(pts: Vec<V2>) -> Self {
        let mut clean: Vec<V2> = Vec::with_capacity(pts.len());
        for p in pts {
            if clean.last().is_none_or(|q: &V2| q.dist(p) > 1e-6) {
                clean.push(p);
            }
        }
        let mut cum = Vec::with_capacity(clean.len());
        let mut acc = 0.0;
        for i in 0..clean.len() {
            if i > 0 {
                acc += clean[i].dist(clean[i - 1]);
            }
            cum.push(acc);
        }
        Self { pts: clean, cum }
    }
    /// Total length.
    pub fn length(&self) -> f64 {
        self.cum.last().copied().unwrap_or(0.0)
    }
    fn seg_at(&self, s: f64) -> usize {
        let n = self.pts.len();
        if n < 2 {
            return 0;
        }
        match self.cum.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        }
    }
    /// Point at arc length `s` (extrapolated linearly beyond the ends).
    pub fn point_at(&self, s: f64) -> V2 {
        match self.pts.len() {
            0 => V2::default(),
            1 => self.pts[0],
            _ => {
                let i = self.seg_at(s);
                let (a, b) = (self.pts[i], self.pts[i + 1]);
                let l = self.cum[i + 1] - self.cum[i];
                a + (b - a) * ((s - self.cum[i]) / l)
            }
        }
    }
    /// Unit heading at arc length `s`.
    pub fn heading_at(&self, s: f64) -> V2 {
        if self.pts.len() < 2 {
            return V2::new(1.0, 0.0);
        }
        let i = self.seg_at(s);
        (self.pts[i + 1] - self.pts[i]).unit()
    }
    /// Projects a point on the nearest segment.
    pub fn project(&self, p: V2) -> Projection {
        if self.pts.len() < 2 {
            let dist = self.pts.first().map_or(f64::INFINITY, |&q| p.dist(q));
            return Projection {
                s: 0.0,
                lateral: 0.0,
                dist,
            };
        }
        self.project_segments(p, 0, self.pts.len() - 2)
    }
    /// Projects `p` only onto segments overlapping `[s_lo, s_hi]` (faster
    /// and unambiguous for self-approaching lines).
    pub fn project_window(&self, p: V2, s_lo: f64, s_hi: f64) -> Projection {
        if self.pts.len() < 2 {
            return self.project(p);
        }
        let i0 = self.seg_at(s_lo.max(0.0));
        let i1 = self.seg_at(s_hi.min(self.length()));
        self.project_segments(p, i0, i1)
    }
    /// The nearest foot point of `p` on segments `i0..=i1` (the first
    /// segment wins a tie); `dist` is infinite when the range is empty.
    fn project_segments(&self, p: V2, i0: usize, i1: usize) -> Projection {
        let mut best = Projection {
            s: 0.0,
            lateral: 0.0,
            dist: f64::INFINITY,
        };
        for i in i0..=i1 {
            let (a, b) = (self.pts[i], self.pts[i + 1]);
            let ab = b - a;
            let l2 = ab.dot(ab);
            let t = ((p - a).dot(ab) / l2).clamp(0.0, 1.0);
            let f = a + ab * t;
            let d = p.dist(f);
            if d < best.dist {
                best = Projection {
                    s: self.cum[i] + t * l2.sqrt(),
                    lateral: (p - a).dot(ab.unit().right()),
                    dist: d,
                };
            }
        }
        best
    }
}

/// An oriented box on the ground plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// Centre.
    pub c: V2,
    /// Heading, radians.
    pub yaw: f64,
    /// Half length (forward) and half width (right), metres.
    pub half: [f64; 2],
}

impl Obb {
    /// The four corners.
    pub fn corners(&self) -> [V2; 4] {
        let f = V2::from_yaw(self.yaw);
        let r = f.right();
        let (a, b) = (f * self.half[0], r * self.half[1]);
        [
            self.c + a + b,
            self.c + a - b,
            self.c - a - b,
            self.c - a + b,
        ]
    }
    /// Separating-axis overlap test.
    pub fn overlaps(&self, o: &Obb) -> bool {
        if self.c.dist(o.c) > self.half[0].hypot(self.half[1]) + o.half[0].hypot(o.half[1]) {
            return false;
        }
        let (ca, cb) = (self.corners(), o.corners());
        for axis in [
            V2::from_yaw(self.yaw),
            V2::from_yaw(self.yaw).right(),
            V2::from_yaw(o.yaw),
            V2::from_yaw(o.yaw).right(),
        ] {
            let (mut a0, mut a1, mut b0, mut b1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for p in ca {
                let d = p.dot(axis);
                a0 = a0.min(d);
                a1 = a1.max(d);
            }
            for p in cb {
                let d = p.dot(axis);
                b0 = b0.min(d);
                b1 = b1.max(d);
            }
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
        true
    }
}

/// Cubic Bézier from `p0` to `p3` with control points `p1`, `p2`, sampled
/// at `n + 1` points.
pub fn bezier(p0: V2, p1: V2, p2: V2, p3: V2, n: usize) -> Vec<V2> {
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let u = 1.0 - t;
            p0 * (u * u * u) + p1 * (3.0 * u * u * t) + p2 * (3.0 * u * t * t) + p3 * (t * t * t)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_sign_and_length() {
        let pl = Polyline::new(vec![
            V2::new(0.0, 0.0),
            V2::new(10.0, 0.0),
            V2::new(10.0, 10.0),
        ]);
        assert_eq!(pl.length(), 20.0);
        // heading east, south (+y) is to the right
        let p = pl.project(V2::new(4.0, 1.5));
        assert!((p.s - 4.0).abs() < 1e-9 && (p.lateral - 1.5).abs() < 1e-9);
        assert!((pl.point_at(15.0).y - 5.0).abs() < 1e-9);
    }

    #[test]
    fn boxes_overlap() {
        let a = Obb {
            c: V2::new(0.0, 0.0),
            yaw: 0.0,
            half: [2.0, 1.0],
        };
        let b = Obb {
            c: V2::new(3.9, 0.0),
            yaw: 0.0,
            half: [2.0, 1.0],
        };
        let c = Obb {
            c: V2::new(4.1, 0.0),
            yaw: 0.0,
            half: [2.0, 1.0],
        };
        assert!(a.overlaps(&b));
        assert!(!a.overlaps(&c));
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    }
}

//! A uniform-grid spatial index over the ground polygons, so that the camera
//! rasteriser can ask "which polygon colours the ground at (x, y)?" per pixel
//! in a few nanoseconds.
//!
//! Each grid cell lists the polygons whose bounding box overlaps it, topmost
//! first (higher `layer` first; within a layer, later polygons first, so a
//! later polygon paints over an earlier one). A polygon that covers a cell
//! entirely (the cell centre is inside and no edge passes through the cell)
//! ends the list: nothing beneath it can show there, and the lookup returns it
//! without a point-in-polygon test. Containment is even–odd (crossing
//! number), so both windings and concave simple polygons work.

use super::scene::{GroundPolygon, Rgb};

/// Default grid cell size, metres.
const DEFAULT_CELL_M: f32 = 1.0;
/// Upper bound on the number of cells; beyond it the cells grow.
const MAX_CELLS: f32 = 4.0e6;
/// Bit of a cell's `len` word that says "the last entry covers the cell".
const FULL_BIT: u32 = 1 << 31;

/// One polygon ready for containment tests.
#[derive(Debug, Clone)]
struct Prepared {
    points: Vec<[f32; 2]>,
    color: Rgb,
}

impl Prepared {
    /// Even–odd point-in-polygon test.
    #[inline]
    fn contains(&self, x: f32, y: f32) -> bool {
        let pts = &self.points;
        let mut inside = false;
        let mut j = pts.len() - 1;
        for i in 0..pts.len() {
            let [xi, yi] = pts[i];
            let [xj, yj] = pts[j];
            if (yi > y) != (yj > y) {
                let xc = xi + (y - yi) * (xj - xi) / (yj - yi);
                if x < xc {
                    inside = !inside;
                }
            }
            j = i;
        }
        inside
    }
}

/// The grid index over a scene's ground polygons (see the module doc).
///
/// Build it once per static ground with [`GroundIndex::new`] and reuse it
/// across frames ([`super::camera::Renderer`] caches it for you).
#[derive(Debug, Clone)]
pub struct GroundIndex {
    polys: Vec<Prepared>,
    origin: [f32; 2],
    cell_m: f32,
    inv_cell: f32,
    nx: usize,
    ny: usize,
    /// Per cell: start into `entries`, and length (| `FULL_BIT`).
    cells: Vec<(u32, u32)>,
    entries: Vec<u32>,
}

impl Default for GroundIndex {
    /// The index of an empty ground (every lookup misses).
    fn default() -> Self {
        Self::new(&[])
    }
}

impl GroundIndex {
    /// Builds the index. Polygons with fewer than 3 corners, a non-finite
    /// coordinate, or zero area are ignored (they cover nothing).
    pub fn new(ground: &[GroundPolygon]) -> Self {
        // Keep valid polygons with their layer and original order.
        let mut polys = Vec::new();
        let mut keys = Vec::new();
        let (mut min, mut max) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for (i, g) in ground.iter().enumerate() {
            if g.points.len() < 3 || g.points.iter().flatten().any(|v| !v.is_finite()) {
                continue;
            }
            let area2: f32 = (0..g.points.len())
                .map(|k| {
                    let a = g.points[k];
                    let b = g.points[(k + 1) % g.points.len()];
                    a[0] * b[1] - b[0] * a[1]
                })
                .sum();
            if area2.abs() < 1e-9 {
                continue;
            }
            for p in &g.points {
                for a in 0..2 {
                    min[a] = min[a].min(p[a]);
                    max[a] = max[a].max(p[a]);
                }
            }
            polys.push(Prepared {
                points: g.points.clone(),
                color: g.color,
            });
            keys.push((g.layer, i as u32));
        }
        if polys.is_empty() {
            return Self {
                polys,
                origin: [0.0; 2],
                cell_m: DEFAULT_CELL_M,
                inv_cell: 1.0 / DEFAULT_CELL_M,
                nx: 0,
                ny: 0,
                cells: Vec::new(),
                entries: Vec::new(),
            };
        }
        let span = [max[0] - min[0], max[1] - min[1]];
        let mut cell_m = DEFAULT_CELL_M;
        let area = (span[0] + cell_m) * (span[1] + cell_m);
        if area / (cell_m * cell_m) > MAX_CELLS {
            cell_m = (area / MAX_CELLS).sqrt();
        }
        let inv_cell = 1.0 / cell_m;
        let nx = ((span[0] * inv_cell).floor() as usize + 1).max(1);
        let ny = ((span[1] * inv_cell).floor() as usize + 1).max(1);

        // (sort key, polygon, covers-the-cell) for every (cell, polygon) pair.
        let mut pairs: Vec<(u64, u32, bool)> = Vec::new();
        let mut boundary: Vec<bool> = Vec::new();
        for (pi, p) in polys.iter().enumerate() {
            let (mut pmin, mut pmax) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
            for q in &p.points {
                for a in 0..2 {
                    pmin[a] = pmin[a].min(q[a]);
                    pmax[a] = pmax[a].max(q[a]);
                }
            }
            let cell_of = |v: f32, o: f32, n: usize| -> usize {
                (((v - o) * inv_cell).floor().max(0.0) as usize).min(n - 1)
            };
            let (c0, c1) = (cell_of(pmin[0], min[0], nx), cell_of(pmax[0], min[0], nx));
            let (r0, r1) = (cell_of(pmin[1], min[1], ny), cell_of(pmax[1], min[1], ny));
            let bw = c1 - c0 + 1;
            boundary.clear();
            boundary.resize(bw * (r1 - r0 + 1), false);
            // Mark every cell an edge passes through (conservatively).
            let n = p.points.len();
            for k in 0..n {
                let a = p.points[k];
                let b = p.points[(k + 1) % n];
                let (ylo, yhi) = (a[1].min(b[1]), a[1].max(b[1]));
                let ra = cell_of(ylo, min[1], ny);
                let rb = cell_of(yhi, min[1], ny);
                for r in ra..=rb {
                    let band_lo = min[1] + r as f32 * cell_m;
                    let band_hi = band_lo + cell_m;
                    let (xa, xb) = if (b[1] - a[1]).abs() < 1e-12 {
                        (a[0].min(b[0]), a[0].max(b[0]))
                    } else {
                        let ta = ((band_lo - a[1]) / (b[1] - a[1])).clamp(0.0, 1.0);
                        let tb = ((band_hi - a[1]) / (b[1] - a[1])).clamp(0.0, 1.0);
                        let x0 = a[0] + ta * (b[0] - a[0]);
                        let x1 = a[0] + tb * (b[0] - a[0]);
                        (x0.min(x1), x0.max(x1))
                    };
                    let ca = cell_of(xa - 1e-4, min[0], nx).max(c0);
                    let cb = cell_of(xb + 1e-4, min[0], nx).min(c1);
                    // Rows just outside the bbox band can appear from the
                    // epsilon; clamp them into it.
                    let rr = r.clamp(r0, r1);
                    for c in ca..=cb {
                        boundary[(rr - r0) * bw + (c - c0)] = true;
                    }
                }
            }
            let (layer, order) = keys[pi];
            let rank = ((255 - layer as u64) << 32) | (u32::MAX - order) as u64;
            for r in r0..=r1 {
                for c in c0..=c1 {
                    let cell = (r * nx + c) as u64;
                    let key = (cell << 40) | rank;
                    if boundary[(r - r0) * bw + (c - c0)] {
                        pairs.push((key, pi as u32, false));
                    } else {
                        let cx = min[0] + (c as f32 + 0.5) * cell_m;
                        let cy = min[1] + (r as f32 + 0.5) * cell_m;
                        if p.contains(cx, cy) {
                            pairs.push((key, pi as u32, true));
                        }
                    }
                }
            }
        }
        pairs.sort_unstable_by_key(|e| e.0);

        let mut cells = vec![(0u32, 0u32); nx * ny];
        let mut entries = Vec::with_capacity(pairs.len());
        let mut k = 0;
        while k < pairs.len() {
            let cell = (pairs[k].0 >> 40) as usize;
            let start = entries.len() as u32;
            let mut full = false;
            while k < pairs.len() && (pairs[k].0 >> 40) as usize == cell {
                if !full {
                    entries.push(pairs[k].1);
                    full = pairs[k].2;
                }
                k += 1;
            }
            let len = entries.len() as u32 - start;
            cells[cell] = (start, if full { len | FULL_BIT } else { len });
        }
        Self {
            polys,
            origin: min,
            cell_m,
            inv_cell,
            nx,
            ny,
            cells,
            entries,
        }
    }

    /// Grid cell size, metres.
    pub fn cell_size_m(&self) -> f32 {
        self.cell_m
    }

    /// Colour of the topmost polygon covering world point `(x, y)`, or
    /// `None` where no polygon does (the renderer paints its base ground).
    #[inline]
    pub fn lookup(&self, x: f32, y: f32) -> Option<Rgb> {
        let fx = (x - self.origin[0]) * self.inv_cell;
        let fy = (y - self.origin[1]) * self.inv_cell;
        // Written so that NaN fails too.
        if !(fx >= 0.0 && fy >= 0.0 && fx < self.nx as f32 && fy < self.ny as f32) {
            return None;
        }
        let (start, len) = self.cells[fy as usize * self.nx + fx as usize];
        let full = len & FULL_BIT != 0;
        let n = (len & !FULL_BIT) as usize;
        let list = &self.entries[start as usize..start as usize + n];
        for (k, &pi) in list.iter().enumerate() {
            let p = &self.polys[pi as usize];
            if (full && k + 1 == n) || p.contains(x, y) {
                return Some(p.color);
            }
        }
        None
    }
}

/// Brute-force reference for [`GroundIndex::lookup`]: the topmost polygon
/// containing the point, by the same ordering rule.
#[cfg(test)]
pub(crate) fn lookup_brute(ground: &[GroundPolygon], x: f32, y: f32) -> Option<Rgb> {
    let mut best: Option<(u8, usize)> = None;
    for (i, g) in ground.iter().enumerate() {
        if g.points.len() < 3 || g.points.iter().flatten().any(|v| !v.is_finite()) {
            continue;
        }
        let p = Prepared {
            points: g.points.clone(),
            color: g.color,
        };
        if p.contains(x, y) && best.is_none_or(|(l, _)| g.layer >= l) {
            best = Some((g.layer, i));
        }
    }
    best.map(|(_, i)| ground[i].color)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn rect(x0: f32, y0: f32, x1: f32, y1: f32, color: Rgb, layer: u8) -> GroundPolygon {
        GroundPolygon {
            points: vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]],
            color,
            layer,
        }
    }

    #[test]
    fn layers_order_and_concave() {
        let l_shape = GroundPolygon {
            // An L: the notch [2,10]x[2,10] is outside.
            points: vec![
                [0.0, 0.0],
                [10.0, 0.0],
                [10.0, 2.0],
                [2.0, 2.0],
                [2.0, 10.0],
                [0.0, 10.0],
            ],
            color: [1, 1, 1],
            layer: 1,
        };
        let ground = vec![
            rect(-5.0, -5.0, 20.0, 20.0, [9, 9, 9], 0),
            rect(5.0, 5.0, 6.0, 6.0, [7, 7, 7], 3),
            l_shape,
            rect(0.5, 0.5, 1.5, 1.5, [2, 2, 2], 1),
        ];
        let idx = GroundIndex::new(&ground);
        assert_eq!(idx.lookup(1.0, 5.0), Some([1, 1, 1]));
        assert_eq!(idx.lookup(5.0, 1.0), Some([1, 1, 1]));
        assert_eq!(idx.lookup(7.0, 8.0), Some([9, 9, 9]), "notch shows layer 0");
        assert_eq!(idx.lookup(5.5, 5.5), Some([7, 7, 7]));
        // Same layer: the later polygon wins.
        assert_eq!(idx.lookup(1.0, 1.0), Some([2, 2, 2]));
        assert_eq!(idx.lookup(-50.0, 0.0), None);
        assert_eq!(idx.lookup(f32::NAN, 0.0), None);
    }

    #[test]
    fn bad_polygons_are_ignored() {
        let ground = vec![
            GroundPolygon {
                points: vec![[0.0, 0.0], [1.0, 1.0]],
                color: [1, 0, 0],
                layer: 5,
            },
            GroundPolygon {
                points: vec![[0.0, 0.0], [f32::NAN, 1.0], [1.0, 0.0]],
                color: [2, 0, 0],
                layer: 5,
            },
            GroundPolygon {
                points: vec![[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]],
                color: [3, 0, 0],
                layer: 5,
            },
        ];
        let idx = GroundIndex::new(&ground);
        assert_eq!(idx.lookup(0.5, 0.2), None);
        assert_eq!(GroundIndex::new(&[]).lookup(0.0, 0.0), None);
    }

    #[test]
    fn matches_brute_force_on_bench_ground() {
        let scene = super::super::bench::bench_scene();
        let idx = GroundIndex::new(&scene.ground);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut hits = 0;
        for _ in 0..20_000 {
            let x = rng.gen_range(-90.0f32..90.0);
            let y = rng.gen_range(-90.0f32..90.0);
            let want = lookup_brute(&scene.ground, x, y);
            hits += want.is_some() as usize;
            assert_eq!(idx.lookup(x, y), want, "at ({x}, {y})");
        }
        assert!(hits > 2_000);
    }
}

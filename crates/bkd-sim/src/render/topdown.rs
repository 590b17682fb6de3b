//! A top-down PNG of a route for people (and for `bkd data show`-style
//! debugging): ground polygons, box footprints, the ego's driven path,
//! other agents' tracks, infraction markers and the route's start and goal.
//!
//! Image axes: x east to the right, y south downward (north is up), so
//! pixel `(col, row) = ((x − min_x)·px_per_m, (y − min_y)·px_per_m)`.
//!
//! ```no_run
//! use bkd_sim::render::topdown::{Marker, TopDownPlot};
//! let scene = bkd_sim::render::bench_scene();
//! let mut plot = TopDownPlot::new([-60.0, -60.0, 60.0, 60.0], 4.0)?;
//! plot.ground(&scene).footprints(&scene);
//! plot.path(&[[-50.0, 1.75], [0.0, 1.75], [1.75, -50.0]], [20, 90, 230], 3.0);
//! plot.marker([0.0, 1.75], Marker::Collision);
//! plot.save_png("/tmp/route.png")?;
//! # Ok::<(), bkd_sim::render::RenderError>(())
//! ```

use std::path::Path;

use image::{ImageFormat, RgbImage};

use super::error::RenderError;
use super::font::{GLYPH_H, GLYPH_W, glyph};
use super::scene::{LightColor, RenderScene, Rgb};
use super::shapes::lamp_lit_color;

/// The largest plot side, pixels.
pub const MAX_SIDE_PX: u32 = 16_384;
/// Background colour (off-road).
pub const BACKGROUND: Rgb = [222, 226, 214];
/// Ego path colour.
pub const EGO_PATH: Rgb = [20, 90, 230];
/// Track colour of other vehicles.
pub const TRACK_VEHICLE: Rgb = [230, 120, 20];
/// Track colour of walkers.
pub const TRACK_WALKER: Rgb = [170, 40, 170];
/// Track colour of anything else.
pub const TRACK_OTHER: Rgb = [110, 110, 110];

/// Track colour for a Bench2Drive `class` string (`ego_vehicle`, `vehicle`,
/// `walker`, anything else).
pub fn track_color(class: &str) -> Rgb {
    match class {
        "ego_vehicle" | "ego" => EGO_PATH,
        "vehicle" => TRACK_VEHICLE,
        "walker" | "pedestrian" => TRACK_WALKER,
        _ => TRACK_OTHER,
    }
}

/// A marker: a filled circle with a letter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    /// A collision: `C`, red.
    Collision,
    /// A red light run: `R`, dark red.
    RedLight,
    /// Driving off the road / outside the route lanes: `O`, purple.
    OffRoad,
    /// A stop sign run: `X`, orange.
    StopSign,
    /// The route's start: `S`, green.
    Start,
    /// The route's goal: `G`, blue.
    Goal,
    /// Any other letter and colour.
    Custom(char, Rgb),
}

impl Marker {
    /// The marker's letter and colour.
    pub fn style(self) -> (char, Rgb) {
        match self {
            Marker::Collision => ('C', [220, 30, 30]),
            Marker::RedLight => ('R', [150, 0, 0]),
            Marker::OffRoad => ('O', [130, 50, 200]),
            Marker::StopSign => ('X', [235, 130, 0]),
            Marker::Start => ('S', [30, 160, 60]),
            Marker::Goal => ('G', [30, 70, 200]),
            Marker::Custom(c, rgb) => (c, rgb),
        }
    }
}

/// A top-down plot being drawn (see the module doc).
#[derive(Debug, Clone)]
pub struct TopDownPlot {
    min: [f32; 2],
    px_per_m: f32,
    img: RgbImage,
}

impl TopDownPlot {
    /// A plot of the world rectangle `bounds = [min_x, min_y, max_x, max_y]`
    /// (metres) at `px_per_m` pixels per metre, filled with [`BACKGROUND`].
    /// Fails on non-finite or empty bounds, a non-positive scale, or a side
    /// over [`MAX_SIDE_PX`].
    pub fn new(bounds: [f32; 4], px_per_m: f32) -> Result<Self, RenderError> {
        let [x0, y0, x1, y1] = bounds;
        if bounds.iter().any(|v| !v.is_finite()) || x1 <= x0 || y1 <= y0 {
            return Err(RenderError::InvalidPlot {
                field: "bounds",
                reason: format!(
                    "must be finite [min_x, min_y, max_x, max_y] with min < max, got {bounds:?}"
                ),
            });
        }
        if !(px_per_m.is_finite() && px_per_m > 0.0) {
            return Err(RenderError::InvalidPlot {
                field: "px_per_m",
                reason: format!("must be positive, got {px_per_m}"),
            });
        }
        let w = ((x1 - x0) * px_per_m).ceil();
        let h = ((y1 - y0) * px_per_m).ceil();
        if w > MAX_SIDE_PX as f32 || h > MAX_SIDE_PX as f32 {
            return Err(RenderError::InvalidPlot {
                field: "px_per_m",
                reason: format!("gives a {w}×{h} image, over {MAX_SIDE_PX} pixels a side"),
            });
        }
        let img =
            RgbImage::from_pixel((w as u32).max(1), (h as u32).max(1), image::Rgb(BACKGROUND));
        Ok(Self {
            min: [x0, y0],
            px_per_m,
            img,
        })
    }

    /// The bounds that fit `points` with `margin_m` metres around them
    /// (`[-1, -1, 1, 1]` for no finite point).
    pub fn bounds_of(points: &[[f32; 2]], margin_m: f32) -> [f32; 4] {
        let mut b = [
            f32::INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
        ];
        for p in points
            .iter()
            .filter(|p| p[0].is_finite() && p[1].is_finite())
        {
            b = [
                b[0].min(p[0]),
                b[1].min(p[1]),
                b[2].max(p[0]),
                b[3].max(p[1]),
            ];
        }
        if !b[0].is_finite() {
            return [-1.0, -1.0, 1.0, 1.0];
        }
        let m = margin_m.max(0.0) + 1e-3;
        [b[0] - m, b[1] - m, b[2] + m, b[3] + m]
    }

    /// World point to (continuous) pixel coordinates.
    pub fn to_px(&self, xy: [f32; 2]) -> [f32; 2] {
        [
            (xy[0] - self.min[0]) * self.px_per_m,
            (xy[1] - self.min[1]) * self.px_per_m,
        ]
    }

    /// The image drawn so far.
    pub fn image(&self) -> &RgbImage {
        &self.img
    }

    /// The image, consuming the plot.
    pub fn into_image(self) -> RgbImage {
        self.img
    }

    /// Paints the scene's ground polygons, lowest layer first (within a
    /// layer, in order), like the camera does.
    pub fn ground(&mut self, scene: &RenderScene) -> &mut Self {
        let mut order: Vec<usize> = (0..scene.ground.len()).collect();
        order.sort_by_key(|&i| scene.ground[i].layer); // stable
        for i in order {
            let g = &scene.ground[i];
            let pts: Vec<[f32; 2]> = g.points.iter().map(|&p| self.to_px(p)).collect();
            self.fill_px(&pts, g.color);
        }
        self
    }

    /// Draws the footprints of the scene's boxes (filled, darker outline)
    /// and its traffic lights as dots of their colour.
    pub fn footprints(&mut self, scene: &RenderScene) -> &mut Self {
        for b in &scene.boxes {
            let (s, c) = b.yaw.sin_cos();
            let [hl, hw, _] = b.half_extent;
            let corners: Vec<[f32; 2]> = [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)]
                .iter()
                .map(|&(a, r)| {
                    self.to_px([
                        b.center[0] + a * hl * c - r * hw * s,
                        b.center[1] + a * hl * s + r * hw * c,
                    ])
                })
                .collect();
            self.fill_px(&corners, b.color);
            let dark = b.color.map(|v| v / 2);
            for k in 0..4 {
                self.segment_px(corners[k], corners[(k + 1) % 4], 1.0, dark);
            }
        }
        for l in &scene.lights {
            let c = match l.color {
                LightColor::Off => [60, 60, 60],
                other => lamp_lit_color(other),
            };
            let p = self.to_px(l.position);
            self.disc_px(p, 4.0, [0, 0, 0]);
            self.disc_px(p, 3.0, c);
        }
        self
    }

    /// Draws a polyline through world `points` of `width_px` pixels (at
    /// least 1), with round joins. Non-finite points break the line.
    pub fn path(&mut self, points: &[[f32; 2]], color: Rgb, width_px: f32) -> &mut Self {
        let w = if width_px.is_finite() {
            width_px.max(1.0)
        } else {
            1.0
        };
        let ok = |p: &[f32; 2]| p[0].is_finite() && p[1].is_finite();
        for pair in points.windows(2) {
            if ok(&pair[0]) && ok(&pair[1]) {
                let (a, b) = (self.to_px(pair[0]), self.to_px(pair[1]));
                self.segment_px(a, b, w, color);
            }
        }
        if w > 2.0 {
            for p in points.iter().filter(|p| ok(p)) {
                let q = self.to_px(*p);
                self.disc_px(q, 0.5 * w, color);
            }
        }
        self
    }

    /// Draws `marker` at world point `xy`: a disc of radius 9 px with a black
    /// rim and its letter in white.
    pub fn marker(&mut self, xy: [f32; 2], marker: Marker) -> &mut Self {
        let (letter, color) = marker.style();
        let p = self.to_px(xy);
        self.disc_px(p, 10.0, [0, 0, 0]);
        self.disc_px(p, 9.0, color);
        let s = 2;
        let org = [
            p[0] - (GLYPH_W * s) as f32 * 0.5,
            p[1] - (GLYPH_H * s) as f32 * 0.5,
        ];
        self.text_px(org, &letter.to_string(), [255, 255, 255], s);
        self
    }

    /// Writes `text` (5×7 font, scaled by `scale`) with its top-left corner
    /// at world point `xy`. Characters the font lacks show as blanks.
    pub fn label(&mut self, xy: [f32; 2], text: &str, color: Rgb, scale: u32) -> &mut Self {
        let p = self.to_px(xy);
        self.text_px(p, text, color, scale.max(1));
        self
    }

    /// Writes `lines` of text (5×7 font) on a white box in the image's
    /// top-left corner (`top`) or bottom-left corner, at `scale`, or at
    /// scale 1 where a line would not fit the image's width at `scale`.
    pub fn caption(&mut self, lines: &[&str], top: bool, scale: u32) -> &mut Self {
        let width = |s: u32| {
            lines.iter().map(|l| l.chars().count()).max().unwrap_or(0) as u32 * (GLYPH_W + 1) * s
        };
        let mut s = scale.max(1);
        if s > 1 && width(s) + 8 > self.img.width() {
            s = 1;
        }
        let line_h = (GLYPH_H + 3) * s;
        let (w, h) = (width(s) + 6, lines.len() as u32 * line_h + 4);
        let y0 = if top {
            2
        } else {
            self.img.height().saturating_sub(h + 2)
        };
        let (x0, y0f) = (2.0, y0 as f32);
        let (x1, y1) = (x0 + w as f32, y0f + h as f32);
        self.fill_px(&[[x0, y0f], [x1, y0f], [x1, y1], [x0, y1]], [255, 255, 255]);
        for (k, line) in lines.iter().enumerate() {
            let org = [x0 + 3.0, y0f + 3.0 + (k as u32 * line_h) as f32];
            self.text_px(org, line, [0, 0, 0], s);
        }
        self
    }

    /// Saves the plot as a PNG.
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<(), RenderError> {
        let path = path.as_ref();
        self.img
            .save_with_format(path, ImageFormat::Png)
            .map_err(|source| RenderError::Write {
                path: path.to_path_buf(),
                source,
            })
    }

    // ----- pixel-space primitives -----------------------------------------

    #[inline]
    fn set(&mut self, i: i64, j: i64, c: Rgb) {
        if i >= 0 && j >= 0 && (i as u32) < self.img.width() && (j as u32) < self.img.height() {
            self.img.put_pixel(i as u32, j as u32, image::Rgb(c));
        }
    }

    /// Even–odd scanline fill of a polygon in pixel coordinates (pixel
    /// centres at `i + 0.5`).
    fn fill_px(&mut self, pts: &[[f32; 2]], c: Rgb) {
        if pts.len() < 3 || pts.iter().flatten().any(|v| !v.is_finite()) {
            return;
        }
        let (w, h) = (self.img.width() as f32, self.img.height() as f32);
        let ymin = pts
            .iter()
            .map(|p| p[1])
            .fold(f32::INFINITY, f32::min)
            .max(0.0);
        let ymax = pts
            .iter()
            .map(|p| p[1])
            .fold(f32::NEG_INFINITY, f32::max)
            .min(h);
        if ymin >= ymax {
            return;
        }
        let mut xs: Vec<f32> = Vec::new();
        for j in ((ymin - 0.5).ceil().max(0.0) as i64)..((ymax - 0.5).ceil() as i64) {
            let vc = j as f32 + 0.5;
            xs.clear();
            for k in 0..pts.len() {
                let a = pts[k];
                let b = pts[(k + 1) % pts.len()];
                if (a[1] <= vc) != (b[1] <= vc) {
                    xs.push(a[0] + (vc - a[1]) * (b[0] - a[0]) / (b[1] - a[1]));
                }
            }
            xs.sort_by(f32::total_cmp);
            for span in xs.chunks_exact(2) {
                let i0 = (span[0] - 0.5).ceil().max(0.0) as i64;
                let i1 = (span[1] - 0.5).ceil().min(w) as i64;
                for i in i0..i1 {
                    self.set(i, j, c);
                }
            }
        }
    }

    /// A thick segment as a filled rectangle (a 1-px line when short).
    fn segment_px(&mut self, a: [f32; 2], b: [f32; 2], width: f32, c: Rgb) {
        let d = [b[0] - a[0], b[1] - a[1]];
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
        if len < 1e-6 {
            self.disc_px(a, 0.5 * width.max(1.0), c);
            return;
        }
        let hw = 0.5 * width.max(1.0);
        let n = [-d[1] / len * hw, d[0] / len * hw];
        // Rectangles thinner than a pixel can miss every pixel centre; step
        // along the segment instead.
        if width <= 1.5 {
            let steps = len.ceil() as i64;
            for s in 0..=steps {
                let t = s as f32 / steps.max(1) as f32;
                self.set(
                    (a[0] + t * d[0]).floor() as i64,
                    (a[1] + t * d[1]).floor() as i64,
                    c,
                );
            }
            return;
        }
        let quad = [
            [a[0] + n[0], a[1] + n[1]],
            [b[0] + n[0], b[1] + n[1]],
            [b[0] - n[0], b[1] - n[1]],
            [a[0] - n[0], a[1] - n[1]],
        ];
        self.fill_px(&quad, c);
    }

    fn disc_px(&mut self, p: [f32; 2], r: f32, c: Rgb) {
        if !(p[0].is_finite() && p[1].is_finite() && r.is_finite()) {
            return;
        }
        let r = r.max(0.5);
        let (j0, j1) = ((p[1] - r).floor() as i64, (p[1] + r).ceil() as i64);
        let (i0, i1) = ((p[0] - r).floor() as i64, (p[0] + r).ceil() as i64);
        for j in j0..=j1 {
            for i in i0..=i1 {
                let dx = i as f32 + 0.5 - p[0];
                let dy = j as f32 + 0.5 - p[1];
                if dx * dx + dy * dy <= r * r {
                    self.set(i, j, c);
                }
            }
        }
    }

    fn text_px(&mut self, org: [f32; 2], text: &str, c: Rgb, scale: u32) {
        if !(org[0].is_finite() && org[1].is_finite()) {
            return;
        }
        let (ox, oy) = (org[0].round() as i64, org[1].round() as i64);
        let s = scale as i64;
        for (n, ch) in text.chars().enumerate() {
            let Some(rows) = glyph(ch) else { continue };
            let gx = ox + n as i64 * (GLYPH_W as i64 + 1) * s;
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..GLYPH_W as i64 {
                    if bits >> (GLYPH_W as i64 - 1 - col) & 1 == 1 {
                        for dy in 0..s {
                            for dx in 0..s {
                                self.set(gx + col * s + dx, oy + r as i64 * s + dy, c);
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::bench::{ASPHALT, bench_scene};
    use super::*;

    #[test]
    fn rejects_bad_parameters() {
        assert!(TopDownPlot::new([0.0, 0.0, 0.0, 1.0], 1.0).is_err());
        assert!(TopDownPlot::new([0.0, 0.0, 1.0, f32::NAN], 1.0).is_err());
        assert!(TopDownPlot::new([0.0, 0.0, 10.0, 10.0], -1.0).is_err());
        let e = TopDownPlot::new([0.0, 0.0, 1e6, 1.0], 10.0).unwrap_err();
        assert!(e.to_string().contains("px_per_m"), "{e}");
    }

    #[test]
    fn draws_ground_path_and_markers_where_they_belong() {
        let scene = bench_scene();
        let mut p = TopDownPlot::new([-50.0, -50.0, 50.0, 50.0], 2.0).unwrap();
        assert_eq!(p.image().dimensions(), (200, 200));
        p.ground(&scene);
        // On the road, 30 m east of the centre, 5 m north: asphalt or paint.
        let at = |p: &TopDownPlot, xy: [f32; 2]| {
            let q = p.to_px(xy);
            p.image().get_pixel(q[0] as u32, q[1] as u32).0
        };
        assert_eq!(at(&p, [30.0, -5.0]), ASPHALT);
        assert_eq!(at(&p, [30.0, -30.0]), BACKGROUND);
        // North is up: a point north of the centre lies in the upper half.
        assert!(p.to_px([0.0, -10.0])[1] < 100.0);
        p.path(&[[-45.0, 30.0], [-15.0, 30.0]], EGO_PATH, 3.0);
        assert_eq!(at(&p, [-30.0, 30.0]), EGO_PATH);
        assert_eq!(at(&p, [-30.0, 33.0]), BACKGROUND);
        p.marker([-20.0, -30.0], Marker::Collision);
        assert_eq!(at(&p, [-20.0 + 4.0, -30.0]), Marker::Collision.style().1);
        let img = p.image();
        let white = img.pixels().filter(|c| c.0 == [255, 255, 255]).count();
        assert!(white > 10, "the letter is drawn");
    }

    #[test]
    fn captions_fit_the_width_and_sit_in_their_corner() {
        let mut p = TopDownPlot::new([-50.0, -50.0, 50.0, 50.0], 2.0).unwrap();
        // 29 characters are 348 px at scale 2, wider than the 200-px image:
        // drawn at scale 1 (174 px), on a box 180 px wide from x = 2
        p.caption(&["ParkingCrossingPedestrian 11a", "RC 1"], true, 2);
        p.caption(&["legend"], false, 1);
        let img = p.image();
        let inked = |x: u32, y: u32| img.get_pixel(x, y).0 != BACKGROUND;
        assert!(
            inked(150, 4) && inked(181, 20),
            "the top box spans the text"
        );
        assert!(!inked(190, 4), "and ends where the text does");
        let dark = (0..200)
            .flat_map(|x| (0..30).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 == [0, 0, 0])
            .count();
        assert!(dark > 50, "the text is drawn: {dark}");
        assert!(
            inked(5, 196) && !inked(5, 150),
            "the legend sits at the bottom"
        );
    }

    #[test]
    fn saves_a_png_that_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("route.png");
        let mut p =
            TopDownPlot::new(TopDownPlot::bounds_of(&[[0.0, 0.0], [10.0, 5.0]], 2.0), 4.0).unwrap();
        p.footprints(&bench_scene())
            .label([0.0, 0.0], "RC 97%", [0, 0, 0], 1);
        p.save_png(&path).unwrap();
        let back = image::open(&path).unwrap().to_rgb8();
        assert_eq!(back.dimensions(), p.image().dimensions());
        assert_eq!(back.as_raw(), p.image().as_raw());
        let bad = p
            .save_png(dir.path().join("no/such/dir/x.png"))
            .unwrap_err();
        assert!(bad.to_string().contains("x.png"), "{bad}");
    }
}

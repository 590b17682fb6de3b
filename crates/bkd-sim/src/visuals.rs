//! Visual variety (`docs/sim.md`, "Visual variety"): what a planner has to
//! generalise over, drawn per scenario instance and a pure function of its
//! seed. Time of day and weather follow the instance's weather id, read as
//! CARLA's 14 classic presets ([`WEATHER_PRESETS`]: sky, light level and
//! colour, sun direction, haze, wet-road tint), so that the id the
//! annotation writes means what the cameras show; vehicles and walkers get
//! sizes and colours of their own (the same sizes in the physics, the
//! contacts, the annotation boxes and the images: the actors' extents *are*
//! the drawn ones); lane markings wear; roadside buildings are drawn anew.
//!
//! [`VisualsMode::Plain`] keeps the one look of commit c19fdf7 byte for
//! byte (`tests/plain_bytes.rs`); [`VisualsMode::Varied`] is the default of
//! new configs. Everything is drawn when the scenario is built (ground
//! colours, buildings, the style) or per actor id from a hash (an actor a
//! traffic source adds later gets its look the same way), so a frame costs
//! what it cost before: one colour multiply per box face more.

use crate::geom::{Obb, V2};
use crate::map::{JUNCTION_HALF, Map, ROAD_HALF, SIDEWALK, StaticBox};
use crate::render::camera::RenderStyle;
use crate::render::scene::{GroundPolygon, Rgb};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Whether instances differ in look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VisualsMode {
    /// One look for every instance: the world of commit c19fdf7, byte for
    /// byte (the weather id is annotation only there).
    Plain,
    /// Weather and time of day from the weather id, actor sizes and colours,
    /// marking wear and buildings drawn per instance (the default).
    #[default]
    Varied,
}

impl VisualsMode {
    /// `plain` or `varied`, as configs and flags spell it.
    pub fn name(self) -> &'static str {
        match self {
            VisualsMode::Plain => "plain",
            VisualsMode::Varied => "varied",
        }
    }
    /// Parses [`VisualsMode::name`].
    pub fn from_name(s: &str) -> Option<Self> {
        [VisualsMode::Plain, VisualsMode::Varied]
            .into_iter()
            .find(|m| m.name() == s)
    }
    /// [`VisualsMode::Plain`], for serde's `default` where a missing look
    /// means plain (records and configs written before the look existed;
    /// the type's own `Default` is the varied look).
    pub fn plain() -> Self {
        VisualsMode::Plain
    }
    /// True for [`VisualsMode::Plain`] (serde's `skip_serializing_if`).
    pub fn is_plain(&self) -> bool {
        *self == VisualsMode::Plain
    }
}

/// One of CARLA's weather presets (`carla.WeatherParameters`), the values
/// of CARLA 0.9.15's `WeatherParameters.cpp` for the fields written to the
/// annotation (the sun's azimuth, −1 there, is drawn per instance here).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeatherPreset {
    /// CARLA's name, e.g. `ClearNoon`.
    pub name: &'static str,
    /// Cloud cover, 0–100.
    pub cloudiness: f64,
    /// Rain, 0–100.
    pub precipitation: f64,
    /// Puddles on the road, 0–100.
    pub precipitation_deposits: f64,
    /// Wind, 0–100.
    pub wind_intensity: f64,
    /// Sun above the horizon, degrees (45 noon, 15 sunset).
    pub sun_altitude_angle: f64,
    /// Fog density, 0–100.
    pub fog_density: f64,
}

const fn preset(
    name: &'static str,
    cloudiness: f64,
    precipitation: f64,
    precipitation_deposits: f64,
    wind_intensity: f64,
    sun_altitude_angle: f64,
    fog_density: f64,
) -> WeatherPreset {
    WeatherPreset {
        name,
        cloudiness,
        precipitation,
        precipitation_deposits,
        wind_intensity,
        sun_altitude_angle,
        fog_density,
    }
}

/// CARLA's 14 classic presets in weather-id order (id `k` is entry `k`, as
/// the `Weather{k}` of a clip's folder name); no night among them.
pub const WEATHER_PRESETS: [WeatherPreset; 14] = [
    preset("ClearNoon", 5.0, 0.0, 0.0, 10.0, 45.0, 2.0),
    preset("CloudyNoon", 60.0, 0.0, 0.0, 10.0, 45.0, 3.0),
    preset("WetNoon", 5.0, 0.0, 50.0, 10.0, 45.0, 3.0),
    preset("WetCloudyNoon", 60.0, 0.0, 50.0, 10.0, 45.0, 3.0),
    preset("MidRainyNoon", 60.0, 60.0, 60.0, 60.0, 45.0, 3.0),
    preset("HardRainNoon", 100.0, 100.0, 90.0, 100.0, 45.0, 7.0),
    preset("SoftRainNoon", 20.0, 30.0, 50.0, 30.0, 45.0, 3.0),
    preset("ClearSunset", 5.0, 0.0, 0.0, 10.0, 15.0, 2.0),
    preset("CloudySunset", 60.0, 0.0, 0.0, 10.0, 15.0, 3.0),
    preset("WetSunset", 5.0, 0.0, 50.0, 10.0, 15.0, 2.0),
    preset("WetCloudySunset", 60.0, 0.0, 50.0, 10.0, 15.0, 2.0),
    preset("MidRainSunset", 60.0, 60.0, 60.0, 60.0, 15.0, 3.0),
    preset("HardRainSunset", 100.0, 100.0, 90.0, 100.0, 15.0, 7.0),
    preset("SoftRainSunset", 20.0, 30.0, 50.0, 30.0, 15.0, 2.0),
];

impl WeatherPreset {
    /// The preset of weather id `id` (ids wrap at 14).
    pub fn of(id: u32) -> &'static WeatherPreset {
        &WEATHER_PRESETS[id as usize % WEATHER_PRESETS.len()]
    }
    /// True for the low-sun presets.
    pub fn is_sunset(&self) -> bool {
        self.sun_altitude_angle < 30.0
    }
    /// How wet the road is, 0–1 (puddles or rain, whichever is more).
    pub fn wetness(&self) -> f64 {
        self.precipitation_deposits.max(self.precipitation) / 100.0
    }
}

/// A walker's size and clothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WalkerLook {
    /// Half depth, half width, half height, metres (footprint and box).
    pub half: [f64; 3],
    /// Clothing colour.
    pub color: Rgb,
}

/// The look of one scenario instance ([`crate::world::World::visuals`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Visuals {
    /// Plain or varied.
    pub mode: VisualsMode,
    /// The weather id it shows (the annotation's).
    pub weather: u32,
    /// The sun's azimuth, degrees from +x toward +y (drawn per instance).
    pub sun_azimuth_deg: f64,
    /// What the rasteriser draws with (sky, sun, light, haze).
    pub style: RenderStyle,
    /// Share of lane dashes worn away, 0–1.
    pub dash_wear: f64,
    /// Opacity of the markings that are left, 0–1.
    pub marking_alpha: f64,
    /// Seed of the per-actor looks.
    seed: u64,
}

impl Default for Visuals {
    fn default() -> Self {
        Self::plain()
    }
}

/// SplitMix64: a well-mixed 64-bit hash step.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from a hash.
fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Vehicle body types: half (length, width, height), metres. The sedan is
/// the plain world's one car; none is longer or wider than the ego
/// (2.45 × 1.05), so every scripted gap and passing manoeuvre still fits.
pub const VEHICLE_SIZES: [[f64; 3]; 5] = [
    [2.0, 0.9, 0.72],   // compact
    [2.15, 0.93, 0.76], // hatchback
    [2.3, 1.0, 0.75],   // sedan
    [2.35, 1.02, 0.88], // SUV
    [2.35, 1.0, 1.0],   // van
];

/// Car paints (white, black, silvers, greys, red, blues, green, yellow,
/// beige, orange, maroon).
pub const CAR_PAINTS: [Rgb; 14] = [
    [225, 225, 222],
    [28, 28, 30],
    [168, 170, 172],
    [110, 112, 116],
    [180, 30, 30],
    [30, 60, 160],
    [24, 36, 80],
    [60, 130, 80],
    [200, 160, 40],
    [200, 186, 150],
    [210, 110, 30],
    [100, 26, 34],
    [70, 110, 150],
    [200, 200, 200],
];

/// Clothing colours of walkers.
pub const CLOTHES: [Rgb; 10] = [
    [200, 120, 90],
    [40, 44, 60],
    [150, 30, 40],
    [60, 90, 150],
    [220, 210, 190],
    [50, 110, 70],
    [90, 70, 55],
    [230, 180, 40],
    [25, 25, 28],
    [160, 160, 170],
];

/// Facade colours of buildings.
const FACADES: [Rgb; 8] = [
    [178, 160, 140],
    [150, 90, 70],
    [200, 196, 186],
    [120, 124, 130],
    [170, 150, 110],
    [96, 84, 78],
    [210, 200, 170],
    [140, 150, 160],
];

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * t)
}

fn rgb(c: [f32; 3]) -> Rgb {
    c.map(|v| v.round().clamp(0.0, 255.0) as u8)
}

fn f3(c: Rgb) -> [f32; 3] {
    c.map(|v| v as f32)
}

impl Visuals {
    /// The plain look: [`RenderStyle::default`], nothing drawn per actor.
    pub fn plain() -> Self {
        Visuals {
            mode: VisualsMode::Plain,
            weather: 0,
            sun_azimuth_deg: 0.0,
            style: RenderStyle::default(),
            dash_wear: 0.0,
            marking_alpha: 1.0,
            seed: 0,
        }
    }

    /// The look of the instance with seed `seed` of the type at index
    /// `kind_index` and weather id `weather`, in `mode` (plain: [`Visuals::plain`]).
    /// Its own random stream: the scenario's draws are not touched.
    pub fn draw(mode: VisualsMode, kind_index: u64, seed: u64, weather: u32) -> Self {
        if mode.is_plain() {
            return Self::plain();
        }
        let vseed = mix(mix(seed ^ 0x5649_5355_414C_5321) ^ kind_index.wrapping_mul(0x2545_F491));
        let mut rng = ChaCha8Rng::seed_from_u64(vseed);
        let p = WeatherPreset::of(weather);
        let azimuth = rng.gen_range(0.0..360.0f64);
        let exposure = rng.gen_range(0.93..1.05f32);
        let dash_wear = rng.gen_range(0.0..0.45);
        let marking_alpha = rng.gen_range(0.45..1.0);
        Visuals {
            mode,
            weather,
            sun_azimuth_deg: azimuth,
            style: style_of(p, azimuth, exposure),
            dash_wear,
            marking_alpha,
            seed: vseed,
        }
    }

    /// True for [`VisualsMode::Varied`].
    pub fn varied(&self) -> bool {
        !self.mode.is_plain()
    }

    fn hash(&self, id: u32, salt: u64) -> u64 {
        mix(self.seed ^ mix(((id as u64) << 8) | salt))
    }

    /// A vehicle's half sizes and paint (None in the plain look), from its
    /// actor id.
    pub fn vehicle_look(&self, id: u32) -> Option<([f64; 3], Rgb)> {
        if !self.varied() {
            return None;
        }
        let h = self.hash(id, 1);
        let size = VEHICLE_SIZES[(h % VEHICLE_SIZES.len() as u64) as usize];
        let paint = CAR_PAINTS[((h >> 16) % CAR_PAINTS.len() as u64) as usize];
        // a little per-car shade so that two cars of one paint differ
        let shade = 0.9 + 0.2 * unit(self.hash(id, 2)) as f32;
        Some((size, rgb(f3(paint).map(|c| c * shade))))
    }

    /// A walker's size and clothing (None in the plain look), from its
    /// actor id: 1.5–1.9 m tall, 0.44–0.64 m wide, 0.4–0.56 m deep.
    pub fn walker_look(&self, id: u32) -> Option<WalkerLook> {
        if !self.varied() {
            return None;
        }
        let u = |salt| unit(self.hash(id, salt));
        Some(WalkerLook {
            half: [0.2 + 0.08 * u(3), 0.22 + 0.1 * u(4), 0.75 + 0.2 * u(5)],
            color: CLOTHES[(self.hash(id, 6) % CLOTHES.len() as u64) as usize],
        })
    }

    /// Recolours the map's ground for this look: markings worn (a share of
    /// the lane dashes gone, the rest faded toward the asphalt), the road
    /// and sidewalks darkened and tinted by the wet, then everything lit by
    /// the preset's light. A no-op in the plain look.
    pub fn restyle_ground(&self, ground: &mut Vec<GroundPolygon>) {
        if !self.varied() {
            return;
        }
        let p = WeatherPreset::of(self.weather);
        let wet = p.wetness() as f32;
        let sky = f3(self.style.sky_horizon);
        let light = self.style.light;
        let asphalt = f3(crate::map::ASPHALT);
        let wet_asphalt = |c: [f32; 3]| {
            // darker, with a sheen of the sky it reflects
            let dark = c.map(|v| v * (1.0 - 0.4 * wet));
            lerp3(dark, sky, 0.12 * wet)
        };
        let mut k = 0u32;
        ground.retain(|g| {
            k += 1;
            !(is_lane_dash(g) && unit(self.hash(k, 7)) < self.dash_wear)
        });
        for g in ground.iter_mut() {
            let mut c = f3(g.color);
            match g.layer {
                1 => c = c.map(|v| v * (1.0 - 0.25 * wet)),
                2 => c = wet_asphalt(c),
                3 => c = wet_asphalt(lerp3(asphalt, c, self.marking_alpha as f32)),
                _ => {}
            }
            g.color = rgb([0, 1, 2].map(|i| c[i] * light[i]));
        }
    }

    /// The roadside buildings of this look: rows of boxes beyond the
    /// sidewalks of every road, 2–6 m back from the sidewalk's edge (never
    /// on the road or the sidewalk), 6–20 m long, 5–24 m tall, in facade
    /// colours, with gaps; `None` in the plain look (the map keeps its own).
    pub fn buildings(&self, map: &Map) -> Option<Vec<StaticBox>> {
        if !self.varied() {
            return None;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(mix(self.seed ^ 0xB111_D146));
        let mut out = vec![];
        for r in &map.roads {
            let (pa, pb) = (map.nodes[r.a].pos, map.nodes[r.b].pos);
            let len = pa.dist(pb);
            let trim = |n: usize| {
                if map.nodes[n].is_junction() {
                    JUNCTION_HALF + 10.0
                } else {
                    0.0
                }
            };
            for side in [-1.0, 1.0] {
                let back = rng.gen_range(2.0..6.0);
                let mut s = trim(r.a) + rng.gen_range(0.0..6.0);
                let end = len - trim(r.b);
                while s < end {
                    let l = rng.gen_range(6.0..20.0f64).min(end - s);
                    let depth = rng.gen_range(6.0..14.0);
                    let height = rng.gen_range(5.0..24.0);
                    let facade = FACADES[rng.gen_range(0..FACADES.len())];
                    let shade = rng.gen_range(0.85..1.1f32);
                    if l > 3.0 && rng.gen_bool(0.85) {
                        let off = ROAD_HALF + SIDEWALK + back + depth / 2.0;
                        let c: V2 = pa + r.dir * (s + l / 2.0) + r.dir.right() * (side * off);
                        let light = self.style.light;
                        out.push(StaticBox {
                            obb: Obb {
                                c,
                                yaw: r.dir.yaw(),
                                half: [l / 2.0, depth / 2.0],
                            },
                            height,
                            color: rgb([0, 1, 2].map(|i| facade[i] as f32 * shade * light[i])),
                        });
                    }
                    s += l + rng.gen_range(1.0..8.0);
                }
            }
        }
        Some(out)
    }
}

impl crate::world::World {
    /// Gives the world the look `v` after its scenario has built it: the
    /// ground recoloured, the buildings drawn anew (the light poles kept),
    /// and every vehicle, plain parked car ([`crate::world::PARKED_GREY`];
    /// the scripted police and crashed cars keep theirs) and walker its own
    /// size and colour by actor id; actors added later get theirs as they
    /// are added. Sizes change in the actors themselves, so physics,
    /// contacts, annotation and images agree. With a plain `v` nothing
    /// changes but the field.
    pub fn apply_visuals(&mut self, v: Visuals) {
        if v.varied() {
            v.restyle_ground(&mut self.map.ground);
            if let Some(b) = v.buildings(&self.map) {
                self.map.statics.truncate(self.map.lights.len());
                self.map.statics.extend(b);
            }
            for veh in &mut self.vehicles {
                if let Some((half, color)) = v.vehicle_look(veh.id) {
                    (veh.half, veh.color) = (half, color);
                }
            }
            for p in &mut self.parked {
                if p.color == crate::world::PARKED_GREY
                    && let Some((half, color)) = v.vehicle_look(p.id)
                {
                    (p.obb.half, p.half_z, p.color) = ([half[0], half[1]], half[2], color);
                }
            }
            for w in &mut self.walkers {
                w.look = v.walker_look(w.id);
            }
        }
        self.visuals = v;
    }
}

/// A lane dash of [`Map`]'s ground: a white marking (layer 3) under 1 m²
/// (dashes are 3 × 0.14 m; crosswalk stripes and stop lines are larger,
/// centre lines longer), the markings that wear away.
pub fn is_lane_dash(g: &GroundPolygon) -> bool {
    if g.layer != 3 || g.color != crate::map::WHITE {
        return false;
    }
    let n = g.points.len();
    let twice: f32 = (0..n)
        .map(|i| {
            let (a, b) = (g.points[i], g.points[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    twice.abs() * 0.5 < 1.0
}

/// The rasteriser's style for a preset: clear noon is the plain sky; clouds
/// grey the sky and soften the sun (more ambient light, less light in all);
/// rain darkens and closes in the haze; the sunset's low sun is warm and
/// dim, its horizon orange.
fn style_of(p: &WeatherPreset, azimuth_deg: f64, exposure: f32) -> RenderStyle {
    let plain = RenderStyle::default();
    let cloud = (p.cloudiness / 100.0) as f32;
    let rain = (p.precipitation / 100.0) as f32;
    let (mut zenith, mut horizon, mut light, mut ambient) = if p.is_sunset() {
        (
            [58.0, 78.0, 140.0],
            [236.0, 160.0, 104.0],
            [0.96, 0.78, 0.6],
            0.45,
        )
    } else {
        (
            f3(plain.sky_zenith),
            f3(plain.sky_horizon),
            [1.0, 1.0, 1.0],
            plain.ambient,
        )
    };
    // overcast: grey sky, a softer, dimmer light
    let grey_z = [140.0, 146.0, 156.0].map(|v: f32| v * if p.is_sunset() { 0.7 } else { 1.0 });
    let grey_h = [190.0, 192.0, 196.0].map(|v: f32| v * if p.is_sunset() { 0.8 } else { 1.0 });
    // (CARLA's CloudyNoon, cloudiness 60, is an overcast sky: the zenith is
    // nearly grey from about 60 % cloud on)
    zenith = lerp3(zenith, grey_z, (cloud * 1.6).min(1.0) * 0.9);
    horizon = lerp3(horizon, grey_h, cloud * 0.7);
    ambient += (0.85 - ambient) * cloud * 0.6;
    let dim = (1.0 - 0.2 * cloud) * (1.0 - 0.3 * rain) * exposure;
    light = light.map(|v| v * dim);
    // rain: a darker, bluish sky
    zenith = lerp3(zenith, [96.0, 102.0, 114.0], rain * 0.6);
    horizon = lerp3(horizon, [150.0, 156.0, 166.0], rain * 0.6);
    let alt = p.sun_altitude_angle.to_radians();
    let az = azimuth_deg.to_radians();
    let sun = [alt.cos() * az.cos(), alt.cos() * az.sin(), alt.sin()].map(|v| v as f32);
    let base = f3(plain.base_ground).map(|v| v * (1.0 - 0.2 * rain));
    RenderStyle {
        sky_horizon: rgb(horizon),
        sky_zenith: rgb(zenith),
        base_ground: rgb([0, 1, 2].map(|i| base[i] * light[i])),
        sun_dir: sun,
        ambient,
        fog_distance_m: plain.fog_distance_m / (1.0 + 2.0 * rain + 0.1 * p.fog_density as f32),
        light,
        ..plain
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_show_what_they_say() {
        let style = |id| Visuals::draw(VisualsMode::Varied, 0, 9, id).style;
        let lum = |c: [f32; 3]| c[0] + c[1] + c[2];
        let clear = style(0);
        let sunset = style(7);
        let rain = style(5);
        let cloudy = style(1);
        // sunset: warm, low light; a low sun
        assert!(
            sunset.light[0] > sunset.light[2] + 0.2,
            "{:?}",
            sunset.light
        );
        assert!(lum(sunset.light) < lum(clear.light));
        assert!(sunset.sun_dir[2] < 0.3 && clear.sun_dir[2] > 0.6);
        assert!(sunset.sky_horizon[0] > sunset.sky_horizon[2] + 60);
        // cloudy: a grey sky (zenith no longer clearly blue)
        let z = cloudy.sky_zenith.map(|v| v as i32);
        assert!(z[2] - z[0] < 40, "{z:?}");
        // hard rain: darker, hazier
        assert!(lum(rain.light) < lum(cloudy.light));
        assert!(rain.fog_distance_m < clear.fog_distance_m / 2.0);
        assert_eq!(WeatherPreset::of(5).name, "HardRainNoon");
        assert_eq!(WeatherPreset::of(13).name, "SoftRainSunset");
    }

    #[test]
    fn plain_draws_nothing_and_varied_is_deterministic() {
        let p = Visuals::draw(VisualsMode::Plain, 3, 5, 7);
        assert_eq!(p, Visuals::plain());
        assert!(p.vehicle_look(101).is_none() && p.walker_look(101).is_none());
        let a = Visuals::draw(VisualsMode::Varied, 3, 5, 7);
        assert_eq!(a, Visuals::draw(VisualsMode::Varied, 3, 5, 7));
        assert_ne!(a, Visuals::draw(VisualsMode::Varied, 3, 6, 7));
        let looks: Vec<_> = (100..140).filter_map(|id| a.vehicle_look(id)).collect();
        assert!(looks.iter().any(|l| l.0 != looks[0].0), "sizes vary");
        assert!(looks.iter().any(|l| l.1 != looks[0].1), "paints vary");
        for id in 100..200 {
            let w = a.walker_look(id).unwrap();
            assert!((0.75..=0.95).contains(&w.half[2]) && w.half[1] <= 0.32);
            let (h, _) = a.vehicle_look(id).unwrap();
            assert!(h[0] <= 2.35 && h[1] <= 1.05);
        }
    }

    #[test]
    fn buildings_stay_off_the_road_and_sidewalks() {
        let map = Map::build(crate::map::Layout::Cross, &[]);
        let v = Visuals::draw(VisualsMode::Varied, 0, 1, 0);
        let b = v.buildings(&map).unwrap();
        assert!(b.len() > 20, "{}", b.len());
        for s in &b {
            for c in s.obb.corners() {
                assert!(!map.on_road(c), "building corner {c:?} on the road");
                for r in &map.roads {
                    let (pa, pb) = (map.nodes[r.a].pos, map.nodes[r.b].pos);
                    let t = (c - pa).dot(r.dir);
                    if t > 0.0 && t < pa.dist(pb) {
                        let lat = (c - pa).dot(r.dir.right()).abs();
                        assert!(lat > ROAD_HALF + SIDEWALK + 1.9, "{lat}");
                    }
                }
            }
        }
        assert_ne!(
            b.iter().map(|s| s.height).sum::<f64>(),
            Visuals::draw(VisualsMode::Varied, 0, 2, 0)
                .buildings(&map)
                .unwrap()
                .iter()
                .map(|s| s.height)
                .sum::<f64>()
        );
    }
}

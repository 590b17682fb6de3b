//! Per-frame annotations, `anno/NNNNN.json.gz` (docs/data.md, "Bench2Drive
//! conventions"): reading (gzip, Python-style `NaN`/`Infinity` tokens) and
//! typed structs. Unknown keys are ignored; a field of the wrong type is an
//! error naming its path (`bounding_boxes[3].speed`); `theta` NaN/null → 0
//! and `speed` null → 0 as the reference does; value ranges are checked by
//! [`validate_frame`].

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use bkd_buckets::facts::{JunctionState, LightState};
use serde::{Deserialize, Deserializer};

use crate::error::{Error, Result, SkipReason};

/// One bounding box of `bounding_boxes` (any class). Fields absent for a
/// class are `None`/empty.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct BoundingBox {
    /// `ego_vehicle`, `vehicle`, `walker`, `traffic_light`, `traffic_sign`, …
    #[serde(default)]
    pub class: String,
    /// Actor id (number or string in the data), as text.
    #[serde(default, deserialize_with = "de_id")]
    pub id: Option<String>,
    /// World location `[x, y, z]`, metres (NaN where the file had NaN/null).
    #[serde(default, deserialize_with = "de_vec")]
    pub location: Vec<f64>,
    /// Rotation `[pitch, roll, yaw]`, degrees.
    #[serde(default, deserialize_with = "de_vec")]
    pub rotation: Vec<f64>,
    /// World bounding-box centre (static vehicles: use this, not `location`).
    #[serde(default, deserialize_with = "de_vec")]
    pub center: Vec<f64>,
    /// Half-size `[x, y, z]`, metres.
    #[serde(default, deserialize_with = "de_vec")]
    pub extent: Vec<f64>,
    /// Speed, m/s (walkers: recorded as 0).
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub speed: Option<f64>,
    /// Lights and trigger-volume signs: world location of the trigger
    /// volume's centre, metres.
    #[serde(default, deserialize_with = "de_vec")]
    pub trigger_volume_location: Vec<f64>,
    /// Trigger volume rotation `[pitch, roll, yaw]`, degrees, world (the
    /// parent's rotation already added by the collector).
    #[serde(default, deserialize_with = "de_vec")]
    pub trigger_volume_rotation: Vec<f64>,
    /// Trigger volume half sizes `[x, y, z]`, metres, in the volume's axes.
    #[serde(default, deserialize_with = "de_vec")]
    pub trigger_volume_extent: Vec<f64>,
    /// Vehicles: `dynamic`/`static`; traffic lights: CARLA state (number or name).
    #[serde(default)]
    pub state: Option<StateField>,
    /// Lights and signs: whether it affects the ego.
    #[serde(default, deserialize_with = "de_opt_bool")]
    pub affects_ego: Option<bool>,
    /// CARLA blueprint id (`vehicle.*`, `traffic.stop`, `static.prop.constructioncone`, …).
    #[serde(default, deserialize_with = "de_opt_text")]
    pub type_id: Option<String>,
    /// Distance to the ego as recorded, metres.
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub distance: Option<f64>,
}

/// The `state` field: a number or a string.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum StateField {
    /// A number (traffic lights: CARLA enum value).
    Num(f64),
    /// A string (`dynamic`, `static`, or a light-state name).
    Text(String),
}

impl StateField {
    /// Reads a traffic-light state: CARLA number (Red 0, Yellow 1, Green 2,
    /// Off 3, Unknown 4) or name in any case. `None` if neither.
    pub fn light_state(&self) -> Option<LightState> {
        match self {
            StateField::Num(v) => match *v as i64 {
                0 => Some(LightState::Red),
                1 => Some(LightState::Yellow),
                2 => Some(LightState::Green),
                3 => Some(LightState::Off),
                4 => Some(LightState::Unknown),
                _ => None,
            },
            StateField::Text(s) => {
                let s = s.trim().to_ascii_lowercase();
                let s = s.rsplit('.').next().unwrap_or(&s); // "TrafficLightState.Red"
                match s {
                    "red" | "0" => Some(LightState::Red),
                    "yellow" | "1" => Some(LightState::Yellow),
                    "green" | "2" => Some(LightState::Green),
                    "off" | "3" => Some(LightState::Off),
                    "unknown" | "4" => Some(LightState::Unknown),
                    _ => None,
                }
            }
        }
    }

    /// `true` for a vehicle's `"static"` state.
    pub fn is_static(&self) -> bool {
        matches!(self, StateField::Text(s) if s.eq_ignore_ascii_case("static"))
    }
}

/// One frame's annotation: the fields the sample builder reads.
#[derive(Debug, Clone, Deserialize)]
pub struct Frame {
    /// Ego world x, metres.
    pub x: f64,
    /// Ego world y, metres.
    pub y: f64,
    /// Compass, radians (NaN/null/absent → 0, as the reference).
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub theta: Option<f64>,
    /// Forward speed, m/s (required; null/NaN → 0, the reference's rule
    /// for CARLA's occasional `None`, counted as `speed_null`).
    #[serde(deserialize_with = "de_opt_f64")]
    pub speed: Option<f64>,
    /// Throttle in [0, 1] of the control applied during the step that
    /// ended at this frame, i.e. the decision made at the previous frame
    /// (docs/data.md, "(c) Control timing").
    #[serde(deserialize_with = "de_opt_f64")]
    pub throttle: Option<f64>,
    /// Steer in [−1, 1] (same timing as `throttle`).
    #[serde(deserialize_with = "de_opt_f64")]
    pub steer: Option<f64>,
    /// Brake in [0, 1] (same timing as `throttle`).
    #[serde(deserialize_with = "de_opt_f64")]
    pub brake: Option<f64>,
    /// Reverse gear.
    #[serde(default, deserialize_with = "de_opt_bool")]
    pub reverse: Option<bool>,
    /// Target point world x.
    pub x_target: f64,
    /// Target point world y.
    pub y_target: f64,
    /// The target point's command (CARLA RoadOption), TCP's command input.
    #[serde(deserialize_with = "de_command")]
    pub next_command: i64,
    /// The near command (RoadOption); absent → VOID (−1).
    #[serde(default, deserialize_with = "de_opt_command")]
    pub command_near: Option<i64>,
    /// All boxes; element 0 is the ego (required: a frame without the key
    /// is an error, not an empty scene).
    #[serde(deserialize_with = "de_boxes")]
    pub bounding_boxes: Vec<BoundingBox>,
    /// Explicit junction field of the synthetic world (`no`, `approaching`,
    /// `in_junction`); Bench2Drive has none.
    #[serde(default, deserialize_with = "de_junction")]
    pub junction: Option<JunctionState>,
    /// IMU accelerometer `[x, y, z]`, m/s², in the IMU's (= the vehicle
    /// body's) axes: x forward, y right, z up, gravity included (≈ +9.81
    /// on z at rest). Absent in some writers.
    #[serde(default, deserialize_with = "de_vec")]
    pub acceleration: Vec<f64>,
    /// IMU gyroscope `[x, y, z]`, rad/s, same axes; z = d yaw / dt in
    /// CARLA's convention (positive turning right).
    #[serde(default, deserialize_with = "de_vec")]
    pub angular_velocity: Vec<f64>,
    /// The `sensors` block: cameras (with `intrinsic`), radars and the
    /// lidar (without), by name (`CAM_FRONT`, `RADAR_FRONT`, `LIDAR_TOP`, …).
    #[serde(default, deserialize_with = "de_sensors")]
    pub sensors: BTreeMap<String, SensorEntry>,
}

/// One entry of `sensors`. Cameras have `intrinsic`, `world2cam`,
/// `cam2ego`, `fov`, `image_size_x/y`; radars `world2radar`, `radar2ego`;
/// the lidar `world2lidar`, `lidar2ego`. Every field is optional so any of
/// them parses; matrices are rows of numbers (null → NaN).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct SensorEntry {
    /// World location `[x, y, z]`, metres.
    #[serde(default, deserialize_with = "de_vec")]
    pub location: Vec<f64>,
    /// World rotation `[pitch, roll, yaw]`, degrees.
    #[serde(default, deserialize_with = "de_vec")]
    pub rotation: Vec<f64>,
    /// Camera intrinsic K (3×3).
    #[serde(default, deserialize_with = "de_mat")]
    pub intrinsic: Vec<Vec<f64>>,
    /// Camera: inverse of the camera's world transform (4×4, CARLA axes).
    #[serde(default, deserialize_with = "de_mat")]
    pub world2cam: Vec<Vec<f64>>,
    /// Camera: mount transform, camera → ego (4×4, CARLA axes).
    #[serde(default, deserialize_with = "de_mat")]
    pub cam2ego: Vec<Vec<f64>>,
    /// Radar: world → radar (4×4).
    #[serde(default, deserialize_with = "de_mat")]
    pub world2radar: Vec<Vec<f64>>,
    /// Radar: radar → ego (4×4).
    #[serde(default, deserialize_with = "de_mat")]
    pub radar2ego: Vec<Vec<f64>>,
    /// Lidar: world → lidar (4×4).
    #[serde(default, deserialize_with = "de_mat")]
    pub world2lidar: Vec<Vec<f64>>,
    /// Lidar: lidar → ego (4×4).
    #[serde(default, deserialize_with = "de_mat")]
    pub lidar2ego: Vec<Vec<f64>>,
    /// Camera horizontal field of view, degrees.
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub fov: Option<f64>,
    /// Camera image width, pixels.
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub image_size_x: Option<f64>,
    /// Camera image height, pixels.
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub image_size_y: Option<f64>,
}

/// IMU readings of a frame as Bench2Drive writes them (docs/data.md, "(b) IMU").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Imu {
    /// Accelerometer, m/s², vehicle body axes (x forward, y right, z up), gravity included.
    pub acceleration: [f64; 3],
    /// Gyroscope, rad/s, same axes (z: yaw rate, positive turning right).
    pub angular_velocity: [f64; 3],
}

impl Frame {
    /// `theta` with NaN / null / absent → 0 (the reference's rule).
    pub fn theta_or_zero(&self) -> f64 {
        match self.theta {
            Some(t) if t.is_finite() => t,
            _ => 0.0,
        }
    }

    /// Speed with null → 0.
    pub fn speed_or_zero(&self) -> f64 {
        self.speed.filter(|v| v.is_finite()).unwrap_or(0.0)
    }

    /// Recorded control `(throttle, steer, brake)`: the control applied
    /// during the step that ended at this frame (the decision of the
    /// previous frame). Missing → 0 ([`validate_frame`] rejects missing ones).
    pub fn controls(&self) -> [f32; 3] {
        let g = |v: Option<f64>| v.filter(|v| v.is_finite()).unwrap_or(0.0) as f32;
        [g(self.throttle), g(self.steer), g(self.brake)]
    }

    /// The IMU readings, when both vectors have 3 components.
    pub fn imu(&self) -> Option<Imu> {
        let a = <[f64; 3]>::try_from(self.acceleration.as_slice()).ok()?;
        let g = <[f64; 3]>::try_from(self.angular_velocity.as_slice()).ok()?;
        Some(Imu {
            acceleration: a,
            angular_velocity: g,
        })
    }

    /// The ego's box: element 0 when its class is `ego_vehicle` (or any
    /// `ego_vehicle` box).
    pub fn ego_box(&self) -> Option<&BoundingBox> {
        self.bounding_boxes
            .iter()
            .find(|b| b.class == "ego_vehicle")
    }
}

/// The fields of a frame that other samples read (future waypoints and
/// actions, previous walker positions): parsed once per clip into a
/// [`crate::track::ClipTrack`].
#[derive(Debug, Clone, Deserialize)]
pub struct TrackFrame {
    /// Ego world x.
    pub x: f64,
    /// Ego world y.
    pub y: f64,
    /// Throttle (decision of the previous frame).
    #[serde(deserialize_with = "de_opt_f64")]
    pub throttle: Option<f64>,
    /// Steer.
    #[serde(deserialize_with = "de_opt_f64")]
    pub steer: Option<f64>,
    /// Brake.
    #[serde(deserialize_with = "de_opt_f64")]
    pub brake: Option<f64>,
    /// Reverse.
    #[serde(default, deserialize_with = "de_opt_bool")]
    pub reverse: Option<bool>,
    /// Boxes (only class, id and positions are read).
    #[serde(deserialize_with = "de_track_boxes")]
    pub bounding_boxes: Vec<TrackBox>,
}

/// A box as a [`TrackFrame`] reads it.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct TrackBox {
    /// Class.
    #[serde(default)]
    pub class: String,
    /// Actor id.
    #[serde(default, deserialize_with = "de_id")]
    pub id: Option<String>,
    /// Actor origin.
    #[serde(default, deserialize_with = "de_vec")]
    pub location: Vec<f64>,
    /// Box centre.
    #[serde(default, deserialize_with = "de_vec")]
    pub center: Vec<f64>,
}

/// Reads and gunzips a file, naming the reason on failure: absent →
/// `AnnoMissing`, bad magic → `AnnoNotGzip`, bad stream → `AnnoTruncated`.
pub fn read_gz(path: &Path) -> Result<Vec<u8>> {
    let raw = std::fs::read(path).map_err(|e| Error::data_io(SkipReason::AnnoMissing, path, e))?;
    if raw.len() < 2 || raw[0] != 0x1f || raw[1] != 0x8b {
        return Err(Error::invalid(
            SkipReason::AnnoNotGzip,
            path,
            "gzip",
            "not a gzip file (bad magic bytes)",
        ));
    }
    let mut out = Vec::with_capacity(raw.len() * 8);
    flate2::read::MultiGzDecoder::new(&raw[..])
        .read_to_end(&mut out)
        .map_err(|e| Error::invalid(SkipReason::AnnoTruncated, path, "gzip", e.to_string()))?;
    Ok(out)
}

/// Rewrites Python's non-standard JSON number tokens (`NaN`, `Infinity`,
/// `-Infinity`) outside strings to `null`, which serde_json accepts; the
/// typed fields read `null` as "missing" (theta → 0, speed → 0, a location
/// component → NaN). Returns the input unchanged when it has none.
pub fn sanitize_json(src: &[u8]) -> std::borrow::Cow<'_, [u8]> {
    let needs = src.windows(3).any(|w| w == b"NaN" || w == b"Inf");
    if !needs {
        return std::borrow::Cow::Borrowed(src);
    }
    let mut out = Vec::with_capacity(src.len() + 16);
    let mut i = 0;
    let mut in_str = false;
    while i < src.len() {
        let c = src[i];
        if in_str {
            out.push(c);
            if c == b'\\' && i + 1 < src.len() {
                out.push(src[i + 1]);
                i += 2;
                continue;
            }
            if c == b'"' {
                in_str = false;
            }
            i += 1;
            continue;
        }
        if c == b'"' {
            in_str = true;
            out.push(c);
            i += 1;
        } else if src[i..].starts_with(b"NaN") {
            out.extend_from_slice(b"null");
            i += 3;
        } else if src[i..].starts_with(b"-Infinity") {
            out.extend_from_slice(b"null");
            i += 9;
        } else if src[i..].starts_with(b"Infinity") {
            out.extend_from_slice(b"null");
            i += 8;
        } else {
            out.push(c);
            i += 1;
        }
    }
    std::borrow::Cow::Owned(out)
}

/// Parses JSON bytes (after [`sanitize_json`]) into `T`; a failure is
/// `AnnoBadJson` naming the file and the field's path (`speed`,
/// `bounding_boxes[3].extent[1]`; `json` for a syntax error).
pub fn parse_json<T: for<'de> Deserialize<'de>>(bytes: &[u8], path: &Path) -> Result<T> {
    let clean = sanitize_json(bytes);
    let de = &mut serde_json::Deserializer::from_slice(&clean);
    let out: T = serde_path_to_error::deserialize(de).map_err(|e| {
        let at = e.path().to_string();
        let inner = e.into_inner();
        let msg = inner.to_string();
        // serde names a missing field only in its message.
        let missing = msg
            .strip_prefix("missing field `")
            .and_then(|r| r.split('`').next())
            .map(|m| {
                if at == "." {
                    m.to_string()
                } else {
                    format!("{at}.{m}")
                }
            });
        let field = match missing {
            Some(m) => m,
            None if inner.is_syntax() || inner.is_eof() => "json".to_string(),
            None if at == "." => "field".to_string(),
            None => at,
        };
        Error::invalid(SkipReason::AnnoBadJson, path, field, msg)
    })?;
    Ok(out)
}

/// Reads a full frame annotation.
pub fn read_frame(path: &Path) -> Result<Frame> {
    parse_json(&read_gz(path)?, path)
}

/// Reads the [`TrackFrame`] fields of a frame.
pub fn read_track_frame(path: &Path) -> Result<TrackFrame> {
    parse_json(&read_gz(path)?, path)
}

/// Largest |world coordinate| accepted, metres (CARLA's largest towns span
/// about ±10 km).
pub const MAX_COORD: f64 = 1.0e5;
/// Largest |speed| accepted, m/s.
pub const MAX_SPEED: f64 = 100.0;
/// Largest box half-extent accepted, metres.
pub const MAX_EXTENT: f64 = 50.0;

fn bad(path: &Path, field: impl Into<String>, detail: String) -> Error {
    Error::invalid(SkipReason::BadValue, path, field, detail)
}

/// `v` finite and |v| ≤ `max`, else a `bad_value` error naming `field`.
pub fn check_range(path: &Path, field: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(bad(path, field, format!("{v} is not in [{lo}, {hi}]")))
    }
}

/// Checks the ego fields every sample uses: `x`, `y`, `x_target`,
/// `y_target` finite within ±[`MAX_COORD`]; `theta` finite (after NaN → 0)
/// within ±100 rad; `speed` (when not null) within ±[`MAX_SPEED`];
/// `throttle`, `brake` ∈ [0, 1] and `steer` ∈ [−1, 1], all present.
pub fn validate_ego(path: &Path, x: f64, y: f64, controls: [Option<f64>; 3]) -> Result<()> {
    check_range(path, "x", x, -MAX_COORD, MAX_COORD)?;
    check_range(path, "y", y, -MAX_COORD, MAX_COORD)?;
    let tol = 1e-6;
    for ((name, v), (lo, hi)) in ["throttle", "steer", "brake"].iter().zip(controls).zip([
        (0.0, 1.0),
        (-1.0, 1.0),
        (0.0, 1.0),
    ]) {
        match v {
            Some(v) => check_range(path, name, v, lo - tol, hi + tol)?,
            None => return Err(bad(path, *name, "missing (null)".into())),
        }
    }
    Ok(())
}

/// [`validate_ego`] plus the current-frame fields: target point, theta,
/// speed.
pub fn validate_frame(f: &Frame, path: &Path) -> Result<()> {
    validate_ego(path, f.x, f.y, [f.throttle, f.steer, f.brake])?;
    check_range(path, "x_target", f.x_target, -MAX_COORD, MAX_COORD)?;
    check_range(path, "y_target", f.y_target, -MAX_COORD, MAX_COORD)?;
    check_range(path, "theta", f.theta_or_zero(), -100.0, 100.0)?;
    if let Some(v) = f.speed.filter(|v| !v.is_nan()) {
        check_range(path, "speed", v, -MAX_SPEED, MAX_SPEED)?;
    }
    if f.bounding_boxes.is_empty() {
        return Err(Error::invalid(
            SkipReason::AnnoBadJson,
            path,
            "bounding_boxes",
            "empty: Bench2Drive writes the ego box first",
        ));
    }
    Ok(())
}

// ---- lenient field deserialisers -------------------------------------------

/// A JSON value that may be a number, bool, string or null.
#[derive(Deserialize)]
#[serde(untagged)]
enum Loose {
    Num(f64),
    Bool(bool),
    Text(String),
    Null(()),
}

/// A number or null (null and Python's NaN → `None`); a string or a bool
/// is an error ("expected a number").
fn de_opt_f64<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Option<f64>, D::Error> {
    use serde::de::Error as _;
    match Option::<Loose>::deserialize(d)? {
        Some(Loose::Num(v)) => Ok(Some(v)),
        None | Some(Loose::Null(())) => Ok(None),
        Some(Loose::Text(s)) => Err(D::Error::custom(format!(
            "expected a number, found the string \"{s}\""
        ))),
        Some(Loose::Bool(b)) => Err(D::Error::custom(format!(
            "expected a number, found the boolean {b}"
        ))),
    }
}

fn de_opt_text<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Option<String>, D::Error> {
    Ok(match Option::<Loose>::deserialize(d)? {
        Some(Loose::Text(s)) => Some(s),
        Some(Loose::Num(v)) => Some(v.to_string()),
        Some(Loose::Bool(b)) => Some(b.to_string()),
        _ => None,
    })
}

/// A bool, 0/1, "True"/"False" (Python's `str(bool)`), or null; anything
/// else is an error.
fn de_opt_bool<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Option<bool>, D::Error> {
    use serde::de::Error as _;
    match Option::<Loose>::deserialize(d)? {
        Some(Loose::Bool(b)) => Ok(Some(b)),
        Some(Loose::Num(v)) if v == 0.0 || v == 1.0 => Ok(Some(v != 0.0)),
        Some(Loose::Text(s)) => match s.trim().to_ascii_lowercase().as_str() {
            "true" | "1" => Ok(Some(true)),
            "false" | "0" => Ok(Some(false)),
            _ => Err(D::Error::custom(format!(
                "expected a boolean, found \"{s}\""
            ))),
        },
        Some(Loose::Num(v)) => Err(D::Error::custom(format!("expected a boolean, found {v}"))),
        None | Some(Loose::Null(())) => Ok(None),
    }
}

fn de_id<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Option<String>, D::Error> {
    Ok(match Option::<Loose>::deserialize(d)? {
        Some(Loose::Num(v)) if v.fract() == 0.0 => Some(format!("{}", v as i64)),
        Some(Loose::Num(v)) => Some(v.to_string()),
        Some(Loose::Text(s)) => Some(s),
        Some(Loose::Bool(b)) => Some(b.to_string()),
        _ => None,
    })
}

fn de_vec<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Vec<f64>, D::Error> {
    let v: Option<Vec<Option<f64>>> = Option::deserialize(d)?;
    Ok(v.unwrap_or_default()
        .into_iter()
        .map(|x| x.unwrap_or(f64::NAN))
        .collect())
}

fn to_command<E: serde::de::Error>(v: Loose) -> std::result::Result<i64, E> {
    match v {
        Loose::Num(x) if x.is_finite() && x.fract() == 0.0 => Ok(x as i64),
        Loose::Text(s) => s
            .trim()
            .parse::<i64>()
            .map_err(|_| E::custom(format!("command '{s}' is not an integer"))),
        _ => Err(E::custom("command is not an integer")),
    }
}

fn de_command<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<i64, D::Error> {
    to_command(Loose::deserialize(d)?)
}

fn de_opt_command<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Option<i64>, D::Error> {
    match Option::<Loose>::deserialize(d)? {
        None | Some(Loose::Null(())) => Ok(None),
        Some(v) => to_command(v).map(Some),
    }
}

fn de_boxes<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Vec<BoundingBox>, D::Error> {
    use serde::de::Error as _;
    Option::<Vec<BoundingBox>>::deserialize(d)?
        .ok_or_else(|| D::Error::custom("bounding_boxes is null"))
}

fn de_track_boxes<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Vec<TrackBox>, D::Error> {
    use serde::de::Error as _;
    Option::<Vec<TrackBox>>::deserialize(d)?
        .ok_or_else(|| D::Error::custom("bounding_boxes is null"))
}

fn de_mat<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Vec<Vec<f64>>, D::Error> {
    let v: Option<Vec<Vec<Option<f64>>>> = Option::deserialize(d)?;
    Ok(v.unwrap_or_default()
        .into_iter()
        .map(|r| r.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
        .collect())
}

fn de_sensors<'de, D: Deserializer<'de>>(
    d: D,
) -> std::result::Result<BTreeMap<String, SensorEntry>, D::Error> {
    Ok(Option::<BTreeMap<String, SensorEntry>>::deserialize(d)?.unwrap_or_default())
}

fn de_junction<'de, D: Deserializer<'de>>(
    d: D,
) -> std::result::Result<Option<JunctionState>, D::Error> {
    use serde::de::Error as _;
    match Option::<Loose>::deserialize(d)? {
        None | Some(Loose::Null(())) => Ok(None),
        Some(Loose::Text(s)) => match s.trim().to_ascii_lowercase().replace('-', "_").as_str() {
            "no" | "none" => Ok(Some(JunctionState::No)),
            "approaching" => Ok(Some(JunctionState::Approaching)),
            "in_junction" | "injunction" | "in" => Ok(Some(JunctionState::InJunction)),
            other => Err(D::Error::custom(format!(
                "junction '{other}' is not no / approaching / in_junction"
            ))),
        },
        Some(Loose::Bool(b)) => Ok(Some(if b {
            JunctionState::InJunction
        } else {
            JunctionState::No
        })),
        Some(Loose::Num(_)) => Err(D::Error::custom("junction must be a string")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Frame> {
        parse_json(s.as_bytes(), Path::new("t.json"))
    }

    #[test]
    fn nan_tokens_and_nulls() {
        let f = parse(
            r#"{"x": 1.5, "y": -2, "theta": NaN, "speed": null, "x_target": 3, "y_target": 4,
                "throttle": 0, "steer": 0, "brake": 1, "next_command": 4, "extra": {"a": [Infinity, -Infinity]}, "s": "NaN in a string",
                "bounding_boxes": [{"class": "ego_vehicle", "id": 7, "location": [1, NaN, 0]}]}"#,
        )
        .unwrap();
        assert_eq!(f.theta_or_zero(), 0.0);
        assert_eq!(f.speed_or_zero(), 0.0);
        assert_eq!(f.bounding_boxes[0].id.as_deref(), Some("7"));
        assert!(f.bounding_boxes[0].location[1].is_nan());
        assert_eq!(f.command_near, None);
        assert_eq!(f.junction, None);
    }

    #[test]
    fn sanitize_keeps_strings() {
        let s = br#"{"a": "NaN \" Infinity", "b": NaN}"#;
        let out = sanitize_json(s);
        assert_eq!(&*out, br#"{"a": "NaN \" Infinity", "b": null}"#);
    }

    #[test]
    fn light_states_number_or_name() {
        assert_eq!(StateField::Num(0.0).light_state(), Some(LightState::Red));
        assert_eq!(StateField::Num(2.0).light_state(), Some(LightState::Green));
        assert_eq!(
            StateField::Text("YELLOW".into()).light_state(),
            Some(LightState::Yellow)
        );
        assert_eq!(
            StateField::Text("off".into()).light_state(),
            Some(LightState::Off)
        );
        assert_eq!(StateField::Text("dynamic".into()).light_state(), None);
    }

    #[test]
    fn missing_required_field_named() {
        let e = parse(
            r#"{"x": 1, "y": 2, "x_target": 3, "next_command": 4, "speed": 0, "throttle": 0,
                "steer": 0, "brake": 0, "bounding_boxes": []}"#,
        )
        .unwrap_err();
        assert_eq!(e.skip_reason(), Some(SkipReason::AnnoBadJson));
        assert!(
            matches!(&e, Error::Invalid { field, .. } if field == "y_target"),
            "{e}"
        );
        // A type error names the field's path, not only a column.
        let base = r#""x": 1, "y": 2, "x_target": 3, "y_target": 4, "next_command": 4,
            "throttle": 0, "steer": 0, "brake": 0"#;
        let e = parse(&format!(
            r#"{{{base}, "speed": "fast", "bounding_boxes": []}}"#
        ))
        .unwrap_err();
        assert!(
            matches!(&e, Error::Invalid { field, .. } if field == "speed"),
            "{e}"
        );
        assert!(e.to_string().contains("\"fast\""), "{e}");
        let e = parse(&format!(
            r#"{{{base}, "speed": 1, "bounding_boxes": [{{"class": "ego_vehicle"}}, {{"class": "vehicle", "extent": [1, null, "x"]}}]}}"#
        ))
        .unwrap_err();
        assert!(
            matches!(&e, Error::Invalid { field, .. } if field.starts_with("bounding_boxes[1].extent")),
            "{e}"
        );
        // Missing speed and missing boxes are errors, not 0 / an empty scene.
        let e = parse(&format!(r#"{{{base}, "bounding_boxes": []}}"#)).unwrap_err();
        assert!(e.to_string().contains("speed"), "{e}");
        let e = parse(&format!(r#"{{{base}, "speed": 3}}"#)).unwrap_err();
        assert!(e.to_string().contains("bounding_boxes"), "{e}");
        let e = parse(r#"{"x": 1, "y": 2"#).unwrap_err();
        assert_eq!(e.skip_reason(), Some(SkipReason::AnnoBadJson));
    }

    #[test]
    fn junction_field() {
        let f = parse(
            r#"{"x":0,"y":0,"x_target":0,"y_target":0,"next_command":3,"junction":"In_Junction",
                "speed":0,"throttle":0,"steer":0,"brake":0,"bounding_boxes":[]}"#,
        )
        .unwrap();
        assert_eq!(f.junction, Some(JunctionState::InJunction));
    }
}

//! Per-frame annotations, `anno/NNNNN.json.gz` (`reference/bench2drive.md`,
//! "Per-frame annotation"): reading (gzip, Python-style `NaN`/`Infinity`
//! tokens) and typed structs. Unknown keys are ignored; optional fields are
//! `Option`; `theta` NaN/null → 0 as the reference does.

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
    /// Vehicles: `dynamic`/`static`; traffic lights: CARLA state (number or name).
    #[serde(default)]
    pub state: Option<StateField>,
    /// Lights and signs: whether it affects the ego.
    #[serde(default, deserialize_with = "de_opt_bool")]
    pub affects_ego: Option<bool>,
    /// Signs: CARLA blueprint id (`traffic.stop`, …).
    #[serde(default)]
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
    /// Forward speed, m/s (may be null → 0).
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub speed: Option<f64>,
    /// Applied throttle in [0, 1].
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub throttle: Option<f64>,
    /// Applied steer in [−1, 1].
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub steer: Option<f64>,
    /// Applied brake in [0, 1].
    #[serde(default, deserialize_with = "de_opt_f64")]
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
    /// All boxes; element 0 is the ego.
    #[serde(default, deserialize_with = "de_boxes")]
    pub bounding_boxes: Vec<BoundingBox>,
    /// Explicit junction field of the synthetic world (`no`, `approaching`,
    /// `in_junction`); Bench2Drive has none.
    #[serde(default, deserialize_with = "de_junction")]
    pub junction: Option<JunctionState>,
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

    /// Recorded control `(throttle, steer, brake)`, missing → 0.
    pub fn controls(&self) -> [f32; 3] {
        let g = |v: Option<f64>| v.filter(|v| v.is_finite()).unwrap_or(0.0) as f32;
        [g(self.throttle), g(self.steer), g(self.brake)]
    }

    /// The ego's box: element 0 when its class is `ego_vehicle` (or any
    /// `ego_vehicle` box).
    pub fn ego_box(&self) -> Option<&BoundingBox> {
        self.bounding_boxes
            .iter()
            .find(|b| b.class == "ego_vehicle")
    }
}

/// The few fields read from a future frame (waypoints, future actions).
#[derive(Debug, Clone, Deserialize)]
pub struct LightFrame {
    /// Ego world x.
    pub x: f64,
    /// Ego world y.
    pub y: f64,
    /// Throttle.
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub throttle: Option<f64>,
    /// Steer.
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub steer: Option<f64>,
    /// Brake.
    #[serde(default, deserialize_with = "de_opt_f64")]
    pub brake: Option<f64>,
    /// Reverse.
    #[serde(default, deserialize_with = "de_opt_bool")]
    pub reverse: Option<bool>,
}

/// Walker positions of a frame (for velocities by finite difference).
#[derive(Debug, Clone, Deserialize)]
pub struct BoxesOnly {
    /// All boxes.
    #[serde(default, deserialize_with = "de_boxes")]
    pub bounding_boxes: Vec<BoundingBox>,
}

/// Reads and gunzips a file, naming the reason on failure: absent →
/// `AnnoMissing`, bad magic → `AnnoNotGzip`, bad stream → `AnnoTruncated`.
pub fn read_gz(path: &Path) -> Result<Vec<u8>> {
    let raw = std::fs::read(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            Error::invalid(SkipReason::AnnoMissing, path, "file", "not found")
        } else {
            Error::Io {
                path: path.to_path_buf(),
                source: e,
            }
        }
    })?;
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
/// `AnnoBadJson` naming the file and serde's field/position message.
pub fn parse_json<T: for<'de> Deserialize<'de>>(bytes: &[u8], path: &Path) -> Result<T> {
    let clean = sanitize_json(bytes);
    serde_json::from_slice(&clean).map_err(|e| {
        let field = if e.is_data() { "field" } else { "json" };
        Error::invalid(SkipReason::AnnoBadJson, path, field, e.to_string())
    })
}

/// Reads a full frame annotation.
pub fn read_frame(path: &Path) -> Result<Frame> {
    parse_json(&read_gz(path)?, path)
}

/// Reads only the ego position and controls of a frame.
pub fn read_light_frame(path: &Path) -> Result<LightFrame> {
    parse_json(&read_gz(path)?, path)
}

/// Reads only the boxes of a frame.
pub fn read_boxes(path: &Path) -> Result<BoxesOnly> {
    parse_json(&read_gz(path)?, path)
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

fn de_opt_f64<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Option<f64>, D::Error> {
    Ok(match Option::<Loose>::deserialize(d)? {
        Some(Loose::Num(v)) => Some(v),
        Some(Loose::Bool(b)) => Some(b as u8 as f64),
        Some(Loose::Text(s)) => s.trim().parse::<f64>().ok(),
        _ => None,
    })
}

fn de_opt_bool<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Option<bool>, D::Error> {
    Ok(match Option::<Loose>::deserialize(d)? {
        Some(Loose::Bool(b)) => Some(b),
        Some(Loose::Num(v)) => Some(v != 0.0),
        Some(Loose::Text(s)) => match s.trim().to_ascii_lowercase().as_str() {
            "true" | "1" => Some(true),
            "false" | "0" => Some(false),
            _ => None,
        },
        _ => None,
    })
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
    Ok(Option::<Vec<BoundingBox>>::deserialize(d)?.unwrap_or_default())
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
                "next_command": 4, "extra": {"a": [Infinity, -Infinity]}, "s": "NaN in a string",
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
        let e = parse(r#"{"x": 1, "y": 2, "x_target": 3, "next_command": 4}"#).unwrap_err();
        assert_eq!(e.skip_reason(), Some(SkipReason::AnnoBadJson));
        assert!(e.to_string().contains("y_target"), "{e}");
        let e = parse(r#"{"x": 1, "y": 2"#).unwrap_err();
        assert_eq!(e.skip_reason(), Some(SkipReason::AnnoBadJson));
    }

    #[test]
    fn junction_field() {
        let f = parse(
            r#"{"x":0,"y":0,"x_target":0,"y_target":0,"next_command":3,"junction":"In_Junction"}"#,
        )
        .unwrap();
        assert_eq!(f.junction, Some(JunctionState::InJunction));
    }
}

//! Planning-state specs (docs/method.md, "Planning states"; the
//! paper's §"Bucket-based Planning-relevant Feature Distillation"): each
//! state reads one [`Variable`] of the scene facts and turns it into one of
//! a few classes, either by **bucket edges** (continuous variables: counts,
//! controls, speed) or by the variable's **fixed categorical rule**
//! (traffic light, junction, pedestrian zone, …).
//!
//! A [`PlanningStates`] set is a TOML file (`[[state]]` tables), so users can
//! define their own; the two presets are [`PlanningStates::bucketkd`] and
//! [`PlanningStates::plankd`].
//!
//! Bucket rule for edges `e_1 < … < e_{K−1}` and K classes: the class is the
//! number of edges the value has passed. With `at_edge = "upper"` (default)
//! a value equal to an edge counts as past it (classes `[e_{k}, e_{k+1})`,
//! i.e. "< e_1 / < e_2 / … / ≥ e_{K−1}"); with `at_edge = "lower"` it does
//! not (classes `(e_k, e_{k+1}]`, i.e. "> e" tests, as PlanKD's binary states).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Default radius (metres, ego frame, Euclidean distance of the centre) for
/// "nearby" vehicles and walkers: docs/method.md, "Planning states", says 20 m for the
/// BucketKD states; PlanKD's "present" states use the same 20 m here.
pub const DEFAULT_RADIUS: f64 = 20.0;

/// Default distance (metres) to the target point within which a junction
/// command ahead counts as "approaching" (docs/method.md, "Planning states": 30 m).
pub const DEFAULT_APPROACH_DISTANCE: f64 = 30.0;

/// A scene quantity a planning state reads from `SceneFacts`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variable {
    /// Continuous: number of vehicles whose centre is within `radius`.
    VehicleCount,
    /// Continuous: number of walkers whose centre is within `radius`.
    WalkerCount,
    /// Categorical (none / crosswalk-involved / roadside): walkers within
    /// `radius`; crosswalk-involved if any of them is inside the `corridor`.
    PedestrianZone,
    /// Categorical (absent / red / yellow / green): the affecting light.
    Light,
    /// Categorical (none affecting / not red / red): PlanKD's light state.
    LightRed,
    /// Categorical (no / approaching / in-junction), see `junction_class`.
    Junction,
    /// Categorical (no / yes): in a junction, by the same rule as `junction`.
    InJunction,
    /// Categorical (no / yes): a stop sign affects the ego.
    StopSign,
    /// Categorical (none / left / right): lane-change command (`next_command`).
    LaneChange,
    /// Continuous: expert brake in [0, 1].
    Brake,
    /// Continuous: expert throttle in [0, 1].
    Throttle,
    /// Continuous: |expert steer| in [0, 1].
    AbsSteer,
    /// Continuous: ego speed, m/s.
    Speed,
}

/// How a variable becomes a class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VariableKind {
    /// A scalar, bucketed by edges.
    Continuous,
    /// A fixed rule with this many classes.
    Categorical(usize),
}

impl Variable {
    /// Every variable, in declaration order.
    pub const ALL: [Variable; 13] = [
        Variable::VehicleCount,
        Variable::WalkerCount,
        Variable::PedestrianZone,
        Variable::Light,
        Variable::LightRed,
        Variable::Junction,
        Variable::InJunction,
        Variable::StopSign,
        Variable::LaneChange,
        Variable::Brake,
        Variable::Throttle,
        Variable::AbsSteer,
        Variable::Speed,
    ];

    /// Continuous (edges) or categorical (fixed rule, class count).
    pub fn kind(self) -> VariableKind {
        use Variable::*;
        match self {
            VehicleCount | WalkerCount | Brake | Throttle | AbsSteer | Speed => {
                VariableKind::Continuous
            }
            PedestrianZone | LightRed | Junction | LaneChange => VariableKind::Categorical(3),
            Light => VariableKind::Categorical(4),
            InJunction | StopSign => VariableKind::Categorical(2),
        }
    }

    /// The snake_case name used in TOML.
    pub fn name(self) -> &'static str {
        use Variable::*;
        match self {
            VehicleCount => "vehicle_count",
            WalkerCount => "walker_count",
            PedestrianZone => "pedestrian_zone",
            Light => "light",
            LightRed => "light_red",
            Junction => "junction",
            InJunction => "in_junction",
            StopSign => "stop_sign",
            LaneChange => "lane_change",
            Brake => "brake",
            Throttle => "throttle",
            AbsSteer => "abs_steer",
            Speed => "speed",
        }
    }

    /// Whether the rule reads a `radius`.
    pub fn uses_radius(self) -> bool {
        matches!(
            self,
            Variable::VehicleCount | Variable::WalkerCount | Variable::PedestrianZone
        )
    }
}

/// Which class a value exactly on an edge belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AtEdge {
    /// The upper one: classes are "< e_1 / < e_2 / … / ≥ e_last" (default).
    #[default]
    Upper,
    /// The lower one: classes are "≤ e_1 / … / > e_last" (PlanKD's "> t").
    Lower,
}

/// The driving corridor of the `pedestrian_zone` rule: a walker is
/// crosswalk-involved when `x_min < x < x_max` and `|y| < half_width`
/// (strict inequalities; ego frame, metres). Default 0 < x < 20, |y| < 3.5.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Corridor {
    /// Near end, metres ahead (default 0).
    pub x_min: f64,
    /// Far end, metres ahead (default 20).
    pub x_max: f64,
    /// Half width, metres (default 3.5).
    pub half_width: f64,
}

impl Default for Corridor {
    fn default() -> Self {
        Self {
            x_min: 0.0,
            x_max: 20.0,
            half_width: 3.5,
        }
    }
}

/// How a state's classes are assigned, as [`BucketSpec::rule`] reports it.
#[derive(Debug, Clone, PartialEq)]
pub enum Rule {
    /// Bucket a scalar by these edges.
    Edges {
        /// Strictly increasing edges, one fewer than classes.
        edges: Vec<f64>,
        /// Which class a value on an edge takes.
        at_edge: AtEdge,
    },
    /// The variable's fixed categorical rule.
    Categorical,
}

/// One planning state: a variable, its classes, and either edges or the
/// variable's fixed rule, plus the rule's parameters where it has any.
///
/// TOML (one `[[state]]` table each):
/// ```toml
/// [[state]]
/// name = "nearby_vehicles"
/// variable = "vehicle_count"
/// classes = ["none", "single", "few", "many"]
/// edges = [1.0, 2.0, 4.0]
/// radius = 20.0
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BucketSpec {
    /// Unique name (used in logs and reports).
    pub name: String,
    /// What the state reads.
    pub variable: Variable,
    /// Class names, in label order (label k = `classes[k]`). For a
    /// categorical variable their number is fixed by the variable.
    pub classes: Vec<String>,
    /// Continuous variables only: strictly increasing, finite, exactly
    /// `classes.len() − 1` of them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub edges: Option<Vec<f64>>,
    /// Continuous variables only; default `upper`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_edge: Option<AtEdge>,
    /// `vehicle_count`, `walker_count`, `pedestrian_zone` only: metres;
    /// default [`DEFAULT_RADIUS`] (a centre at exactly `radius` is within).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// `pedestrian_zone` only; default [`Corridor::default`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corridor: Option<Corridor>,
    /// `junction` only: metres; default [`DEFAULT_APPROACH_DISTANCE`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub approach_distance: Option<f64>,
}

impl BucketSpec {
    fn base(name: &str, variable: Variable, classes: &[&str]) -> Self {
        Self {
            name: name.to_string(),
            variable,
            classes: classes.iter().map(|c| c.to_string()).collect(),
            edges: None,
            at_edge: None,
            radius: None,
            corridor: None,
            approach_distance: None,
        }
    }

    /// A continuous state bucketed by `edges` (`at_edge = upper`).
    pub fn edges(name: &str, variable: Variable, classes: &[&str], edges: &[f64]) -> Self {
        Self {
            edges: Some(edges.to_vec()),
            ..Self::base(name, variable, classes)
        }
    }

    /// A categorical state with the variable's fixed rule.
    pub fn categorical(name: &str, variable: Variable, classes: &[&str]) -> Self {
        Self::base(name, variable, classes)
    }

    /// Builder: set `radius`.
    pub fn with_radius(mut self, r: f64) -> Self {
        self.radius = Some(r);
        self
    }

    /// Builder: set `at_edge`.
    pub fn with_at_edge(mut self, a: AtEdge) -> Self {
        self.at_edge = Some(a);
        self
    }

    /// Number of classes.
    pub fn num_classes(&self) -> usize {
        self.classes.len()
    }

    /// The rule: edges for a continuous variable, the fixed rule otherwise.
    pub fn rule(&self) -> Rule {
        match self.variable.kind() {
            VariableKind::Continuous => Rule::Edges {
                edges: self.edges.clone().unwrap_or_default(),
                at_edge: self.at_edge.unwrap_or_default(),
            },
            VariableKind::Categorical(_) => Rule::Categorical,
        }
    }

    /// The radius the rule uses ([`DEFAULT_RADIUS`] if unset).
    pub fn radius_or_default(&self) -> f64 {
        self.radius.unwrap_or(DEFAULT_RADIUS)
    }

    /// The corridor the rule uses (default if unset).
    pub fn corridor_or_default(&self) -> Corridor {
        self.corridor.unwrap_or_default()
    }

    /// The approach distance the rule uses (default if unset).
    pub fn approach_or_default(&self) -> f64 {
        self.approach_distance.unwrap_or(DEFAULT_APPROACH_DISTANCE)
    }

    /// Check the spec; `origin` names the file or preset in the error.
    pub fn validate(&self, origin: &str) -> Result<()> {
        let bad = |field: &'static str, detail: String| Error::BadSpec {
            origin: origin.to_string(),
            state: self.name.clone(),
            field,
            detail,
        };
        if self.name.trim().is_empty() {
            return Err(bad("name", "must not be empty".into()));
        }
        if self.classes.len() < 2 {
            return Err(bad(
                "classes",
                format!("need at least 2, got {}", self.classes.len()),
            ));
        }
        for (i, c) in self.classes.iter().enumerate() {
            if c.trim().is_empty() || self.classes[..i].contains(c) {
                return Err(bad("classes", format!("'{c}' is empty or repeated")));
            }
        }
        let var = self.variable.name();
        match self.variable.kind() {
            VariableKind::Continuous => {
                let Some(edges) = &self.edges else {
                    return Err(bad("edges", format!("variable '{var}' needs edges")));
                };
                if edges.len() + 1 != self.classes.len() {
                    return Err(bad(
                        "edges",
                        format!(
                            "{} edges for {} classes; need classes − 1",
                            edges.len(),
                            self.classes.len()
                        ),
                    ));
                }
                if edges.iter().any(|e| !e.is_finite()) || edges.windows(2).any(|w| w[0] >= w[1]) {
                    return Err(bad(
                        "edges",
                        format!("must be finite and strictly increasing, got {edges:?}"),
                    ));
                }
            }
            VariableKind::Categorical(k) => {
                if self.edges.is_some() {
                    return Err(bad("edges", format!("'{var}' is categorical: no edges")));
                }
                if self.at_edge.is_some() {
                    return Err(bad("at_edge", format!("'{var}' is categorical: no edges")));
                }
                if self.classes.len() != k {
                    return Err(bad(
                        "classes",
                        format!("'{var}' has {k} classes, got {}", self.classes.len()),
                    ));
                }
            }
        }
        match self.radius {
            Some(_) if !self.variable.uses_radius() => {
                return Err(bad("radius", format!("'{var}' takes no radius")));
            }
            Some(r) if !(r.is_finite() && r > 0.0) => {
                return Err(bad("radius", format!("must be finite and > 0, got {r}")));
            }
            _ => {}
        }
        if let Some(c) = self.corridor {
            if self.variable != Variable::PedestrianZone {
                return Err(bad("corridor", format!("'{var}' takes no corridor")));
            }
            let ok = [c.x_min, c.x_max, c.half_width]
                .iter()
                .all(|v| v.is_finite())
                && c.x_min < c.x_max
                && c.half_width > 0.0;
            if !ok {
                return Err(bad(
                    "corridor",
                    format!("need finite x_min < x_max and half_width > 0, got {c:?}"),
                ));
            }
        }
        match self.approach_distance {
            Some(_) if self.variable != Variable::Junction => {
                return Err(bad("approach_distance", format!("'{var}' takes none")));
            }
            Some(d) if !(d.is_finite() && d >= 0.0) => {
                return Err(bad(
                    "approach_distance",
                    format!("must be finite and >= 0, got {d}"),
                ));
            }
            _ => {}
        }
        Ok(())
    }
}

/// The two built-in planning-state presets of M1: which [`PlanningStates`]
/// a distillation variant uses ([`PlanningStates::for_preset`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StatePreset {
    /// BucketKD's multi-class bucket states (`configs/states/bucketkd.toml`).
    Bucketkd,
    /// PlanKD's binary states (`configs/states/plankd.toml`).
    Plankd,
}

impl StatePreset {
    /// The config name (`bucketkd` / `plankd`).
    pub fn name(self) -> &'static str {
        match self {
            StatePreset::Bucketkd => "bucketkd",
            StatePreset::Plankd => "plankd",
        }
    }
}

/// The M planning states of a run, in label-column order. TOML layout:
/// `name = "…"`, optional `fitted_on = N`, then one `[[state]]` per state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanningStates {
    /// Name of the set (`bucketkd`, `plankd`, or the user's).
    pub name: String,
    /// Set by edge fitting: the number of training samples the edges were
    /// fitted on (absent for hand-set edges).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fitted_on: Option<u64>,
    /// The states (TOML: `[[state]]`).
    #[serde(rename = "state")]
    pub states: Vec<BucketSpec>,
}

impl PlanningStates {
    /// The BucketKD preset (docs/method.md, "Planning states", table): 8 states,
    /// 4 + 3 + 4 + 3 + 3 + 3 + 3 + 3 = 26 classes.
    pub fn bucketkd() -> Self {
        use Variable::*;
        let states = vec![
            BucketSpec::edges(
                "nearby_vehicles",
                VehicleCount,
                &["none", "single", "few", "many"],
                &[1.0, 2.0, 4.0],
            )
            .with_radius(DEFAULT_RADIUS),
            BucketSpec {
                radius: Some(DEFAULT_RADIUS),
                corridor: Some(Corridor::default()),
                ..BucketSpec::categorical(
                    "pedestrians",
                    PedestrianZone,
                    &["none", "crosswalk_involved", "roadside"],
                )
            },
            BucketSpec::categorical(
                "traffic_light",
                Light,
                &["absent", "red", "yellow", "green"],
            ),
            BucketSpec {
                approach_distance: Some(DEFAULT_APPROACH_DISTANCE),
                ..BucketSpec::categorical(
                    "junction",
                    Junction,
                    &["no", "approaching", "in_junction"],
                )
            },
            BucketSpec::edges("brake", Brake, &["none", "mild", "strong"], &[0.05, 0.5]),
            BucketSpec::edges(
                "throttle",
                Throttle,
                &["none", "mild", "strong"],
                &[0.1, 0.5],
            ),
            BucketSpec::edges(
                "steer",
                AbsSteer,
                &["straight", "mild", "strong"],
                &[0.1, 0.35],
            ),
            BucketSpec::categorical("lane_change", LaneChange, &["none", "left", "right"]),
        ];
        Self {
            name: "bucketkd".into(),
            fitted_on: None,
            states,
        }
    }

    /// The PlanKD preset (binary states, docs/method.md, "Planning states"): vehicle
    /// present and pedestrian present (≥ 1 within 20 m), traffic light (none
    /// affecting / not red / red), in junction, stop sign, brake > 0,
    /// |steer| > 0.1, throttle > 0.1; 2·7 + 3 = 17 classes.
    pub fn plankd() -> Self {
        use Variable::*;
        let states = vec![
            BucketSpec::edges("vehicle", VehicleCount, &["absent", "present"], &[1.0])
                .with_radius(DEFAULT_RADIUS),
            BucketSpec::edges("pedestrian", WalkerCount, &["absent", "present"], &[1.0])
                .with_radius(DEFAULT_RADIUS),
            BucketSpec::categorical(
                "traffic_light",
                LightRed,
                &["none_affecting", "not_red", "red"],
            ),
            BucketSpec::categorical("junction", InJunction, &["no", "yes"]),
            BucketSpec::categorical("stop_sign", StopSign, &["no", "yes"]),
            BucketSpec::edges("brake", Brake, &["no", "yes"], &[0.0]).with_at_edge(AtEdge::Lower),
            BucketSpec::edges("steer", AbsSteer, &["straight", "turning"], &[0.1])
                .with_at_edge(AtEdge::Lower),
            BucketSpec::edges("throttle", Throttle, &["no", "yes"], &[0.1])
                .with_at_edge(AtEdge::Lower),
        ];
        Self {
            name: "plankd".into(),
            fitted_on: None,
            states,
        }
    }

    /// A preset by name (`bucketkd` or `plankd`).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "bucketkd" => Some(Self::bucketkd()),
            "plankd" => Some(Self::plankd()),
            _ => None,
        }
    }

    /// The states of a preset (the one a distillation variant names,
    /// `bkd_distill::objective::VariantSpec::states`).
    pub fn for_preset(preset: StatePreset) -> Self {
        match preset {
            StatePreset::Bucketkd => Self::bucketkd(),
            StatePreset::Plankd => Self::plankd(),
        }
    }

    /// Number of states M.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// Whether there are no states.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// Classes per state, in label-column order (the IB decoder's logit
    /// groups).
    pub fn group_sizes(&self) -> Vec<i64> {
        self.states.iter().map(|s| s.num_classes() as i64).collect()
    }

    /// Σ classes (the IB decoder's output width).
    pub fn total_classes(&self) -> i64 {
        self.group_sizes().iter().sum()
    }

    /// Check every state and that names are unique and there is at least one.
    pub fn validate(&self, origin: &str) -> Result<()> {
        if self.states.is_empty() {
            return Err(Error::BadSpec {
                origin: origin.into(),
                state: "-".into(),
                field: "state",
                detail: "no planning states".into(),
            });
        }
        for (i, s) in self.states.iter().enumerate() {
            s.validate(origin)?;
            if self.states[..i].iter().any(|o| o.name == s.name) {
                return Err(Error::BadSpec {
                    origin: origin.into(),
                    state: s.name.clone(),
                    field: "name",
                    detail: "repeated".into(),
                });
            }
        }
        Ok(())
    }

    /// Parse and validate TOML; `origin` names the source in errors.
    pub fn from_toml_str(s: &str, origin: &str) -> Result<Self> {
        let p: Self = toml::from_str(s).map_err(|source| Error::TomlRead {
            path: origin.into(),
            source,
        })?;
        p.validate(origin)?;
        Ok(p)
    }

    /// The set as TOML (validated first).
    pub fn to_toml_string(&self) -> Result<String> {
        self.validate(&format!("planning states '{}'", self.name))?;
        Ok(toml::to_string(self)?)
    }

    /// Load and validate a planning-states TOML file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let p: Self = bkd_core::read_toml(path)?;
        p.validate(&path.display().to_string())?;
        Ok(p)
    }

    /// Write the set as TOML (a run saves its states, fitted or not, next to
    /// its outputs and reloads them with [`PlanningStates::load`]).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let s = self.to_toml_string()?;
        std::fs::write(path, s).map_err(|source| Error::Io {
            path: path.into(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variable_names_are_the_toml_names() {
        for v in Variable::ALL {
            assert_eq!(toml::Value::try_from(v).unwrap().as_str(), Some(v.name()));
        }
    }

    #[test]
    fn presets_are_valid_and_sized() {
        let b = PlanningStates::bucketkd();
        b.validate("preset bucketkd").unwrap();
        assert_eq!(b.len(), 8);
        assert_eq!(b.group_sizes(), vec![4, 3, 4, 3, 3, 3, 3, 3]);
        assert_eq!(b.total_classes(), 26);
        let p = PlanningStates::plankd();
        p.validate("preset plankd").unwrap();
        assert_eq!(p.group_sizes(), vec![2, 2, 3, 2, 2, 2, 2, 2]);
        assert!(PlanningStates::preset("nope").is_none());
    }

    #[test]
    fn toml_round_trip_of_both_presets_and_a_file() {
        for p in [PlanningStates::bucketkd(), PlanningStates::plankd()] {
            let s = p.to_toml_string().unwrap();
            let q = PlanningStates::from_toml_str(&s, "mem").unwrap();
            assert_eq!(p, q, "{s}");
        }
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("states.toml");
        PlanningStates::bucketkd().save(&f).unwrap();
        assert_eq!(
            PlanningStates::load(&f).unwrap(),
            PlanningStates::bucketkd()
        );
        let text = std::fs::read_to_string(&f).unwrap();
        assert!(
            text.contains("[[state]]") && text.contains("edges = [0.05, 0.5]"),
            "{text}"
        );
    }

    #[test]
    fn user_defined_states_from_toml() {
        let s = r#"
name = "mine"
[[state]]
name = "speed"
variable = "speed"
classes = ["stopped", "slow", "fast"]
edges = [0.5, 8.0]
at_edge = "lower"
[[state]]
name = "peds"
variable = "pedestrian_zone"
classes = ["none", "ahead", "side"]
radius = 15.0
corridor = { x_max = 10.0 }
"#;
        let p = PlanningStates::from_toml_str(s, "mine.toml").unwrap();
        assert_eq!(p.group_sizes(), vec![3, 3]);
        let c = p.states[1].corridor_or_default();
        assert_eq!((c.x_min, c.x_max, c.half_width), (0.0, 10.0, 3.5));
        assert_eq!(
            p.states[0].rule(),
            Rule::Edges {
                edges: vec![0.5, 8.0],
                at_edge: AtEdge::Lower
            }
        );
    }

    #[test]
    fn bad_specs_name_state_and_field() {
        let cases = [
            // unknown key
            (
                "name='x'\n[[state]]\nname='a'\nvariable='brake'\nclasses=['a','b']\nedges=[0.1]\nedge=[1]",
                "edge",
            ),
            // wrong edge count
            (
                "name='x'\n[[state]]\nname='a'\nvariable='brake'\nclasses=['a','b']\nedges=[0.1,0.2]",
                "edges",
            ),
            // not increasing
            (
                "name='x'\n[[state]]\nname='a'\nvariable='brake'\nclasses=['a','b','c']\nedges=[0.2,0.2]",
                "edges",
            ),
            // categorical with edges
            (
                "name='x'\n[[state]]\nname='a'\nvariable='light'\nclasses=['a','b','c','d']\nedges=[1,2,3]",
                "edges",
            ),
            // wrong class count for categorical
            (
                "name='x'\n[[state]]\nname='a'\nvariable='junction'\nclasses=['a','b']",
                "classes",
            ),
            // radius where none is read
            (
                "name='x'\n[[state]]\nname='a'\nvariable='brake'\nclasses=['a','b']\nedges=[0.1]\nradius=3",
                "radius",
            ),
            // unknown variable
            (
                "name='x'\n[[state]]\nname='a'\nvariable='weather'\nclasses=['a','b']",
                "weather",
            ),
            // repeated names
            (
                "name='x'\n[[state]]\nname='a'\nvariable='stop_sign'\nclasses=['a','b']\n[[state]]\nname='a'\nvariable='stop_sign'\nclasses=['a','b']",
                "name",
            ),
        ];
        for (toml, needle) in cases {
            let e = PlanningStates::from_toml_str(toml, "f.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains("f.toml") && e.contains(needle), "{needle}: {e}");
        }
    }
}

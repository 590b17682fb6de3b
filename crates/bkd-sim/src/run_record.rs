//! What produced a closed-loop run folder (`run.json`, [`RunRecord`]) and
//! the check that a resumed run is the same run ([`prepare_run_folder`]);
//! re-exported by [`crate::eval`].

use crate::SimError;
use crate::eval::EvalConfig;
use crate::visuals::VisualsMode;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What produced a run folder (`run.json`): a resumed run must match it
/// field for field (the weights by content hash, not by path).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunRecord {
    /// Policy kind (`expert`, `tcp`, `oracle`).
    pub policy: String,
    /// Model preset (learned policies).
    pub model: Option<String>,
    /// Weights file as given (informative, not compared).
    pub weights: Option<String>,
    /// FNV-1a 64 of the whole weights file, hex ([`file_fnv1a64`]).
    pub weights_fnv1a64: Option<String>,
    /// Fusion mode (TCP-style policies).
    pub fusion: Option<String>,
    /// What follows the fusion (TCP-style policies): `none` or
    /// `bench2drive` (the agent limits).
    pub agent_limits: Option<String>,
    /// The model's inference path (`eager`, `folded-fp32-cl`,
    /// `folded-bf16-cl`, …: bkd-eval's `ModelPath::name`); bf16
    /// paths drive slightly differently from fp32 ones, so a run folder
    /// records which one it was scored with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_path: Option<String>,
    /// Intra-op threads of each model call: results can differ in the last
    /// bits between thread counts, and a closed loop can drive those apart,
    /// so a folder's routes are all driven with one count (`None`: not
    /// recorded, as in folders written before this field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_threads: Option<usize>,
    /// Route-set seed.
    pub route_seed: u64,
    /// Instances per scenario type.
    pub per_type: usize,
    /// Routes run (a prefix of the set).
    pub routes: usize,
    /// Camera width.
    pub width: u32,
    /// Camera height.
    pub height: u32,
    /// The look every route is drawn in (`bkd_sim::visuals`); the plain
    /// look is not written, as in folders written before this field.
    #[serde(
        default = "VisualsMode::plain",
        skip_serializing_if = "VisualsMode::is_plain"
    )]
    pub visuals: VisualsMode,
}

impl RunRecord {
    /// A record for the expert (or any policy without model options).
    pub fn plain(
        policy: &str,
        route_seed: u64,
        per_type: usize,
        routes: usize,
        width: u32,
        height: u32,
    ) -> Self {
        RunRecord {
            policy: policy.into(),
            model: None,
            weights: None,
            weights_fnv1a64: None,
            fusion: None,
            agent_limits: None,
            model_path: None,
            model_threads: None,
            route_seed,
            per_type,
            routes,
            width,
            height,
            visuals: VisualsMode::Plain,
        }
    }

    /// The same record for routes drawn in the look `visuals`.
    pub fn with_visuals(self, visuals: VisualsMode) -> Self {
        RunRecord { visuals, ..self }
    }

    /// The fields in which `other` differs from `self` (not the weights
    /// path, whose hash is compared, nor the route count, a prefix of the
    /// same set).
    pub fn differences(&self, other: &RunRecord) -> Vec<String> {
        let a = serde_json::to_value(self).unwrap_or_default();
        let b = serde_json::to_value(other).unwrap_or_default();
        let mut out = vec![];
        if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
            for (k, va) in a {
                // the weights are compared by hash; the route count and the
                // instances per type only pick a prefix of the same set
                // (`route_set(k, seed)` begins with `route_set(j, seed)` for
                // j < k, and each route file is checked by id, seed and
                // scenario)
                if k == "weights" || k == "routes" || k == "per_type" || k == "visuals" {
                    continue;
                }
                let vb = b.get(k).cloned().unwrap_or_default();
                if *va != vb {
                    out.push(format!("{k}: {va} there, {vb} now"));
                }
            }
        }
        // compared both ways: the plain look is not written, so a plain
        // folder's record has no key to iterate over
        if self.visuals != other.visuals {
            out.push(format!(
                "visuals: {} there, {} now",
                self.visuals.name(),
                other.visuals.name()
            ));
        }
        out
    }
}

/// FNV-1a 64 of a file's whole content, as 16 hex digits.
pub fn file_fnv1a64(path: &Path) -> Result<String, SimError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| SimError::io(path, e))?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| SimError::io(path, e))?;
        if n == 0 {
            break;
        }
        for &b in &buf[..n] {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    Ok(format!("{h:016x}"))
}

/// Checks `cfg.out/run.json` against `cfg.record` (or clears the folder's
/// results with `cfg.restart`), then writes the record.
pub(crate) fn prepare_run_folder(cfg: &EvalConfig) -> Result<(), SimError> {
    let rec = cfg.out.join("run.json");
    let routes = cfg.out.join("routes");
    let old: Option<RunRecord> = match std::fs::read(&rec) {
        Ok(b) => Some(
            serde_json::from_slice(&b).map_err(|source| SimError::RunRecord {
                path: rec.clone(),
                source,
            })?,
        ),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(SimError::io(&rec, e)),
    };
    let has_results = routes.is_dir()
        && std::fs::read_dir(&routes)
            .map_err(|e| SimError::io(&routes, e))?
            .next()
            .is_some();
    if !cfg.restart {
        match &old {
            Some(o) => {
                let d = o.differences(&cfg.record);
                if !d.is_empty() {
                    return Err(SimError::Config(format!(
                        "{} holds a different run ({}); use --restart to discard it, or another --out",
                        rec.display(),
                        d.join("; ")
                    )));
                }
            }
            None if has_results => {
                return Err(SimError::Config(format!(
                    "{} holds route results but no run.json (what produced them is unknown); use --restart to discard them, or another --out",
                    routes.display()
                )));
            }
            None => {}
        }
    } else {
        for d in ["routes", "topdown"] {
            let p = cfg.out.join(d);
            if p.exists() {
                std::fs::remove_dir_all(&p).map_err(|e| SimError::io(&p, e))?;
            }
        }
        for f in ["results.json", "results.md"] {
            let p = cfg.out.join(f);
            if p.exists() {
                std::fs::remove_file(&p).map_err(|e| SimError::io(&p, e))?;
            }
        }
    }
    std::fs::create_dir_all(&cfg.out).map_err(|e| SimError::io(&cfg.out, e))?;
    let text = serde_json::to_vec_pretty(&cfg.record).map_err(|e| SimError::json(&rec, e))?;
    std::fs::write(&rec, text).map_err(|e| SimError::io(&rec, e))
}

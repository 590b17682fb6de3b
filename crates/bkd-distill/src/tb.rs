//! TensorBoard event files (`docs/training.md`, "TensorBoard"): what a run
//! logs, written so that TensorBoard itself reads it (`tensorboard
//! --logdir runs/`). The record framing (length, masked CRC32C) and the
//! TensorFlow protos are the `tfrecord` crate's; the hparams plugin's
//! messages are declared below with `prost`, field for field as in
//! TensorBoard's `plugins/hparams/plugin_data.proto` and `api.proto`.
//!
//! One file per process that writes the run
//! (`tb/events.out.tfevents.<seconds>.<host>.<pid>.<n>.bkd`). A resumed run
//! starts its file with a `SessionLog` START event at the checkpoint's
//! step: TensorBoard's reader then drops every event of the earlier files
//! at that step or later (the steps the resumed run writes again), as the
//! JSONL log is cut back, so a resumed run reads as an uninterrupted one.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message;
use tfrecord::protobuf::summary::{Image, Value as SummaryValue, value::Value as ValueKind};
use tfrecord::protobuf::summary_metadata::PluginData;
use tfrecord::protobuf::{
    DataType, Event, SessionLog, Summary, SummaryMetadata, TensorProto, TensorShapeProto, event,
    session_log,
};
use tfrecord::{EventWriter, EventWriterConfig};

use crate::{Error, Result};

/// The folder of a run's event files.
pub const TB_DIR: &str = "tb";

/// An hparams value: a number, a string or a flag.
#[derive(Debug, Clone, PartialEq)]
pub enum HValue {
    /// A number (weights, learning rate, seed).
    Number(f64),
    /// A string (variant, preset).
    Text(String),
    /// A flag.
    Bool(bool),
}

/// A run's event file, open for appending events.
pub struct TbWriter {
    w: EventWriter<BufWriter<File>>,
    path: PathBuf,
}

impl std::fmt::Debug for TbWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TbWriter")
            .field("path", &self.path)
            .finish()
    }
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn tb_err(path: &Path, e: tfrecord::Error) -> Error {
    Error::Input {
        path: path.to_path_buf(),
        detail: format!("cannot write TensorBoard events: {e}"),
    }
}

fn plugin(name: &str, content: Vec<u8>) -> Option<SummaryMetadata> {
    Some(SummaryMetadata {
        plugin_data: Some(PluginData {
            plugin_name: name.into(),
            content,
        }),
        ..Default::default()
    })
}

impl TbWriter {
    /// Opens a new event file in `run/tb/`. `resumed_at`: the checkpoint
    /// step a resumed run continues from (its later events in earlier
    /// files are then superseded).
    pub fn create(run: &Path, resumed_at: Option<u64>) -> Result<Self> {
        let dir = run.join(TB_DIR);
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let host = std::fs::read_to_string("/etc/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "localhost".into());
        // sorted by name is the order TensorBoard reads files in: seconds
        // first, then a counter for files a process opens within one
        static OPENED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = OPENED.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let path = dir.join(format!(
            "events.out.tfevents.{:010}.{host}.{}.{n}.bkd",
            now() as u64,
            std::process::id()
        ));
        let w = EventWriter::create(&path, EventWriterConfig { auto_flush: false })
            .map_err(|e| tb_err(&path, e))?;
        let mut t = TbWriter { w, path };
        t.event(0, event::What::FileVersion("brain.Event:2".into()))?;
        if let Some(step) = resumed_at {
            t.event(
                step as i64,
                event::What::SessionLog(SessionLog {
                    status: session_log::SessionStatus::Start as i32,
                    ..Default::default()
                }),
            )?;
        }
        t.flush()?;
        Ok(t)
    }

    /// The event file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn event(&mut self, step: i64, what: event::What) -> Result<()> {
        let e = Event {
            wall_time: now(),
            step,
            source_metadata: None,
            what: Some(what),
        };
        let path = self.path.clone();
        self.w.write_event(e).map_err(|e| tb_err(&path, e))
    }

    fn summary(&mut self, step: u64, value: SummaryValue) -> Result<()> {
        self.event(
            step as i64,
            event::What::Summary(Summary { value: vec![value] }),
        )
    }

    /// A scalar (TensorBoard's scalars dashboard), as f32.
    pub fn scalar(&mut self, tag: &str, step: u64, value: f64) -> Result<()> {
        self.summary(
            step,
            SummaryValue {
                tag: tag.into(),
                value: Some(ValueKind::SimpleValue(value as f32)),
                ..Default::default()
            },
        )
    }

    /// Markdown text (the text dashboard).
    pub fn text(&mut self, tag: &str, step: u64, markdown: &str) -> Result<()> {
        self.summary(
            step,
            SummaryValue {
                tag: tag.into(),
                metadata: plugin("text", vec![]),
                value: Some(ValueKind::Tensor(TensorProto {
                    dtype: DataType::DtString as i32,
                    tensor_shape: Some(TensorShapeProto::default()),
                    string_val: vec![markdown.as_bytes().to_vec()],
                    ..Default::default()
                })),
                ..Default::default()
            },
        )
    }

    /// A PNG image (the images dashboard); `png` is the encoded file.
    pub fn png(&mut self, tag: &str, step: u64, png: &[u8], width: u32, height: u32) -> Result<()> {
        self.summary(
            step,
            SummaryValue {
                tag: tag.into(),
                value: Some(ValueKind::Image(Image {
                    height: height as i32,
                    width: width as i32,
                    colorspace: 3,
                    encoded_image_string: png.to_vec(),
                })),
                ..Default::default()
            },
        )
    }

    /// The run's hyper-parameters for TensorBoard's hparams dashboard (a
    /// session start), so that a folder of runs compares in one table;
    /// `metrics` are the scalar tags shown beside them.
    pub fn hparams(&mut self, hparams: &BTreeMap<String, HValue>, metrics: &[&str]) -> Result<()> {
        let experiment = hp::HParamsPluginData {
            version: 0,
            data: Some(hp::Data::Experiment(hp::Experiment {
                hparam_infos: hparams
                    .keys()
                    .map(|k| hp::HParamInfo {
                        name: k.clone(),
                        ..Default::default()
                    })
                    .collect(),
                metric_infos: metrics
                    .iter()
                    .map(|m| hp::MetricInfo {
                        name: Some(hp::MetricName {
                            group: String::new(),
                            tag: (*m).into(),
                        }),
                        ..Default::default()
                    })
                    .collect(),
                ..Default::default()
            })),
        };
        let start = hp::HParamsPluginData {
            version: 0,
            data: Some(hp::Data::SessionStartInfo(hp::SessionStartInfo {
                hparams: hparams
                    .iter()
                    .map(|(k, v)| {
                        let kind = match v {
                            HValue::Number(x) => hp::Kind::Number(*x),
                            HValue::Text(s) => hp::Kind::Text(s.clone()),
                            HValue::Bool(b) => hp::Kind::Bool(*b),
                        };
                        (k.clone(), hp::PbValue { kind: Some(kind) })
                    })
                    .collect(),
                start_time_secs: now(),
                ..Default::default()
            })),
        };
        for (tag, data) in [
            ("_hparams_/experiment", experiment),
            ("_hparams_/session_start_info", start),
        ] {
            self.summary(
                0,
                SummaryValue {
                    tag: tag.into(),
                    metadata: plugin("hparams", data.encode_to_vec()),
                    value: Some(ValueKind::Tensor(TensorProto {
                        dtype: DataType::DtFloat as i32,
                        tensor_shape: Some(TensorShapeProto::default()),
                        float_val: vec![0.0],
                        ..Default::default()
                    })),
                    ..Default::default()
                },
            )?;
        }
        Ok(())
    }

    /// Writes the buffered events to the file.
    pub fn flush(&mut self) -> Result<()> {
        let path = self.path.clone();
        self.w.flush().map_err(|e| tb_err(&path, e))
    }
}

impl Drop for TbWriter {
    fn drop(&mut self) {
        let _ = self.w.flush();
    }
}

impl TbWriter {
    /// A training step's JSONL record as scalars: `loss/<term>` for every
    /// objective term (unweighted, `total` included), `train/lr`,
    /// `train/grad_norm` (when finite), `train/samples_per_s`,
    /// `train/data_wait_ms`, and on the steps they are logged the per-term
    /// gradient norms `grad_norm/<term>/<parameter set>`.
    pub fn step_record(&mut self, r: &crate::log::StepRecord) -> Result<()> {
        for (k, v) in &r.terms {
            if v.is_finite() {
                self.scalar(&format!("loss/{k}"), r.step, *v)?;
            }
        }
        self.scalar("train/lr", r.step, r.lr)?;
        if r.grad_norm.is_finite() {
            self.scalar("train/grad_norm", r.step, r.grad_norm)?;
        }
        self.scalar("train/samples_per_s", r.step, r.samples_per_s)?;
        // per-term gradient norms on the student and the KD modules, on
        // the steps they are logged (`log.grad_norms_every_steps`)
        if let Some(g) = &r.grad_norms {
            for (term, sets) in g {
                for (set, v) in &sets.0 {
                    if v.is_finite() {
                        self.scalar(&format!("grad_norm/{term}/{set}"), r.step, *v)?;
                    }
                }
            }
        }
        self.scalar("train/data_wait_ms", r.step, r.data_wait_ms)
    }

    /// A validation record as scalars `val/<metric>` (every finite number
    /// of the open-loop metrics; `val/l2_<k>` per horizon), at the global
    /// step it ran after.
    pub fn val_record(&mut self, r: &crate::log::ValRecord) -> Result<()> {
        let v = serde_json::to_value(&r.metrics).unwrap_or_default();
        if let Some(m) = v.as_object() {
            for (k, x) in m {
                match x {
                    serde_json::Value::Number(n) if k != "samples" => {
                        if let Some(f) = n.as_f64() {
                            self.scalar(&format!("val/{k}"), r.step, f)?;
                        }
                    }
                    serde_json::Value::Array(a) => {
                        for (i, y) in a.iter().enumerate() {
                            if let Some(f) = y.as_f64() {
                                self.scalar(&format!("val/{k}_{}", i + 1), r.step, f)?;
                            }
                        }
                    }
                    _ => {}
                }
            }
        }
        self.flush()
    }
}

/// The scalar tags the hparams dashboard shows beside a run's
/// hyper-parameters.
pub const HPARAM_METRICS: &[&str] = &["val/val_loss", "val/ade", "val/fde", "loss/total"];

/// A run's hyper-parameters as the hparams dashboard shows them: variant,
/// seed, learning rate, batch size, the objective's weights, the IB tap,
/// parameters of the student (`model/*`).
pub fn run_hparams(cfg: &crate::config::RunConfig) -> BTreeMap<String, HValue> {
    let mut h = BTreeMap::new();
    h.insert("variant".into(), HValue::Text(cfg.variant.to_string()));
    h.insert("seed".into(), HValue::Number(cfg.seed as f64));
    h.insert("optim/lr".into(), HValue::Number(cfg.optim.lr));
    h.insert(
        "loader/batch_size".into(),
        HValue::Number(cfg.loader.batch_size as f64),
    );
    if cfg.variant.spec().distill {
        let w = &cfg.kd.weights;
        h.insert("kd/alpha_z".into(), HValue::Number(w.alpha_z));
        h.insert("kd/alpha_r".into(), HValue::Number(w.alpha_r));
        h.insert("kd/alpha_e".into(), HValue::Number(w.alpha_e));
        h.insert("kd/tap".into(), HValue::Text(cfg.kd.tap.to_string()));
    }
    h.insert(
        "model/resnet_width".into(),
        HValue::Number(cfg.model.resnet_width as f64),
    );
    h.insert(
        "model/input".into(),
        HValue::Text(format!(
            "{}x{}",
            cfg.model.image_height, cfg.model.image_width
        )),
    );
    h
}

/// TensorBoard's hparams plugin messages (`plugin_data.proto`, `api.proto`)
/// and `google.protobuf.Value`, as prost structs with the same field
/// numbers.
mod hp {
    use std::collections::HashMap;

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct HParamsPluginData {
        #[prost(int32, tag = "1")]
        pub version: i32,
        #[prost(oneof = "Data", tags = "2, 3")]
        pub data: Option<Data>,
    }

    #[derive(Clone, PartialEq, prost::Oneof)]
    pub enum Data {
        #[prost(message, tag = "2")]
        Experiment(Experiment),
        #[prost(message, tag = "3")]
        SessionStartInfo(SessionStartInfo),
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Experiment {
        #[prost(string, tag = "1")]
        pub description: String,
        #[prost(string, tag = "2")]
        pub user: String,
        #[prost(double, tag = "3")]
        pub time_created_secs: f64,
        #[prost(message, repeated, tag = "4")]
        pub hparam_infos: Vec<HParamInfo>,
        #[prost(message, repeated, tag = "5")]
        pub metric_infos: Vec<MetricInfo>,
        #[prost(string, tag = "6")]
        pub name: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct HParamInfo {
        #[prost(string, tag = "1")]
        pub name: String,
        #[prost(string, tag = "2")]
        pub display_name: String,
        #[prost(string, tag = "3")]
        pub description: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct MetricName {
        #[prost(string, tag = "1")]
        pub group: String,
        #[prost(string, tag = "2")]
        pub tag: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct MetricInfo {
        #[prost(message, optional, tag = "1")]
        pub name: Option<MetricName>,
        #[prost(string, tag = "3")]
        pub display_name: String,
        #[prost(string, tag = "4")]
        pub description: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct SessionStartInfo {
        #[prost(map = "string, message", tag = "1")]
        pub hparams: HashMap<String, PbValue>,
        #[prost(string, tag = "2")]
        pub model_uri: String,
        #[prost(string, tag = "3")]
        pub monitor_url: String,
        #[prost(string, tag = "4")]
        pub group_name: String,
        #[prost(double, tag = "5")]
        pub start_time_secs: f64,
    }

    /// `google.protobuf.Value`.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct PbValue {
        #[prost(oneof = "Kind", tags = "2, 3, 4")]
        pub kind: Option<Kind>,
    }

    #[derive(Clone, PartialEq, prost::Oneof)]
    pub enum Kind {
        /// `number_value`.
        #[prost(double, tag = "2")]
        Number(f64),
        /// `string_value`.
        #[prost(string, tag = "3")]
        Text(String),
        /// `bool_value`.
        #[prost(bool, tag = "4")]
        Bool(bool),
    }
}

//! A bkd-tcp model as a closed-loop [`Policy`], as the reference TCP agent
//! runs it (`docs/models.md`; `docs/sim.md`, "Closed loop"): each camera frame is JPEG-encoded at quality 20 and decoded
//! again; the image is prepared exactly as the training reader does, by
//! bkd-data's own image function on those JPEG files (crop, join, bilinear
//! resize, ImageNet normalisation); the 9-d state is
//! `[speed/12, target_x, target_y, one-hot(command)]`; the waypoints and
//! action logits go through bkd-tcp's controller and fusion.

use crate::Result;
use bkd_data::ImageConfig;
use bkd_sim::SimError;
use bkd_sim::agents::Control;
pub use bkd_sim::eval::ModelLatency;
use bkd_sim::eval::{Policy, RouteInfo, SensorFrame};
use bkd_sim::sensors::{CAMERA_DIRS, JPEG_QUALITY, encode_jpeg};
use bkd_sim::world::World;
use bkd_tcp::actions::NUM_ACTIONS;
use bkd_tcp::fusion::PostProcess;
use bkd_tcp::infer::{InferOptions, InferenceModel};
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{ControlFusion, FusionMode, Preset, TcpConfig};
use rayon::prelude::*;
use std::path::Path;
use std::time::Instant;
use tch::{Device, Kind, Tensor};

/// Which pass a [`TcpPolicy`] runs the model with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelPath {
    /// The eval-mode model as trained (`Tcp::forward_t`, every output).
    Eager,
    /// bkd-tcp's inference path ([`InferenceModel::drive`]): BatchNorm
    /// folded, weights converted once, only the waypoints and the current
    /// action computed.
    Folded(InferOptions),
}

impl ModelPath {
    /// The default: the folded path with [`InferOptions::fastest`] for
    /// `device` (bf16 oneDNN-blocked on AMX CPUs, bf16 channels-last on CUDA,
    /// fp32 channels-last otherwise).
    pub fn fastest(device: Device) -> Self {
        ModelPath::Folded(InferOptions::fastest(device))
    }

    /// `eager` or the folded path's name (`folded-bf16-cl`, …).
    pub fn name(&self) -> String {
        match self {
            ModelPath::Eager => "eager".into(),
            ModelPath::Folded(o) => o.name(),
        }
    }
}

/// libtorch's intra-op thread count now, and each copy's share when
/// `copies` models drive routes at once ([`bkd_sim::eval::evaluate_pool`]):
/// the count divided among them, at least one each.
pub fn threads_per_copy(copies: usize) -> (usize, usize) {
    let threads = tch::get_num_threads().max(1) as usize;
    (threads, (threads / copies.max(1)).max(1))
}

/// Runs `f` with libtorch's intra-op thread count set to `per_copy`, then
/// sets it back to `threads` (the pair [`threads_per_copy`] returns; the
/// count is process-wide, so it is set around the whole pool).
pub fn with_threads<T>(threads: usize, per_copy: usize, f: impl FnOnce() -> T) -> T {
    if per_copy != threads {
        tch::set_num_threads(per_copy as i32);
    }
    let out = f();
    if per_copy != threads {
        tch::set_num_threads(threads as i32);
    }
    out
}

/// How a closed-loop TCP-style policy turns waypoints and action logits
/// into a control: the fusion mode (reference controller constants,
/// α = 0.5) and what follows it, either nothing or the Bench2Drive agent's
/// limits ([`PostProcess::BENCH2DRIVE`]: speed-dependent throttle cap,
/// binary brake, zero control on the first frame).
///
/// The synthetic closed loop defaults to [`PostProcess::None`]
/// (`docs/sim.md`, "Agent limits", says why); anything meant for CARLA
/// uses [`PostProcess::BENCH2DRIVE`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOptions {
    /// Which branch drives.
    pub mode: FusionMode,
    /// After fusion.
    pub post: PostProcess,
}

impl Default for ControlOptions {
    /// `only_traj`, no agent limits (the synthetic closed loop's default).
    fn default() -> Self {
        ControlOptions {
            mode: FusionMode::OnlyTraj,
            post: PostProcess::None,
        }
    }
}

impl ControlOptions {
    /// A short description for reports and run records, e.g.
    /// `only_traj, agent limits bench2drive`.
    pub fn describe(&self) -> String {
        format!("{}, agent limits {}", self.mode, self.post)
    }
}

/// Waypoints + action logits → control, shared by [`TcpPolicy`] and the
/// oracle ([`crate::oracle::OraclePolicy`]) so both go through exactly the
/// same controller, fusion and post-processing.
#[derive(Debug, Clone)]
pub struct ControlStage {
    fusion: ControlFusion,
}

impl ControlStage {
    /// A stage with the reference controller constants.
    pub fn new(o: ControlOptions) -> Self {
        Self {
            fusion: ControlFusion::with_post(o.mode, o.post),
        }
    }
    /// A new route: PIDs cleared.
    pub fn reset(&mut self) {
        self.fusion.reset();
    }
    /// One frame: waypoints (x forward, y right, m), logits, speed (m/s),
    /// target point (m) → control (zero on a warm-up frame of the agent
    /// limits).
    pub fn control(
        &mut self,
        waypoints: &[[f32; 2]],
        logits: &[f32; NUM_ACTIONS],
        speed: f32,
        target: [f32; 2],
    ) -> Control {
        let c = self.fusion.step(waypoints, logits, speed, target);
        Control {
            throttle: c.throttle as f64,
            steer: c.steer as f64,
            brake: c.brake as f64,
        }
    }
}

/// A TCP model driving.
pub struct TcpPolicy {
    model: TcpModel,
    /// The folded path when [`ModelPath::Folded`].
    folded: Option<InferenceModel>,
    path: ModelPath,
    latency: ModelLatency,
    cfg: TcpConfig,
    stage: ControlStage,
    options: ControlOptions,
    image: ImageConfig,
    device: Device,
    name: String,
}

impl std::fmt::Debug for TcpPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TcpPolicy")
            .field("name", &self.name)
            .field("options", &self.options)
            .field("path", &self.path.name())
            .finish()
    }
}

impl TcpPolicy {
    /// Loads preset `preset` (e.g. `tcp-26.6m`) with weights `weights`
    /// (safetensors, strict) on `device`, driving through `options`.
    pub fn load(
        preset: &str,
        weights: &Path,
        options: ControlOptions,
        device: Device,
    ) -> Result<Self> {
        let p: Preset = preset.parse()?;
        Self::from_config(&p.config(), weights, options, device, preset)
    }

    /// A policy from an architecture (any input size: images are built at
    /// the config's size) and its weights (safetensors, strict).
    pub fn from_config(
        cfg: &TcpConfig,
        weights: &Path,
        options: ControlOptions,
        device: Device,
        name: &str,
    ) -> Result<Self> {
        let model =
            TcpModel::load(cfg, device, weights).map_err(|source| crate::Error::Weights {
                path: weights.into(),
                source: Box::new(source),
            })?;
        let image = ImageConfig {
            height: cfg.image_height as usize,
            width: cfg.image_width as usize,
            ..Default::default()
        };
        Self::assemble(
            model,
            cfg.clone(),
            options,
            image,
            device,
            format!("tcp {name} ({})", options.describe()),
        )
    }

    fn assemble(
        model: TcpModel,
        cfg: TcpConfig,
        options: ControlOptions,
        image: ImageConfig,
        device: Device,
        name: String,
    ) -> Result<Self> {
        let mut p = Self {
            model,
            folded: None,
            path: ModelPath::Eager,
            latency: ModelLatency::default(),
            cfg,
            stage: ControlStage::new(options),
            options,
            image,
            device,
            name,
        };
        p.set_model_path(ModelPath::fastest(device))?;
        Ok(p)
    }

    /// Switches the model pass (the constructors pick
    /// [`ModelPath::fastest`]); a folded path is built from the loaded
    /// weights now, once. Resets the latency statistics.
    pub fn set_model_path(&mut self, path: ModelPath) -> Result<()> {
        self.folded = match path {
            ModelPath::Eager => None,
            ModelPath::Folded(o) => Some(
                InferenceModel::new(
                    &self.model,
                    InferOptions {
                        device: self.device,
                        ..o
                    },
                )
                .map_err(|e| SimError::Config(format!("inference path {}: {e}", o.name())))?,
            ),
        };
        self.path = path;
        self.latency = ModelLatency::default();
        Ok(())
    }

    /// The model pass in use.
    pub fn model_path(&self) -> ModelPath {
        self.path
    }

    /// Model latency per frame so far (see [`ModelLatency`]).
    pub fn model_latency(&self) -> ModelLatency {
        self.latency
    }

    /// One frame as [`Policy::act`] runs it, with the time of each step:
    /// JPEG-encode the cameras at q20 and decode them again (as the
    /// reference agent does, so closed-loop images match the training data)
    /// with bkd-data's image builder (crop, join, resize, normalise), the
    /// model call, and the controller + fusion. The cameras are encoded and
    /// decoded in parallel on rayon's pool (the same bytes on any number of
    /// threads).
    pub fn act_timed(
        &mut self,
        frame: &SensorFrame,
    ) -> std::result::Result<(Control, FrameTiming), SimError> {
        let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let jpegs = frame
            .images
            .par_iter()
            .map(|img| encode_jpeg(img, JPEG_QUALITY))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let encode_ms = ms(t);
        let t = Instant::now();
        let refs: Vec<&[u8]> = jpegs.iter().map(|j| j.as_slice()).collect();
        let names: Vec<&Path> = CAMERA_DIRS.iter().map(Path::new).collect();
        let chw = bkd_data::image::build_image_from_jpegs(&refs, &names, &self.image)
            .map_err(SimError::PolicyImage)?;
        let (h, w) = (self.image.height as i64, self.image.width as i64);
        let image = Tensor::from_slice(&chw)
            .view([1, 3, h, w])
            .to_device(self.device);
        let decode_ms = ms(t);
        let t = Instant::now();
        let tp = [frame.target_point[0] as f32, frame.target_point[1] as f32];
        let state = bkd_tcp::input::state_vector(frame.speed as f32, tp, frame.command)
            .ok_or_else(|| SimError::Policy(format!("invalid command {}", frame.command)))?;
        let state = Tensor::from_slice(&state)
            .view([1, bkd_tcp::input::STATE_DIM as i64])
            .to_device(self.device);
        let tpt = Tensor::from_slice(&tp).view([1, 2]).to_device(self.device);
        let (wp, lg) = match &self.folded {
            Some(m) => {
                let d = m
                    .drive(&image, &state, &tpt)
                    .map_err(|e| SimError::Policy(format!("model: {e}")))?;
                (d.pred_wp, d.action_index)
            }
            None => {
                let o = tch::no_grad(|| self.model.model.forward_t(&image, &state, &tpt, false));
                (o.pred_wp, o.action_index)
            }
        };
        let wp = wp.to_kind(Kind::Float).to_device(Device::Cpu).view([-1]);
        let wp: Vec<f32> = Vec::<f32>::try_from(&wp).map_err(|source| SimError::Torch {
            what: "waypoints",
            source: Box::new(source),
        })?;
        let lg = lg.to_kind(Kind::Float).to_device(Device::Cpu).view([-1]);
        let lg: Vec<f32> = Vec::<f32>::try_from(&lg).map_err(|source| SimError::Torch {
            what: "logits",
            source: Box::new(source),
        })?;
        let model_ms = ms(t);
        self.latency.add(model_ms);
        let t = Instant::now();
        if wp.len() != 2 * self.cfg.pred_len as usize {
            return Err(SimError::Policy(format!(
                "expected {} waypoints, got {} values",
                self.cfg.pred_len,
                wp.len()
            )));
        }
        let wps: Vec<[f32; 2]> = wp.chunks(2).map(|c| [c[0], c[1]]).collect();
        let logits: [f32; NUM_ACTIONS] = lg
            .try_into()
            .map_err(|_| SimError::Policy(format!("expected {NUM_ACTIONS} action logits")))?;
        let c = self.stage.control(&wps, &logits, frame.speed as f32, tp);
        let control_ms = ms(t);
        Ok((
            c,
            FrameTiming {
                encode_ms,
                decode_ms,
                model_ms,
                control_ms,
            },
        ))
    }
}

/// Where one [`TcpPolicy::act_timed`] frame's time went, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameTiming {
    /// JPEG q20 encoding of the camera images.
    pub encode_ms: f64,
    /// Decoding them and building the model's input (crop, join, resize,
    /// normalise) into a tensor on the device.
    pub decode_ms: f64,
    /// The model call, input tensors → waypoints and logits on the host
    /// (what [`ModelLatency`] counts).
    pub model_ms: f64,
    /// Controller and fusion.
    pub control_ms: f64,
}

impl Policy for TcpPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn reset(&mut self, _info: &RouteInfo) -> std::result::Result<(), SimError> {
        self.stage.reset();
        Ok(())
    }
    fn model_latency(&self) -> Option<ModelLatency> {
        Some(self.latency)
    }
    fn act(
        &mut self,
        frame: &SensorFrame,
        _world: &World,
    ) -> std::result::Result<Control, SimError> {
        Ok(self.act_timed(frame)?.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bkd_sim::scenario::{Scenario, ScenarioKind};
    use bkd_sim::sensors::Cameras;

    #[test]
    fn tcp_policy_drives_with_finite_controls() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = Preset::Tcp5m.config();
        let w = dir.path().join("w.safetensors");
        TcpModel::new(&cfg, Device::Cpu)
            .unwrap()
            .save(&w, bkd_core::checkpoint::StorageDtype::F32)
            .unwrap();
        let opts = ControlOptions {
            mode: FusionMode::Merge,
            post: PostProcess::BENCH2DRIVE,
        };
        let mut pol = TcpPolicy::load("tcp-5.4m", &w, opts, Device::Cpu).unwrap();
        let sc = Scenario::build(ScenarioKind::LaneFollowing, 1).unwrap();
        let info = RouteInfo {
            spec: bkd_sim::scenario::route_set(1, 0)[0],
            route: sc.route.clone(),
        };
        pol.reset(&info).unwrap();
        let mut cams = Cameras::new(160, 90);
        let frame = SensorFrame {
            images: cams.render(&sc.world),
            speed: 3.0,
            target_point: [20.0, 0.5],
            command: 4,
            frame: 0,
        };
        // the agent limits' first frame is zero control
        let c0 = pol.act(&frame, &sc.world).unwrap();
        assert_eq!((c0.throttle, c0.steer, c0.brake), (0.0, 0.0, 0.0));
        for _ in 0..2 {
            let c = pol.act(&frame, &sc.world).unwrap();
            assert!(
                c.is_finite()
                    && (0.0..=1.0).contains(&c.throttle)
                    && (-1.0..=1.0).contains(&c.steer)
            );
        }
    }

    /// The folded fp32 path drives exactly as the eager model (controls
    /// within 1e-4), the default path is the fastest one for the device,
    /// and the model latency is counted per frame.
    #[test]
    fn folded_path_drives_as_the_eager_model() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = Preset::Tcp5m.config().with_input(64, 160);
        let w = dir.path().join("w.safetensors");
        tch::manual_seed(3);
        TcpModel::new(&cfg, Device::Cpu)
            .unwrap()
            .save(&w, bkd_core::checkpoint::StorageDtype::F32)
            .unwrap();
        let opts = ControlOptions {
            mode: FusionMode::Merge,
            post: PostProcess::None,
        };
        let mut eager = TcpPolicy::from_config(&cfg, &w, opts, Device::Cpu, "s").unwrap();
        assert_eq!(eager.model_path(), ModelPath::fastest(Device::Cpu));
        eager.set_model_path(ModelPath::Eager).unwrap();
        let mut folded = TcpPolicy::from_config(&cfg, &w, opts, Device::Cpu, "s").unwrap();
        folded
            .set_model_path(ModelPath::Folded(InferOptions::fp32(Device::Cpu)))
            .unwrap();
        let sc = Scenario::build(ScenarioKind::LaneFollowing, 1).unwrap();
        let mut cams = Cameras::new(160, 90);
        let frame = SensorFrame {
            images: cams.render(&sc.world),
            speed: 3.0,
            target_point: [20.0, 0.5],
            command: 4,
            frame: 0,
        };
        for _ in 0..2 {
            let a = eager.act(&frame, &sc.world).unwrap();
            let (b, t) = folded.act_timed(&frame).unwrap();
            for (x, y) in [
                (a.throttle, b.throttle),
                (a.steer, b.steer),
                (a.brake, b.brake),
            ] {
                assert!((x - y).abs() <= 1e-4, "eager {a:?} folded {b:?}");
            }
            assert!(t.model_ms > 0.0 && t.encode_ms > 0.0 && t.decode_ms > 0.0);
        }
        assert_eq!(folded.model_latency().frames, 2);
        assert_eq!(Policy::model_latency(&eager).map(|l| l.frames), Some(2));
    }
}

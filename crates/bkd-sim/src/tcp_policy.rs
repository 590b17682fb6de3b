//! A bkd-tcp model as a closed-loop [`Policy`], as the reference TCP agent
//! runs it (`docs/models.md`; `docs/sim.md`, "Closed loop"): each camera frame is JPEG-encoded at quality 20 and decoded
//! again; the image is prepared exactly as the training reader does, by
//! bkd-data's own image function on those JPEG files (crop, join, bilinear
//! resize, ImageNet normalisation); the 9-d state is
//! `[speed/12, target_x, target_y, one-hot(command)]`; the waypoints and
//! action logits go through bkd-tcp's controller and fusion.

use crate::SimError;
use crate::agents::Control;
use crate::eval::{Policy, RouteInfo, SensorFrame};
use crate::sensors::{CAMERA_DIRS, JPEG_QUALITY, encode_jpeg};
use crate::world::World;
use bkd_data::ImageConfig;
use bkd_tcp::actions::NUM_ACTIONS;
use bkd_tcp::fusion::PostProcess;
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{ControlFusion, FusionMode, Preset, TcpConfig};
use std::path::Path;
use tch::{Device, Kind, Tensor};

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
    ) -> Result<Self, SimError> {
        let p: Preset = preset.parse().map_err(|e| SimError::Tcp(Box::new(e)))?;
        let cfg = p.config();
        let model = TcpModel::load(&cfg, device, weights).map_err(|source| SimError::Weights {
            path: weights.into(),
            source: Box::new(source),
        })?;
        let image = ImageConfig {
            height: cfg.image_height as usize,
            width: cfg.image_width as usize,
            ..Default::default()
        };
        Ok(Self {
            model,
            cfg,
            stage: ControlStage::new(options),
            options,
            image,
            device,
            name: format!("tcp {preset} ({})", options.describe()),
        })
    }

    /// A policy from an architecture (any input size: images are built at
    /// the config's size) and its weights (safetensors, strict).
    pub fn from_config(
        cfg: &TcpConfig,
        weights: &Path,
        options: ControlOptions,
        device: Device,
        name: &str,
    ) -> Result<Self, SimError> {
        let model = TcpModel::load(cfg, device, weights).map_err(|source| SimError::Weights {
            path: weights.into(),
            source: Box::new(source),
        })?;
        let image = ImageConfig {
            height: cfg.image_height as usize,
            width: cfg.image_width as usize,
            ..Default::default()
        };
        Ok(Self {
            model,
            cfg: cfg.clone(),
            stage: ControlStage::new(options),
            options,
            image,
            device,
            name: format!("tcp {name} ({})", options.describe()),
        })
    }

    /// The model's 3×H×W input for a frame: each camera JPEG-encoded at
    /// q20 and decoded again (as the reference agent does, so closed-loop
    /// images match the training data), then bkd-data's image builder.
    fn image_tensor(&self, frame: &SensorFrame) -> Result<Tensor, SimError> {
        let jpegs = frame
            .images
            .iter()
            .map(|img| encode_jpeg(img, JPEG_QUALITY))
            .collect::<Result<Vec<_>, _>>()?;
        let refs: Vec<&[u8]> = jpegs.iter().map(|j| j.as_slice()).collect();
        let names: Vec<&Path> = CAMERA_DIRS.iter().map(Path::new).collect();
        let chw = bkd_data::image::build_image_from_jpegs(&refs, &names, &self.image)
            .map_err(SimError::PolicyImage)?;
        let (h, w) = (self.image.height as i64, self.image.width as i64);
        Ok(Tensor::from_slice(&chw)
            .view([1, 3, h, w])
            .to_device(self.device))
    }
}

impl Policy for TcpPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn reset(&mut self, _info: &RouteInfo) -> Result<(), SimError> {
        self.stage.reset();
        Ok(())
    }
    fn act(&mut self, frame: &SensorFrame, _world: &World) -> Result<Control, SimError> {
        let image = self.image_tensor(frame)?;
        let tp = [frame.target_point[0] as f32, frame.target_point[1] as f32];
        let state = bkd_tcp::input::state_vector(frame.speed as f32, tp, frame.command)
            .ok_or_else(|| SimError::Policy(format!("invalid command {}", frame.command)))?;
        let state = Tensor::from_slice(&state)
            .view([1, bkd_tcp::input::STATE_DIM as i64])
            .to_device(self.device);
        let tpt = Tensor::from_slice(&tp).view([1, 2]).to_device(self.device);
        let out = tch::no_grad(|| self.model.model.forward_t(&image, &state, &tpt, false));
        let wp = out
            .pred_wp
            .to_kind(Kind::Float)
            .to_device(Device::Cpu)
            .view([-1]);
        let wp: Vec<f32> = Vec::<f32>::try_from(&wp).map_err(|source| SimError::Torch {
            what: "waypoints",
            source,
        })?;
        let wps: Vec<[f32; 2]> = wp.chunks(2).map(|c| [c[0], c[1]]).collect();
        let lg = out
            .action_index
            .to_kind(Kind::Float)
            .to_device(Device::Cpu)
            .view([-1]);
        let lg: Vec<f32> = Vec::<f32>::try_from(&lg).map_err(|source| SimError::Torch {
            what: "logits",
            source,
        })?;
        let logits: [f32; NUM_ACTIONS] = lg
            .try_into()
            .map_err(|_| SimError::Policy(format!("expected {NUM_ACTIONS} action logits")))?;
        let _ = self.cfg.pred_len;
        Ok(self.stage.control(&wps, &logits, frame.speed as f32, tp))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{Scenario, ScenarioKind};
    use crate::sensors::Cameras;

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
            spec: crate::scenario::route_set(1, 0)[0],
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
}

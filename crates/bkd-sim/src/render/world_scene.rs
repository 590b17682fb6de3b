//! The world as the renderer sees it: [`World::render_scene`] turns the
//! map's ground and static boxes, the agents and the traffic lights' states
//! into a [`RenderScene`]. The one place of [`crate::render`] that knows the
//! world; the rest draws whatever scene it is given.

use super::scene::{Box3, LightColor, RenderScene, Rgb, TrafficLightGfx};
use super::shapes::{vehicle_boxes, walker_boxes};
use crate::geom::V2;
use crate::world::{LightState, World};

impl World {
    /// What the cameras see (the ego itself is left out unless `with_ego`).
    pub fn render_scene(&self, with_ego: bool) -> RenderScene {
        let mut boxes = self.map.static_boxes();
        let bx = |c: V2, yaw: f64, h: [f64; 3], color: Rgb| Box3 {
            center: [c.x as f32, c.y as f32, h[2] as f32],
            half_extent: [h[0] as f32, h[1] as f32, h[2] as f32],
            yaw: yaw as f32,
            color,
        };
        if with_ego {
            boxes.push(bx(
                self.ego.pos,
                self.ego.yaw,
                self.ego_params.half,
                [240, 240, 240],
            ));
        }
        let h32 = |h: [f64; 3]| [h[0] as f32, h[1] as f32, h[2] as f32];
        for v in &self.vehicles {
            let (c, yaw) = self.vehicle_pose(v);
            boxes.extend(vehicle_boxes(c.f32(), yaw as f32, h32(v.half), v.color));
        }
        for p in &self.parked {
            boxes.extend(vehicle_boxes(
                p.obb.c.f32(),
                p.obb.yaw as f32,
                h32([p.obb.half[0], p.obb.half[1], p.half_z]),
                p.color,
            ));
        }
        for p in &self.props {
            boxes.push(bx(
                p.obb.c,
                p.obb.yaw,
                [p.obb.half[0], p.obb.half[1], p.half_z],
                p.color,
            ));
        }
        for w in &self.walkers {
            let (half, color) = match w.look {
                Some(l) => (h32(l.half), l.color),
                None => ([0.25, 0.3, 0.9], [200, 120, 90]),
            };
            boxes.extend(walker_boxes(w.pos().f32(), w.yaw() as f32, half, color));
        }
        let lights = (0..self.map.lights.len())
            .map(|i| {
                let l = &self.map.lights[i];
                TrafficLightGfx {
                    position: l.pole.f32(),
                    yaw: (l.heading.yaw() + std::f64::consts::PI) as f32,
                    height: crate::map::LIGHT_HEAD_HEIGHT as f32,
                    color: match self.light_state(i) {
                        LightState::Red => LightColor::Red,
                        LightState::Yellow => LightColor::Yellow,
                        LightState::Green => LightColor::Green,
                    },
                }
            })
            .collect();
        RenderScene {
            ground: self.map.ground.clone(),
            boxes,
            lights,
        }
    }
}

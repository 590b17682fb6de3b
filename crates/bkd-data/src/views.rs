//! Views of a [`Batch`] as what the model and the losses take, so no call
//! site renames fields by hand: [`Batch::tcp_input`] (the TCP's inputs) and
//! [`Batch::task_targets`] (the expert labels of the TCP task loss).

use bkd_tcp::TcpInput;
use bkd_tcp::loss::TaskTargets;

use crate::loader::Batch;

impl Batch {
    /// The model's inputs (shallow copies sharing storage with the batch).
    pub fn tcp_input(&self) -> TcpInput {
        TcpInput {
            image: self.image.shallow_clone(),
            state: self.state.shallow_clone(),
            target_point: self.target_point.shallow_clone(),
        }
    }

    /// The task loss's targets, borrowed from the batch.
    pub fn task_targets(&self) -> TaskTargets<'_> {
        TaskTargets {
            waypoints: &self.waypoints,
            speed: &self.speed,
            value: &self.expert_value,
            features: &self.expert_features,
            action_index: &self.action_index,
            future_action_index: &self.future_action_index,
            future_features: &self.future_features,
            has_expert: &self.has_expert,
        }
    }
}

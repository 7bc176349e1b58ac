//! Service names (docs/messages.md), rooted at the bus namespace.

use iceoryx2::prelude::ServiceName;

use crate::error::{Error, Result};

/// Builds the service names of one bus.
#[derive(Debug, Clone)]
pub struct Names {
    namespace: String,
}

impl Names {
    /// Names under `namespace` (`emtrack` by default; tests use a unique one each).
    pub fn new(namespace: &str) -> Self {
        Self {
            namespace: namespace.trim_matches('/').to_owned(),
        }
    }

    fn name(&self, parts: &[&str]) -> Result<ServiceName> {
        let value = std::iter::once(self.namespace.as_str())
            .chain(parts.iter().copied())
            .collect::<Vec<_>>()
            .join("/");
        ServiceName::new(&value).map_err(|e| Error::InvalidName {
            what: "service name",
            value: value.clone(),
            detail: format!("{e:?}"),
        })
    }

    /// Frames of a camera: `[u8]` with a `FrameHeader`.
    pub fn frame(&self, sensor: &str) -> Result<ServiceName> {
        self.name(&[sensor, "frame"])
    }
    /// Pose stream of a sensor.
    pub fn pose(&self, sensor: &str) -> Result<ServiceName> {
        self.name(&[sensor, "pose"])
    }
    /// Measurements of a sensor (one per frame).
    pub fn measurement(&self, sensor: &str) -> Result<ServiceName> {
        self.name(&[sensor, "measurement"])
    }
    /// Every candidate spot of each of a sensor's frames (one list per frame).
    pub fn candidates(&self, sensor: &str) -> Result<ServiceName> {
        self.name(&[sensor, "candidates"])
    }
    /// The simulator's truth of every light of a sensor's scene (scoring only).
    pub fn scene_truth(&self, sensor: &str) -> Result<ServiceName> {
        self.name(&[sensor, "scene_truth"])
    }
    /// Every track of a target's multi-target estimator (one list per frame).
    pub fn tracks(&self, target: &str) -> Result<ServiceName> {
        self.name(&[target, "tracks"])
    }
    /// Low-rate image patches of a sensor's frames, for remote viewers.
    pub fn patch(&self, sensor: &str) -> Result<ServiceName> {
        self.name(&[sensor, "patch"])
    }
    /// Simulation truth of a sensor's scene (scoring only).
    pub fn truth(&self, sensor: &str) -> Result<ServiceName> {
        self.name(&[sensor, "truth"])
    }
    /// Estimates of a target.
    pub fn estimate(&self, target: &str) -> Result<ServiceName> {
        self.name(&[target, "estimate"])
    }
    /// What the estimator of a target consumed for each estimate (`EstimatorInput`).
    pub fn estimator_input(&self, target: &str) -> Result<ServiceName> {
        self.name(&[target, "estimator_input"])
    }
    /// Commands to the estimator of a target.
    pub fn command(&self, target: &str) -> Result<ServiceName> {
        self.name(&[target, "command"])
    }
    /// The estimator's answers to those commands.
    pub fn command_ack(&self, target: &str) -> Result<ServiceName> {
        self.name(&[target, "command_ack"])
    }
    /// Status of a process.
    pub fn status(&self, process: &str) -> Result<ServiceName> {
        self.name(&[process, "status"])
    }
    /// Counter board of one incarnation of a process (`incarnation` 0 for its first start, n
    /// after its n-th restart): a blackboard the launcher creates, see [`crate::counters`].
    pub fn counters(&self, process: &str, incarnation: u64) -> Result<ServiceName> {
        self.name(&[process, "counters", &incarnation.to_string()])
    }
    /// Velocity commands for a vehicle.
    pub fn cmd_vel(&self, vehicle: &str) -> Result<ServiceName> {
        self.name(&[vehicle, "cmd_vel"])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_design_md() {
        let n = Names::new("emtrack");
        assert_eq!(
            n.frame("cam0").expect("valid").as_str(),
            "emtrack/cam0/frame"
        );
        assert_eq!(
            n.estimate("target0").expect("valid").as_str(),
            "emtrack/target0/estimate"
        );
        assert_eq!(
            n.status("detector").expect("valid").as_str(),
            "emtrack/detector/status"
        );
        assert_eq!(
            Names::new("/t1/").pose("s").expect("valid").as_str(),
            "t1/s/pose"
        );
    }
}

/// The default names every service's config falls back to (`#[serde(default = ...)]`), so a
/// process configured with none of them finds the others.
pub mod defaults {
    /// The sensor: `cam0`.
    pub fn sensor() -> String {
        "cam0".into()
    }
    /// The target: `target0`.
    pub fn target() -> String {
        "target0".into()
    }
    /// The vehicle: `vehicle0`.
    pub fn vehicle() -> String {
        "vehicle0".into()
    }
}

//! Which way the vehicle faces: a forward camera keeps the emitter in view only if the vehicle
//! turns toward it.

use emtrack_core::geometry::Vec3;
use emtrack_msgs::{Estimate, estimate_flags as ef};
use serde::Deserialize;

/// How the vehicle turns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum YawMode {
    /// Keep `start_yaw_deg`.
    Fixed,
    /// Face the estimated emitter (horizontally), holding the heading while there is no track:
    /// a forward camera then keeps the flare in view while the vehicle moves around it.
    #[default]
    TowardEstimate,
}

/// The heading (rad, counter-clockwise from east) that faces `estimate` from `position`, if the
/// estimate holds a state and is not straight above or below.
pub fn heading_to(estimate: &Estimate, position: &Vec3) -> Option<f64> {
    if !estimate.has(ef::HAS_STATE) {
        return None;
    }
    let d = Vec3::from(estimate.position) - position;
    (d.xy().norm() > 0.1 && d.iter().all(|v| v.is_finite())).then(|| d.y.atan2(d.x))
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::VERSION;

    #[test]
    fn the_heading_faces_the_estimate_and_none_without_a_track() {
        let mut e = Estimate {
            version: VERSION,
            status: 0,
            seq: 0,
            stamp_ns: 0,
            measurement_seq: 0,
            position: [0.0, 10.0, 0.0],
            velocity: [0.0; 3],
            sqrt_power: 1.0,
            covariance: [0.0; 49],
            nis: 0.0,
            observability: 0.0,
            nis_dof: 3,
            update: 1,
            flags: ef::HAS_STATE,
            filter: 4,
            publish_ns: 0,
            frame_publish_ns: 0,
        };
        let h = heading_to(&e, &Vec3::new(0.0, 0.0, 3.0)).expect("a heading");
        assert!((h - 90f64.to_radians()).abs() < 1e-12, "north");
        assert_eq!(heading_to(&e, &Vec3::new(0.0, 10.0, 3.0)), None, "overhead");
        e.flags = 0;
        assert_eq!(heading_to(&e, &Vec3::zeros()), None, "no track");
    }
}

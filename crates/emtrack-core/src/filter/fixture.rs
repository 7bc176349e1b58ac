//! The benchmark case every speed figure of the estimators uses (criterion's `filters` bench
//! and `emtrack bench`): a converged track in the paper's radial geometry, range ~5 m, 50 Hz,
//! the paper's noise, each step one 20 ms predict and one update. One definition, so the two
//! benchmarks time the same work.

use super::{Belief, Covariance, Measurement, State};
use crate::geometry::Vec3;

/// Frame period of the case, ns.
pub const FRAME_NS: u64 = 20_000_000;

/// A converged belief: the emitter at (0, 10, 0), `c = 1`, small covariance.
pub fn converged_prior() -> Belief<7> {
    let mut p = Covariance::identity() * 1e-4;
    p[(6, 6)] = 1e-5;
    Belief {
        x: State::from_column_slice(&[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        p,
        stamp_ns: 0,
    }
}

/// A frame consistent with that emitter seen from (0, 5, 0), with a small fixed error so the
/// update does real work.
pub fn measurement(stamp_ns: u64) -> Measurement {
    Measurement {
        stamp_ns,
        sensor_position: Vec3::new(0.0, 5.0, 0.0),
        bearing: Vec3::new(0.004, 1.0, -0.003).normalize(),
        strength: Some(0.0401),
        sqrt_strength_sigma: None,
    }
}

//! How a closed-loop pursuit went, from the simulation's truth (emitter and sensor positions at
//! every frame) and the planner's own counts: whether the vehicle reached its standoff, when,
//! how close it came, and both paths at 10 Hz so anyone can recompute the closest approach.

use emtrack_msgs::Truth;
use emtrack_msgs::tracks::SceneTruth;
use serde::Serialize;

/// How much farther than the standoff still counts as having reached it, m.
pub const STANDOFF_TOLERANCE_M: f64 = 0.5;

/// Path samples are kept at most this often, ns (10 Hz).
const PATH_PERIOD_NS: u64 = 100_000_000;

/// The pursuit block of the summary.
#[derive(Debug, Clone, Serialize)]
pub struct PursuitSummary {
    /// The sensor came within `standoff_m` + [`STANDOFF_TOLERANCE_M`] of the emitter.
    pub reached_standoff: bool,
    /// The planner's standoff, m.
    pub standoff_m: f64,
    /// From the first frame to the first within the standoff tolerance, s.
    pub time_to_standoff_s: Option<f64>,
    /// The smallest sensor–emitter distance over the frames, m.
    pub closest_approach_m: Option<f64>,
    /// Of the estimates the planner answered, the fraction it answered with a flyable command
    /// (its own counts).
    pub commands_valid_fraction: Option<f64>,
    /// In a scene with other lights, the smallest sensor distance to each of them (by name),
    /// m: a vehicle that chased a lamp came close to it.
    pub closest_to_others_m: Vec<(String, f64)>,
    /// `[stamp_ns, e, n, u]` of the emitter at 10 Hz.
    pub emitter_path: Vec<(u64, f64, f64, f64)>,
    /// `[stamp_ns, e, n, u]` of the sensor at 10 Hz.
    pub sensor_path: Vec<(u64, f64, f64, f64)>,
}

/// The distance between two points, if both are finite, m.
fn distance(a: &[f64; 3], b: &[f64; 3]) -> Option<f64> {
    a.iter()
        .chain(b)
        .all(|v| v.is_finite())
        .then(|| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt())
}

/// Collects the truth of a pursuit.
#[derive(Debug, Clone)]
pub struct PursuitLog {
    standoff_m: f64,
    first_ns: Option<u64>,
    reached_ns: Option<u64>,
    closest_m: Option<f64>,
    last_path_ns: Option<u64>,
    emitter_path: Vec<(u64, f64, f64, f64)>,
    sensor_path: Vec<(u64, f64, f64, f64)>,
    closest_to_others: Vec<(String, f64)>,
}

impl PursuitLog {
    /// A log for a planner holding `standoff_m`.
    pub fn new(standoff_m: f64) -> Self {
        Self {
            standoff_m,
            first_ns: None,
            reached_ns: None,
            closest_m: None,
            last_path_ns: None,
            emitter_path: Vec::new(),
            sensor_path: Vec::new(),
            closest_to_others: Vec::new(),
        }
    }

    /// Takes one frame's truth of every light: the closest approach to the lights not pursued.
    pub fn scene_truth(&mut self, t: &SceneTruth) {
        let s = t.sensor_position;
        let others = t.lights().iter().filter(|l| l.pursued == 0);
        for (i, l) in others.enumerate() {
            let Some(d) = distance(&l.position, &s) else {
                continue;
            };
            match self.closest_to_others.get_mut(i) {
                Some((_, c)) => *c = c.min(d),
                None => self
                    .closest_to_others
                    .push((emtrack_msgs::str_of(&l.name), d)),
            }
        }
    }

    /// Takes one frame's truth.
    pub fn truth(&mut self, t: &Truth) {
        let (e, s) = (t.emitter_position, t.sensor_position);
        let Some(d) = distance(&e, &s) else {
            return;
        };
        self.first_ns.get_or_insert(t.stamp_ns);
        self.closest_m = Some(self.closest_m.map_or(d, |c| c.min(d)));
        if self.reached_ns.is_none() && d <= self.standoff_m + STANDOFF_TOLERANCE_M {
            self.reached_ns = Some(t.stamp_ns);
        }
        if self
            .last_path_ns
            .is_none_or(|last| t.stamp_ns >= last + PATH_PERIOD_NS)
        {
            self.last_path_ns = Some(t.stamp_ns);
            self.emitter_path.push((t.stamp_ns, e[0], e[1], e[2]));
            self.sensor_path.push((t.stamp_ns, s[0], s[1], s[2]));
        }
    }

    /// The summary, with the planner's counts of estimates answered and valid commands.
    pub fn summary(&self, planner_estimates: u64, planner_valid: u64) -> PursuitSummary {
        PursuitSummary {
            reached_standoff: self.reached_ns.is_some(),
            standoff_m: self.standoff_m,
            time_to_standoff_s: self
                .reached_ns
                .zip(self.first_ns)
                .map(|(r, f)| r.saturating_sub(f) as f64 * 1e-9),
            closest_approach_m: self.closest_m,
            commands_valid_fraction: (planner_estimates > 0)
                .then(|| planner_valid as f64 / planner_estimates as f64),
            closest_to_others_m: self.closest_to_others.clone(),
            emitter_path: self.emitter_path.clone(),
            sensor_path: self.sensor_path.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::VERSION;

    fn truth(stamp_ns: u64, sensor_y: f64) -> Truth {
        Truth {
            version: VERSION,
            reserved: 0,
            frame_seq: 0,
            stamp_ns,
            emitter_position: [0.0, 0.0, 0.0],
            emitter_velocity: [0.0; 3],
            sqrt_power: 1.0,
            sensor_position: [0.0, sensor_y, 0.0],
        }
    }

    #[test]
    fn the_closest_approach_and_the_time_to_standoff_come_from_the_frames() {
        let mut log = PursuitLog::new(2.0);
        // 50 Hz, closing from 10 m at 1 m/s to 1 m and back out.
        for k in 0..1000u64 {
            let t = k as f64 * 0.02;
            let y = if t < 9.0 { 10.0 - t } else { 1.0 + (t - 9.0) };
            log.truth(&truth(1_000_000_000 + k * 20_000_000, y));
        }
        let s = log.summary(100, 80);
        assert!(s.reached_standoff);
        // 2.5 m is reached at t = 7.5 s.
        assert!(
            (s.time_to_standoff_s.expect("reached") - 7.5).abs() < 0.021,
            "{s:?}"
        );
        assert!((s.closest_approach_m.expect("frames") - 1.0).abs() < 0.021);
        assert_eq!(s.commands_valid_fraction, Some(0.8));
        assert_eq!(s.emitter_path.len(), 200, "10 Hz over 20 s");
        assert_eq!(s.sensor_path[1].0 - s.sensor_path[0].0, 100_000_000);
    }

    #[test]
    fn a_pursuit_that_never_closes_in_says_so() {
        let mut log = PursuitLog::new(2.0);
        for k in 0..100u64 {
            log.truth(&truth(k * 20_000_000, 3.0));
        }
        let s = log.summary(0, 0);
        assert!(!s.reached_standoff && s.time_to_standoff_s.is_none());
        assert_eq!(s.closest_approach_m, Some(3.0));
        assert_eq!(s.commands_valid_fraction, None);
    }
}

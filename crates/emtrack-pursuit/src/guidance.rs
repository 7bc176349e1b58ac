//! Pursuit guidance: from an estimate and the sensor's position, the velocity command toward
//! the predicted intercept point (what `emtrack-planner` publishes on `<ns>/<vehicle>/cmd_vel`,
//! and what the closed-loop Monte Carlo of `emtrack-sim` flies).
//!
//! Guidance: with the emitter at `p̂` moving at `v̂` and the sensor at `p_s`, the intercept
//! time `t` solves `‖p̂ + v̂ t − p_s‖ = speed · t` (the sensor flying at its cruise speed); the
//! command points at `p̂ + v̂ t` at the cruise speed; inside `slow_radius_m` of `standoff_m` it
//! blends linearly into the emitter's own velocity `v̂` (capped at the cruise speed), so at the
//! standoff the vehicle flies with the emitter: a static one is held still, a moving one is
//! followed at the standoff rather than trailed by the distance a fading closing speed needs to
//! match its speed. Intercept guidance runs only while the track is tracking and observable:
//! guidance on an unobservable range would fly the vehicle at a guess.
//!
//! **Acquisition.** A hovering camera never observes the range of an emitter, so waiting for
//! observability would never start a pursuit. With `approach_speed_mps > 0`, a tracked but not
//! yet observable emitter is approached along its bearing (the direction of the estimate, which
//! is well known even while its distance is not) at that bounded speed: motion along the line of
//! sight is exactly what makes bearing-strength observable (the paper's §IV) and what leaves
//! bearing-only blind. Once the observability figure passes its threshold, intercept guidance
//! takes over.
//!
//! **Orbit.** At the standoff, following the emitter would hold the geometry still relative to
//! it: the same bearing and strength frame after frame, which cannot tell range from power, and
//! the estimate drifts along the line of sight (in the closed-loop Monte Carlo of
//! `pursuit.toml` run for 90 s, the median closest approach was 3.0 m for a 5 m standoff and
//! the track was lost 1.9 times a run; orbiting at 2 m/s, as `pursuit.toml` does: 4.7 m and
//! 0.09). With `orbit_speed_mps > 0` the vehicle circles the emitter there instead
//! (counter-clockwise seen from above, faded in as `(1 − s)⁴` of the slow-down blend `s`, so
//! the approach stays straight until the standoff is near, given only the speed that closing
//! and following leave under the cruise speed, and leaning inward by `orbit_lead_s` of its turn
//! so a lagging velocity loop does not spiral it outward),
//! which keeps the bearing turning and observes range for every filter.
//! With `hold_altitude`, commands are horizontal (a ground emitter is pursued at the
//! vehicle's altitude, not dived at).

use emtrack_msgs::{Estimate, VERSION, VelocityCommand, estimate_flags as ef, track_status};
use nalgebra::Vector3;
use serde::Deserialize;

use crate::{Error, Result};

/// The least fraction of `approach_speed_mps` an acquiring vehicle flies at.
pub const ACQUISITION_MIN_FRACTION: f64 = 0.3;

/// Guidance parameters.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Guidance {
    /// Cruise speed, m/s.
    pub speed_mps: f64,
    /// Distance to keep from the emitter, m.
    pub standoff_m: f64,
    /// Start slowing down inside this distance of the standoff, m.
    pub slow_radius_m: f64,
    /// Speed along the bearing while the track is not yet observable, m/s; 0 waits.
    pub approach_speed_mps: f64,
    /// Command no vertical velocity.
    pub hold_altitude: bool,
    /// Speed of the orbit flown around the emitter at the standoff, m/s (counter-clockwise
    /// seen from above); 0 holds still relative to it.
    pub orbit_speed_mps: f64,
    /// How far behind its command the vehicle's velocity turns, s (its velocity loop's time
    /// constant plus the pipeline's latency): the orbit leads its turn by this much, or the
    /// lagging velocity would spiral the vehicle outward.
    pub orbit_lead_s: f64,
    /// Inside the standoff, back away (as fast as the vehicle closes from as far outside)
    /// rather than only follow: the standoff is held from both sides.
    pub back_off: bool,
}

impl Default for Guidance {
    fn default() -> Self {
        Self {
            speed_mps: 3.0,
            standoff_m: 2.0,
            slow_radius_m: 3.0,
            approach_speed_mps: 0.0,
            hold_altitude: false,
            orbit_speed_mps: 0.0,
            orbit_lead_s: 0.35,
            back_off: false,
        }
    }
}

impl Guidance {
    /// The guidance if its numbers can fly a vehicle: 0 < speed ≤ 1000 m/s, 0 ≤ standoff ≤
    /// 10 km, 0 < slow-down radius ≤ 10 km. A NaN here would turn every command into NaN, and a
    /// speed of 1e200 m/s into an overflow.
    pub fn validated(self) -> Result<Self> {
        let checks = [
            (
                "guidance.speed_mps",
                self.speed_mps,
                self.speed_mps > 0.0 && self.speed_mps <= 1000.0,
            ),
            (
                "guidance.standoff_m",
                self.standoff_m,
                (0.0..=1e4).contains(&self.standoff_m),
            ),
            (
                "guidance.slow_radius_m",
                self.slow_radius_m,
                self.slow_radius_m > 0.0 && self.slow_radius_m <= 1e4,
            ),
            (
                "guidance.approach_speed_mps",
                self.approach_speed_mps,
                (0.0..=self.speed_mps).contains(&self.approach_speed_mps),
            ),
            (
                "guidance.orbit_speed_mps",
                self.orbit_speed_mps,
                (0.0..=self.speed_mps).contains(&self.orbit_speed_mps),
            ),
            (
                "guidance.orbit_lead_s",
                self.orbit_lead_s,
                (0.0..=10.0).contains(&self.orbit_lead_s),
            ),
        ];
        for (key, value, ok) in checks {
            if !ok {
                return Err(Error::OutOfRange {
                    key,
                    expected: "out of range (speed (0, 1000] m/s, standoff [0, 10 km], radius (0, 10 km], approach and orbit speeds [0, speed], orbit lead [0, 10 s])".into(),
                    value,
                });
            }
        }
        Ok(self)
    }

    /// The command for estimate `e` seen from sensor position `sensor`. An estimate or sensor
    /// position that is not finite (a corrupted remote sample) gives an invalid (stop) command.
    pub fn command(&self, e: &Estimate, sensor: Option<[f64; 3]>) -> VelocityCommand {
        let mut cmd = VelocityCommand {
            version: VERSION,
            valid: 0,
            stamp_ns: e.stamp_ns,
            estimate_seq: e.seq,
            velocity: [0.0; 3],
            time_to_go_s: f64::INFINITY,
        };
        let finite = e.position.iter().chain(&e.velocity).all(|v| v.is_finite())
            && sensor.is_some_and(|s| s.iter().all(|v| v.is_finite()));
        // A track still initializing (its position not yet converged) is approached but never
        // intercepted.
        let held = finite
            && e.has(ef::HAS_STATE)
            && matches!(
                e.status,
                track_status::TRACKING | track_status::INITIALIZING
            );
        let observable = held && e.has(ef::OBSERVABLE) && e.status == track_status::TRACKING;
        let acquiring = held && !observable && self.approach_speed_mps > 0.0;
        let Some(sensor) = sensor.filter(|_| observable || acquiring) else {
            return cmd;
        };
        let (p, v, s) = (
            Vector3::from(e.position),
            Vector3::from(e.velocity),
            Vector3::from(sensor),
        );
        let rel = p - s;
        let flat = |d: Vector3<f64>| {
            if self.hold_altitude {
                Vector3::new(d.x, d.y, 0.0)
            } else {
                d
            }
        };
        let distance = rel.norm();
        let scale = ((distance - self.standoff_m) / self.slow_radius_m).clamp(0.0, 1.0);
        if acquiring {
            // The distance is a guess until the range is observable: slowing to a stop at a
            // guessed standoff would hover, and a hovering camera never observes the range of
            // a moving emitter. So the approach slows by the guess but never below
            // ACQUISITION_MIN_FRACTION of its speed.
            if let Some(dir) = flat(rel).try_normalize(1e-9) {
                let scale = scale.max(ACQUISITION_MIN_FRACTION);
                cmd.velocity = (dir * self.approach_speed_mps * scale).into();
            }
            if cmd.velocity.iter().all(|v| v.is_finite()) {
                cmd.valid = 1;
            } else {
                cmd.velocity = [0.0; 3];
            }
            return cmd;
        }
        // ‖rel + v t‖ = speed t  →  (v·v − speed²) t² + 2 (rel·v) t + rel·rel = 0.
        let a = v.dot(&v) - self.speed_mps * self.speed_mps;
        let b = 2.0 * rel.dot(&v);
        let c = rel.dot(&rel);
        let disc = b * b - 4.0 * a * c;
        let t = if a.abs() < 1e-9 {
            (b < 0.0).then(|| -c / b)
        } else if disc >= 0.0 {
            let roots = [
                (-b - disc.sqrt()) / (2.0 * a),
                (-b + disc.sqrt()) / (2.0 * a),
            ];
            roots.into_iter().filter(|t| *t > 0.0).reduce(f64::min)
        } else {
            None
        };
        let aim = match t {
            Some(t) => rel + v * t,
            None => rel,
        };
        // Near the standoff the closing speed fades to zero; the emitter's own velocity takes
        // its place, so a moving emitter is held at the standoff instead of trailed at the
        // distance where the faded closing speed matches its speed (6.2 m for a 1 m/s emitter
        // with a 5 m standoff, 3 m slow-down radius and 2.5 m/s cruise).
        let follow = flat(v).cap_magnitude(self.speed_mps);
        let close = flat(aim)
            .try_normalize(1e-9)
            .map_or_else(Vector3::zeros, |dir| dir * self.speed_mps);
        // Inside the standoff, with `back_off`, away along the line of sight.
        let inside = if self.back_off {
            ((distance - self.standoff_m) / self.slow_radius_m).clamp(-1.0, 0.0)
        } else {
            0.0
        };
        let retreat = flat(rel)
            .try_normalize(1e-9)
            .map_or_else(Vector3::zeros, |dir| dir * self.speed_mps * inside);
        let base = close * scale + follow * (1.0 - scale) + retreat;
        let orbit = self.orbit(&base, &Vector3::new(rel.x, rel.y, 0.0), scale);
        cmd.velocity = (base + orbit).cap_magnitude(self.speed_mps).into();
        cmd.time_to_go_s = t.unwrap_or(f64::INFINITY);
        // Finite inputs can still overflow (positions near f64::MAX): never command NaN.
        if cmd.velocity.iter().all(|v| v.is_finite()) && !cmd.time_to_go_s.is_nan() {
            cmd.valid = 1;
        } else {
            cmd.velocity = [0.0; 3];
            cmd.time_to_go_s = f64::INFINITY;
        }
        cmd
    }

    /// The orbit's share of a command whose other terms add up to `base`, for the horizontal
    /// line of sight `level` at slow-down blend `scale`. At the standoff, flying with the
    /// emitter would see the same bearing and strength frame after frame: range and power would
    /// trade off freely and the estimate drift along the line of sight. Circling it keeps the
    /// bearing turning, which observes range for every filter. The orbit gets what the cruise
    /// speed leaves: capped together with the rest, the closing term would lose its share and
    /// the vehicle hold outside the standoff.
    fn orbit(&self, base: &Vector3<f64>, level: &Vector3<f64>, scale: f64) -> Vector3<f64> {
        let Some(dir) = Vector3::z().cross(level).try_normalize(1e-9) else {
            return Vector3::zeros();
        };
        // The largest k with ‖base + k·dir‖ ≤ speed (dir is a unit vector).
        let along = base.dot(&dir);
        let room = along * along - base.norm_squared() + self.speed_mps * self.speed_mps;
        let k_max = (room.max(0.0).sqrt() - along).max(0.0);
        let k = (self.orbit_speed_mps * (1.0 - scale).powi(4)).min(k_max);
        // A circle of radius d flown at k turns at k/d; a velocity lagging its command by
        // `orbit_lead_s` points that angle outward, so the command leans inward by it.
        let inward = level.normalize() * (k * k * self.orbit_lead_s / level.norm());
        dir * k + inward
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(position: [f64; 3], velocity: [f64; 3]) -> Estimate {
        Estimate {
            version: VERSION,
            status: track_status::TRACKING,
            seq: 3,
            stamp_ns: 7,
            measurement_seq: 3,
            position,
            velocity,
            sqrt_power: 1.0,
            covariance: [0.0; 49],
            nis: 0.0,
            observability: 50.0,
            nis_dof: 3,
            update: 1,
            flags: ef::HAS_STATE | ef::OBSERVABLE,
            filter: 4,
            publish_ns: 0,
            frame_publish_ns: 0,
        }
    }

    #[test]
    fn a_static_emitter_is_approached_straight_and_the_vehicle_stops_at_standoff() {
        let g = Guidance::default();
        let c = g.command(&estimate([0.0, 10.0, 0.0], [0.0; 3]), Some([0.0, 0.0, 0.0]));
        assert_eq!(c.valid, 1);
        assert!((Vector3::from(c.velocity) - Vector3::new(0.0, 3.0, 0.0)).norm() < 1e-9);
        assert!((c.time_to_go_s - 10.0 / 3.0).abs() < 1e-9);
        let c = g.command(&estimate([0.0, 10.0, 0.0], [0.0; 3]), Some([0.0, 8.5, 0.0]));
        assert!(
            Vector3::from(c.velocity).norm() < 1e-9,
            "inside the standoff: hold"
        );
    }

    /// At the standoff the command is the emitter's velocity; farther out it closes faster
    /// than the emitter recedes, so the standoff is an equilibrium rather than a lag.
    #[test]
    fn a_moving_emitter_is_followed_at_the_standoff_not_trailed() {
        let g = Guidance {
            speed_mps: 2.5,
            standoff_m: 5.0,
            slow_radius_m: 3.0,
            ..Guidance::default()
        };
        let away = [0.0, 1.0, 0.0];
        let at = g.command(&estimate([0.0, 5.0, 0.0], away), Some([0.0; 3]));
        assert_eq!(at.valid, 1);
        assert!(
            (Vector3::from(at.velocity) - Vector3::from(away)).norm() < 1e-9,
            "{:?}",
            at.velocity
        );
        for d in [5.5, 6.2, 7.0, 8.0] {
            let c = g.command(&estimate([0.0, d, 0.0], away), Some([0.0; 3]));
            assert!(c.velocity[1] > 1.0, "{d} m: closes at {:?}", c.velocity);
        }
        let fast = g.command(&estimate([0.0, 5.0, 0.0], [0.0, 40.0, 0.0]), Some([0.0; 3]));
        assert!(
            (Vector3::from(fast.velocity).norm() - 2.5).abs() < 1e-9,
            "a wild velocity estimate is capped at the cruise speed: {:?}",
            fast.velocity
        );
    }

    /// With an orbit, the vehicle at the standoff circles the emitter (tangential, on top of
    /// the emitter's own velocity); far out the approach is straight, as without one.
    #[test]
    fn at_the_standoff_the_vehicle_orbits_the_emitter() {
        let g = Guidance {
            speed_mps: 2.5,
            standoff_m: 5.0,
            slow_radius_m: 3.0,
            orbit_speed_mps: 1.5,
            orbit_lead_s: 0.0,
            ..Guidance::default()
        };
        let c = g.command(&estimate([0.0, 5.0, 0.0], [0.0; 3]), Some([0.0; 3]));
        assert!(
            (Vector3::from(c.velocity) - Vector3::new(-1.5, 0.0, 0.0)).norm() < 1e-9,
            "counter-clockwise around an emitter to the north: {:?}",
            c.velocity
        );
        let moving = g.command(&estimate([0.0, 5.0, 0.0], [0.0, 1.0, 0.0]), Some([0.0; 3]));
        assert!(
            (Vector3::from(moving.velocity) - Vector3::new(-1.5, 1.0, 0.0)).norm() < 1e-9,
            "{:?}",
            moving.velocity
        );
        let fast = Guidance {
            orbit_speed_mps: 2.5,
            ..g
        };
        let capped = fast.command(&estimate([0.0, 5.0, 0.0], [0.0, 2.0, 0.0]), Some([0.0; 3]));
        let v = Vector3::from(capped.velocity);
        assert!(
            (v.norm() - 2.5).abs() < 1e-9 && (v.y - 2.0).abs() < 1e-9,
            "never over the cruise speed, and the orbit gets what following leaves: {v:?}"
        );
        // Leading the turn: inward by k²·lead/d, here 1.5² · 0.5 / 5.
        let led = Guidance {
            orbit_lead_s: 0.5,
            ..g
        }
        .command(&estimate([0.0, 5.0, 0.0], [0.0; 3]), Some([0.0; 3]));
        assert!(
            (Vector3::from(led.velocity) - Vector3::new(-1.5, 0.225, 0.0)).norm() < 1e-9,
            "{:?}",
            led.velocity
        );
        let far = g.command(&estimate([0.0, 20.0, 0.0], [0.0; 3]), Some([0.0; 3]));
        assert!(
            (Vector3::from(far.velocity) - Vector3::new(0.0, 2.5, 0.0)).norm() < 1e-9,
            "{:?}",
            far.velocity
        );
        assert!(
            Guidance {
                orbit_speed_mps: 3.0,
                ..g
            }
            .validated()
            .is_err()
        );
    }

    /// With `back_off`, a vehicle inside the standoff backs away along the line of sight, as
    /// fast as it would close from as far outside; without, it only follows.
    #[test]
    fn inside_the_standoff_back_off_retreats() {
        let g = Guidance {
            speed_mps: 2.5,
            standoff_m: 5.0,
            slow_radius_m: 3.0,
            back_off: true,
            ..Guidance::default()
        };
        let c = g.command(&estimate([0.0, 3.5, 0.0], [0.0; 3]), Some([0.0; 3]));
        assert!(
            (Vector3::from(c.velocity) - Vector3::new(0.0, -1.25, 0.0)).norm() < 1e-9,
            "{:?}",
            c.velocity
        );
        let outside = g.command(&estimate([0.0, 6.5, 0.0], [0.0; 3]), Some([0.0; 3]));
        assert!((Vector3::from(outside.velocity) - Vector3::new(0.0, 1.25, 0.0)).norm() < 1e-9);
        let only_follow = Guidance {
            back_off: false,
            ..g
        }
        .command(&estimate([0.0, 3.5, 0.0], [0.0; 3]), Some([0.0; 3]));
        assert!(Vector3::from(only_follow.velocity).norm() < 1e-9);
    }

    #[test]
    fn a_crossing_emitter_is_led() {
        let g = Guidance::default();
        let c = g.command(&estimate([0.0, 20.0, 0.0], [1.0, 0.0, 0.0]), Some([0.0; 3]));
        assert!(
            c.velocity[0] > 0.0,
            "aims ahead of the emitter: {:?}",
            c.velocity
        );
        let t = c.time_to_go_s;
        let intercept = Vector3::new(t, 20.0, 0.0);
        assert!((intercept.norm() - 3.0 * t).abs() < 1e-6);
    }

    #[test]
    fn no_command_without_an_observable_tracked_estimate() {
        let g = Guidance::default();
        let mut e = estimate([0.0, 10.0, 0.0], [0.0; 3]);
        e.flags = ef::HAS_STATE;
        assert_eq!(g.command(&e, Some([0.0; 3])).valid, 0, "acquisition is off");
        let e = estimate([0.0, 10.0, 0.0], [0.0; 3]);
        assert_eq!(g.command(&e, None).valid, 0, "no pose yet");
    }

    #[test]
    fn an_unobservable_track_is_approached_along_its_bearing_at_the_approach_speed() {
        let g = Guidance {
            approach_speed_mps: 1.5,
            hold_altitude: true,
            ..Guidance::default()
        };
        let mut e = estimate([0.0, 20.0, 0.0], [1.0, 0.0, 0.0]);
        e.flags = ef::HAS_STATE;
        let c = g.command(&e, Some([0.0, 0.0, 3.0]));
        assert_eq!(c.valid, 1);
        // Along the bearing (no lead: the velocity is as unobservable as the range), level.
        assert!(
            (Vector3::from(c.velocity) - Vector3::new(0.0, 1.5, 0.0)).norm() < 1e-9,
            "{:?}",
            c.velocity
        );
        assert_eq!(c.time_to_go_s, f64::INFINITY);
        // Once observable, intercept guidance at cruise speed, still level, leading the target.
        e.flags = ef::HAS_STATE | ef::OBSERVABLE;
        let c = g.command(&e, Some([0.0, 0.0, 3.0]));
        let v = Vector3::from(c.velocity);
        assert!(
            (v.norm() - 3.0).abs() < 1e-9 && v.z == 0.0 && v.x > 0.0,
            "{v:?}"
        );
        // Inside the guessed standoff it still closes in, slowly: hovering would never
        // observe the range.
        e.flags = ef::HAS_STATE;
        let c = g.command(&e, Some([0.0, 19.5, 1.0]));
        assert!(
            (Vector3::from(c.velocity).norm() - 1.5 * ACQUISITION_MIN_FRACTION).abs() < 1e-9,
            "{:?}",
            c.velocity
        );
        // A lost or coasting track is not approached.
        e.flags = ef::HAS_STATE;
        e.status = track_status::COASTING;
        assert_eq!(g.command(&e, Some([0.0; 3])).valid, 0);
    }

    #[test]
    fn an_approach_faster_than_the_cruise_is_refused() {
        let g = Guidance {
            approach_speed_mps: 4.0,
            ..Guidance::default()
        };
        assert!(g.validated().is_err());
    }
}

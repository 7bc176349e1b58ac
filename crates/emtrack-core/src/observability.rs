//! Observability, as a theorem you can test and as a number you can watch.
//!
//! **The paper's test (§IV).** Model the emitter as a `k`-th order polynomial
//! `p_e(t) = Σ b_i tⁱ`. Noise-free bearings and strengths give `p_e(t) − p_s(t) = g(t) sqrt(n_e /
//! n(t))`, which is linear in the unknowns `(b_0 … b_k, sqrt(n_e))`:
//! `[I, tI, …, tᵏI, −g/sqrt(n)] X = p_s(t)`. Stacking the frames of a window, the state is
//! observable iff that matrix has full column rank `3k + 4`: iff the sensor moves with higher
//! order than the emitter, in any direction. Bearing-only has only `P_g(t) Σ b_i tⁱ = P_g(t)
//! p_s(t)` (`3k + 3` columns), which additionally needs that motion to be lateral.
//! [`polynomial_rank`] runs exactly this test on sampled data.
//!
//! **The live figure.** [`ObservabilityWindow`] sums the Fisher information of the frames of the
//! last `W` seconds at the current estimate, marginalizes `c`, and reports
//!
//! `figure = r̂ · sqrt(λ_min(J_pos))`,
//!
//! the current range divided by the standard deviation of the worst-determined position
//! direction that the window alone could deliver. It is unit-free and reads directly: 20 means
//! the window pins the range to 5 %; **below [`NOT_OBSERVABLE_BELOW`] = 1 the window cannot even
//! tell the range from zero or from twice its value, and the estimate is reported as not
//! observable**. In the paper's radial scenario (2 s window, σg = σn = 0.01) bearing-only reads
//! ~0 and bearing-strength ~10²; on the circle both read ~10³ (see the tests).
//!
//! Each frame's information is taken where the emitter was at that frame under the estimated
//! velocity (`p̂ − v̂ (t_now − t_k)`): the window's `k = 0` test in the frame that moves with the
//! emitter. What observes range is the sensor's motion *relative to the emitter*, and a static-
//! emitter window would miss exactly the case a pursuit ends in: a vehicle holding its standoff
//! behind a moving emitter sees the same bearing and strength frame after frame, so range and
//! power trade off freely (the theorem's `k = 1` emitter with a sensor of the same order), while
//! the sensor's own metres of travel would read as a well-observed range. For a static emitter
//! (`v̂ = 0`) the two hypotheses are the same. The velocity is taken as known, so the figure
//! is still an upper bound on what the window delivers.

use std::collections::VecDeque;

use nalgebra::{DMatrix, Matrix3, Matrix4};

use crate::filter::{NoiseModel, POS, POW, State, VEL};
use crate::geometry::{Vec3, projector};
use crate::pcrlb::measurement_information;

/// Below this value of the live figure the estimate is flagged "not observable".
pub const NOT_OBSERVABLE_BELOW: f64 = 1.0;

/// One noise-free (or measured) frame for the rank test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RankSample {
    /// Time, seconds.
    pub t: f64,
    /// Sensor position, world frame.
    pub sensor: Vec3,
    /// Unit bearing to the emitter, world frame.
    pub bearing: Vec3,
    /// `sqrt(ñ)`.
    pub sqrt_strength: f64,
}

/// Outcome of the rank test.
#[derive(Debug, Clone, PartialEq)]
pub struct RankReport {
    /// Numerical rank of the stacked matrix.
    pub rank: usize,
    /// Number of unknowns (columns): `3k + 4` with strength, `3k + 3` without.
    pub unknowns: usize,
    /// Singular values, largest first.
    pub singular_values: Vec<f64>,
}

impl RankReport {
    /// Full column rank.
    pub fn observable(&self) -> bool {
        self.rank == self.unknowns
    }
}

/// The paper's §IV test over a window of frames, for an emitter polynomial of `order` `k`.
/// Time is rescaled to `[0, 1]` over the window so the `tⁱ` columns are commensurate; the rank
/// counts singular values above `1e-9 · σ_max`.
pub fn polynomial_rank(samples: &[RankSample], order: usize, with_strength: bool) -> RankReport {
    let unknowns = 3 * (order + 1) + usize::from(with_strength);
    if samples.is_empty() {
        return RankReport {
            rank: 0,
            unknowns,
            singular_values: Vec::new(),
        };
    }
    let t0 = samples[0].t;
    let span = samples
        .iter()
        .map(|s| (s.t - t0).abs())
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    let mut a = DMatrix::<f64>::zeros(3 * samples.len(), unknowns);
    for (n, s) in samples.iter().enumerate() {
        let tau = (s.t - t0) / span;
        let block = if with_strength {
            Matrix3::identity()
        } else {
            projector(&s.bearing)
        };
        for i in 0..=order {
            let w = tau.powi(i as i32);
            a.view_mut((3 * n, 3 * i), (3, 3)).copy_from(&(block * w));
        }
        if with_strength {
            let rho = -s.bearing / s.sqrt_strength;
            a.view_mut((3 * n, unknowns - 1), (3, 1)).copy_from(&rho);
        }
    }
    let mut singular_values: Vec<f64> = a.singular_values().iter().copied().collect();
    singular_values.sort_by(|x, y| y.total_cmp(x));
    let max = singular_values.first().copied().unwrap_or(0.0);
    let rank = singular_values
        .iter()
        .filter(|v| **v > 1e-9 * max && max > 0.0)
        .count();
    RankReport {
        rank,
        unknowns,
        singular_values,
    }
}

/// The frames of a sliding window, for the live observability figure.
#[derive(Debug, Clone)]
pub struct ObservabilityWindow {
    window_ns: u64,
    frames: VecDeque<(u64, Vec3, bool)>,
}

impl ObservabilityWindow {
    /// A window of `window_ns` nanoseconds (2 s is a good default at 50 Hz).
    pub fn new(window_ns: u64) -> Self {
        Self {
            window_ns,
            frames: VecDeque::new(),
        }
    }

    /// Records a frame that was fused: its stamp, the sensor position, and whether its strength
    /// was used. Frames older than the window are dropped; a window of 0 keeps none (the figure
    /// is off: 0).
    pub fn push(&mut self, stamp_ns: u64, sensor: Vec3, strength_used: bool) {
        if self.window_ns == 0 {
            return;
        }
        self.frames.push_back((stamp_ns, sensor, strength_used));
        while let Some(&(old, _, _)) = self.frames.front() {
            if stamp_ns.saturating_sub(old) > self.window_ns {
                self.frames.pop_front();
            } else {
                break;
            }
        }
    }

    /// Forgets every frame (a track was dropped).
    pub fn clear(&mut self) {
        self.frames.clear();
    }

    /// Number of frames in the window.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the window holds no frame.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The live figure `r̂ · sqrt(λ_min)` of the window's position information at estimate `x`
    /// at `now_ns` (`c` marginalized out when strengths were used), each frame's taken at the
    /// emitter's position then under `x`'s velocity. 0 for an empty window.
    pub fn figure(&self, x: &State, now_ns: u64, sensor_now: &Vec3, noise: &NoiseModel) -> f64 {
        if self.frames.is_empty() {
            return 0.0;
        }
        let mut j = Matrix4::<f64>::zeros();
        let idx = [POS, POS + 1, POS + 2, POW];
        let velocity = x.fixed_rows::<3>(VEL).into_owned();
        for (stamp_ns, sensor, strength) in &self.frames {
            // Seconds before now (negative for a frame stamped after it: extrapolated forward).
            let age_s = (now_ns as f64 - *stamp_ns as f64) * 1e-9;
            let mut then = *x;
            then.fixed_rows_mut::<3>(POS)
                .copy_from(&(x.fixed_rows::<3>(POS) - velocity * age_s));
            let info = measurement_information(&then, sensor, noise, *strength);
            for (a, ia) in idx.iter().enumerate() {
                for (b, ib) in idx.iter().enumerate() {
                    j[(a, b)] += info[(*ia, *ib)];
                }
            }
        }
        let jpp = j.fixed_view::<3, 3>(0, 0).into_owned();
        let jpc = j.fixed_view::<3, 1>(0, 3).into_owned();
        let jcc = j[(3, 3)];
        let marginal = if jcc > 0.0 {
            jpp - jpc * jpc.transpose() / jcc
        } else {
            jpp
        };
        let lambda_min = marginal.symmetric_eigenvalues().min().max(0.0);
        let range = (x.fixed_rows::<3>(POS) - sensor_now).norm();
        range * lambda_min.sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, sensor: Vec3, emitter: Vec3, c: f64) -> RankSample {
        let d = emitter - sensor;
        RankSample {
            t,
            sensor,
            bearing: d.normalize(),
            sqrt_strength: c / d.norm(),
        }
    }

    /// Sensor moving along the line of sight with the radial scenario's ±2 m/s².
    fn radial(order_of_emitter_motion: usize) -> Vec<RankSample> {
        (0..50)
            .map(|i| {
                let t = i as f64 * 0.02;
                let sensor = Vec3::new(0.0, 5.0 + 4.0 * t - t * t, 0.0);
                let emitter = if order_of_emitter_motion == 0 {
                    Vec3::new(0.0, 12.0, 0.0)
                } else {
                    Vec3::new(0.0, 12.0 + 0.5 * t, 0.0)
                };
                sample(t, sensor, emitter, 1.0)
            })
            .collect()
    }

    #[test]
    fn radial_motion_is_observable_with_strength_only() {
        let s = radial(0);
        let bs = polynomial_rank(&s, 0, true);
        let bo = polynomial_rank(&s, 0, false);
        assert!(bs.observable(), "{bs:?}");
        assert!(!bo.observable(), "{bo:?}");
        assert_eq!(bo.rank, 2);
    }

    #[test]
    fn sensor_motion_must_be_of_higher_order_than_the_emitter() {
        // Emitter at constant velocity, sensor accelerating: order 2 > 1, observable.
        assert!(polynomial_rank(&radial(1), 1, true).observable());
        // Emitter at constant velocity, sensor at constant velocity: not observable.
        let same_order: Vec<_> = (0..50)
            .map(|i| {
                let t = i as f64 * 0.02;
                sample(
                    t,
                    Vec3::new(0.3 * t, 4.0 * t, 0.0),
                    Vec3::new(1.0, 12.0 + 0.5 * t, 0.2),
                    1.0,
                )
            })
            .collect();
        assert!(!polynomial_rank(&same_order, 1, true).observable());
        // Static sensor, static emitter: nothing moves, nothing is observable.
        let still: Vec<_> = (0..10)
            .map(|i| sample(i as f64, Vec3::zeros(), Vec3::new(1.0, 9.0, 2.0), 1.0))
            .collect();
        assert!(!polynomial_rank(&still, 0, true).observable());
    }

    #[test]
    fn circling_is_observable_for_both() {
        let s: Vec<_> = (0..50)
            .map(|i| {
                let a = i as f64 * 0.012;
                sample(
                    i as f64 * 0.02,
                    Vec3::new(5.0 * a.sin(), 10.0 - 5.0 * a.cos(), 0.0),
                    Vec3::new(0.0, 10.0, 0.0),
                    1.0,
                )
            })
            .collect();
        assert!(polynomial_rank(&s, 0, true).observable());
        assert!(polynomial_rank(&s, 0, false).observable());
    }

    #[test]
    fn live_figure_separates_radial_bearing_only_from_bearing_strength() {
        let noise = NoiseModel::paper();
        let x = State::from_column_slice(&[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let mut bs = ObservabilityWindow::new(2_000_000_000);
        let mut bo = ObservabilityWindow::new(2_000_000_000);
        let mut circle = ObservabilityWindow::new(2_000_000_000);
        let mut sensor = Vec3::zeros();
        for i in 0..100u64 {
            let t = i as f64 * 0.02;
            sensor = Vec3::new(0.0, 5.0 + 4.0 * t - t * t, 0.0);
            bs.push(i * 20_000_000, sensor, true);
            bo.push(i * 20_000_000, sensor, false);
            let a = 0.6 * t;
            circle.push(
                i * 20_000_000,
                Vec3::new(5.0 * a.sin(), 10.0 - 5.0 * a.cos(), 0.0),
                false,
            );
        }
        let now = 99 * 20_000_000;
        let f_bs = bs.figure(&x, now, &sensor, &noise);
        let f_bo = bo.figure(&x, now, &sensor, &noise);
        let f_circle = circle.figure(&x, now, &Vec3::new(0.0, 5.0, 0.0), &noise);
        assert!(f_bo < 1e-6, "bearing-only radial: {f_bo}");
        assert!(
            f_bs > 10.0 * NOT_OBSERVABLE_BELOW,
            "bearing-strength radial: {f_bs}"
        );
        assert!(f_circle > 100.0, "bearing-only circle: {f_circle}");
    }

    /// A sensor flying with a moving emitter (a pursuit holding its standoff) travels metres,
    /// yet sees the same bearing and strength: the figure, taken relative to the emitter's
    /// estimated motion, reads not observable. Against the same emitter estimated static it
    /// reads the sensor's travel as parallax, which is the error the relative frame avoids;
    /// and a sensor moving along the line of sight relative to the moving emitter still reads
    /// observable with strength.
    #[test]
    fn a_sensor_moving_with_the_emitter_observes_nothing() {
        let noise = NoiseModel::paper();
        let v = Vec3::new(1.0, 0.5, 0.0);
        let offset = Vec3::new(0.0, -5.0, 3.0);
        let (mut following, mut closing) = (
            ObservabilityWindow::new(2_000_000_000),
            ObservabilityWindow::new(2_000_000_000),
        );
        let (mut now, mut emitter) = (0, Vec3::zeros());
        for i in 0..100u64 {
            let t = i as f64 * 0.02;
            now = i * 20_000_000;
            emitter = Vec3::new(2.0, 10.0, 0.0) + v * t;
            following.push(now, emitter - offset, true);
            // Closing in along the line of sight (0.47 m/s relative), as an approach does.
            closing.push(now, emitter - offset * (1.0 - 0.08 * t), true);
        }
        let mut x = State::zeros();
        x.fixed_rows_mut::<3>(POS).copy_from(&emitter);
        x.fixed_rows_mut::<3>(VEL).copy_from(&v);
        x[POW] = 1.0;
        let sensor = emitter - offset;
        let f_following = following.figure(&x, now, &sensor, &noise);
        assert!(f_following < 1e-3, "following: {f_following}");
        let f_closing = closing.figure(&x, now, &(emitter - offset * 0.92), &noise);
        assert!(
            f_closing > 5.0 * NOT_OBSERVABLE_BELOW,
            "closing: {f_closing}"
        );
        x.fixed_rows_mut::<3>(VEL).fill(0.0);
        let f_static = following.figure(&x, now, &sensor, &noise);
        assert!(
            f_static > 10.0 * NOT_OBSERVABLE_BELOW,
            "the static hypothesis is fooled: {f_static}"
        );
    }

    #[test]
    fn the_window_slides() {
        let mut w = ObservabilityWindow::new(100);
        for t in 0..10 {
            w.push(t * 50, Vec3::zeros(), true);
        }
        assert_eq!(w.len(), 3, "stamps 350, 400, 450 are within 100 of 450");
        w.clear();
        assert!(w.is_empty());
    }
}

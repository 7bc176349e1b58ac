//! Scenes with more than one light: what a camera on a vehicle sees besides the emitter.
//!
//! One description ([`SceneConfig`]) holds every light and every nuisance:
//! - **emitters**, each with its power (`c = sqrt(n_e)`), its path, an optional blink, and a
//!   time it appears and leaves;
//! - **distractors**: static lights (a street lamp, a lit window), brighter than the emitter
//!   at range;
//! - **glints**: a Poisson number a frame, each at a random place in the field of view, lasting
//!   a few frames;
//! - **missed detections**: a detection probability below 1, and occlusion spells (a Poisson
//!   number a second, each of a set length) per light;
//! - **the sun** or its reflection: one extended, saturated spot, in whose glare lights near it
//!   are not detected;
//! - the **field of view** (a cone around the camera's boresight): lights enter and leave it;
//!   two lights closer than `merge_rad` make one spot (their images cross).
//!
//! [`SceneRun`] draws one seeded run of it, frame by frame, as candidates in the world frame
//! with the truth label of each: the measurement-level Monte Carlo of `emtrack sim --scenario
//! clean|clutter|crossing|sun`. Persistent lights (emitters and distractors) are the truth a tracker
//! is scored against; glints and the sun are clutter.

use emtrack_core::filter::Measurement;
use emtrack_core::geometry::Vec3;
use emtrack_multitarget::Candidate;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::truth::stamp_ns;

/// How a light moves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "path", rename_all = "kebab-case", deny_unknown_fields)]
pub enum LightPath {
    /// Fixed at `position` (ENU, m).
    Static {
        /// Where.
        position: [f64; 3],
    },
    /// Constant velocity from `start`.
    Linear {
        /// Position at t = 0, m.
        start: [f64; 3],
        /// Velocity, m/s.
        velocity: [f64; 3],
    },
}

impl LightPath {
    /// Position and velocity at `t` s.
    pub fn at(&self, t: f64) -> (Vec3, Vec3) {
        match *self {
            LightPath::Static { position } => (Vec3::from(position), Vec3::zeros()),
            LightPath::Linear { start, velocity } => {
                let v = Vec3::from(velocity);
                (Vec3::from(start) + v * t, v)
            }
        }
    }
}

/// A light that switches on and off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Blink {
    /// Period, s.
    pub period_s: f64,
    /// Time on in each period, s (from the period's start).
    pub on_s: f64,
}

/// A persistent light: an emitter or a distractor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Light {
    /// What it is, for reports (`emitter`, `lamp`, …).
    pub name: String,
    /// Its path.
    pub path: LightPath,
    /// `c = sqrt(power)`: `sqrt(strength) = c / r`.
    pub sqrt_power: f64,
    /// On and off, if it blinks.
    pub blink: Option<Blink>,
    /// It exists from this time, s.
    #[serde(default)]
    pub appears_s: f64,
    /// … until this time, s.
    #[serde(default = "forever")]
    pub leaves_s: f64,
    /// Whether it is the one to pursue (the others are distractors or other emitters).
    #[serde(default)]
    pub pursued: bool,
}

impl Light {
    /// Whether it exists at `t` s (between `appears_s` and `leaves_s`).
    pub fn exists_at(&self, t: f64) -> bool {
        self.appears_s <= t && t < self.leaves_s
    }

    /// Whether it is switched on at `t` s (always, without a blink).
    pub fn lit_at(&self, t: f64) -> bool {
        self.blink.is_none_or(|b| t.rem_euclid(b.period_s) < b.on_s)
    }

    /// What is wrong with its numbers, if anything.
    pub(crate) fn problem(&self) -> Option<String> {
        if !(self.sqrt_power.is_finite() && self.sqrt_power > 0.0 && self.appears_s < self.leaves_s)
        {
            return Some(format!(
                "light `{}` needs sqrt_power > 0 and appears_s < leaves_s",
                self.name
            ));
        }
        match self.blink {
            Some(b) if !(b.period_s > 0.0 && b.on_s > 0.0 && b.on_s <= b.period_s) => {
                Some(format!(
                    "light `{}`: blink {b:?} needs 0 < on_s ≤ period_s",
                    self.name
                ))
            }
            _ => None,
        }
    }
}

/// What is wrong with a detection probability and a glints table, if anything (the
/// measurement-level and the image scenes check them alike).
pub(crate) fn check_detection_and_glints(detection_probability: f64, g: &Glints) -> Option<String> {
    if !(detection_probability > 0.0 && detection_probability <= 1.0) {
        return Some(format!(
            "detection_probability = {detection_probability} is not in (0, 1]"
        ));
    }
    let valid = g.per_frame.is_finite()
        && (0.0..=100.0).contains(&g.per_frame)
        && 1 <= g.min_frames
        && g.min_frames <= g.max_frames
        && g.sqrt_strength[0] > 0.0
        && g.sqrt_strength[0] < g.sqrt_strength[1]
        && g.sqrt_strength[1].is_finite();
    (!valid).then(|| {
        format!("glints {g:?} need 0 ≤ per_frame ≤ 100, 1 ≤ min_frames ≤ max_frames, 0 < lo < hi")
    })
}

fn forever() -> f64 {
    f64::INFINITY
}

/// Short reflections.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Glints {
    /// Mean number starting per frame (Poisson).
    pub per_frame: f64,
    /// Shortest life, frames.
    pub min_frames: u32,
    /// Longest life, frames.
    pub max_frames: u32,
    /// Range of their `sqrt(strength)`.
    pub sqrt_strength: [f64; 2],
}

/// The sun or its reflection: an extended saturated region.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sun {
    /// Direction from the sensor, world frame (at infinity: the same from everywhere).
    pub direction: [f64; 3],
    /// Angular radius of the glare, rad: lights within it are not detected.
    pub radius_rad: f64,
}

/// A scene. See the module's doc.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    /// Name.
    pub name: String,
    /// Length of a run, s.
    pub duration_s: f64,
    /// Frame period, s.
    pub dt_s: f64,
    /// Sensor path: `start + velocity t + amplitude ⊙ sin(rate t)` (a weave, so bearings range).
    pub sensor_start: [f64; 3],
    /// See `sensor_start`, m/s.
    pub sensor_velocity: [f64; 3],
    /// See `sensor_start`, m.
    pub sensor_amplitude: [f64; 3],
    /// See `sensor_start`, rad/s.
    pub sensor_rate: [f64; 3],
    /// The camera looks at this point, m.
    pub look_at: [f64; 3],
    /// Half the field of view's cone, rad.
    pub half_fov_rad: f64,
    /// Lights.
    pub lights: Vec<Light>,
    /// Glints.
    pub glints: Glints,
    /// The sun, if in the scene.
    pub sun: Option<Sun>,
    /// Probability that a light in view is detected in a frame.
    pub detection_probability: f64,
    /// Occlusion spells per light and second (Poisson).
    pub occlusions_per_s: f64,
    /// Length of a spell, s.
    pub occlusion_s: f64,
    /// Bearing noise per tangent axis, rad.
    pub bearing_sigma: f64,
    /// Noise on `sqrt(strength)`.
    pub sqrt_strength_sigma: f64,
    /// A spot with `sqrt(strength)` above this saturates: its strength is not usable.
    pub saturation_sqrt_strength: f64,
    /// Lights closer than this in bearing make one spot, rad.
    pub merge_rad: f64,
}

/// What made a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// Light `i` of the scene (the brightest of a merged spot).
    Light(usize),
    /// A glint.
    Glint,
    /// The sun.
    Sun,
}

/// One candidate with its truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneCandidate {
    /// What a tracker receives.
    pub candidate: Candidate,
    /// Its brightest pixel, relative: what a brightest-spot front end ranks by (saturated
    /// spots rank first).
    pub peak: f64,
    /// Where it came from.
    pub source: Source,
}

/// One frame of a run.
#[derive(Debug, Clone)]
pub struct SceneFrame {
    /// Stamp, ns.
    pub stamp_ns: u64,
    /// Sensor position.
    pub sensor: Vec3,
    /// Candidates, in no particular order.
    pub candidates: Vec<SceneCandidate>,
    /// Each light's position when it exists and is in the field of view (the truth scored).
    pub truth: Vec<Option<Vec3>>,
}

impl SceneFrame {
    /// Its candidates as the tracker takes them, into `out` (cleared first).
    pub fn tracker_candidates(&self, out: &mut Vec<Candidate>) {
        out.clear();
        out.extend(self.candidates.iter().map(|c| c.candidate));
    }
}

impl SceneConfig {
    /// The names of the built-in scenes.
    pub const NAMES: [&'static str; 4] = ["clean", "clutter", "crossing", "sun"];

    /// A built-in scene:
    /// - `clean`: the emitter of `clutter` alone, always detected: the one-light case, where
    ///   the multi-target tracker must do what the single-target one does;
    /// - `clutter`: one emitter driving across at 0.6 m/s, 12 m out; a static lamp, 14 m out
    ///   and 6.6 times as bright at the sensor; glints at 2 a frame; detection probability 0.9;
    /// - `crossing`: two emitters of about the same brightness driving opposite ways at 10 and
    ///   14 m, whose images cross (and merge) mid-run; glints at 0.5 a frame; neither is
    ///   `pursued` (the figures are both tracks' and their ids);
    /// - `sun`: the `clutter` emitter with a sun glare 0.2 rad above its path, and glints at 1 a
    ///   frame.
    pub fn named(name: &str) -> Result<Self> {
        let emitter = Light {
            name: "emitter".into(),
            path: LightPath::Linear {
                start: [-6.0, 12.0, 0.5],
                velocity: [0.6, 0.0, 0.0],
            },
            sqrt_power: 1.0,
            blink: None,
            appears_s: 0.0,
            leaves_s: f64::INFINITY,
            pursued: true,
        };
        let base = Self {
            name: name.to_owned(),
            duration_s: 20.0,
            dt_s: 0.02,
            sensor_start: [0.0, 0.0, 1.5],
            sensor_velocity: [0.0, 0.15, 0.0],
            sensor_amplitude: [2.0, 0.0, 0.5],
            sensor_rate: [0.7, 0.0, 0.5],
            look_at: [0.0, 12.0, 1.0],
            half_fov_rad: 0.6,
            lights: vec![emitter.clone()],
            glints: Glints {
                per_frame: 2.0,
                min_frames: 1,
                max_frames: 3,
                sqrt_strength: [0.03, 0.3],
            },
            sun: None,
            detection_probability: 0.9,
            occlusions_per_s: 0.05,
            occlusion_s: 0.3,
            bearing_sigma: 0.002,
            sqrt_strength_sigma: 0.005,
            saturation_sqrt_strength: 0.5,
            merge_rad: 0.004,
        };
        let scene = match name {
            "clean" => Self {
                glints: Glints {
                    per_frame: 0.0,
                    ..base.glints
                },
                detection_probability: 1.0,
                occlusions_per_s: 0.0,
                ..base
            },
            "clutter" => Self {
                lights: vec![
                    emitter.clone(),
                    Light {
                        name: "lamp".into(),
                        path: LightPath::Static {
                            position: [2.5, 14.0, 2.0],
                        },
                        sqrt_power: 3.0,
                        pursued: false,
                        ..emitter
                    },
                ],
                ..base
            },
            "crossing" => Self {
                lights: vec![
                    Light {
                        name: "near".into(),
                        path: LightPath::Linear {
                            start: [-4.0, 10.0, 1.5],
                            velocity: [0.5, 0.0, 0.0],
                        },
                        pursued: false,
                        ..emitter.clone()
                    },
                    Light {
                        name: "far".into(),
                        path: LightPath::Linear {
                            start: [4.0, 14.0, 1.5],
                            velocity: [-0.5, 0.0, 0.0],
                        },
                        sqrt_power: 1.3,
                        pursued: false,
                        ..emitter
                    },
                ],
                glints: Glints {
                    per_frame: 0.5,
                    ..base.glints
                },
                detection_probability: 0.95,
                // No vertical weave: both at the sensor's height, their images meet exactly.
                sensor_amplitude: [2.0, 0.0, 0.0],
                ..base
            },
            "sun" => Self {
                sun: Some(Sun {
                    direction: [0.0, 1.0, 0.2],
                    radius_rad: 0.05,
                }),
                glints: Glints {
                    per_frame: 1.0,
                    ..base.glints
                },
                detection_probability: 0.95,
                ..base
            },
            _ => {
                return Err(Error::UnknownName {
                    what: "scene",
                    name: name.to_owned(),
                    expected: Self::NAMES.join(", "),
                });
            }
        };
        scene.validated()
    }

    /// Checks every number, naming the first that is wrong.
    pub fn validated(self) -> Result<Self> {
        self.check()?;
        Ok(self)
    }

    /// [`SceneConfig::validated`] without taking the scene.
    pub fn check(&self) -> Result<()> {
        let bad = |what: String| Err(Error::Config(format!("scene `{}`: {what}", self.name)));
        if !(1e-3..=1.5).contains(&self.half_fov_rad) {
            return bad(format!(
                "half_fov_rad = {} is not in 0.001..=1.5",
                self.half_fov_rad
            ));
        }
        let positive = [
            ("duration_s", self.duration_s),
            ("dt_s", self.dt_s),
            ("bearing_sigma", self.bearing_sigma),
            ("sqrt_strength_sigma", self.sqrt_strength_sigma),
            ("saturation_sqrt_strength", self.saturation_sqrt_strength),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} = {v} must be finite and > 0"));
            }
        }
        if self.duration_s / self.dt_s > 1e7 {
            return bad("more than 10⁷ frames".into());
        }
        if let Some(why) = check_detection_and_glints(self.detection_probability, &self.glints) {
            return bad(why);
        }
        for (name, v) in [
            ("occlusions_per_s", self.occlusions_per_s),
            ("occlusion_s", self.occlusion_s),
            ("merge_rad", self.merge_rad),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} = {v} must be finite and ≥ 0"));
            }
        }
        if self.lights.iter().filter(|l| l.pursued).count() > 1 {
            return bad("more than one light is `pursued`".into());
        }
        if let Some(why) = self.lights.iter().find_map(Light::problem) {
            return bad(why);
        }
        if let Some(s) = self.sun
            && !(Vec3::from(s.direction).norm() > 0.0 && s.radius_rad >= 0.0)
        {
            return bad(format!("sun {s:?} needs a direction and a radius ≥ 0"));
        }
        Ok(())
    }

    /// Frames in a run.
    pub fn frames(&self) -> usize {
        (self.duration_s / self.dt_s).round() as usize
    }

    /// Sensor position at `t`.
    pub fn sensor(&self, t: f64) -> Vec3 {
        Vec3::from_fn(|i, _| {
            self.sensor_start[i]
                + self.sensor_velocity[i] * t
                + self.sensor_amplitude[i] * (self.sensor_rate[i] * t).sin()
        })
    }

    /// The index of the light to pursue, if one is.
    pub fn pursued(&self) -> Option<usize> {
        self.lights.iter().position(|l| l.pursued)
    }
}

/// A live glint: a fixed world direction and strength for its frames.
#[derive(Debug, Clone, Copy)]
struct Glint {
    direction: Vec3,
    sqrt_strength: f64,
    frames_left: u32,
}

/// One seeded run of a scene.
#[derive(Debug)]
pub struct SceneRun<'a> {
    scene: &'a SceneConfig,
    rng: ChaCha8Rng,
    frame: usize,
    glints: Vec<Glint>,
    /// Per light, its occlusion spells `[start, end)` in s.
    occlusions: Vec<Vec<(f64, f64)>>,
}

impl<'a> SceneRun<'a> {
    /// Run `run` of `scene` under `seed` (ChaCha8, stream `run`). Fails on a scene that does not
    /// validate.
    pub fn new(scene: &'a SceneConfig, seed: u64, run: usize) -> Result<Self> {
        scene.check()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(run as u64);
        let spells = scene.occlusions_per_s * scene.duration_s;
        let count = if spells > 0.0 {
            Some(Poisson::new(spells).map_err(|e| Error::Config(format!("occlusions: {e}")))?)
        } else {
            None
        };
        let occlusions = scene
            .lights
            .iter()
            .map(|_| {
                let n = count.map_or(0, |p| p.sample(&mut rng) as usize);
                (0..n)
                    .map(|_| {
                        let start = rng.random_range(0.0..scene.duration_s);
                        (start, start + scene.occlusion_s)
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            scene,
            rng,
            frame: 0,
            glints: Vec::new(),
            occlusions,
        })
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    fn boresight(&self, sensor: &Vec3) -> Vec3 {
        (Vec3::from(self.scene.look_at) - sensor).normalize()
    }

    /// A random unit direction in the field-of-view cone around `axis`.
    fn direction_in_view(&mut self, axis: &Vec3) -> Vec3 {
        let basis = emtrack_core::geometry::tangent_basis(axis);
        let cos_max = self.scene.half_fov_rad.cos();
        let cos: f64 = self.rng.random_range(cos_max..1.0);
        let sin = (1.0 - cos * cos).max(0.0).sqrt();
        let phi: f64 = self.rng.random_range(0.0..std::f64::consts::TAU);
        axis * cos + basis.column(0) * (sin * phi.cos()) + basis.column(1) * (sin * phi.sin())
    }

    fn measurement(
        &mut self,
        stamp_ns: u64,
        sensor: Vec3,
        direction: Vec3,
        sqrt_n: f64,
    ) -> (Measurement, f64) {
        let s = self.scene;
        let noise = Vec3::new(self.normal(), self.normal(), self.normal()) * s.bearing_sigma;
        let measured = sqrt_n + self.normal() * s.sqrt_strength_sigma;
        let saturated = sqrt_n >= s.saturation_sqrt_strength;
        let usable = !saturated && measured > 0.0;
        (
            Measurement {
                stamp_ns,
                sensor_position: sensor,
                bearing: (direction + noise).normalize(),
                strength: usable.then_some(measured * measured),
                sqrt_strength_sigma: None,
            },
            if saturated {
                f64::INFINITY
            } else {
                measured.max(0.0)
            },
        )
    }

    /// The next frame, `None` after the last.
    pub fn next_frame(&mut self) -> Option<SceneFrame> {
        let s = self.scene;
        if self.frame >= s.frames() {
            return None;
        }
        self.frame += 1;
        let t = self.frame as f64 * s.dt_s;
        let stamp = stamp_ns(t);
        let sensor = s.sensor(t);
        let axis = self.boresight(&sensor);
        let cos_fov = s.half_fov_rad.cos();
        let sun = s
            .sun
            .map(|sun| (Vec3::from(sun.direction).normalize(), sun.radius_rad));
        let in_glare = |d: &Vec3| sun.is_some_and(|(dir, radius)| d.dot(&dir) > radius.cos());
        let mut truth = Vec::with_capacity(s.lights.len());
        // (direction, sqrt strength, light) of every light detected this frame.
        let mut seen: Vec<(Vec3, f64, usize)> = Vec::new();
        for (i, light) in s.lights.iter().enumerate() {
            let (p, _) = light.path.at(t);
            let d = p - sensor;
            let direction = d.normalize();
            let in_view = light.exists_at(t) && direction.dot(&axis) > cos_fov;
            truth.push(in_view.then_some(p));
            let on = light.lit_at(t);
            let occluded = self.occlusions[i]
                .iter()
                .any(|(a, b)| (*a..*b).contains(&t));
            let detected = self.rng.random_bool(s.detection_probability);
            if in_view && on && !occluded && detected && !in_glare(&direction) {
                seen.push((direction, light.sqrt_power / d.norm(), i));
            }
        }
        // Lights whose images touch make one spot: the strength-weighted bearing of both.
        let mut merged: Vec<(Vec3, f64, usize)> = Vec::new();
        seen.sort_by(|a, b| b.1.total_cmp(&a.1));
        for (direction, sqrt_n, i) in seen {
            match merged
                .iter_mut()
                .find(|(d, _, _)| d.dot(&direction) > s.merge_rad.cos())
            {
                Some((d, n, _)) => {
                    let (w0, w1) = (*n * *n, sqrt_n * sqrt_n);
                    *d = ((*d * w0 + direction * w1) / (w0 + w1)).normalize();
                    *n = (w0 + w1).sqrt();
                }
                None => merged.push((direction, sqrt_n, i)),
            }
        }
        let mut candidates = Vec::with_capacity(merged.len() + self.glints.len() + 4);
        for (direction, sqrt_n, i) in merged {
            let (measurement, peak) = self.measurement(stamp, sensor, direction, sqrt_n);
            candidates.push(SceneCandidate {
                candidate: Candidate {
                    measurement,
                    extended: false,
                },
                peak,
                source: Source::Light(i),
            });
        }
        // Glints: the live ones, then the new ones of this frame.
        let new = if s.glints.per_frame > 0.0 {
            Poisson::new(s.glints.per_frame).map_or(0, |p| p.sample(&mut self.rng) as usize)
        } else {
            0
        };
        for _ in 0..new {
            let direction = self.direction_in_view(&axis);
            let [lo, hi] = s.glints.sqrt_strength;
            let sqrt_strength = self.rng.random_range(lo..hi);
            let frames_left = self
                .rng
                .random_range(s.glints.min_frames..=s.glints.max_frames);
            self.glints.push(Glint {
                direction,
                sqrt_strength,
                frames_left,
            });
        }
        let glints = std::mem::take(&mut self.glints);
        for mut g in glints {
            let (measurement, peak) = self.measurement(stamp, sensor, g.direction, g.sqrt_strength);
            candidates.push(SceneCandidate {
                candidate: Candidate {
                    measurement,
                    extended: false,
                },
                peak,
                source: Source::Glint,
            });
            g.frames_left -= 1;
            if g.frames_left > 0 {
                self.glints.push(g);
            }
        }
        if let Some((direction, _)) = sun
            && direction.dot(&axis) > cos_fov
        {
            let (mut measurement, _) = self.measurement(stamp, sensor, direction, f64::INFINITY);
            measurement.strength = None;
            candidates.push(SceneCandidate {
                candidate: Candidate {
                    measurement,
                    extended: true,
                },
                peak: f64::INFINITY,
                source: Source::Sun,
            });
        }
        Some(SceneFrame {
            stamp_ns: stamp,
            sensor,
            candidates,
            truth,
        })
    }
}

#[cfg(test)]
mod tests;

//! The lights of a [`crate::scene`] drawn by the camera's image renderer: what the simulated
//! camera (`[sim.scene]`) adds to its scenario's emitter.
//!
//! The same kinds, in the same types, as the measurement-level scenes ([`Light`], [`Glints`],
//! [`Sun`]): every light's `sqrt_power` and every glint's `sqrt_strength` are relative to the
//! scenario's emitter (`sqrt_power = 1` is a light as bright as the emitter at the same range),
//! so a scene reads the same whichever renderer draws it. In the image:
//! - a light is a point spread function like the emitter's, of peak `n_e c² / r²`;
//! - a glint is a spot at a random pixel for `min_frames..=max_frames` frames, of peak
//!   `n_e s²` (`s` drawn in `sqrt_strength`);
//! - the sun is a disc of 255 of the radius its `radius_rad` projects to, with a halo;
//! - each light, the emitter included, is missed (not drawn) with probability
//!   `1 − detection_probability`.

use emtrack_core::camera::CameraModel;
use emtrack_core::geometry::Vec3;
use emtrack_msgs::tracks::LIGHT_CAPACITY;
use nalgebra::UnitQuaternion;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson};
use serde::Deserialize;

use crate::error::{Error, Result};
use crate::render::{Glare, ImageModel, Spot};
use crate::scene::{Glints, Light, Sun, check_detection_and_glints};

/// The lights beside the scenario's emitter (the camera's `[sim.scene]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageScene {
    /// Persistent lights: distractors (a lamp, a window) and other emitters.
    pub lights: Vec<Light>,
    /// Short reflections.
    pub glints: Glints,
    /// The sun or its reflection.
    pub sun: Option<Sun>,
    /// Probability that a light (the emitter too) is drawn in a frame.
    pub detection_probability: f64,
}

impl Default for ImageScene {
    /// No other light, no glint, no sun, every light drawn: the scenario alone.
    fn default() -> Self {
        Self {
            lights: Vec::new(),
            glints: Glints {
                per_frame: 0.0,
                min_frames: 1,
                max_frames: 3,
                sqrt_strength: [0.03, 0.3],
            },
            sun: None,
            detection_probability: 1.0,
        }
    }
}

impl ImageScene {
    /// Whether it adds nothing to the scenario.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// Checks every number, naming the first that is wrong.
    pub fn validated(self) -> Result<Self> {
        let bad = |what: String| Err(Error::Config(format!("[sim.scene] {what}")));
        if let Some(why) = check_detection_and_glints(self.detection_probability, &self.glints) {
            return bad(why);
        }
        // One light is the emitter already: a light here is not pursued.
        if let Some(l) = self.lights.iter().find(|l| l.pursued) {
            return bad(format!(
                "light `{}` is `pursued`: the scenario's emitter is the pursued light",
                l.name
            ));
        }
        if let Some(why) = self.lights.iter().find_map(Light::problem) {
            return bad(why);
        }
        if self.lights.len() + 1 > LIGHT_CAPACITY {
            return bad(format!(
                "{} lights and the emitter are more than the truth message holds ({LIGHT_CAPACITY})",
                self.lights.len(),
            ));
        }
        if let Some(s) = self.sun
            && !(Vec3::from(s.direction).norm() > 0.0
                && s.direction.iter().all(|v| v.is_finite())
                && s.radius_rad > 0.0
                && s.radius_rad < 0.5)
        {
            return bad(format!(
                "sun {s:?} needs a direction and 0 < radius_rad < 0.5"
            ));
        }
        Ok(self)
    }
}

/// One light of one frame, as drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrawnLight {
    /// Position, world, m.
    pub position: Vec3,
    /// Velocity, world, m/s.
    pub velocity: Vec3,
    /// It exists and projects into the image.
    pub in_view: bool,
    /// Drawn in this frame (in the image, on, not missed).
    pub drawn: bool,
}

/// What one frame of a scene draws, beside the emitter.
#[derive(Debug, Clone, Default)]
pub struct SceneDraw {
    /// Point spots: the emitter (if drawn) first, then the lights, then the glints.
    pub spots: Vec<Spot>,
    /// Glares.
    pub glares: Vec<Glare>,
    /// Every light of the scene (not the emitter), in the scene's order.
    pub lights: Vec<DrawnLight>,
    /// Glints drawn.
    pub glints: u32,
    /// Whether the sun's glare is in the image.
    pub sun: bool,
    /// Whether the emitter (in the image) was drawn, not missed.
    pub emitter_drawn: bool,
}

#[derive(Debug, Clone, Copy)]
struct PixelGlint {
    u: f64,
    v: f64,
    amplitude: f64,
    frames_left: u32,
}

/// One seeded run of an [`ImageScene`].
#[derive(Debug)]
pub struct ImageSceneRun {
    scene: ImageScene,
    rng: ChaCha8Rng,
    glints: Vec<PixelGlint>,
    /// How many glints start in a frame (none without glints).
    glint_births: Option<Poisson<f64>>,
    /// The sun's centre and a direction on its rim, world (at infinity: fixed for the run).
    sun: Option<(Vec3, Vec3)>,
}

/// The pixel a world direction `d` (from the camera) lands on, when it is in the image;
/// `to_optical` rotates world vectors into the camera's optical frame.
pub fn pixel(
    camera: &CameraModel,
    to_optical: &UnitQuaternion<f64>,
    d: &Vec3,
) -> Option<(f64, f64)> {
    camera
        .project(&(to_optical * d))
        .ok()
        .filter(|px| camera.contains(px.x, px.y))
        .map(|px| (px.x, px.y))
}

/// Where the camera is for one frame.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// Simulation time, s.
    pub t: f64,
    /// Camera position, world.
    pub sensor: Vec3,
    /// Optical → world.
    pub attitude: UnitQuaternion<f64>,
    /// The camera.
    pub camera: &'a CameraModel,
    /// The image model (the emitter's `n_e`).
    pub image: &'a ImageModel,
}

impl ImageSceneRun {
    /// A run of `scene` under `seed`; fails on a scene that does not validate.
    pub fn new(scene: ImageScene, seed: u64) -> Result<Self> {
        let scene = scene.validated()?;
        let per_frame = scene.glints.per_frame;
        let glint_births = (per_frame > 0.0)
            .then(|| Poisson::new(per_frame).ok())
            .flatten();
        let sun = scene.sun.map(|sun| {
            let axis = Vec3::from(sun.direction).normalize();
            let off = emtrack_core::geometry::tangent_basis(&axis)
                .column(0)
                .into_owned();
            (
                axis,
                axis * sun.radius_rad.cos() + off * sun.radius_rad.sin(),
            )
        });
        Ok(Self {
            scene,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5CE7E),
            glints: Vec::new(),
            glint_births,
            sun,
        })
    }

    /// Draws one frame into `out` (cleared first): `emitter` is the scenario's emitter spot
    /// when it is in the image.
    pub fn frame(&mut self, view: &View<'_>, emitter: Option<Spot>, out: &mut SceneDraw) {
        out.spots.clear();
        out.glares.clear();
        out.lights.clear();
        out.glints = 0;
        out.sun = false;
        let p = self.scene.detection_probability;
        let to_optical = view.attitude.inverse();
        out.emitter_drawn = emitter.is_some() && self.rng.random_bool(p);
        if out.emitter_drawn {
            out.spots.extend(emitter);
        }
        for light in &self.scene.lights {
            let (position, velocity) = light.path.at(view.t);
            let d = position - view.sensor;
            let seen = self.rng.random_bool(p);
            let at = light
                .exists_at(view.t)
                .then(|| pixel(view.camera, &to_optical, &d))
                .flatten();
            let spot = at
                .filter(|_| light.lit_at(view.t) && seen)
                .map(|(u, v)| Spot {
                    u,
                    v,
                    amplitude: view.image.peak_above_background(d.norm(), 0.0)
                        * light.sqrt_power.powi(2),
                });
            out.spots.extend(spot);
            out.lights.push(DrawnLight {
                position,
                velocity,
                in_view: at.is_some(),
                drawn: spot.is_some(),
            });
        }
        let g = self.scene.glints;
        let new = self
            .glint_births
            .map_or(0, |d| d.sample(&mut self.rng) as usize);
        let (w, h) = (f64::from(view.camera.width), f64::from(view.camera.height));
        for _ in 0..new {
            let s: f64 = self
                .rng
                .random_range(g.sqrt_strength[0]..g.sqrt_strength[1]);
            let glint = PixelGlint {
                u: self.rng.random_range(0.0..w - 1.0),
                v: self.rng.random_range(0.0..h - 1.0),
                amplitude: view.image.peak_gray_at_1m * s * s,
                frames_left: self.rng.random_range(g.min_frames..=g.max_frames),
            };
            self.glints.push(glint);
        }
        self.glints.retain_mut(|glint| {
            out.spots.push(Spot {
                u: glint.u,
                v: glint.v,
                amplitude: glint.amplitude,
            });
            out.glints += 1;
            glint.frames_left -= 1;
            glint.frames_left > 0
        });
        if let (Some((axis, edge)), Some(sun)) = (self.sun, self.scene.sun)
            && let Some((u, v)) = pixel(view.camera, &to_optical, &axis)
        {
            // Its radius in pixels: where a direction `radius_rad` off its centre lands.
            let radius_px = view
                .camera
                .project(&(to_optical * edge))
                .map_or(sun.radius_rad * w, |px| {
                    ((px.x - u).powi(2) + (px.y - v).powi(2)).sqrt()
                });
            out.glares.push(Glare { u, v, radius_px });
            out.sun = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::LightPath;
    use emtrack_core::geometry::look_at;

    fn lamp() -> Light {
        Light {
            name: "lamp".into(),
            path: LightPath::Static {
                position: [1.0, 10.0, 0.0],
            },
            sqrt_power: 3.0,
            blink: None,
            appears_s: 0.0,
            leaves_s: f64::INFINITY,
            pursued: false,
        }
    }

    fn view_at<'a>(camera: &'a CameraModel, image: &'a ImageModel, t: f64) -> View<'a> {
        let sensor = Vec3::zeros();
        View {
            t,
            sensor,
            attitude: look_at(&sensor, &Vec3::new(0.0, 10.0, 0.0), &Vec3::z()).expect("aim"),
            camera,
            image,
        }
    }

    #[test]
    fn a_lamp_is_drawn_where_it_projects_with_its_relative_brightness() {
        let camera = CameraModel::pinhole_from_fov("t", 640, 480, 1.5).expect("camera");
        let image = ImageModel::default();
        let scene = ImageScene {
            lights: vec![lamp()],
            ..ImageScene::default()
        };
        let mut run = ImageSceneRun::new(scene, 1).expect("valid");
        let mut out = SceneDraw::default();
        run.frame(&view_at(&camera, &image, 0.0), None, &mut out);
        assert_eq!(out.spots.len(), 1);
        let s = out.spots[0];
        assert!(s.u > 320.0 && (s.v - 239.5).abs() < 1.0, "{s:?}");
        let r2 = 1.0 + 100.0;
        assert!((s.amplitude - 2000.0 * 9.0 / r2).abs() < 1e-9);
        assert!(out.lights[0].drawn && !out.sun && out.glints == 0);
    }

    #[test]
    fn glints_live_their_frames_the_sun_is_a_glare_and_misses_come_at_their_rate() {
        let camera = CameraModel::pinhole_from_fov("t", 640, 480, 1.5).expect("camera");
        let image = ImageModel::default();
        let scene = ImageScene {
            lights: vec![lamp()],
            glints: Glints {
                per_frame: 2.0,
                min_frames: 1,
                max_frames: 3,
                sqrt_strength: [0.1, 0.3],
            },
            sun: Some(Sun {
                direction: [-0.2, 1.0, 0.1],
                radius_rad: 0.05,
            }),
            detection_probability: 0.9,
        };
        let mut run = ImageSceneRun::new(scene, 2).expect("valid");
        let mut out = SceneDraw::default();
        let (mut glints, mut lamp_drawn, frames) = (0u32, 0u32, 2000);
        let emitter = Spot {
            u: 320.0,
            v: 240.0,
            amplitude: 50.0,
        };
        let mut emitter_drawn = 0;
        for k in 0..frames {
            run.frame(
                &view_at(&camera, &image, k as f64 * 0.02),
                Some(emitter),
                &mut out,
            );
            glints += out.glints;
            lamp_drawn += u32::from(out.lights[0].drawn);
            emitter_drawn += u32::from(out.emitter_drawn);
            assert!(out.sun);
            let g = out.glares[0];
            // 0.05 rad at f = 320 / tan(0.75) ≈ 344 px: about 17 px.
            assert!((g.radius_px - 17.2).abs() < 1.0, "{g:?}");
        }
        // 2 a frame, each alive 2 frames on average: about 4 in a frame.
        let per_frame = f64::from(glints) / f64::from(frames);
        assert!((per_frame - 4.0).abs() < 0.25, "{per_frame} glints a frame");
        for drawn in [lamp_drawn, emitter_drawn] {
            let rate = f64::from(drawn) / f64::from(frames);
            assert!((rate - 0.9).abs() < 0.02, "drawn {rate}");
        }
    }

    #[test]
    fn bad_scenes_are_refused_by_name() {
        let pursued = ImageScene {
            lights: vec![Light {
                pursued: true,
                ..lamp()
            }],
            ..ImageScene::default()
        };
        let err = ImageSceneRun::new(pursued, 1)
            .expect_err("refused")
            .to_string();
        assert!(err.contains("pursued"), "{err}");
        let zero = ImageScene {
            detection_probability: 0.0,
            ..ImageScene::default()
        };
        let err = ImageSceneRun::new(zero, 1)
            .expect_err("refused")
            .to_string();
        assert!(err.contains("detection_probability"), "{err}");
        let sun = ImageScene {
            sun: Some(Sun {
                direction: [0.0; 3],
                radius_rad: 0.1,
            }),
            ..ImageScene::default()
        };
        assert!(ImageSceneRun::new(sun, 1).is_err());
        assert!(ImageScene::default().is_empty());
    }
}

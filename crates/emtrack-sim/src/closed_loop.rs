//! `emtrack sim --scenario pursuit-closed`: the closed loop of `config/pursuit.toml` as a seeded
//! Monte Carlo, in one process, per estimator.
//!
//! Every model is the one the processes run, configured from the same run config: the
//! estimator's [`Fusion`] (tracker, pose lookup, the `Estimate` it publishes), the planner's
//! [`Guidance`], the vehicle's [`CommandGate`] and [`Multirotor`], the camera's mounting and
//! intrinsics. What replaces the camera and detector is the measurement model of the other
//! Monte Carlo studies ([`truth::measure`]), at the frame rate: the bearing to the emitter with noise
//! `bearing_sigma`, `sqrt(ñ) = c / r + N(0, sqrt_strength_sigma²)` with `c` the flux the camera
//! table's image model gives, no detection when the emitter is outside the image, and the
//! strength flagged invalid when the flare would saturate 8 bits. The planner's command of one
//! frame is flown from the next: one frame of latency, as in the pipeline.
//!
//! Each run draws the geometry: the emitter's figure-eight starts at a uniform phase of its lap,
//! the vehicle at the config's start distance from it, at a uniform azimuth, at the config's
//! altitude, facing it (±5°). A run *captures* when the 3-D distance comes within the standoff +
//! 0.5 m before the run's duration ends; whether the track was `tracking` at that moment says
//! whether the filter knew where the emitter was or the acquisition mode flew into it along
//! the bearing.

use std::collections::BTreeMap;
use std::path::PathBuf;

use emtrack_core::camera::CameraModel;
use emtrack_core::filter::{FilterKind, POS, POW, State, VEL};
use emtrack_core::frames::{CameraMount, MountConfig};
use emtrack_core::geometry::{Vec3, quaternion_to_wxyz};
use emtrack_core::stats::{median, quantile};
use emtrack_fusion::{Fusion, FusionConfig};
use emtrack_msgs::{Measurement, SensorPose, VERSION, measurement_flags as mf, track_status};
use emtrack_pursuit::multirotor::SimVehicleConfig;
use emtrack_pursuit::{
    CommandGate, GateConfig, Guidance, Multirotor, Setpoint, YawMode, heading_to,
};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::camera::SimConfig;
use crate::render::ImageModel;
use crate::{EmitterPath, Error, Result, Scenario, ScenarioKind, truth};

/// The gray level at which an 8-bit flare saturates.
const SATURATION_GRAY: f64 = 255.0;

/// The process tables of a pursuit run config that the closed loop is made from, each the
/// `[process.config]` table of its process.
#[derive(Debug, Clone, Copy)]
pub struct Tables<'a> {
    /// The estimator's.
    pub estimator: &'a toml::Table,
    /// The planner's.
    pub planner: &'a toml::Table,
    /// The vehicle's (a simulated multirotor: `[source.sim]`).
    pub vehicle: &'a toml::Table,
    /// The camera's (its `[sim]` table: the emitter, the image model, the frame rate).
    pub camera: &'a toml::Table,
}

/// What the closed loop reads of the planner's table: its guidance. Public so that the fuzz
/// targets read the planner's table as this same type, not a copy of it.
#[derive(Debug, Deserialize)]
pub struct PlannerView {
    /// The planner's guidance (`[guidance]`; its defaults when absent).
    #[serde(default)]
    pub guidance: Guidance,
}

/// What the closed loop reads of the vehicle's table: the gate, the heading, the camera's
/// mounting and the simulated airframe (the same types the vehicle process reads them as).
#[derive(Debug, Deserialize)]
struct VehicleView {
    #[serde(default)]
    gate: GateConfig,
    #[serde(default)]
    yaw: YawMode,
    #[serde(default)]
    camera_to_body: MountConfig,
    source: SimulatedSource,
}

/// The only vehicle link the closed loop flies.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "snake_case")]
enum SimulatedSource {
    Sim(SimVehicleConfig),
}

/// What the closed loop reads of the camera's table: its simulated scene. Public so that the
/// fuzz targets read the camera's table as this same type, not a copy of it.
#[derive(Debug, Deserialize)]
pub struct CameraView {
    /// The simulated camera (`[sim]`; its defaults when absent).
    #[serde(default)]
    pub sim: SimConfig,
}

fn view<T: serde::de::DeserializeOwned>(table: &toml::Table, process: &str) -> Result<T> {
    toml::Value::Table(table.clone()).try_into().map_err(|e| {
        Error::Config(format!(
            "the {process}'s table: {}",
            e.to_string().trim_end()
        ))
    })
}

/// Everything one closed-loop run needs, from the run config.
pub struct Setup {
    fusion: FusionConfig,
    guidance: Guidance,
    gate: GateConfig,
    yaw: YawMode,
    vehicle: SimVehicleConfig,
    mount: CameraMount,
    camera: CameraModel,
    image: ImageModel,
    emitter: EmitterPath,
    /// The lap of `emitter`, s: a figure-eight's (the only path [`Setup::new`] accepts), bound
    /// there so that a run need not check the path again.
    lap_s: f64,
    frame_rate_hz: f64,
    duration_s: f64,
}

impl Setup {
    /// The closed loop of a pursuit run config: its estimator, planner, simulated vehicle and
    /// camera `tables`, the camera's model, and the run's duration.
    pub fn new(tables: Tables<'_>, camera: CameraModel, duration_s: f64) -> Result<Self> {
        // Read leniently (the processes' own checks refuse unknown keys): only what the
        // closed loop models.
        let fusion: FusionConfig = view(tables.estimator, "estimator")?;
        let planner: PlannerView = view(tables.planner, "planner")?;
        let vehicle: VehicleView = view(tables.vehicle, "vehicle").map_err(|e| {
            Error::Config(format!(
                "{e} (the closed loop flies a simulated multirotor: `[source.sim]` with `start_enu`)"
            ))
        })?;
        let CameraView { sim } = view(tables.camera, "camera")?;
        let EmitterPath::FigureEight { lap_s, .. } = sim.emitter else {
            return Err(Error::Config(
                "the closed loop needs a moving emitter (`emitter = { path = \"figure-eight\", ... }`)".into(),
            ));
        };
        let SimulatedSource::Sim(sim_vehicle) = vehicle.source;
        let bad = |e: emtrack_pursuit::Error| Error::Config(e.to_string());
        sim_vehicle.validated().map_err(bad)?;
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err(Error::Config(format!(
                "the run's duration must be > 0 s, got {duration_s}"
            )));
        }
        Ok(Self {
            fusion,
            guidance: planner.guidance.validated().map_err(bad)?,
            gate: vehicle.gate.validated().map_err(bad)?,
            yaw: vehicle.yaw,
            vehicle: sim_vehicle,
            mount: vehicle.camera_to_body.mount()?,
            camera,
            image: sim.image,
            emitter: sim.emitter.validated()?,
            lap_s,
            frame_rate_hz: sim.frame_rate_hz,
            duration_s,
        })
    }
}

/// One run of one estimator.
#[derive(Debug, Clone, Copy, Default)]
struct RunOutcome {
    /// When the distance first came within standoff + 0.5 m, s.
    captured_s: Option<f64>,
    /// Whether the track was `tracking` then.
    tracking_at_capture: bool,
    closest_m: f64,
    final_distance_m: f64,
    final_error_m: f64,
    losses: u64,
}

/// Per-estimator results.
#[derive(Debug, Clone, Serialize)]
pub struct ClosedLoopFilter {
    /// Estimator name.
    pub estimator: &'static str,
    /// Runs that reached standoff + 0.5 m within the duration.
    pub capture_rate: f64,
    /// Of those, the ones whose track was `tracking` at capture (the others flew in on the
    /// acquisition mode's bearing).
    pub tracking_at_capture_rate: f64,
    /// Median time to capture over the captured runs, s (null if none).
    pub time_to_capture_s: Option<f64>,
    /// 90th percentile of it, s.
    pub time_to_capture_p90_s: Option<f64>,
    /// Median closest approach, m.
    pub closest_approach_median_m: f64,
    /// Median distance at the end, m.
    pub final_distance_median_m: f64,
    /// Median position error of the estimate at the end, m.
    pub final_error_median_m: f64,
    /// Mean track losses per run.
    pub track_losses_mean: f64,
}

/// The whole study.
#[derive(Debug, Clone, Serialize)]
pub struct ClosedLoopReport {
    /// `pursuit-closed`.
    pub scenario: &'static str,
    /// The run config the models came from.
    pub config: PathBuf,
    /// Runs per estimator.
    pub runs: usize,
    /// Seed of run 0's stream.
    pub seed: u64,
    /// Time limit of a run, s.
    pub duration_s: f64,
    /// The capture distance, m (standoff + 0.5).
    pub capture_distance_m: f64,
    /// Per estimator, by the name asked for.
    pub filters: BTreeMap<String, ClosedLoopFilter>,
}

fn normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    StandardNormal.sample(rng)
}

/// Runs `runs` seeded closed loops of each filter in `filters`; `config` names the run config
/// the setup came from, for the report.
pub fn study(
    setup: &Setup,
    config: PathBuf,
    filters: &[(String, FilterKind)],
    runs: usize,
    seed: u64,
) -> Result<ClosedLoopReport> {
    if runs == 0 {
        return Err(Error::Config("--runs must be at least 1".into()));
    }
    let mut out = BTreeMap::new();
    for (label, kind) in filters {
        let outcomes = (0..runs)
            .map(|run| run_once(setup, *kind, seed, run))
            .collect::<Result<Vec<_>>>()?;
        out.insert(label.clone(), summarize(*kind, &outcomes));
    }
    Ok(ClosedLoopReport {
        scenario: "pursuit-closed",
        config,
        runs,
        seed,
        duration_s: setup.duration_s,
        capture_distance_m: setup.guidance.standoff_m + 0.5,
        filters: out,
    })
}

fn summarize(kind: FilterKind, outcomes: &[RunOutcome]) -> ClosedLoopFilter {
    let n = outcomes.len() as f64;
    let times: Vec<f64> = outcomes.iter().filter_map(|o| o.captured_s).collect();
    let captured = times.len() as f64;
    let tracking = outcomes.iter().filter(|o| o.tracking_at_capture).count() as f64;
    let pick = |f: fn(&RunOutcome) -> f64| median(&outcomes.iter().map(f).collect::<Vec<_>>());
    ClosedLoopFilter {
        estimator: kind.name(),
        capture_rate: captured / n,
        tracking_at_capture_rate: if captured > 0.0 {
            tracking / captured
        } else {
            0.0
        },
        closest_approach_median_m: pick(|o| o.closest_m),
        final_distance_median_m: pick(|o| o.final_distance_m),
        final_error_median_m: pick(|o| o.final_error_m),
        track_losses_mean: outcomes.iter().map(|o| o.losses as f64).sum::<f64>() / n,
        time_to_capture_p90_s: (!times.is_empty()).then(|| quantile(&times, 0.9)),
        time_to_capture_s: (!times.is_empty()).then(|| median(&times)),
    }
}

fn run_once(setup: &Setup, kind: FilterKind, seed: u64, run: usize) -> Result<RunOutcome> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(run as u64);
    let v = &setup.vehicle;
    let mut fusion_config = setup.fusion;
    fusion_config.tracker.filter = kind;
    let noise = fusion_config.tracker.noise;
    let mut fusion = Fusion::new(&fusion_config)?;
    // The scenario argument of `EmitterPath::at` is only read by `EmitterPath::Scenario`.
    let unused = Scenario::new(ScenarioKind::Radial);
    let phase = rng.random_range(0.0..setup.lap_s);
    let emitter_at = |t: f64| setup.emitter.at(&unused, phase + t);

    // The start: the config's distance from the emitter's start, at a random azimuth.
    let (e0, _) = emitter_at(0.0);
    let start = Vec3::from(v.start_enu);
    let horizontal = (start - e0).xy().norm();
    let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
    let start = Vec3::new(
        e0.x + horizontal * azimuth.cos(),
        e0.y + horizontal * azimuth.sin(),
        start.z,
    );
    let facing = (e0.y - start.y).atan2(e0.x - start.x) + 5f64.to_radians() * normal(&mut rng);
    let mut vehicle = Multirotor::new(v.multirotor, start, facing);
    let mut gate = CommandGate::new(setup.gate, 0);
    let mut heading = None;
    let c = setup.image.sqrt_flux_power();
    let dt = 1.0 / setup.frame_rate_hz;
    let steps = (setup.duration_s * setup.frame_rate_hz).round() as usize;
    let capture = setup.guidance.standoff_m + 0.5;
    let mut outcome = RunOutcome {
        closest_m: f64::INFINITY,
        ..RunOutcome::default()
    };
    for k in 1..=steps {
        let t = k as f64 * dt;
        let now = crate::truth::stamp_ns(t);
        let velocity = match gate.setpoint(now) {
            Setpoint::Velocity(v) => Some(v),
            Setpoint::Hold | Setpoint::Release => None,
        };
        let want_yaw = match setup.yaw {
            YawMode::Fixed => Some(facing),
            YawMode::TowardEstimate => heading,
        };
        vehicle.step(dt, velocity, want_yaw);
        let (sensor, attitude) = setup
            .mount
            .sensor_pose(&vehicle.position, &vehicle.attitude());
        fusion.pose(&SensorPose {
            version: VERSION,
            reserved: 0,
            seq: k as u64,
            stamp_ns: now,
            position: sensor.into(),
            orientation_wxyz: quaternion_to_wxyz(&attitude),
        });
        let (emitter, emitter_velocity) = emitter_at(t);
        let mut x = State::zeros();
        x.fixed_rows_mut::<3>(POS).copy_from(&emitter);
        x.fixed_rows_mut::<3>(VEL).copy_from(&emitter_velocity);
        x[POW] = c;
        let measured = truth::measure(&x, &sensor, t, &noise, &mut rng);
        let d = emitter - sensor;
        let r = d.norm();
        let optical = attitude.inverse() * measured.bearing;
        let seen = setup
            .camera
            .project(&(attitude.inverse() * d))
            .is_ok_and(|px| setup.camera.contains(px.x, px.y));
        let strength = measured.strength.unwrap_or(0.0);
        let saturated =
            setup.image.background + setup.image.peak_above_background(r, 0.0) >= SATURATION_GRAY;
        let mut flags = 0;
        if seen {
            flags |= mf::DETECTED;
            if !saturated && measured.strength.is_some() {
                flags |= mf::STRENGTH_VALID;
            }
        }
        let measurement = Measurement {
            version: VERSION,
            flags,
            seq: k as u64,
            frame_seq: k as u64,
            stamp_ns: now,
            bearing: optical.into(),
            pixel: [0.0; 2],
            strength,
            // σ of ñ from σ of sqrt(ñ): dn = 2 sqrt(n) d sqrt(n).
            strength_sigma: 2.0 * strength.sqrt() * noise.sqrt_strength_sigma,
            peak: 0.0,
            flux: 0.0,
            background: 0.0,
            saturated_pixels: u32::from(saturated),
            reject_reason: 0,
            frames_missed_before: 0,
            frame_publish_ns: 0,
        };
        let estimate = fusion.measurement(&measurement, now);
        if let Some(h) = heading_to(&estimate, &vehicle.position) {
            heading = Some(h);
        }
        let command = setup.guidance.command(&estimate, Some(sensor.into()));
        gate.offer(&command, now);

        outcome.closest_m = outcome.closest_m.min(r);
        if outcome.captured_s.is_none() && r <= capture {
            outcome.captured_s = Some(t);
            outcome.tracking_at_capture = estimate.status == track_status::TRACKING;
        }
        if k == steps {
            outcome.final_distance_m = r;
            outcome.final_error_m = if estimate.has(emtrack_msgs::estimate_flags::HAS_STATE) {
                (Vec3::from(estimate.position) - emitter).norm()
            } else {
                f64::NAN
            };
        }
    }
    outcome.losses = fusion.counters().losses;
    Ok(outcome)
}

//! The simulated source: a scenario of `emtrack-sim` seen by the configured camera.
//!
//! With `pose = "vehicle"` (the demo and the pursuit) the camera makes no poses: it renders
//! each frame from the vehicle process's pose interpolated to mid-exposure
//! ([`FrameSource::offer_pose`]), whether the vehicle flies a script or the planner's commands,
//! so a commanded manoeuvre changes what it sees.
//!
//! With `pose = "scenario"` (a rig without a vehicle: the bench, camera-only tests) the camera
//! flies the scenario's script itself ([`ScriptedSensor`], the function the vehicle's script
//! uses) and publishes the poses, on a fixed schedule at `pose_rate_hz`; every
//! `pose_rate / frame_rate`-th pose is followed by a frame whose mid-exposure stamp lies half an
//! exposure before it, so the estimator always holds the two poses that bracket a frame. A frame waits for the first pose at or after its stamp, and
//! is dropped (counted, never numbered) when none has come 100 ms later. The emitter then moves
//! on its own path ([`EmitterPath`]) and its beam axis points at the vehicle's first position.
//!
//! Simulation time counts from `EMTRACK_EPOCH_NS` (CLOCK_MONOTONIC, set by `emtrack run` when a
//! run starts) so a restarted camera continues the same trajectory; without it, from the
//! camera's own start.

use anyhow::{Result, bail};
use std::collections::VecDeque;

use emtrack_core::camera::CameraModel;
use emtrack_core::geometry::{
    Pose, PoseHistory, PoseLookupLimits, StampedPose, Vec3, quaternion_from_wxyz,
    quaternion_to_wxyz,
};
use emtrack_msgs::tracks::{LightTruth, SceneTruth};
use emtrack_msgs::{SensorPose, Truth, VERSION, fixed_str};
use emtrack_sim::ScriptedSensor;
use emtrack_sim::camera::{PoseFrom, SimConfig};
use emtrack_sim::image_scene::{ImageSceneRun, SceneDraw, View, pixel};
use emtrack_sim::render::{Renderer, Spot};
use nalgebra::UnitQuaternion;

use crate::{FrameSource, PoseRole, SourceOutput, mono8_header};

/// How long a frame waits for a pose at or after its stamp before it is dropped, ns.
const POSE_WAIT_NS: u64 = 100_000_000;

/// Renders a scenario.
pub struct SimSource {
    config: SimConfig,
    script: ScriptedSensor,
    camera: CameraModel,
    renderer: Renderer,
    poses_per_frame: u64,
    period_ns: u64,
    epoch_ns: Option<u64>,
    next_pose_ns: Option<u64>,
    poses: u64,
    frames: u64,
    skipped_poses: u64,
    faults_injected: u64,
    /// `pose = "vehicle"`: the vehicle's poses, frames waiting for one, and what was refused.
    vehicle: Option<VehiclePoses>,
    /// The emitter's beam axis (toward where the sensor started).
    axis: Option<Vec3>,
    /// `[sim.scene]`: the other lights, and what the last frame drew of them.
    scene: Option<(ImageSceneRun, SceneDraw)>,
}

/// The vehicle's poses as the camera sees them.
struct VehiclePoses {
    history: PoseHistory,
    /// Mid-exposure stamps of frames due but not yet rendered, oldest first.
    waiting: VecDeque<u64>,
    next_frame_ns: Option<u64>,
    frame_period_ns: u64,
    /// Poses refused (NaN, non-unit quaternion, stamp not increasing).
    rejected: u64,
    /// Frames dropped for want of a pose at their stamp.
    without_pose: u64,
}

impl SimSource {
    /// Checks the configuration and pre-generates the image noise.
    pub fn new(config: &SimConfig, camera: CameraModel) -> Result<Self> {
        let script = ScriptedSensor::new(&config.script())?;
        // Bounded rates: a rate of 1e-300 Hz or 1e12 Hz would make periods that overflow the
        // clock arithmetic or a source that never catches up.
        if !((0.01..=100_000.0).contains(&config.frame_rate_hz)
            && (config.frame_rate_hz..=1_000_000.0).contains(&config.pose_rate_hz))
        {
            bail!(
                "sim: need 0.01 ≤ frame_rate_hz ({}) ≤ pose_rate_hz ({}) ≤ 1e6",
                config.frame_rate_hz,
                config.pose_rate_hz
            );
        }
        let ratio = config.pose_rate_hz / config.frame_rate_hz;
        if (ratio - ratio.round()).abs() > 1e-9 {
            bail!(
                "sim: pose_rate_hz must be an integer multiple of frame_rate_hz, got ratio {ratio}"
            );
        }
        let period_ns = (1e9 / config.pose_rate_hz).round() as u64;
        if u64::from(config.exposure_us) * 1000 >= 2 * period_ns {
            bail!("sim: exposure_us must be shorter than two pose periods");
        }
        let epoch_ns = emtrack_bus::run_epoch_ns();
        let vehicle = (config.pose == PoseFrom::Vehicle).then(|| VehiclePoses {
            history: PoseHistory::new(64),
            waiting: VecDeque::new(),
            next_frame_ns: None,
            frame_period_ns: (1e9 / config.frame_rate_hz).round() as u64,
            rejected: 0,
            without_pose: 0,
        });
        let axis = (vehicle.is_none()).then(|| {
            let (s0, _) = script.scenario().sensor(0.0);
            (s0 - script.emitter(0.0).0).normalize()
        });
        let scene = if config.scene.is_empty() {
            None
        } else {
            let run = ImageSceneRun::new(config.scene.clone(), config.seed)?;
            Some((run, SceneDraw::default()))
        };
        Ok(Self {
            scene,
            renderer: Renderer::new(
                config.image,
                camera.width as usize,
                camera.height as usize,
                config.seed,
            ),
            config: config.clone(),
            script,
            camera,
            poses_per_frame: ratio.round() as u64,
            period_ns,
            epoch_ns,
            next_pose_ns: None,
            poses: 0,
            frames: 0,
            skipped_poses: 0,
            faults_injected: 0,
            vehicle,
            axis,
        })
    }

    fn time(&self, stamp_ns: u64) -> f64 {
        let epoch = self.epoch_ns.unwrap_or(0);
        stamp_ns.saturating_sub(epoch) as f64 * 1e-9
    }

    fn emitter(&self, t: f64) -> (Vec3, Vec3) {
        self.script.emitter(t)
    }

    /// Camera position and attitude (optical → world) at simulation time `t`.
    pub fn pose_at(&self, t: f64) -> Result<(Vec3, UnitQuaternion<f64>)> {
        Ok(self.script.pose_at(t)?)
    }

    fn emit_pose(&mut self, stamp_ns: u64, out: &mut dyn SourceOutput) -> Result<()> {
        let (position, attitude) = self.pose_at(self.time(stamp_ns))?;
        self.poses += 1;
        out.pose(SensorPose::new(
            stamp_ns,
            position.into(),
            quaternion_to_wxyz(&attitude),
        ))
    }

    fn emit_frame(&mut self, stamp_ns: u64, pose: Pose, out: &mut dyn SourceOutput) -> Result<()> {
        let t = self.time(stamp_ns);
        let (sensor, attitude) = (pose.position, pose.attitude);
        let (emitter, velocity) = self.emitter(t);
        let axis = *self
            .axis
            .get_or_insert_with(|| (sensor - emitter).try_normalize(1e-9).unwrap_or(Vec3::z()));
        let d = emitter - sensor;
        let range = d.norm();
        let spot = pixel(&self.camera, &attitude.inverse(), &d).map(|(u, v)| Spot {
            u,
            v,
            // The emitter's axis is taken to face the sensor's start: off-axis angle is the
            // angle between the line of sight and the initial one.
            amplitude: self
                .config
                .image
                .peak_above_background(range, off_axis(&d, &axis)),
        });
        let mut header = mono8_header(
            self.camera.width,
            self.camera.height,
            stamp_ns,
            self.config.exposure_us,
        );
        self.frames += 1;
        let every = self.config.faults.bad_frame_every;
        if every > 0 && self.frames.is_multiple_of(every) {
            self.faults_injected += 1;
            match (self.frames / every) % 3 {
                0 => header.width += 1,
                1 => header.stride = header.width - 1,
                _ => header.pixel_format = 99,
            }
        }
        let truth = Truth {
            version: VERSION,
            reserved: 0,
            frame_seq: 0,
            stamp_ns,
            emitter_position: emitter.into(),
            emitter_velocity: velocity.into(),
            sqrt_power: self.config.image.sqrt_flux_power(),
            sensor_position: sensor.into(),
        };
        let renderer = &mut self.renderer;
        let Some((run, draw)) = self.scene.as_mut() else {
            return out.frame(
                header,
                &mut |pixels| renderer.render(pixels, spot),
                Some(truth),
            );
        };
        let view = View {
            t,
            sensor,
            attitude,
            camera: &self.camera,
            image: &self.config.image,
        };
        run.frame(&view, spot, draw);
        out.scene_truth(scene_truth(&self.config, &truth, spot.is_some(), draw))?;
        let draw = &*draw;
        out.frame(
            header,
            &mut |pixels| renderer.render_scene(pixels, &draw.spots, &draw.glares),
            Some(truth),
        )
    }

    /// `pose = "vehicle"`: queues the frames due by `now_ns`, then renders every waiting
    /// frame a pose at or after its stamp has arrived for.
    fn advance_on_vehicle_poses(&mut self, now_ns: u64, out: &mut dyn SourceOutput) -> Result<()> {
        let exposure_half_ns = u64::from(self.config.exposure_us) * 500;
        let Some(v) = self.vehicle.as_mut() else {
            return Ok(());
        };
        let (mut next, skipped) =
            skip_stall(v.next_frame_ns.unwrap_or(now_ns), now_ns, v.frame_period_ns);
        v.without_pose += skipped;
        while next <= now_ns {
            v.waiting.push_back(next.saturating_sub(exposure_half_ns));
            next += v.frame_period_ns;
        }
        v.next_frame_ns = Some(next);
        // The estimator's limits: a frame stamped before the camera's first pose (it subscribed
        // after the vehicle started) is rendered from that pose, ≤ 10 ms away, like the
        // estimator would look it up.
        let limits = PoseLookupLimits::default();
        loop {
            let Some(v) = self.vehicle.as_mut() else {
                return Ok(());
            };
            let Some(&stamp) = v.waiting.front() else {
                return Ok(());
            };
            let covered = v.history.latest().is_some_and(|l| l.stamp_ns >= stamp);
            if !covered {
                if now_ns.saturating_sub(stamp) > POSE_WAIT_NS {
                    v.waiting.pop_front();
                    v.without_pose += 1;
                    continue;
                }
                return Ok(());
            }
            v.waiting.pop_front();
            match v.history.at(stamp, &limits) {
                Ok(pose) => self.emit_frame(stamp, pose, out)?,
                Err(_) => v.without_pose += 1,
            }
        }
    }
}

/// The truth of every light `draw` holds, the scenario's emitter (`truth`, in the image when
/// `emitter_in_view`) first.
fn scene_truth(
    config: &SimConfig,
    truth: &Truth,
    emitter_in_view: bool,
    draw: &SceneDraw,
) -> SceneTruth {
    let mut t = SceneTruth {
        version: VERSION,
        stamp_ns: truth.stamp_ns,
        sensor_position: truth.sensor_position,
        glints: draw.glints,
        sun: u32::from(draw.sun),
        ..bytemuck::Zeroable::zeroed()
    };
    let c = truth.sqrt_power;
    let emitter = LightTruth {
        position: truth.emitter_position,
        velocity: truth.emitter_velocity,
        sqrt_power: c,
        in_view: u32::from(emitter_in_view),
        drawn: u32::from(draw.emitter_drawn),
        pursued: 1,
        reserved: 0,
        name: fixed_str("emitter"),
    };
    let others = config
        .scene
        .lights
        .iter()
        .zip(&draw.lights)
        .map(|(l, d)| LightTruth {
            position: d.position.into(),
            velocity: d.velocity.into(),
            sqrt_power: c * l.sqrt_power,
            in_view: u32::from(d.in_view),
            drawn: u32::from(d.drawn),
            pursued: 0,
            reserved: 0,
            name: fixed_str(&l.name),
        });
    for (slot, light) in t
        .lights
        .iter_mut()
        .zip(std::iter::once(emitter).chain(others))
    {
        *slot = light;
        t.count += 1;
    }
    t
}

/// A schedule `next` that fell more than 200 ms behind `now_ns` (the process was stopped, the
/// machine starved) skips the periods it missed rather than replaying them in a burst: the new
/// `next`, and how many periods were skipped.
fn skip_stall(next: u64, now_ns: u64, period_ns: u64) -> (u64, u64) {
    if now_ns.saturating_sub(next) > 200_000_000 {
        let skipped = (now_ns - next) / period_ns;
        (next + skipped * period_ns, skipped)
    } else {
        (next, 0)
    }
}

/// The angle between the emitter's beam axis and the direction from it to the sensor
/// (`d` points from the sensor to the emitter).
fn off_axis(d: &Vec3, axis: &Vec3) -> f64 {
    (-d.normalize()).dot(axis).clamp(-1.0, 1.0).acos()
}

impl FrameSource for SimSource {
    fn size(&self) -> (u32, u32) {
        (self.camera.width, self.camera.height)
    }

    fn advance(&mut self, now_ns: u64, out: &mut dyn SourceOutput) -> Result<()> {
        if self.epoch_ns.is_none() {
            self.epoch_ns = Some(now_ns);
        }
        if self.vehicle.is_some() {
            return self.advance_on_vehicle_poses(now_ns, out);
        }
        let (mut next, skipped) =
            skip_stall(self.next_pose_ns.unwrap_or(now_ns), now_ns, self.period_ns);
        self.skipped_poses += skipped;
        while next <= now_ns {
            self.emit_pose(next, out)?;
            if self.poses.is_multiple_of(self.poses_per_frame) {
                let mid_exposure = next.saturating_sub(u64::from(self.config.exposure_us) * 500);
                let (position, attitude) = self.pose_at(self.time(mid_exposure))?;
                self.emit_frame(mid_exposure, Pose { position, attitude }, out)?;
            }
            next += self.period_ns;
        }
        self.next_pose_ns = Some(next);
        Ok(())
    }

    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.clear();
        out.extend([
            ("skipped_poses", self.skipped_poses),
            ("faults_injected", self.faults_injected),
        ]);
        if let Some(v) = &self.vehicle {
            out.push(("vehicle_poses_rejected", v.rejected));
            out.push(("frames_without_pose", v.without_pose));
        }
    }

    fn has_scene(&self) -> bool {
        self.scene.is_some()
    }

    fn poses(&self) -> PoseRole {
        if self.vehicle.is_some() {
            PoseRole::Reads
        } else {
            PoseRole::Publishes
        }
    }

    fn offer_pose(&mut self, pose: &SensorPose) {
        let Some(v) = self.vehicle.as_mut() else {
            return;
        };
        let stamped = quaternion_from_wxyz(pose.orientation_wxyz).and_then(|attitude| {
            v.history.push(StampedPose {
                stamp_ns: pose.stamp_ns,
                pose: Pose {
                    position: Vec3::from(pose.position),
                    attitude,
                },
            })
        });
        if stamped.is_err() {
            v.rejected += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_core::geometry::look_at;
    use emtrack_msgs::FrameHeader;
    use emtrack_sim::camera::Faults;

    #[derive(Default)]
    struct Recorded {
        poses: Vec<SensorPose>,
        frames: Vec<(FrameHeader, Option<Truth>, u8)>,
    }

    impl SourceOutput for Recorded {
        fn pose(&mut self, pose: SensorPose) -> Result<()> {
            self.poses.push(pose);
            Ok(())
        }
        fn frame(
            &mut self,
            header: FrameHeader,
            draw: &mut dyn FnMut(&mut [u8]),
            truth: Option<Truth>,
        ) -> Result<()> {
            let mut px = vec![0u8; header.width as usize * header.height as usize];
            draw(&mut px);
            self.frames
                .push((header, truth, px.iter().copied().max().unwrap_or(0)));
            Ok(())
        }
    }

    fn source(config: &SimConfig) -> SimSource {
        let camera =
            CameraModel::pinhole_from_fov("sim", 640, 480, 90f64.to_radians()).expect("valid");
        SimSource::new(config, camera).expect("valid")
    }

    #[test]
    fn every_frame_is_bracketed_by_poses_already_sent() {
        let mut s = source(&SimConfig::default());
        let mut out = Recorded::default();
        let start = 1_000_000_000;
        for k in 0..=50 {
            s.advance(start + k * 20_000_000, &mut out).expect("ok");
        }
        assert_eq!(out.poses.len(), 201, "200 Hz for 1 s, both ends");
        assert_eq!(out.frames.len(), 50);
        for (h, truth, max) in &out.frames {
            let before = out
                .poses
                .iter()
                .filter(|p| p.stamp_ns <= h.stamp_ns)
                .count();
            let after = out
                .poses
                .iter()
                .any(|p| p.stamp_ns > h.stamp_ns && p.stamp_ns - h.stamp_ns <= 5_000_000);
            assert!(before > 0 && after, "frame at {} is bracketed", h.stamp_ns);
            assert_eq!(truth.map(|t| t.stamp_ns), Some(h.stamp_ns));
            assert!(*max > 60, "the emitter is in view");
        }
    }

    #[test]
    fn faults_are_injected_on_schedule() {
        let config = SimConfig {
            faults: Faults { bad_frame_every: 5 },
            ..SimConfig::default()
        };
        let mut s = source(&config);
        let mut out = Recorded::default();
        for k in 0..=50 {
            s.advance(k * 20_000_000, &mut out).expect("ok");
        }
        let bad_frames = out
            .frames
            .iter()
            .filter(|(h, _, _)| h.width != 640 || h.stride != 640 || h.pixel_format != 1)
            .count();
        assert_eq!(bad_frames, 10);
        assert_eq!(counter(&s, "faults_injected"), 10);
    }

    #[test]
    fn a_stall_is_skipped_not_replayed() {
        let mut s = source(&SimConfig::default());
        let mut out = Recorded::default();
        s.advance(0, &mut out).expect("ok");
        s.advance(2_000_000_000, &mut out).expect("ok");
        assert!(
            out.poses.len() < 5,
            "{} poses after a 2 s stall",
            out.poses.len()
        );
        assert!(
            crate::listed_counters(&s)
                .iter()
                .any(|(n, v)| *n == "skipped_poses" && *v >= 390)
        );
    }

    fn vehicle_pose(stamp_ns: u64, y: f64) -> SensorPose {
        let eye = Vec3::new(0.0, y, 0.0);
        let aim = look_at(&eye, &Vec3::new(0.0, 10.0, 0.0), &Vec3::z()).expect("an aim");
        SensorPose {
            version: VERSION,
            reserved: 0,
            seq: 0,
            stamp_ns,
            position: eye.into(),
            orientation_wxyz: quaternion_to_wxyz(&aim),
        }
    }

    fn counter(s: &SimSource, name: &str) -> u64 {
        crate::listed_counters(s)
            .iter()
            .find(|(n, _)| *n == name)
            .map_or(u64::MAX, |(_, v)| *v)
    }

    #[test]
    fn with_the_vehicles_pose_a_frame_waits_for_it_and_is_dropped_without_it() {
        let config = SimConfig {
            pose: PoseFrom::Vehicle,
            ..SimConfig::default()
        };
        let mut s = source(&config);
        assert_eq!(s.poses(), PoseRole::Reads);
        let mut out = Recorded::default();
        // Due at 1 s (stamped 2.5 ms before), no pose yet: it waits.
        s.advance(1_000_000_000, &mut out).expect("ok");
        assert!(out.frames.is_empty());
        // Poses bracketing its stamp: rendered from their interpolation.
        s.offer_pose(&vehicle_pose(995_000_000, 5.0));
        s.offer_pose(&vehicle_pose(1_000_000_000, 6.0));
        s.advance(1_000_000_000, &mut out).expect("ok");
        assert_eq!(out.frames.len(), 1);
        let (header, truth, max) = out.frames[0];
        assert_eq!(header.stamp_ns, 997_500_000);
        let sensor = truth.expect("truth").sensor_position;
        assert!((sensor[1] - 5.5).abs() < 1e-9, "mid-exposure: {sensor:?}");
        assert!(max > 60, "the emitter is in view");
        // The source makes no poses of its own.
        assert!(out.poses.is_empty());
        // No pose for the next frames: after 100 ms they are dropped and counted, never sent.
        for now in [1_100_000_000, 1_200_000_000, 1_300_000_000] {
            s.advance(now, &mut out).expect("ok");
        }
        assert_eq!(out.frames.len(), 1);
        // Due at 1.02 … 1.20 s, each dropped 100 ms after its stamp.
        assert_eq!(
            counter(&s, "frames_without_pose"),
            10,
            "{:?}",
            crate::listed_counters(&s)
        );
        // A pose going back in time, or with NaN, is refused and counted.
        s.offer_pose(&vehicle_pose(999_000_000, 6.0));
        let mut nan = vehicle_pose(1_400_000_000, 6.0);
        nan.position[0] = f64::NAN;
        s.offer_pose(&nan);
        assert_eq!(counter(&s, "vehicle_poses_rejected"), 2);
    }

    #[test]
    fn bad_rates_are_refused() {
        for (frame, pose) in [(50.0, 30.0), (0.0, 200.0), (60.0, 200.0)] {
            let config = SimConfig {
                frame_rate_hz: frame,
                pose_rate_hz: pose,
                ..SimConfig::default()
            };
            let camera = CameraModel::pinhole_from_fov("sim", 64, 48, 1.0).expect("valid");
            assert!(SimSource::new(&config, camera).is_err(), "{frame} / {pose}");
        }
    }
}

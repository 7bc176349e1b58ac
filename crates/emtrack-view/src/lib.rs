//! `emtrack view`: the live track of one or more vehicles, on a ground station, in the Foxglove
//! app. It subscribes to what each vehicle's gateway publishes on Zenoh (the bincode estimates,
//! the decimated sensor pose, the detector's image patches) and serves it over Foxglove's
//! WebSocket protocol (the `foxglove` crate's server, subprotocol `foxglove.sdk.v1`; it refuses
//! the older name `foxglove.websocket.v1` with HTTP 400), so Foxglove connects to
//! `ws://127.0.0.1:8765` and shows:
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/<vehicle>/<target>/scene` | `foxglove.SceneUpdate` | the estimate, its 3σ ellipsoid, its velocity |
//! | `/<vehicle>/<target>/track` | JSON `emtrack.Track` | per estimate: ±3σ per axis, the error against the truth of a simulated run, NIS and its χ² bounds, observability, range: for the Plot panel |
//! | `/tf` | `foxglove.FrameTransform` | `map` → `<sensor>_optical_frame` |
//! | `/<vehicle>/<sensor>/pose` | `foxglove.PoseInFrame` | the sensor pose |
//! | `/<vehicle>/<sensor>/patch` | `foxglove.RawImage` | the crop around the flare or the thumbnail |
//!
//! The error needs the truth, which only a simulated run has: its gateway forwards it, one per
//! frame, before the estimate of that frame; the view pairs them by stamp and shows the truth
//! in the scene. A real flight has no truth, and the track then carries the ±3σ band alone.
//!
//! The view serves Foxglove as soon as it starts and waits for the vehicle (a ground station is
//! often started first, and a vehicle reboots): once connected, it rides through a restart of
//! the vehicle's gateway, Zenoh reconnecting and declaring its subscribers again.
//!
//! A sample that does not decode (another layout version, a hostile peer) is counted and
//! dropped, never logged to Foxglove. Stamps are the vehicle's CLOCK_MONOTONIC, as in the
//! recordings, so a live view and a recording of the same flight line up.

#![forbid(unsafe_code)]

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use emtrack_core::stats::chi2_quantile;
use emtrack_foxglove::{self as view, FrameIds};
use emtrack_msgs::remote::{RemoteEstimate, RemotePatch, RemotePose, RemoteTruth, from_bincode};
use emtrack_msgs::{Estimate, SensorPose, Truth, VERSION};
use foxglove::messages::{FrameTransform, PoseInFrame, RawImage, SceneUpdate};
use foxglove::{Channel, Context as FoxgloveContext, Encode, RawChannel, Schema};
use serde::Serialize;

/// Where `emtrack view` serves Foxglove by default (Foxglove's own default).
pub const DEFAULT_PORT: u16 = 8765;

/// What `emtrack view` does.
#[derive(Debug)]
pub struct ViewSettings {
    /// The Zenoh session to the vehicles (client of a vehicle's or a router's endpoint).
    pub zenoh: zenoh::Config,
    /// The vehicle to show (`*`: every vehicle on the link).
    pub vehicle: String,
    /// Address the WebSocket server binds (127.0.0.1: this computer only).
    pub host: String,
    /// Its port (0: any free port, printed).
    pub port: u16,
    /// Stop after this many seconds (none: until SIGINT/SIGTERM).
    pub seconds: Option<f64>,
    /// How long to wait for the vehicle at the start (none: until it comes).
    pub wait: Option<Duration>,
}

/// What the view counted, by what it received.
#[derive(Debug, Default, Clone, PartialEq, Eq, Serialize)]
pub struct ViewCounts {
    /// Estimates received and logged (scene and track).
    pub estimates: u64,
    /// Sensor poses received and logged (transform and pose).
    pub poses: u64,
    /// Image patches received and logged.
    pub patches: u64,
    /// Truths received (simulated runs only).
    pub truths: u64,
    /// Estimates paired with the truth of their stamp.
    pub scored: u64,
    /// Samples that did not decode or did not hold together, dropped.
    pub malformed: u64,
    /// Topics advertised to Foxglove clients.
    pub topics: usize,
    /// Most Foxglove clients connected at once (sampled each second).
    pub clients_max: usize,
    /// The port served.
    pub port: u16,
}

/// One estimate's figures for Foxglove's Plot panel (`/<vehicle>/<target>/track.nis`, ...).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackPoint {
    /// Stamp of the estimate, ns (vehicle CLOCK_MONOTONIC).
    pub stamp_ns: u64,
    /// Estimate counter.
    pub seq: u64,
    /// Track status word (`tracking`, `coasting`, ...).
    pub status: String,
    /// Whether the estimate holds a state (the figures below are 0 without one).
    pub has_state: bool,
    /// Position, world ENU, m.
    pub position: [f64; 3],
    /// Three standard deviations of the position along each world axis, m: the band the
    /// error should stay within.
    pub three_sigma_m: [f64; 3],
    /// NIS of the update (0 without one).
    pub nis: f64,
    /// Its degrees of freedom (3 full, 2 bearing-only, 0 none).
    pub nis_dof: u32,
    /// The two-sided 95 % χ² bounds of that many degrees of freedom (0 without an update).
    pub nis_low: f64,
    /// See `nis_low`.
    pub nis_high: f64,
    /// The live observability figure.
    pub observability: f64,
    /// Whether it is above its threshold.
    pub observable: bool,
    /// Distance from the vehicle's latest sensor pose to the estimate, m (none before a pose).
    pub range_m: Option<f64>,
    /// Estimate minus truth along each world axis, m (simulated runs only).
    pub error_m: Option<[f64; 3]>,
    /// Its length, m.
    pub error_norm_m: Option<f64>,
}

/// The JSON schema of [`TrackPoint`], so Foxglove offers its fields in the Plot panel.
pub const TRACK_SCHEMA: &str = r#"{"type":"object","title":"emtrack.Track","properties":{
"stamp_ns":{"type":"integer"},"seq":{"type":"integer"},"status":{"type":"string"},
"has_state":{"type":"boolean"},"position":{"type":"array","items":{"type":"number"}},
"three_sigma_m":{"type":"array","items":{"type":"number"}},"nis":{"type":"number"},
"nis_dof":{"type":"integer"},"nis_low":{"type":"number"},"nis_high":{"type":"number"},
"observability":{"type":"number"},"observable":{"type":"boolean"},
"range_m":{"type":["number","null"]},
"error_m":{"type":["array","null"],"items":{"type":"number"}},
"error_norm_m":{"type":["number","null"]}}}"#;

impl TrackPoint {
    /// The figures of `e`, with the range from `sensor` and the error against `truth` when
    /// known.
    pub fn of(e: &RemoteEstimate, sensor: Option<[f64; 3]>, truth: Option<&RemoteTruth>) -> Self {
        let error_m = truth
            .filter(|_| e.has_state)
            .map(|t| std::array::from_fn(|i| e.position[i] - t.emitter_position[i]));
        let (nis_low, nis_high) = if e.nis_dof > 0 {
            let dof = f64::from(e.nis_dof);
            (chi2_quantile(0.025, dof), chi2_quantile(0.975, dof))
        } else {
            (0.0, 0.0)
        };
        let sigma = |i: usize| 3.0 * e.covariance[i][i].max(0.0).sqrt();
        let status = serde_json::to_value(e.status)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        Self {
            stamp_ns: e.stamp_ns,
            seq: e.seq,
            status,
            has_state: e.has_state,
            position: e.position,
            three_sigma_m: [sigma(0), sigma(1), sigma(2)],
            nis: e.nis,
            nis_dof: e.nis_dof,
            nis_low,
            nis_high,
            observability: e.observability,
            observable: e.observable,
            range_m: sensor.filter(|_| e.has_state).map(|s| {
                (0..3)
                    .map(|i| (e.position[i] - s[i]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            }),
            error_m,
            error_norm_m: error_m.map(|d: [f64; 3]| d.iter().map(|x| x * x).sum::<f64>().sqrt()),
        }
    }
}

/// What a Zenoh key names: `emtrack/<vehicle>/<name>/<kind>[/bincode]`.
pub fn key_parts(key: &str) -> Option<(&str, &str)> {
    let mut parts = key.split('/');
    (parts.next()? == "emtrack").then_some(())?;
    let vehicle = parts.next().filter(|v| !v.is_empty())?;
    let name = parts.next().filter(|n| !n.is_empty())?;
    Some((vehicle, name))
}

/// The patch as a `foxglove.RawImage` in the sensor's optical frame; `None` when its data
/// does not hold `height` rows of its encoding.
pub fn patch_image(p: &RemotePatch, sensor: &str) -> Option<RawImage> {
    if !p.is_consistent() {
        return None;
    }
    Some(RawImage {
        timestamp: Some(view::timestamp(p.stamp_ns)),
        frame_id: FrameIds::for_sensor(sensor).optical,
        width: p.width,
        height: p.height,
        encoding: p.encoding.clone(),
        step: p.step()?,
        data: foxglove::bytes::Bytes::copy_from_slice(&p.data),
    })
}

/// The Foxglove channels, made the first time their topic has something to show.
struct Channels {
    ctx: Arc<FoxgloveContext>,
    scenes: HashMap<String, Channel<SceneUpdate>>,
    tracks: HashMap<String, Arc<RawChannel>>,
    poses: HashMap<String, Channel<PoseInFrame>>,
    images: HashMap<String, Channel<RawImage>>,
    tf: Channel<FrameTransform>,
    /// Each vehicle's latest sensor position (for the range).
    sensors: HashMap<String, [f64; 3]>,
    /// Each vehicle's latest truths, oldest first (for the error).
    truths: HashMap<String, VecDeque<RemoteTruth>>,
}

/// Truths kept per vehicle to pair with estimates: 5 s at 50 Hz, far more than an estimate
/// lags its frame.
const TRUTHS_KEPT: usize = 256;

fn typed<'a, T: Encode>(
    map: &'a mut HashMap<String, Channel<T>>,
    ctx: &Arc<FoxgloveContext>,
    topic: String,
) -> &'a Channel<T> {
    map.entry(topic.clone())
        .or_insert_with(|| ctx.channel_builder(topic).build::<T>())
}

impl Channels {
    fn new(ctx: Arc<FoxgloveContext>) -> Self {
        Self {
            tf: ctx.channel_builder("/tf").build::<FrameTransform>(),
            ctx,
            scenes: HashMap::new(),
            tracks: HashMap::new(),
            poses: HashMap::new(),
            images: HashMap::new(),
            sensors: HashMap::new(),
            truths: HashMap::new(),
        }
    }

    fn topics(&self) -> usize {
        1 + self.scenes.len() + self.tracks.len() + self.poses.len() + self.images.len()
    }

    /// Logs `e`; returns whether it was paired with a truth.
    fn estimate(&mut self, vehicle: &str, target: &str, e: &RemoteEstimate) -> Result<bool> {
        let local = Estimate::from(e);
        let ids = FrameIds::for_sensor("");
        let truth = self
            .truths
            .get(vehicle)
            .and_then(|ts| ts.iter().rev().find(|t| t.stamp_ns == e.stamp_ns))
            .cloned();
        let scene_truth = truth.as_ref().map(|t| Truth {
            version: VERSION,
            reserved: 0,
            frame_seq: t.frame_seq,
            stamp_ns: t.stamp_ns,
            emitter_position: t.emitter_position,
            emitter_velocity: t.emitter_velocity,
            sqrt_power: 0.0,
            sensor_position: t.sensor_position,
        });
        typed(
            &mut self.scenes,
            &self.ctx,
            format!("/{vehicle}/{target}/scene"),
        )
        .log_with_time(&view::scene(&local, scene_truth.as_ref(), &ids), e.stamp_ns);
        let topic = format!("/{vehicle}/{target}/track");
        let track = match self.tracks.get(&topic) {
            Some(c) => c.clone(),
            None => {
                let c = self
                    .ctx
                    .channel_builder(topic.clone())
                    .message_encoding("json")
                    .schema(Schema::new(
                        "emtrack.Track",
                        "jsonschema",
                        TRACK_SCHEMA.as_bytes().to_vec(),
                    ))
                    .build_raw()
                    .with_context(|| format!("channel {topic}"))?;
                self.tracks.insert(topic, c.clone());
                c
            }
        };
        let point = TrackPoint::of(e, self.sensors.get(vehicle).copied(), truth.as_ref());
        track.log_with_meta(
            &serde_json::to_vec(&point)?,
            foxglove::PartialMetadata::with_log_time(e.stamp_ns),
        );
        Ok(point.error_m.is_some())
    }

    fn truth(&mut self, vehicle: &str, t: RemoteTruth) {
        let kept = self.truths.entry(vehicle.to_owned()).or_default();
        if kept.len() == TRUTHS_KEPT {
            kept.pop_front();
        }
        kept.push_back(t);
    }

    fn pose(&mut self, vehicle: &str, sensor: &str, p: &RemotePose) {
        let local = SensorPose::new(p.stamp_ns, p.position, p.orientation_wxyz);
        let ids = FrameIds::for_sensor(sensor);
        self.tf
            .log_with_time(&view::transform(&local, &ids), p.stamp_ns);
        typed(
            &mut self.poses,
            &self.ctx,
            format!("/{vehicle}/{sensor}/pose"),
        )
        .log_with_time(&view::pose_in_frame(&local, &ids), p.stamp_ns);
        self.sensors.insert(vehicle.to_owned(), p.position);
    }

    fn patch(&mut self, vehicle: &str, sensor: &str, image: &RawImage, stamp_ns: u64) {
        typed(
            &mut self.images,
            &self.ctx,
            format!("/{vehicle}/{sensor}/patch"),
        )
        .log_with_time(image, stamp_ns);
    }
}

/// Which stream a sample came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Estimate,
    Pose,
    Patch,
    Truth,
}

/// Serves the view until `settings.seconds` pass or SIGINT/SIGTERM; `serving(port)` is called
/// once the WebSocket server listens, before the vehicle is reached.
pub async fn serve(settings: ViewSettings, serving: impl FnOnce(u16)) -> Result<ViewCounts> {
    let ctx = FoxgloveContext::new();
    let server = foxglove::WebSocketServer::new()
        .name("emtrack view")
        .context(&ctx)
        .bind(settings.host.clone(), settings.port)
        .start()
        .await
        .map_err(|e| {
            anyhow::anyhow!(
                "serving Foxglove on {}:{}: {e}",
                settings.host,
                settings.port
            )
        })?;
    let mut counts = ViewCounts {
        port: server.port(),
        ..ViewCounts::default()
    };
    serving(counts.port);
    let until = async {
        match settings.seconds {
            Some(s) => tokio::time::sleep(Duration::from_secs_f64(s)).await,
            None => std::future::pending::<()>().await,
        }
    };
    tokio::pin!(until);
    let stop = emtrack_remote::stop_signal();
    tokio::pin!(stop);
    let what = format!("vehicle `{}`", settings.vehicle);
    let session = tokio::select! {
        s = emtrack_remote::open_waiting(settings.zenoh, &what, settings.wait) => s?,
        _ = &mut until => {
            server.stop().wait().await;
            return Ok(counts);
        }
        _ = &mut stop => {
            server.stop().wait().await;
            return Ok(counts);
        }
    };
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(Stream, zenoh::sample::Sample)>();
    let v = &settings.vehicle;
    let mut subscribers = Vec::new();
    for (stream, key) in [
        (Stream::Estimate, format!("emtrack/{v}/*/estimate/bincode")),
        (Stream::Pose, format!("emtrack/{v}/*/pose/bincode")),
        (Stream::Patch, format!("emtrack/{v}/*/patch")),
        (Stream::Truth, format!("emtrack/{v}/*/truth/bincode")),
    ] {
        let tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let _ = tx.send((stream, sample));
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?,
        );
    }
    drop(tx);
    let mut channels = Channels::new(ctx);
    let mut malformed = emtrack_msgs::Failures::default();
    let mut clients = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            sample = rx.recv() => {
                let Some((stream, sample)) = sample else { break };
                let key = sample.key_expr().as_str();
                let bytes = sample.payload().to_bytes();
                let shown = show(&mut channels, &mut counts, stream, key, &bytes);
                // `format_args!`: the message is formatted only when it is logged (the first
                // malformed sample), not for every sample shown.
                malformed.check(format_args!("sample on {key} dropped"), shown);
            }
            _ = clients.tick() => {
                counts.clients_max = counts.clients_max.max(server.client_count());
            }
            _ = &mut until => break,
            _ = &mut stop => break,
        }
    }
    counts.malformed = malformed.count;
    counts.topics = channels.topics();
    counts.clients_max = counts.clients_max.max(server.client_count());
    drop(subscribers);
    server.stop().wait().await;
    Ok(counts)
}

/// Decodes one sample and logs it to its channels.
fn show(
    channels: &mut Channels,
    counts: &mut ViewCounts,
    stream: Stream,
    key: &str,
    bytes: &[u8],
) -> Result<(), String> {
    let (vehicle, name) = key_parts(key).ok_or_else(|| format!("unexpected key {key}"))?;
    match stream {
        Stream::Estimate => {
            let e: RemoteEstimate = from_bincode(bytes)?;
            let scored = channels
                .estimate(vehicle, name, &e)
                .map_err(|e| format!("{e:#}"))?;
            counts.estimates += 1;
            counts.scored += u64::from(scored);
        }
        Stream::Pose => {
            let p: RemotePose = from_bincode(bytes)?;
            channels.pose(vehicle, name, &p);
            counts.poses += 1;
        }
        Stream::Patch => {
            let p: RemotePatch = from_bincode(bytes)?;
            let image = patch_image(&p, name).ok_or_else(|| {
                format!(
                    "a {} patch whose data is {} bytes",
                    p.encoding,
                    p.data.len()
                )
            })?;
            channels.patch(vehicle, name, &image, p.stamp_ns);
            counts.patches += 1;
        }
        Stream::Truth => {
            let t: RemoteTruth = from_bincode(bytes)?;
            channels.truth(vehicle, t);
            counts.truths += 1;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::remote::{TrackState, Update};

    fn estimate() -> RemoteEstimate {
        let mut covariance = [[0.0; 7]; 7];
        for (i, row) in covariance.iter_mut().enumerate() {
            row[i] = (i + 1) as f64;
        }
        RemoteEstimate {
            version: 1,
            seq: 7,
            stamp_ns: 1_000,
            publish_ns: 1_100,
            measurement_seq: 7,
            status: TrackState::Tracking,
            has_state: true,
            observable: true,
            position: [3.0, 4.0, 0.0],
            velocity: [0.0; 3],
            sqrt_power: 10.0,
            power: 100.0,
            covariance,
            nis: 1.5,
            nis_dof: 3,
            observability: 12.0,
            update: Update::Full,
            filter: 1,
        }
    }

    #[test]
    fn a_track_point_has_the_sigma_bands_the_chi2_bounds_and_the_range() {
        let truth = RemoteTruth {
            frame_seq: 7,
            stamp_ns: 1_000,
            emitter_position: [3.0, 4.5, -2.0],
            emitter_velocity: [0.0; 3],
            sensor_position: [0.0; 3],
        };
        let p = TrackPoint::of(&estimate(), Some([0.0, 0.0, 0.0]), Some(&truth));
        assert_eq!(p.error_m, Some([0.0, -0.5, 2.0]));
        assert_eq!(p.error_norm_m, Some(4.25f64.sqrt()));
        assert_eq!(p.three_sigma_m, [3.0, 3.0 * 2f64.sqrt(), 3.0 * 3f64.sqrt()]);
        // χ²(3) 2.5 % and 97.5 % quantiles.
        assert!((p.nis_low - 0.2158).abs() < 1e-3, "{}", p.nis_low);
        assert!((p.nis_high - 9.3484).abs() < 1e-3, "{}", p.nis_high);
        assert_eq!(p.range_m, Some(5.0));
        assert_eq!(p.status, "tracking");
        let mut none = estimate();
        (none.nis_dof, none.has_state) = (0, false);
        let p = TrackPoint::of(&none, Some([0.0; 3]), Some(&truth));
        assert_eq!((p.nis_low, p.nis_high, p.range_m), (0.0, 0.0, None));
        assert_eq!(p.error_m, None);
        // The schema names every field the point serialises.
        let schema: serde_json::Value = serde_json::from_str(TRACK_SCHEMA).expect("schema");
        let fields = serde_json::to_value(&p).expect("point");
        for name in fields.as_object().expect("object").keys() {
            assert!(
                schema["properties"].get(name).is_some(),
                "{name} not in the schema"
            );
        }
    }

    #[test]
    fn keys_name_vehicle_and_stream_owner_and_nothing_else_passes() {
        assert_eq!(
            key_parts("emtrack/demo/target0/estimate/bincode"),
            Some(("demo", "target0"))
        );
        assert_eq!(key_parts("emtrack/demo/cam0/patch"), Some(("demo", "cam0")));
        assert_eq!(key_parts("other/demo/cam0/patch"), None);
        assert_eq!(key_parts("emtrack//cam0"), None);
        assert_eq!(key_parts("emtrack/demo"), None);
    }

    #[test]
    fn a_patch_whose_data_does_not_fill_its_rows_is_refused() {
        let mut p = RemotePatch {
            version: 1,
            kind: "crop".into(),
            frame_seq: 1,
            stamp_ns: 5,
            encoding: "mono16".into(),
            width: 4,
            height: 2,
            origin: [0, 0],
            scale: 1,
            data: vec![1; 16],
        };
        let image = patch_image(&p, "cam0").expect("consistent");
        assert_eq!((image.step, image.encoding.as_str()), (8, "mono16"));
        assert_eq!(image.frame_id, "cam0_optical_frame");
        p.data.pop();
        assert!(patch_image(&p, "cam0").is_none());
        p.encoding = "rgb8".into();
        p.data = vec![0; 24];
        assert!(patch_image(&p, "cam0").is_none());
        (p.encoding, p.width, p.data) = ("mono16".into(), u32::MAX, Vec::new());
        assert!(patch_image(&p, "cam0").is_none());
    }
}

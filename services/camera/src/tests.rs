//! The camera's checks of a live source's configuration, and the live source itself driven by
//! a scripted capture.

use std::sync::atomic::AtomicBool;

use emtrack_capture::Capture;
use emtrack_msgs::pixel_format;

fn v4l2_camera(device: &str) -> crate::CameraConfig {
    toml::from_str(&format!(
        "camera_info = \"camera.yaml\"\nsource = \"v4l2\"\n[v4l2]\ndevice = \"{device}\"\n\
         format = \"y10\"\nframe_rate_hz = 50\nexposure_us = 2000\n"
    ))
    .expect("a valid camera config")
}

fn config_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
}

#[test]
fn a_v4l2_config_is_checked_without_opening_the_device() {
    let err = <crate::Camera as emtrack_bus::service::Service>::check(
        &v4l2_camera("/dev/emtrack-no-such-video"),
        &config_dir(),
    )
    .expect_err("no such device");
    assert!(
        err.to_string().contains("/dev/emtrack-no-such-video"),
        "{err}"
    );
    // An existing path passes the check (it is not opened).
    <crate::Camera as emtrack_bus::service::Service>::check(
        &v4l2_camera("/dev/null"),
        &config_dir(),
    )
    .expect("checks");
}

#[cfg(not(feature = "v4l2"))]
#[test]
fn a_build_without_v4l2_says_how_to_get_it() {
    let Err(err) = crate::open_source(&v4l2_camera("/dev/null"), &config_dir()) else {
        panic!("opened a V4L2 camera without V4L2 support");
    };
    assert!(
        err.to_string().contains("--features emtrack-camera/v4l2"),
        "{err}"
    );
}

/// A capture driven by the test: each `next` first reports that it was entered (so the test
/// knows the previous frame is in the slot), then yields the next frame sent to it, or panics
/// on a frame of fill 0xFF.
struct Scripted {
    frames: std::sync::mpsc::Receiver<(u8, u64)>,
    entered: std::sync::mpsc::Sender<()>,
}

impl Capture for Scripted {
    fn next(&mut self, pixels: &mut [u8], stop: &AtomicBool) -> anyhow::Result<Option<u64>> {
        let _ = self.entered.send(());
        loop {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Ok(None);
            }
            match self
                .frames
                .recv_timeout(std::time::Duration::from_millis(50))
            {
                Ok((0xFF, _)) => panic!("a capture bug"),
                Ok((fill, stamp)) => {
                    pixels.fill(fill);
                    return Ok(Some(stamp));
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
                Err(_) => return Ok(None),
            }
        }
    }

    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.clear();
        out.push(("scripted", 7));
    }
}

#[derive(Default)]
struct Published(Vec<(emtrack_msgs::FrameHeader, Vec<u8>)>);

impl crate::SourceOutput for Published {
    fn pose(&mut self, _pose: emtrack_msgs::SensorPose) -> anyhow::Result<()> {
        unreachable!("a live source publishes no pose")
    }
    fn frame(
        &mut self,
        header: emtrack_msgs::FrameHeader,
        draw: &mut dyn FnMut(&mut [u8]),
        _truth: Option<emtrack_msgs::Truth>,
    ) -> anyhow::Result<()> {
        let mut px = vec![0u8; header.stride as usize * header.height as usize];
        draw(&mut px);
        self.0.push((header, px));
        Ok(())
    }
}

fn scripted_source() -> (
    crate::live::LiveSource,
    std::sync::mpsc::Sender<(u8, u64)>,
    std::sync::mpsc::Receiver<()>,
) {
    let (frames_tx, frames) = std::sync::mpsc::channel();
    let (entered, entered_rx) = std::sync::mpsc::channel();
    let format = crate::live::LiveFormat {
        width: 4,
        height: 2,
        pixel_format: pixel_format::MONO8,
        bytes_per_pixel: 1,
        exposure_us: 1_000,
    };
    let source =
        crate::live::LiveSource::start(format, Scripted { frames, entered }).expect("started");
    (source, frames_tx, entered_rx)
}

fn entered(rx: &std::sync::mpsc::Receiver<()>) {
    rx.recv_timeout(std::time::Duration::from_secs(5))
        .expect("the capture thread asked for its next frame");
}

#[test]
fn a_live_source_publishes_the_newest_frame_and_counts_the_one_it_replaced() {
    use crate::FrameSource;
    let (mut source, frames, entered_rx) = scripted_source();
    entered(&entered_rx);
    let mut out = Published::default();
    source.advance(0, &mut out).expect("nothing yet");
    assert!(out.0.is_empty());
    frames.send((1, 10)).expect("sent");
    entered(&entered_rx);
    frames.send((2, 20)).expect("sent");
    entered(&entered_rx);
    source.advance(0, &mut out).expect("published");
    source.advance(0, &mut out).expect("nothing new");
    assert_eq!(out.0.len(), 1, "one frame: the newest");
    let (h, px) = &out.0[0];
    assert_eq!((h.stamp_ns, h.stride, h.exposure_us), (20, 4, 1_000));
    assert_eq!(h.pixel_format, pixel_format::MONO8);
    assert_eq!(px, &[2u8; 8]);
    let c: std::collections::BTreeMap<_, _> = crate::listed_counters(&source).into_iter().collect();
    assert_eq!(
        (c["frames_captured"], c["frames_replaced"], c["scripted"]),
        (2, 1, 7)
    );
    assert_eq!(source.poses(), crate::PoseRole::Neither);
}

#[test]
fn a_panicking_capture_thread_ends_the_source_with_an_error() {
    use crate::FrameSource;
    use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
    let (mut source, frames, entered_rx) = scripted_source();
    entered(&entered_rx);
    let doorbell = source.doorbell().expect("a live source rings");
    frames.send((0xFF, 0)).expect("sent");
    let mut events = EventLoop::new();
    events
        .doorbell(0u8, doorbell.clone())
        .tick(1u8, std::time::Duration::from_secs(5))
        .expect("tick");
    let mut rung = false;
    events
        .run(|wake| {
            rung = matches!(wake, Wake::Input(0));
            Flow::Stop
        })
        .expect("loop");
    assert!(rung, "the doorbell rang before the deadline");
    let err = source
        .advance(0, &mut Published::default())
        .expect_err("the capture ended");
    assert!(err.to_string().contains("panicked"), "{err}");
}

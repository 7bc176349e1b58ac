//! The live camera's pure parts (formats, strides, flags, stamps, the exposure policy) and the
//! pipe source against real commands.

use std::sync::atomic::AtomicBool;

use emtrack_msgs::pixel_format;

use super::format::{CaptureFormat, FormatError};
use super::pipe::{PipeCapture, PipeConfig};
use super::stamp::{
    DriverSequence, ExposureTiming, StampInstant, buf_flags, kernel_stamp, timeval_ns,
};
use super::v4l2::{ControlReadback, EXPOSURE_MANUAL, ExposureMode, buffer_stamp, exposure_mode};
use crate::Capture;

#[test]
fn fourccs_are_the_kernels() {
    for (f, cc) in [
        (CaptureFormat::Grey, *b"GREY"),
        (CaptureFormat::Y10, *b"Y10 "),
        (CaptureFormat::Y12, *b"Y12 "),
        (CaptureFormat::Y16, *b"Y16 "),
        (CaptureFormat::Yuyv, *b"YUYV"),
        (CaptureFormat::Yuv420, *b"YU12"),
    ] {
        assert_eq!(f.fourcc(), cc);
        assert_eq!(CaptureFormat::from_fourcc(cc), Some(f));
    }
    assert_eq!(
        CaptureFormat::from_fourcc(*b"GRAY"),
        None,
        "nokhwa's misspelling"
    );
    assert_eq!(CaptureFormat::from_fourcc(*b"MJPG"), None);
}

#[test]
fn grey_rows_are_unpadded_from_the_drivers_stride() {
    // 3×2 with 8-byte lines: the padding bytes (0xEE) must not leak into the frame.
    let src = [1, 2, 3, 0xEE, 0xEE, 0xEE, 0xEE, 0xEE, 4, 5, 6, 0xEE];
    let mut dst = [0u8; 6];
    CaptureFormat::Grey
        .convert(&src, 3, 2, 8, &mut dst)
        .expect("fits");
    assert_eq!(dst, [1, 2, 3, 4, 5, 6]);
    assert_eq!(CaptureFormat::Grey.pixel_format(), pixel_format::MONO8);
}

#[test]
fn ten_and_twelve_bit_gray_is_scaled_linearly_to_full_scale() {
    let words = |v: &[u16]| v.iter().flat_map(|w| w.to_le_bytes()).collect::<Vec<u8>>();
    let read = |b: &[u8]| {
        b.chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect::<Vec<u16>>()
    };
    let mut dst = [0u8; 8];
    CaptureFormat::Y10
        .convert(&words(&[0, 1, 512, 1023]), 4, 1, 8, &mut dst)
        .expect("fits");
    // round(v · 65535 / 1023): 64.06 → 64, 32799.9 → 32800.
    assert_eq!(read(&dst), [0, 64, 32800, 65535]);
    // A value above the sensor's depth (a driver bug) saturates, it does not wrap.
    CaptureFormat::Y12
        .convert(&words(&[0, 2048, 4095, 5000]), 4, 1, 8, &mut dst)
        .expect("fits");
    assert_eq!(read(&dst), [0, 32776, 65535, 65535]);
    CaptureFormat::Y16
        .convert(&words(&[0, 7, 40000, 65535]), 4, 1, 8, &mut dst)
        .expect("fits");
    assert_eq!(read(&dst), [0, 7, 40000, 65535]);
    assert_eq!(CaptureFormat::Y10.pixel_format(), pixel_format::MONO16);
    assert_eq!(CaptureFormat::Y16.output_bytes_per_pixel(), 2);
}

#[test]
fn yuyv_keeps_the_luma_and_yuv420_its_plane() {
    // Y0 U Y1 V ×2 per row, 2 rows, 10-byte lines (2 bytes of padding).
    let src = [
        10, 128, 11, 129, 12, 130, 13, 131, 0, 0, 20, 128, 21, 129, 22, 130, 23, 131, 0, 0,
    ];
    let mut dst = [0u8; 8];
    CaptureFormat::Yuyv
        .convert(&src, 4, 2, 10, &mut dst)
        .expect("fits");
    assert_eq!(dst, [10, 11, 12, 13, 20, 21, 22, 23]);
    // I420 4×2: 8 luma bytes, then 2 + 2 chroma bytes.
    let src = [1, 2, 3, 4, 5, 6, 7, 8, 99, 99, 77, 77];
    assert_eq!(CaptureFormat::Yuv420.frame_bytes(2, 4), 12);
    CaptureFormat::Yuv420
        .convert(&src, 4, 2, 4, &mut dst)
        .expect("fits");
    assert_eq!(dst, [1, 2, 3, 4, 5, 6, 7, 8]);
}

#[test]
fn a_buffer_that_does_not_fit_its_geometry_is_an_error_not_a_panic() {
    let mut dst = [0u8; 6];
    assert!(matches!(
        CaptureFormat::Grey.convert(&[0; 5], 3, 2, 3, &mut dst),
        Err(FormatError::Short {
            needed: 6,
            len: 5,
            ..
        })
    ));
    assert!(matches!(
        CaptureFormat::Y16.convert(&[0; 64], 3, 2, 5, &mut [0u8; 12]),
        Err(FormatError::Stride { min: 6, .. })
    ));
    assert!(matches!(
        CaptureFormat::Yuyv.convert(&[0; 64], 3, 2, 6, &mut dst),
        Err(FormatError::Odd { .. })
    ));
}

#[test]
fn only_a_monotonic_kernel_stamp_is_used_and_its_instant_is_read_from_the_flags() {
    use buf_flags::*;
    assert_eq!(
        kernel_stamp(TIMESTAMP_MONOTONIC | TSTAMP_SRC_SOE),
        Some(StampInstant::StartOfExposure)
    );
    assert_eq!(
        kernel_stamp(TIMESTAMP_MONOTONIC | TSTAMP_SRC_EOF | 0x5),
        Some(StampInstant::EndOfFrame)
    );
    assert_eq!(kernel_stamp(TIMESTAMP_UNKNOWN | TSTAMP_SRC_SOE), None);
    assert_eq!(kernel_stamp(TIMESTAMP_COPY), None);
    assert_eq!(kernel_stamp(TIMESTAMP_MONOTONIC | TIMESTAMP_COPY), None);
}

#[test]
fn start_of_exposure_and_end_of_frame_stamps_meet_at_mid_exposure() {
    // A 5 ms exposure with a 20 ms rolling readout: the middle row is exposed from
    // SOE + 10 ms to SOE + 15 ms, the last row read out at SOE + 25 ms.
    let timing = ExposureTiming {
        exposure_us: 5_000,
        readout_us: 20_000,
    };
    let soe = 1_000_000_000u64;
    let eof = soe + 25_000_000;
    let mid = soe + 12_500_000;
    assert_eq!(
        timing.mid_exposure_ns(soe, StampInstant::StartOfExposure),
        mid
    );
    assert_eq!(timing.mid_exposure_ns(eof, StampInstant::EndOfFrame), mid);
    // A global shutter: only the exposure separates them.
    let global = ExposureTiming {
        exposure_us: 5_000,
        readout_us: 0,
    };
    assert_eq!(
        global.mid_exposure_ns(soe, StampInstant::StartOfExposure),
        soe + 2_500_000
    );
    assert_eq!(timeval_ns(12, 345_678), 12_345_678_000);
    assert_eq!(timeval_ns(-1, -5), 0);
}

#[test]
fn a_driver_without_monotonic_stamps_is_stamped_on_dequeue_minus_its_latency() {
    let timing = ExposureTiming {
        exposure_us: 2_000,
        readout_us: 0,
    };
    let (stamp, kernel) = buffer_stamp(
        buf_flags::TIMESTAMP_MONOTONIC | buf_flags::TSTAMP_SRC_SOE,
        7_000_000,
        9_000_000,
        &timing,
        500_000,
    );
    assert_eq!((stamp, kernel), (8_000_000, true));
    let (stamp, kernel) = buffer_stamp(
        buf_flags::TIMESTAMP_UNKNOWN,
        7_000_000,
        9_000_000,
        &timing,
        500_000,
    );
    assert_eq!((stamp, kernel), (8_500_000, false));
}

#[test]
fn gaps_in_the_drivers_sequence_are_counted_as_driver_drops() {
    let mut s = DriverSequence::default();
    assert_eq!(s.see(10), 0, "the first frame has no predecessor");
    assert_eq!(s.see(11), 0);
    assert_eq!(s.see(14), 2);
    assert_eq!(
        s.see(3),
        0,
        "a restarted stream is a reset, not 4 billion drops"
    );
    assert_eq!(s.see(4), 0);
    assert_eq!((s.dropped, s.resets), (2, 1));
}

fn manual(exposure_units: i64) -> ControlReadback {
    ControlReadback {
        exposure_auto: Some(EXPOSURE_MANUAL),
        exposure_absolute: Some(exposure_units),
        autogain: Some(0),
        auto_white_balance: Some(0),
        backlight_compensation: Some(0),
    }
}

#[test]
fn a_camera_that_keeps_automatic_exposure_on_is_refused_unless_allowed() {
    // The read-back exposure wins over the config's: the driver may have rounded it.
    assert_eq!(
        exposure_mode(&manual(50), Some(4_990), false).expect("fixed"),
        ExposureMode::Fixed(5_000)
    );
    for (what, readback) in [
        (
            "exposure_auto",
            ControlReadback {
                exposure_auto: Some(3), // aperture priority: still automatic
                ..manual(50)
            },
        ),
        (
            "autogain",
            ControlReadback {
                autogain: Some(1),
                ..manual(50)
            },
        ),
        (
            "auto_white_balance",
            ControlReadback {
                auto_white_balance: Some(1),
                ..manual(50)
            },
        ),
    ] {
        let refused = exposure_mode(&readback, Some(5_000), false).expect_err("refused");
        assert!(refused.to_string().contains(what), "{refused}");
        assert!(
            refused.to_string().contains("allow_auto_exposure"),
            "{refused}"
        );
        assert_eq!(
            exposure_mode(&readback, Some(5_000), true).expect("allowed"),
            ExposureMode::Automatic
        );
    }
    // A CSI sensor without the UVC controls: the config's exposure is what is known.
    let bare = ControlReadback::default();
    assert_eq!(
        exposure_mode(&bare, Some(3_000), false).expect("fixed"),
        ExposureMode::Fixed(3_000)
    );
    let unknown = exposure_mode(&bare, None, false).expect_err("unknown exposure");
    assert!(unknown.to_string().contains("exposure_us"), "{unknown}");
}

fn pipe(command: &[&str], format: CaptureFormat) -> PipeConfig {
    PipeConfig {
        command: command.iter().map(|s| s.to_string()).collect(),
        format,
        latency_ms: 2.0,
        exposure_us: Some(1_000),
        restart_backoff_ms: 10,
    }
}

#[test]
fn a_pipe_reads_whole_frames_stamps_them_and_restarts_a_command_that_exits() {
    // Two 4×2 frames (the second one's bytes 9..=16), then the command exits: it is started
    // again and the first frame comes once more.
    let script =
        "printf '\\001\\002\\003\\004\\005\\006\\007\\010\\011\\012\\013\\014\\015\\016\\017\\020'";
    let mut capture =
        PipeCapture::new(pipe(&["sh", "-c", script], CaptureFormat::Grey), 4, 2).expect("valid");
    let stop = AtomicBool::new(false);
    let mut px = [0u8; 8];
    let before = emtrack_bus::monotonic_ns();
    let stamp = capture
        .next(&mut px, &stop)
        .expect("read")
        .expect("a frame");
    let after = emtrack_bus::monotonic_ns();
    assert_eq!(px, [1, 2, 3, 4, 5, 6, 7, 8]);
    assert!(
        stamp + 2_000_000 >= before && stamp + 2_000_000 <= after,
        "read time − 2 ms"
    );
    capture
        .next(&mut px, &stop)
        .expect("read")
        .expect("a frame");
    assert_eq!(px, [9, 10, 11, 12, 13, 14, 15, 16]);
    capture
        .next(&mut px, &stop)
        .expect("read")
        .expect("a frame");
    assert_eq!(px, [1, 2, 3, 4, 5, 6, 7, 8], "from the restarted command");
    let mut c = Vec::new();
    capture.counters(&mut c);
    let c: std::collections::BTreeMap<_, _> = c.into_iter().collect();
    assert_eq!((c["pipe_starts"], c["pipe_restarts"]), (2, 1));
    assert_eq!(c["pipe_partial_bytes"], 0);
}

#[test]
fn a_command_that_dies_mid_frame_loses_that_frame_counted() {
    // 12 bytes: one 4×2 frame and half of the next.
    let script = "printf '\\001\\002\\003\\004\\005\\006\\007\\010\\011\\012\\013\\014'";
    let mut capture =
        PipeCapture::new(pipe(&["sh", "-c", script], CaptureFormat::Grey), 4, 2).expect("valid");
    let stop = AtomicBool::new(false);
    let mut px = [0u8; 8];
    capture
        .next(&mut px, &stop)
        .expect("read")
        .expect("a frame");
    capture
        .next(&mut px, &stop)
        .expect("read")
        .expect("a frame");
    assert_eq!(
        px,
        [1, 2, 3, 4, 5, 6, 7, 8],
        "the partial frame was dropped"
    );
    let mut c = Vec::new();
    capture.counters(&mut c);
    let c: std::collections::BTreeMap<_, _> = c.into_iter().collect();
    assert_eq!(c["pipe_partial_bytes"], 4);
    assert_eq!(c["pipe_restarts"], 1);
}

#[test]
fn a_pipe_command_that_cannot_start_is_an_error() {
    let mut capture = PipeCapture::new(
        pipe(
            &["/nonexistent/emtrack-camera-command"],
            CaptureFormat::Grey,
        ),
        4,
        2,
    )
    .expect("valid config");
    let err = capture
        .next(&mut [0u8; 8], &AtomicBool::new(false))
        .expect_err("no such program");
    assert!(format!("{err:#}").contains("nonexistent"), "{err:#}");
    let empty = PipeCapture::new(pipe(&[], CaptureFormat::Grey), 4, 2);
    assert!(empty.is_err());
    let odd = PipeCapture::new(pipe(&["true"], CaptureFormat::Yuv420), 5, 3);
    assert!(odd.is_err(), "4:2:0 needs even sizes");
}

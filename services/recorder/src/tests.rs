use super::*;
use emtrack_msgs::{VERSION, estimate_flags, pixel_format};

fn config(path: &Path) -> RecorderConfig {
    RecorderConfig {
        bus: BusConfig::default(),
        path: path.to_owned(),
        sensor: "cam0".into(),
        target: "target0".into(),
        vehicle: "vehicle0".into(),
        camera_info: None,
        image_decimation: 2,
        view_pose_hz: 0.0,
        frames: true,
        compression: recording::Compression::Zstd,
        chunk_kib: 64,
        flush_ms: 1000,
        zstd_level: 1,
        overwrite: false,
        direct_io: true,
        run_config: None,
    }
}

fn camera() -> CameraModel {
    CameraModel::pinhole_from_fov("t", 8, 4, 90f64.to_radians()).expect("valid")
}

fn header(seq: u64) -> FrameHeader {
    FrameHeader {
        version: VERSION,
        pixel_format: pixel_format::MONO8,
        seq,
        stamp_ns: 1_000 + seq,
        width: 8,
        height: 4,
        stride: 8,
        exposure_us: 500,
        publish_ns: 0,
    }
}

fn estimate(seq: u64) -> Estimate {
    let mut covariance = [0.0; 49];
    for i in 0..7 {
        covariance[i * 8] = 0.25;
    }
    Estimate {
        version: VERSION,
        status: 2,
        seq,
        stamp_ns: 2_000 + seq,
        measurement_seq: seq,
        position: [1.0, 2.0, 3.0],
        velocity: [0.5, 0.0, 0.0],
        sqrt_power: 135.0,
        covariance,
        nis: 1.5,
        observability: 3.0,
        nis_dof: 3,
        update: 1,
        flags: estimate_flags::HAS_STATE,
        filter: 1,
        publish_ns: 7,
        frame_publish_ns: 6,
    }
}

struct Read {
    /// (topic, schema name, schema encoding, message encoding) of each channel.
    channels: Vec<(String, String, String, String)>,
    /// (topic, sequence, data) of each message, in file order.
    messages: Vec<(String, u32, Vec<u8>)>,
}

fn read(path: &Path) -> Read {
    let bytes = std::fs::read(path).expect("read");
    let mut channels = BTreeMap::new();
    let mut messages = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let m = m.expect("a message");
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        channels.insert(
            m.channel.topic.clone(),
            (
                m.channel.topic.clone(),
                schema.name.clone(),
                schema.encoding.clone(),
                m.channel.message_encoding.clone(),
            ),
        );
        messages.push((m.channel.topic.clone(), m.sequence, m.data.into_owned()));
    }
    Read {
        channels: channels.into_values().collect(),
        messages,
    }
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("emtrack-recorder-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    dir
}

#[test]
fn native_messages_are_their_shared_memory_bytes_and_the_view_uses_foxgloves_schemas() {
    let dir = temp("native");
    let path = dir.join("r.mcap");
    let mut rec = Recorder::create(&path, &config(&path), Some(camera()), true).expect("created");
    let pixels: Vec<u8> = (0..32).collect();
    for seq in 0..5 {
        rec.frame(&header(seq), &pixels);
    }
    let e = estimate(0);
    rec.estimate(&e);
    rec.finish().expect("finished");
    let r = read(&path);
    let by_topic: BTreeMap<_, _> = r
        .channels
        .iter()
        .map(|c| (c.0.as_str(), (c.1.as_str(), c.2.as_str(), c.3.as_str())))
        .collect();
    assert_eq!(
        by_topic["/emtrack/target0/estimate"],
        ("emtrack.Estimate.v3", "emtrack.repr_c", "emtrack.repr_c")
    );
    assert_eq!(
        by_topic["/emtrack/cam0/frame"],
        ("emtrack.Frame.v3", "emtrack.repr_c", "emtrack.repr_c")
    );
    assert_eq!(
        by_topic["/cam0/image"],
        ("foxglove.RawImage", "protobuf", "protobuf")
    );
    assert_eq!(
        by_topic["/target0/scene"],
        ("foxglove.SceneUpdate", "protobuf", "protobuf")
    );
    assert_eq!(
        by_topic["/cam0/camera_info"],
        ("foxglove.CameraCalibration", "protobuf", "protobuf")
    );
    // The estimate's bytes read back as the estimate.
    let (_, _, data) = r
        .messages
        .iter()
        .find(|m| m.0 == "/emtrack/target0/estimate")
        .expect("an estimate");
    assert_eq!(data.len(), 528);
    assert_eq!(bytemuck::pod_read_unaligned::<Estimate>(data), e);
    // A frame is its header and its pixels; numbered per channel from 0.
    let frames: Vec<_> = r
        .messages
        .iter()
        .filter(|m| m.0 == "/emtrack/cam0/frame")
        .collect();
    assert_eq!(frames.len(), 5);
    for (i, (_, sequence, data)) in frames.iter().enumerate() {
        assert_eq!(*sequence as usize, i);
        let h: FrameHeader = bytemuck::pod_read_unaligned(&data[..48]);
        assert_eq!(h, header(i as u64));
        assert_eq!(&data[48..], &pixels[..]);
    }
    // Every second frame (seq 0, 2, 4) as an image, each with its calibration.
    let images: Vec<_> = r.messages.iter().filter(|m| m.0 == "/cam0/image").collect();
    assert_eq!(images.len(), 3);
    let image = <RawImage as foxglove::Decode>::decode(&images[1].2[..]).expect("RawImage");
    assert_eq!((image.width, image.height, image.step), (8, 4, 8));
    assert_eq!(image.encoding, "mono8");
    assert_eq!(&image.data[..], &pixels[..]);
    assert_eq!(image.timestamp.map(|t| t.nsec()), Some(1_002));
    let calibrations = r
        .messages
        .iter()
        .filter(|m| m.0 == "/cam0/camera_info")
        .count();
    assert_eq!(calibrations, 3);
    let counters: BTreeMap<_, _> = rec.counters().list().into_iter().collect();
    assert_eq!(
        (
            counters["frames"],
            counters["images"],
            counters["estimates"]
        ),
        (5, 3, 1)
    );
    assert_eq!(counters["messages"], r.messages.len() as u64);
    assert_eq!(counters["messages_durable"], counters["messages"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn gaps_in_each_stream_are_counted_as_the_recorders_losses() {
    let dir = temp("gaps");
    let path = dir.join("r.mcap");
    let mut rec = Recorder::create(&path, &config(&path), None, true).expect("created");
    let px = vec![0u8; 32];
    for seq in [0, 1, 4, 5, 9] {
        rec.frame(&header(seq), &px);
    }
    for seq in [2, 3, 4] {
        rec.estimate(&estimate(seq));
    }
    let c: BTreeMap<_, _> = rec.counters().list().into_iter().collect();
    assert_eq!((c["frames"], c["frames_lost"]), (5, 2 + 3));
    assert_eq!(
        (c["estimates"], c["estimates_lost"]),
        (3, 2),
        "started before the estimator: 0 and 1 were lost to it"
    );
    rec.finish().expect("finished");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_recording_is_never_overwritten_and_a_restart_writes_beside_it() {
    let dir = temp("overwrite");
    let path = dir.join("flight.mcap");
    let c = config(&path);
    check(&c, Path::new(".")).expect("a new file in a writable directory");
    drop(Recorder::create(&path, &c, None, true).expect("created"));
    let err = check(&c, Path::new(".")).expect_err("exists");
    assert!(err.to_string().contains("never overwritten"), "{err}");
    let err = Recorder::create(&path, &c, None, true).expect_err("exists");
    assert!(format!("{err:#}").contains("never overwritten"), "{err:#}");
    assert_eq!(c.incarnation_path(0, 0), path);
    assert_eq!(c.incarnation_path(2, 0), dir.join("flight.2.mcap"));
    let per_flight = config(&dir.join("flight-{utc}.mcap"));
    assert_eq!(
        per_flight.incarnation_path(1, 1_797_672_307),
        dir.join("flight-20261219T092507Z.1.mcap")
    );
    let missing = config(&dir.join("no-such-dir/r.mcap"));
    let err = check(&missing, Path::new(".")).expect_err("no directory");
    assert!(err.to_string().contains("does not exist"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_full_disk_ends_the_recording_counts_what_follows_and_does_not_panic() {
    // /dev/full: every write fails with ENOSPC, as on a full disk.
    let full = Path::new("/dev/full");
    if !emtrack_tests::capable(
        full.exists(),
        "no /dev/full here: the full-disk recorder test",
    ) {
        return;
    }
    let mut c = config(full);
    c.overwrite = true;
    // The recorder comes up with its recording ended, saying why, and counts what it gets.
    let mut rec = Recorder::create(full, &c, None, true).expect("a full disk is no error");
    assert!(
        rec.failure().is_some_and(|f| f.contains("No space left")),
        "{:?}",
        rec.failure()
    );
    for seq in 0..10 {
        rec.estimate(&estimate(seq));
    }
    let counters: BTreeMap<_, _> = rec.counters().list().into_iter().collect();
    assert_eq!(counters["estimates"], 10, "received");
    assert_eq!(
        counters["write_failures"], 1,
        "the first error ends the recording"
    );
    assert_eq!(
        counters["unrecorded"],
        10 * 2,
        "every estimate and its scene counted unrecorded"
    );
    assert_eq!(counters["messages_durable"], 0);
    let err = rec
        .finish()
        .expect_err("finishing says the recording ended early");
    assert!(format!("{err:#}").contains("ended early"), "{err:#}");
}

#[test]
fn utc_stamps_are_calendar_dates() {
    assert_eq!(utc_stamp(0), "19700101T000000Z");
    assert_eq!(utc_stamp(951_868_799), "20000229T235959Z", "a leap day");
    assert_eq!(utc_stamp(951_868_800), "20000301T000000Z");
    assert_eq!(utc_stamp(1_797_672_307), "20261219T092507Z");
}

#[test]
fn a_recording_reads_back_and_a_truncated_one_reads_to_its_last_chunk() {
    let dir = temp("read");
    let path = dir.join("r.mcap");
    let mut c = config(&path);
    c.chunk_kib = 4;
    let mut rec = Recorder::create(&path, &c, None, true).expect("created");
    let px = vec![7u8; 32];
    for seq in 0..200 {
        rec.frame(&header(seq), &px);
        rec.estimate(&estimate(seq));
        let pose = SensorPose {
            seq,
            ..SensorPose::new(3_000 + seq, [seq as f64, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
        };
        rec.pose(&pose);
    }
    rec.finish().expect("finished");
    let flight = emtrack_flight::read(&path).expect("read");
    assert!(flight.truncated.is_none(), "{:?}", flight.truncated);
    assert!(flight.rejected.is_empty(), "{:?}", flight.rejected);
    assert_eq!(
        (flight.frames, flight.estimates.len(), flight.poses.len()),
        (200, 200, 200)
    );
    assert_eq!(flight.estimates[123], estimate(123));
    assert_eq!(flight.poses[7].position, [7.0, 0.0, 1.0]);
    // Cut the file in the middle of a chunk: what came before reads, and it says why it ended.
    let bytes = std::fs::read(&path).expect("bytes");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("cut");
    let flight = emtrack_flight::read(&cut).expect("read");
    assert!(flight.truncated.is_some());
    let n = flight.estimates.len();
    assert!(n > 20 && n < 200, "{n} estimates before the cut");
    assert!(
        flight
            .estimates
            .iter()
            .enumerate()
            .all(|(i, e)| *e == estimate(i as u64))
    );
    std::fs::write(&cut, b"not an MCAP file at all").expect("junk");
    let err = emtrack_flight::read(&cut).expect_err("junk");
    assert!(
        format!("{err:#}").contains("not a readable MCAP file"),
        "{err:#}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn each_compression_writes_its_chunks_with_the_same_messages() {
    use recording::Compression;
    let dir = temp("compress");
    let record = |name: &str, compression: Compression| {
        let path = dir.join(name);
        let mut c = config(&path);
        c.compression = compression;
        c.chunk_kib = 4;
        let mut rec = Recorder::create(&path, &c, None, true).expect("created");
        for seq in 0..50 {
            rec.frame(&header(seq), &[9u8; 32]);
            rec.estimate(&estimate(seq));
        }
        rec.finish().expect("finished");
        let bytes = std::fs::read(&path).expect("bytes");
        let summary = mcap::Summary::read(&bytes)
            .expect("a summary")
            .expect("a complete file");
        let compressions: std::collections::BTreeSet<String> = summary
            .chunk_indexes
            .iter()
            .map(|c| c.compression.clone())
            .collect();
        (compressions, read(&path).messages, bytes.len())
    };
    let (plain, plain_messages, plain_bytes) = record("plain.mcap", Compression::None);
    assert_eq!(plain, ["".to_owned()].into());
    let (zstd, zstd_messages, zstd_bytes) = record("zstd.mcap", Compression::Zstd);
    assert_eq!(zstd, ["zstd".to_owned()].into());
    assert_eq!(zstd_messages, plain_messages);
    assert!(zstd_bytes < plain_bytes, "{zstd_bytes} vs {plain_bytes}");
}

#[test]
fn the_view_shows_at_most_view_pose_hz_poses_and_the_native_stream_has_every_one() {
    let dir = temp("view_poses");
    let path = dir.join("r.mcap");
    let config = RecorderConfig {
        view_pose_hz: 50.0,
        ..config(&path)
    };
    let mut rec = Recorder::create(&path, &config, None, true).expect("created");
    // 200 Hz for 100 ms, then the source restarts with earlier stamps.
    let stamps: Vec<u64> = (0..20)
        .map(|k| 1_000_000_000 + k * 5_000_000)
        .chain([500_000_000, 505_000_000, 520_000_000])
        .collect();
    for (seq, stamp) in stamps.iter().enumerate() {
        let pose = SensorPose {
            seq: seq as u64,
            ..SensorPose::new(*stamp, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
        };
        rec.pose(&pose);
    }
    rec.finish().expect("finished");
    let r = read(&path);
    let count = |topic: &str| r.messages.iter().filter(|m| m.0 == topic).count();
    assert_eq!(count("/emtrack/cam0/pose"), 23, "every native pose");
    // 0, 20, 40, 60, 80 ms of the first source; 500 and 520 ms of the restarted one.
    assert_eq!(count("/tf"), 7);
    assert_eq!(count("/cam0/pose"), 7);
    let bad = RecorderConfig {
        view_pose_hz: f64::NAN,
        ..config
    };
    let e = check(&bad, &dir).expect_err("NaN refused");
    assert!(format!("{e:#}").contains("view_pose_hz"), "{e:#}");
}

//! The bus against real iceoryx2 services, in one process (iceoryx2 ipc works within a process
//! too), each test on its own prefix and namespace.

use std::time::Duration;

use emtrack_bus::counters::{CounterBoard, CounterBoardView};
use emtrack_bus::event_loop::{EventLoop, Exit, Flow, Wake};
use emtrack_bus::{
    BusConfig, Error, FrameReceiver, FrameSender, Names, Qos, Receiver, Sampler, Sender,
    create_node, load_config, remove_run_files,
};
use emtrack_msgs::{FrameHeader, Truth, VERSION};

/// Removes the test's iceoryx2 files when dropped (declared first, so dropped after the node).
struct Cleanup(BusConfig);
impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = remove_run_files(&self.0);
    }
}

fn bus(tag: &str) -> BusConfig {
    BusConfig {
        iceoryx2_prefix: format!("emtrack_bustest_{tag}_{}_", std::process::id()),
        namespace: format!("bustest{tag}{}", std::process::id()),
    }
}

fn truth(seq: u64) -> Truth {
    Truth {
        version: VERSION,
        reserved: 0,
        frame_seq: seq,
        stamp_ns: seq * 10,
        emitter_position: [0.0, 10.0, 0.0],
        emitter_velocity: [0.0; 3],
        sqrt_power: 1.0,
        sensor_position: [0.0; 3],
    }
}

#[test]
fn samples_wake_the_loop_and_arrive_in_order() {
    let bus = bus("order");
    let _cleanup = Cleanup(bus.clone());
    let names = Names::new(&bus.namespace);
    let node = create_node(&bus, "t").expect("node");
    let name = names.truth("cam").expect("name");
    let rx: Receiver<Truth> = Receiver::open(&node, &name, Qos::STREAM).expect("rx");
    let sampled: Sampler<Truth> = Sampler::open(&node, &name, Qos::STREAM).expect("sampler");
    let tx: Sender<Truth> = Sender::open(&node, &name, Qos::STREAM).expect("tx");
    for seq in 0..3 {
        assert_eq!(
            tx.send(truth(seq)).expect("send"),
            2,
            "both subscribers reached"
        );
    }
    let mut got = Vec::new();
    let mut events = EventLoop::new();
    events
        .input("truth", rx.listener())
        .tick("slow", Duration::from_secs(5))
        .expect("tick");
    let exit = events
        .run(|wake| {
            assert_eq!(
                wake,
                Wake::Input("truth"),
                "woken by the notification, not the 5 s tick"
            );
            rx.drain(|t| got.push(t.frame_seq)).expect("drain");
            Flow::Stop
        })
        .expect("loop");
    assert_eq!(exit, Exit::Stopped);
    assert_eq!(got, vec![0, 1, 2]);
    let mut also = Vec::new();
    sampled.drain(|t| also.push(t.frame_seq)).expect("drain");
    assert_eq!(
        also,
        vec![0, 1, 2],
        "the sampler got them without a listener"
    );
}

#[test]
fn a_silent_input_fires_its_deadline() {
    let bus = bus("deadline");
    let _cleanup = Cleanup(bus.clone());
    let names = Names::new(&bus.namespace);
    let node = create_node(&bus, "t").expect("node");
    let rx: Receiver<Truth> =
        Receiver::open(&node, &names.truth("cam").expect("name"), Qos::STREAM).expect("rx");
    let started = std::time::Instant::now();
    let mut events = EventLoop::new();
    events.input_with_deadline("truth", rx.listener(), Duration::from_millis(50));
    events
        .run(|wake| {
            assert_eq!(wake, Wake::Silent("truth"));
            Flow::Stop
        })
        .expect("loop");
    assert!(started.elapsed() >= Duration::from_millis(45));
}

#[test]
fn a_counter_board_outlives_its_writer() {
    let bus = bus("board");
    let _cleanup = Cleanup(bus.clone());
    let names = Names::new(&bus.namespace);
    let launcher = create_node(&bus, "launcher").expect("node");
    let view = CounterBoardView::create(&launcher, &names, "detector", 0).expect("board");
    assert_eq!(view.snapshot().pid, 0, "never written");
    {
        let process = create_node(&bus, "detector").expect("node");
        let board = CounterBoard::open(&process, &names, "detector", 0)
            .expect("opens")
            .expect("the launcher created it");
        assert_eq!(view.snapshot().pid, std::process::id(), "claimed on open");
        assert!(view.snapshot().counters.is_empty());
        board.write([("frames", 41), ("dropped", 2)]);
        board.write([("frames", 42), ("dropped", 2)]);
        // The writer (and its node) goes, as a killed process's would.
    }
    let s = view.snapshot();
    assert_eq!(s.pid, std::process::id());
    assert_eq!((s.get("frames"), s.get("dropped")), (42, 2));
    assert!(s.updated_ns > 0);
    // The next incarnation writes a board of its own.
    let process = create_node(&bus, "detector2").expect("node");
    let next = CounterBoardView::create(&launcher, &names, "detector", 1).expect("board");
    let board = CounterBoard::open(&process, &names, "detector", 1)
        .expect("opens")
        .expect("exists");
    board.write([("frames", 1)]);
    assert_eq!(next.snapshot().get("frames"), 1);
    assert_eq!(view.snapshot().get("frames"), 42, "the first one's stay");
    // A process started without a launcher finds no board and goes on without.
    assert!(
        CounterBoard::open(&process, &names, "nobody", 0)
            .expect("no error")
            .is_none()
    );
}

#[test]
fn frames_travel_in_place_with_their_header_and_have_a_fixed_size() {
    let bus = bus("frames");
    let _cleanup = Cleanup(bus.clone());
    let names = Names::new(&bus.namespace);
    let node = create_node(&bus, "t").expect("node");
    let name = names.frame("cam").expect("name");
    let rx = FrameReceiver::open(&node, &name).expect("rx");
    let tx = FrameSender::open(&node, &name, 64).expect("tx");
    let header = FrameHeader {
        version: VERSION,
        pixel_format: 1,
        seq: 9,
        stamp_ns: 5,
        width: 8,
        height: 8,
        stride: 8,
        exposure_us: 1,
        publish_ns: 0,
    };
    let before = emtrack_bus::monotonic_ns();
    tx.send_with(header, |px| {
        px.iter_mut().enumerate().for_each(|(i, p)| *p = i as u8)
    })
    .expect("send");
    let after = emtrack_bus::monotonic_ns();
    assert!(matches!(
        tx.send_copy(header, &[0; 63]),
        Err(Error::FrameSize {
            expected: 64,
            got: 63
        })
    ));
    let mut seen = 0;
    rx.drain(|h, px| {
        seen += 1;
        // The bus stamps the publish time once the pixels are written.
        assert!((before..=after).contains(&h.publish_ns), "{h:?}");
        assert_eq!(
            FrameHeader {
                publish_ns: 0,
                ..*h
            },
            header
        );
        assert_eq!(px.len(), 64);
        assert_eq!(px[63], 63);
    })
    .expect("drain");
    assert_eq!(seen, 1);
}

#[test]
fn files_still_used_by_a_live_node_of_the_prefix_are_left_in_place() {
    let bus = bus("shared");
    let _cleanup = Cleanup(bus.clone());
    let names = Names::new(&bus.namespace);
    let service = names.truth("cam").expect("name");
    // A program outside the run, on the same prefix.
    let other = create_node(&bus, "logger").expect("node");
    let tx: Sender<Truth> = Sender::open(&other, &service, Qos::STREAM).expect("tx");
    let rx: Receiver<Truth> = Receiver::open(&other, &service, Qos::STREAM).expect("rx");
    {
        let node = create_node(&bus, "run").expect("node");
        let _rx: Receiver<Truth> = Receiver::open(&node, &service, Qos::STREAM).expect("rx");
    }
    // The run ended; the logger still runs.
    assert_eq!(remove_run_files(&bus).expect("listing"), 0);
    tx.send(truth(1)).expect("send");
    let mut got = Vec::new();
    rx.drain(|t| got.push(t.frame_seq))
        .expect("the service still works");
    assert_eq!(got, [1]);
}

#[test]
fn a_finished_run_leaves_no_file_of_its_prefix() {
    let bus = bus("cleanup");
    {
        let names = Names::new(&bus.namespace);
        let node = create_node(&bus, "t").expect("node");
        let _tx: Sender<Truth> =
            Sender::open(&node, &names.truth("cam").expect("name"), Qos::STREAM).expect("tx");
        assert!(
            std::fs::read_dir("/dev/shm")
                .expect("shm")
                .flatten()
                .any(|e| e
                    .file_name()
                    .to_string_lossy()
                    .starts_with(&bus.iceoryx2_prefix))
        );
    }
    remove_run_files(&bus).expect("cleanup");
    let left: Vec<_> = std::fs::read_dir("/dev/shm")
        .expect("shm")
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(&bus.iceoryx2_prefix)
        })
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn config_errors_name_the_file_and_the_key() {
    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct C {
        rate_hz: f64,
    }
    let dir = std::env::temp_dir().join(format!("emtrack-bus-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("c.toml");
    std::fs::write(&path, "rate_hz = 50.0\nrate_hzz = 1\n").expect("write");
    let msg = load_config::<C>(&path)
        .expect_err("unknown key")
        .to_string();
    assert!(msg.contains("c.toml") && msg.contains("rate_hzz"), "{msg}");
    std::fs::write(&path, "rate_hz = \"fast\"\n").expect("write");
    let msg = load_config::<C>(&path).expect_err("wrong type").to_string();
    assert!(msg.contains("rate_hz"), "{msg}");
    let msg = load_config::<C>(&dir.join("missing.toml"))
        .expect_err("missing")
        .to_string();
    assert!(msg.contains("missing.toml"), "{msg}");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        BusConfig {
            iceoryx2_prefix: "bad/prefix".into(),
            namespace: "x".into()
        }
        .iceoryx2_config()
        .is_err()
    );
}

/// A thread that reads a blocking link queues what it read and rings: the loop wakes under the
/// doorbell's key and finds everything queued, however the rings merged, and does not wake for
/// a doorbell nobody rang.
#[test]
fn a_doorbell_rung_from_another_thread_wakes_the_loop() {
    use emtrack_bus::event_loop::Doorbell;
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    enum Key {
        Link,
        Silent,
        Timeout,
    }
    let bell = Doorbell::new().expect("an eventfd");
    let unrung = Doorbell::new().expect("an eventfd");
    let (tx, rx) = std::sync::mpsc::channel();
    let ringer = {
        let bell = bell.clone();
        std::thread::spawn(move || {
            for i in 0..100u32 {
                tx.send(i).expect("the loop listens");
                bell.ring();
            }
        })
    };
    let mut events = EventLoop::new();
    events
        .doorbell(Key::Link, bell.clone())
        .doorbell(Key::Silent, unrung.clone())
        .tick(Key::Timeout, Duration::from_secs(10))
        .expect("a timerfd");
    let mut got = Vec::new();
    let mut wakes = Vec::new();
    let exit = events
        .run(|wake| {
            wakes.push(wake);
            got.extend(rx.try_iter());
            Flow::stop_if(got.len() == 100 || wake != Wake::Input(Key::Link))
        })
        .expect("the loop runs");
    ringer.join().expect("the ringer finishes");
    assert_eq!(exit, Exit::Stopped);
    assert_eq!(got, (0..100).collect::<Vec<_>>());
    assert!(
        wakes.iter().all(|w| *w == Wake::Input(Key::Link)),
        "{wakes:?}"
    );
}

/// Takes the pending datagram from a listener's socket behind iceoryx2's back, leaving its
/// event state "notified" with an empty socket: what the race described at
/// `EventLoop::serve` leaves behind, made on purpose.
#[allow(unsafe_code)]
fn steal_wake_up(listener: &iceoryx2::port::listener::Listener<emtrack_bus::Ipc>) {
    use iceoryx2_bb_posix::file_descriptor::FileDescriptorBased;
    use std::os::fd::BorrowedFd;
    // SAFETY: the descriptor is the listener's open socket, and the listener outlives `fd`.
    let fd = unsafe { BorrowedFd::borrow_raw(listener.file_descriptor().native_handle()) };
    let mut datagram = [0u8; 32];
    let n = nix::unistd::read(fd, &mut datagram).expect("a datagram was pending");
    assert!(n > 0, "a notification datagram");
}

/// A truth stream's receiver and sender on one node, on a prefix of its own (fields drop in
/// order: the ports, the node, then the files).
struct TruthStream {
    rx: Receiver<Truth>,
    tx: Sender<Truth>,
    _node: iceoryx2::node::Node<emtrack_bus::Ipc>,
    _cleanup: Cleanup,
}

fn truth_stream(tag: &str) -> TruthStream {
    let bus = bus(tag);
    let names = Names::new(&bus.namespace);
    let node = create_node(&bus, "t").expect("node");
    let name = names.truth("cam").expect("name");
    TruthStream {
        rx: Receiver::open(&node, &name, Qos::STREAM).expect("rx"),
        tx: Sender::open(&node, &name, Qos::STREAM).expect("tx"),
        _node: node,
        _cleanup: Cleanup(bus),
    }
}

/// Samples whose wake-up was lost while the handler ran (the listener left notified with an
/// empty socket) are served at once: the loop asks the listener again after every handler.
#[test]
fn a_wake_up_lost_during_the_handler_is_recovered_at_once() {
    let TruthStream { rx, tx, .. } = &truth_stream("lostwake");
    tx.send(truth(0)).expect("send");
    let mut batches = Vec::new();
    let mut events = EventLoop::new();
    events
        .input("truth", rx.listener())
        .tick("timeout", Duration::from_secs(3))
        .expect("tick");
    events
        .run(|wake| {
            assert_eq!(wake, Wake::Input("truth"), "not woken for samples waiting");
            let mut got = Vec::new();
            rx.drain(|t| got.push(t.frame_seq)).expect("drain");
            batches.push(got);
            if batches.len() == 1 {
                tx.send(truth(1)).expect("send");
                steal_wake_up(rx.listener());
                tx.send(truth(2)).expect("send");
            }
            Flow::stop_if(batches.len() == 2)
        })
        .expect("loop");
    assert_eq!(batches, vec![vec![0], vec![1, 2]]);
}

/// A listener left notified with an empty socket between two wakes is reset by its deadline,
/// so the notifications after it wake the loop again instead of every later deadline.
#[test]
fn a_deadline_resets_a_listener_whose_wake_up_was_lost() {
    let TruthStream { rx, tx, .. } = &truth_stream("lostwake2");
    tx.send(truth(0)).expect("send");
    steal_wake_up(rx.listener());
    let mut wakes = Vec::new();
    let mut got = Vec::new();
    let mut events = EventLoop::new();
    events.input_with_deadline("truth", rx.listener(), Duration::from_millis(50));
    events
        .run(|wake| {
            wakes.push(wake);
            rx.drain(|t| got.push(t.frame_seq)).expect("drain");
            if wake == Wake::Silent("truth") {
                tx.send(truth(got.len() as u64)).expect("send");
            }
            Flow::stop_if(wake == Wake::Input("truth") || wakes.len() == 3)
        })
        .expect("loop");
    assert_eq!(wakes, vec![Wake::Silent("truth"), Wake::Input("truth")]);
    assert_eq!(got, vec![0, 1]);
}

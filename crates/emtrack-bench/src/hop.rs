//! The floor under every pipeline latency: one bare iceoryx2 hop — `Sender::send` (publish +
//! notify) to a `Receiver` woken in its WaitSet on another thread — at the pipeline's own rate,
//! measured in the same run. The pipeline's frame-to-estimate path is three such hops (camera →
//! detector → estimator → subscriber) plus its work, so this says how much of its latency is the
//! machine's wake-up and how much is emtrack's.

use std::sync::Barrier;
use std::time::Duration;

use anyhow::{Result, anyhow};
use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{
    BusConfig, Names, Qos, Receiver, Sender, create_node, monotonic_ns, remove_run_files,
};
use emtrack_msgs::Estimate;

use emtrack_core::stats::Spread;

/// `samples` hops at `rate_hz` on a private prefix, µs from send to receipt.
pub fn measure(bus: &BusConfig, rate_hz: f64, samples: u64) -> Result<Spread> {
    let names = Names::new(&bus.namespace);
    let service = names.estimate("hop")?;
    let ready = Barrier::new(2);
    let result = std::thread::scope(|scope| -> Result<Vec<f64>> {
        let receiver = scope.spawn(|| -> Result<Vec<f64>> {
            let node = create_node(bus, "hop-rx")?;
            let rx: Receiver<Estimate> = Receiver::open(&node, &service, Qos::STREAM)?;
            ready.wait();
            let mut latencies = Vec::new();
            let mut events = EventLoop::new();
            events.input_with_deadline((), rx.listener(), Duration::from_secs(5));
            events.run(|wake| {
                if let Wake::Silent(()) = wake {
                    return Flow::Stop;
                }
                let mut done = false;
                let drained = rx.drain(|e| {
                    let received = monotonic_ns();
                    done |= e.seq == u64::MAX;
                    if !done {
                        latencies.push(received.saturating_sub(e.publish_ns) as f64 / 1e3);
                    }
                });
                if done || drained.is_err() {
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            })?;
            Ok(latencies)
        });
        let node = create_node(bus, "hop-tx")?;
        let tx: Sender<Estimate> = Sender::open(&node, &service, Qos::STREAM)?;
        ready.wait();
        let mut sent = 0u64;
        let mut failure = None;
        let mut events = EventLoop::new();
        events.tick((), Duration::from_secs_f64(1.0 / rate_hz))?;
        events.run(|_| {
            let mut e = blank();
            sent += 1;
            e.seq = if sent > samples { u64::MAX } else { sent };
            e.publish_ns = monotonic_ns();
            if let Err(err) = tx.send(e) {
                failure = Some(err);
                return Flow::Stop;
            }
            if sent > samples {
                Flow::Stop
            } else {
                Flow::Continue
            }
        })?;
        let latencies = receiver
            .join()
            .map_err(|_| anyhow!("the hop receiver panicked"))??;
        if let Some(e) = failure {
            return Err(e.into());
        }
        Ok(latencies)
    })?;
    let _ = remove_run_files(bus);
    Ok(Spread::of(&result))
}

/// An estimate with nothing in it: only `seq` and `publish_ns` matter here.
fn blank() -> Estimate {
    Estimate {
        version: emtrack_msgs::VERSION,
        status: 0,
        seq: 0,
        stamp_ns: 0,
        measurement_seq: 0,
        position: [0.0; 3],
        velocity: [0.0; 3],
        sqrt_power: 0.0,
        covariance: [0.0; 49],
        nis: 0.0,
        observability: 0.0,
        nis_dof: 0,
        update: 0,
        flags: 0,
        filter: 0,
        publish_ns: 0,
        frame_publish_ns: 0,
    }
}

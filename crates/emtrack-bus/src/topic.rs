//! Data services paired with event services: publishers notify after sending, subscribers
//! sleep in a WaitSet on the paired listener instead of polling.

use std::fmt::Debug;

use emtrack_msgs::FrameHeader;
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{AllocationStrategy, ServiceName, ZeroCopySend};

use crate::error::{Error, Result};
use crate::{Ipc, monotonic_ns};

/// Sizing of a publish-subscribe service. Creator and openers must use the same values (an
/// opener's values are minimum requirements), so every topic's QoS is a constant here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Publishers that may exist at once (2 lets a restarted process overlap its dead
    /// predecessor until that one is cleaned up).
    pub max_publishers: usize,
    /// Subscribers that may exist at once.
    pub max_subscribers: usize,
    /// Samples each subscriber buffers before the oldest is overwritten.
    pub buffer: usize,
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
}

impl Qos {
    /// Per-frame streams (measurements, estimates, truth): deep buffers so a consumer that
    /// wakes late loses nothing; losses still show as sequence gaps. 512 samples cover the
    /// launcher's 100 ms scoring drain up to 5 kHz (64 lost samples above 640 Hz and booked
    /// measured frames as dropped).
    pub const STREAM: Qos = Qos {
        max_publishers: 2,
        max_subscribers: 6,
        buffer: 512,
        history: 0,
    };
    /// Every track of a multi-target estimator, one list a frame (32 KB each: a shallower
    /// buffer than [`Qos::STREAM`], 0.64 s at 50 Hz, what the launcher's 100 ms drain and the
    /// gateway need).
    pub const TRACKS: Qos = Qos {
        max_publishers: 2,
        max_subscribers: 6,
        buffer: 32,
        history: 0,
    };
    /// The sensor pose at up to a few hundred Hz: the estimator drains it every frame. Read by
    /// the estimator, the planner, the gateway and (rendering from the vehicle's pose) the
    /// camera, with room for a restarted one beside its dead predecessor.
    pub const POSE: Qos = Qos {
        max_publishers: 2,
        max_subscribers: 6,
        buffer: 64,
        history: 0,
    };
    /// Image patches (8 kB each, a few a second) for people: the gateway and one more
    /// subscriber, little buffering (a late picture is worth nothing), about 70 kB of shared
    /// memory in all.
    pub const PATCH: Qos = Qos {
        max_publishers: 2,
        max_subscribers: 2,
        buffer: 2,
        history: 1,
    };
    /// Latest-value topics (status, commands): a late subscriber gets the last one.
    pub const LATEST: Qos = Qos {
        max_publishers: 2,
        max_subscribers: 4,
        buffer: 8,
        history: 1,
    };
}

/// Sizing of the frame service: two subscribers (the detector, and the flight recorder when
/// the run records; another detector replaces the detector rather than running beside it),
/// each holding up to 5 buffered and 1 borrowed frame, and 1 frame loaned by the camera:
/// `2 × (5 + 1) + 1 = 13` frames of shared memory per camera (4 MB at 640×480 mono8). Five
/// frames are 2.5 ms of slack at 2 kHz, 100 ms at 50 Hz: on a busy 2-core computer a detector
/// is sometimes not scheduled for a millisecond, and with 2 buffered frames that lost 0.1–0.2 %
/// of the frames at 2 kHz. A slow subscriber loses its oldest frame (counted as a sequence gap
/// by that subscriber) and never blocks the camera or the other subscriber.
pub fn frame_qos() -> Qos {
    Qos {
        max_publishers: 1,
        max_subscribers: 2,
        buffer: 5,
        history: 0,
    }
}

fn event_pair(
    node: &Node<Ipc>,
    name: &ServiceName,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>> {
    node.service_builder(name)
        .event()
        .max_notifiers(8)
        .max_listeners(8)
        .open_or_create()
        .map_err(|e| Error::iox(format!("event service {name}"), e))
}

/// The notifier of the event service paired with `name`.
fn notifier(node: &Node<Ipc>, name: &ServiceName) -> Result<Notifier<Ipc>> {
    event_pair(node, name)?
        .notifier_builder()
        .create()
        .map_err(|e| Error::iox(format!("notifier on {name}"), e))
}

/// A listener on the event service paired with `name`.
fn listener(node: &Node<Ipc>, name: &ServiceName) -> Result<Listener<Ipc>> {
    event_pair(node, name)?
        .listener_builder()
        .create()
        .map_err(|e| Error::iox(format!("listener on {name}"), e))
}

/// Publishes `T` on a service and wakes its subscribers.
#[derive(Debug)]
pub struct Sender<T: ZeroCopySend + Copy + Debug + 'static> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Sender<T> {
    /// Opens (or creates) service `name` with `qos` and a publisher on it.
    pub fn open(node: &Node<Ipc>, name: &ServiceName, qos: Qos) -> Result<Self> {
        let publisher = pubsub_service::<T>(node, name, qos)?
            .publisher_builder()
            .create()
            .map_err(|e| Error::iox(format!("publisher on {name}"), e))?;
        Ok(Self {
            publisher,
            notifier: notifier(node, name)?,
        })
    }

    /// Sends a copy of `value` and notifies; returns how many subscribers it reached.
    pub fn send(&self, value: T) -> Result<usize> {
        let reached = self
            .publisher
            .send_copy(value)
            .map_err(|e| Error::iox("send", e))?;
        self.notifier
            .notify()
            .map_err(|e| Error::iox("notify", e))?;
        Ok(reached)
    }
}

/// Receives `T` from a service; attach [`Receiver::listener`] to a WaitSet.
#[derive(Debug)]
pub struct Receiver<T: ZeroCopySend + Copy + Debug + 'static> {
    samples: Sampler<T>,
    listener: Listener<Ipc>,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Receiver<T> {
    /// Opens (or creates) service `name` with `qos`, a subscriber and a listener on it.
    pub fn open(node: &Node<Ipc>, name: &ServiceName, qos: Qos) -> Result<Self> {
        Ok(Self {
            samples: Sampler::open(node, name, qos)?,
            listener: listener(node, name)?,
        })
    }

    /// The listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Calls `f` on every sample received so far, oldest first; returns how many.
    pub fn drain(&self, f: impl FnMut(&T)) -> Result<usize> {
        self.samples.drain(f)
    }
}

/// Receives `T` without waking anyone: drained whenever another input (or a tick) wakes the
/// loop. For high-rate side streams (the 200 Hz pose) that only matter when the main input
/// arrives: not being woken by them saves a context switch per sample. It creates no listener,
/// so publishers never queue notifications for it.
#[derive(Debug)]
pub struct Sampler<T: ZeroCopySend + Copy + Debug + 'static> {
    subscriber: Subscriber<Ipc, T, ()>,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Sampler<T> {
    /// Opens (or creates) service `name` with `qos` and a subscriber on it.
    pub fn open(node: &Node<Ipc>, name: &ServiceName, qos: Qos) -> Result<Self> {
        let subscriber = pubsub_service::<T>(node, name, qos)?
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create()
            .map_err(|e| Error::iox(format!("subscriber on {name}"), e))?;
        Ok(Self { subscriber })
    }

    /// Calls `f` on every sample received so far, oldest first; returns how many.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> Result<usize> {
        let mut n = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| Error::iox("receive", e))?
        {
            f(sample.payload());
            n += 1;
        }
        Ok(n)
    }
}

fn pubsub_service<T: ZeroCopySend + Copy + Debug + 'static>(
    node: &Node<Ipc>,
    name: &ServiceName,
    qos: Qos,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>> {
    node.service_builder(name)
        .publish_subscribe::<T>()
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .subscriber_max_buffer_size(qos.buffer)
        .history_size(qos.history)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| Error::iox(format!("service {name}"), e))
}

fn frame_service(
    node: &Node<Ipc>,
    name: &ServiceName,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>>
{
    let qos = frame_qos();
    node.service_builder(name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .subscriber_max_buffer_size(qos.buffer)
        .subscriber_max_borrowed_samples(1)
        .history_size(qos.history)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| Error::iox(format!("frame service {name}"), e))
}

/// Publishes frames of a fixed size, rendered or copied straight into loaned shared memory.
#[derive(Debug)]
pub struct FrameSender {
    publisher: Publisher<Ipc, [u8], FrameHeader>,
    notifier: Notifier<Ipc>,
    frame_len: usize,
}

impl FrameSender {
    /// Opens the frame service `name` for frames of exactly `frame_len` bytes (static
    /// allocation: no reallocation, so no frame is lost to a segment switch).
    pub fn open(node: &Node<Ipc>, name: &ServiceName, frame_len: usize) -> Result<Self> {
        let publisher = frame_service(node, name)?
            .publisher_builder()
            .initial_max_slice_len(frame_len)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| Error::iox(format!("frame publisher on {name}"), e))?;
        Ok(Self {
            publisher,
            notifier: notifier(node, name)?,
            frame_len,
        })
    }

    /// Loans a frame, lets `fill` write the pixels in place, and sends it with `header`.
    /// Returns how many subscribers it reached.
    pub fn send_with(&self, header: FrameHeader, fill: impl FnOnce(&mut [u8])) -> Result<usize> {
        let mut sample = self
            .publisher
            .loan_slice(self.frame_len)
            .map_err(|e| Error::LoanFailed(format!("{e:?}")))?;
        fill(sample.payload_mut());
        *sample.user_header_mut() = FrameHeader {
            publish_ns: monotonic_ns(),
            ..header
        };
        let reached = sample.send().map_err(|e| Error::iox("send frame", e))?;
        self.notifier
            .notify()
            .map_err(|e| Error::iox("notify frame", e))?;
        Ok(reached)
    }

    /// Sends a frame already held in memory (the file source); `pixels` must be the frame size.
    pub fn send_copy(&self, header: FrameHeader, pixels: &[u8]) -> Result<usize> {
        if pixels.len() != self.frame_len {
            return Err(Error::FrameSize {
                expected: self.frame_len,
                got: pixels.len(),
            });
        }
        self.send_with(header, |out| out.copy_from_slice(pixels))
    }
}

/// Receives frames; the payload is read in place in shared memory, never copied.
#[derive(Debug)]
pub struct FrameReceiver {
    subscriber: Subscriber<Ipc, [u8], FrameHeader>,
    listener: Listener<Ipc>,
}

impl FrameReceiver {
    /// Opens the frame service `name` and a subscriber on it.
    pub fn open(node: &Node<Ipc>, name: &ServiceName) -> Result<Self> {
        let subscriber = frame_service(node, name)?
            .subscriber_builder()
            .buffer_size(frame_qos().buffer)
            .create()
            .map_err(|e| Error::iox(format!("frame subscriber on {name}"), e))?;
        Ok(Self {
            subscriber,
            listener: listener(node, name)?,
        })
    }

    /// The listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Calls `f(header, pixels)` on every frame received so far, oldest first, with `pixels`
    /// borrowed from the shared-memory sample; returns how many.
    pub fn drain(&self, mut f: impl FnMut(&FrameHeader, &[u8])) -> Result<usize> {
        let mut n = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| Error::iox("receive frame", e))?
        {
            f(sample.user_header(), sample.payload());
            n += 1;
        }
        Ok(n)
    }
}

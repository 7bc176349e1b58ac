//! The WaitSet loop every process runs: sleep until an input is notified, an input has been
//! silent past its deadline, a tick is due or (for a supervisor) a child exited; never poll,
//! never sleep to synchronize.
//!
//! Every source is registered under a key of the caller's own type, and the handler is told
//! which key woke it, so a loop reads `Wake::Input(Port::Acks)` instead of `Wake::Input(1)`:
//!
//! ```
//! use std::time::Duration;
//! use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
//!
//! #[derive(Debug, Clone, Copy, PartialEq, Eq)]
//! enum Key {
//!     Heartbeat,
//! }
//!
//! let mut events = EventLoop::new();
//! events.tick(Key::Heartbeat, Duration::from_millis(1))?;
//! let mut beats = 0;
//! events.run(|wake| {
//!     assert_eq!(wake, Wake::Tick(Key::Heartbeat));
//!     beats += 1;
//!     if beats == 3 { Flow::Stop } else { Flow::Continue }
//! })?;
//! assert_eq!(beats, 3);
//! # Ok::<(), emtrack_bus::Error>(())
//! ```

use std::os::fd::{AsFd, AsRawFd};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use iceoryx2::waitset::{WaitSetAttachmentId, WaitSetRunResult};
use iceoryx2_bb_posix::file_descriptor::{FileDescriptor, FileDescriptorBased};
use iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing;
use iceoryx2_bb_posix::signal::SignalHandler;
use nix::sys::eventfd::{EfdFlags, EventFd};
use nix::sys::signal::{SigSet, Signal};
use nix::sys::signalfd::{SfdFlags, SignalFd};
use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};

use crate::Ipc;
use crate::error::{Error, Result};

/// Why the loop woke, by the key the source was registered under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake<K> {
    /// An input was notified (its events are already consumed; drain its samples).
    Input(K),
    /// An input has been silent past its deadline.
    Silent(K),
    /// A tick is due.
    Tick(K),
    /// A child process exited, or stopped or continued (reap with `try_wait`).
    ChildExited(K),
}

/// What the handler wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep waiting.
    Continue,
    /// Leave the loop.
    Stop,
}

impl Flow {
    /// [`Flow::Stop`] when `failed`, else [`Flow::Continue`].
    pub fn stop_if(failed: bool) -> Self {
        if failed { Flow::Stop } else { Flow::Continue }
    }
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// SIGINT or SIGTERM.
    Signal,
    /// The handler returned [`Flow::Stop`].
    Stopped,
}

/// A readable file descriptor the WaitSet can wait on.
#[derive(Debug)]
struct Fd(FileDescriptor);

impl Fd {
    fn of(fd: &impl AsFd) -> Result<Self> {
        // Not owning: the timerfd or signalfd closes it.
        FileDescriptor::non_owning_new(fd.as_fd().as_raw_fd())
            .map(Self)
            .ok_or_else(|| Error::Os("not a valid file descriptor".into()))
    }
}

impl FileDescriptorBased for Fd {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.0
    }
}

impl SynchronousMultiplexing for Fd {}

/// A periodic tick: a timerfd, exact to the nanosecond. iceoryx2's own `attach_interval` is
/// served through the epoll timeout, which it rounds up to whole milliseconds: a 500 µs tick
/// fired every 1 ms and a 2 kHz camera sent its frames in bursts that overflowed the
/// detector's buffer.
#[derive(Debug)]
struct Ticker {
    timer: TimerFd,
    fd: Fd,
}

impl Ticker {
    fn new(period: Duration) -> Result<Self> {
        let timer = TimerFd::new(
            ClockId::CLOCK_MONOTONIC,
            TimerFlags::TFD_NONBLOCK | TimerFlags::TFD_CLOEXEC,
        )
        .map_err(|e| os("creating a timerfd", e))?;
        let period = TimeSpec::from_duration(period.max(Duration::from_micros(1)));
        timer
            .set(Expiration::Interval(period), TimerSetTimeFlags::empty())
            .map_err(|e| os("arming a timerfd", e))?;
        let fd = Fd::of(&timer)?;
        Ok(Self { timer, fd })
    }

    /// Consumes the expirations that made the descriptor readable.
    fn acknowledge(&self) {
        // Non-blocking: EAGAIN when a spurious wake found nothing to read.
        let _ = self.timer.wait();
    }
}

/// SIGCHLD as a readable descriptor, so a supervisor reaps a child the moment it exits instead
/// of on its next tick. SIGCHLD is blocked in the calling thread (a signalfd only sees blocked
/// signals); children start with an empty signal mask again (Rust's `Command` resets it before
/// `exec`).
#[derive(Debug)]
struct ChildExits {
    signals: SignalFd,
    fd: Fd,
}

impl ChildExits {
    fn new() -> Result<Self> {
        let mut mask = SigSet::empty();
        mask.add(Signal::SIGCHLD);
        mask.thread_block()
            .map_err(|e| os("blocking SIGCHLD for its signalfd", e))?;
        let signals = SignalFd::with_flags(&mask, SfdFlags::SFD_NONBLOCK | SfdFlags::SFD_CLOEXEC)
            .map_err(|e| os("creating a signalfd for SIGCHLD", e))?;
        let fd = Fd::of(&signals)?;
        Ok(Self { signals, fd })
    }

    /// Consumes the pending SIGCHLDs (several exits may have been merged into one).
    fn acknowledge(&self) {
        while let Ok(Some(_)) = self.signals.read_signal() {}
    }
}

/// A wake-up another thread of this process can ring: an eventfd. For inputs that arrive
/// through a blocking call no WaitSet can attach (a serial or MAVLink link read by a thread of
/// its own): the thread queues what it read, rings, and the loop wakes with
/// [`Wake::Input`] under the doorbell's key and drains the queue. Rings merge: one wake may
/// follow many rings, so the handler must drain everything queued.
#[derive(Debug, Clone)]
pub struct Doorbell {
    event: Arc<EventFd>,
}

impl Doorbell {
    /// A doorbell nobody has rung.
    pub fn new() -> Result<Self> {
        let event = EventFd::from_flags(EfdFlags::EFD_NONBLOCK | EfdFlags::EFD_CLOEXEC)
            .map_err(|e| os("creating an eventfd", e))?;
        Ok(Self {
            event: Arc::new(event),
        })
    }

    /// Wakes the loop the doorbell is attached to (from any thread).
    pub fn ring(&self) {
        // Only fails when the counter would overflow (2⁶⁴ − 2 unacknowledged rings): the loop
        // is then woken already.
        let _ = self.event.write(1);
    }

    /// Consumes the rings that made the descriptor readable.
    fn acknowledge(&self) {
        // Non-blocking: EAGAIN when a spurious wake found nothing to read.
        let _ = self.event.read();
    }
}

/// An attachment's result with what was being attached.
fn attach<T>(what: &str, r: std::result::Result<T, impl std::fmt::Debug>) -> Result<T> {
    r.map_err(|e| Error::iox(what, e))
}

fn os(what: &str, e: nix::Error) -> Error {
    Error::Os(format!("{what}: {e}"))
}

struct InputSource<'a, K> {
    key: K,
    listener: &'a Listener<Ipc>,
    deadline: Option<Duration>,
}

/// The sources of one process's loop, each under a key of type `K`; [`EventLoop::run`] waits
/// on all of them in one WaitSet.
pub struct EventLoop<'a, K> {
    inputs: Vec<InputSource<'a, K>>,
    doorbells: Vec<(K, Doorbell)>,
    ticks: Vec<(K, Ticker)>,
    children: Option<(K, ChildExits)>,
}

impl<K> Default for EventLoop<'_, K> {
    fn default() -> Self {
        Self {
            inputs: Vec::new(),
            doorbells: Vec::new(),
            ticks: Vec::new(),
            children: None,
        }
    }
}

impl<'a, K: Copy> EventLoop<'a, K> {
    /// A loop with no sources yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Wakes with [`Wake::Input`] when `listener` (of a [`crate::Receiver`] or
    /// [`crate::FrameReceiver`]) is notified.
    pub fn input(&mut self, key: K, listener: &'a Listener<Ipc>) -> &mut Self {
        self.inputs.push(InputSource {
            key,
            listener,
            deadline: None,
        });
        self
    }

    /// Like [`EventLoop::input`], and wakes with [`Wake::Silent`] when nothing arrived for
    /// `deadline`.
    pub fn input_with_deadline(
        &mut self,
        key: K,
        listener: &'a Listener<Ipc>,
        deadline: Duration,
    ) -> &mut Self {
        self.inputs.push(InputSource {
            key,
            listener,
            deadline: Some(deadline),
        });
        self
    }

    /// Wakes with [`Wake::Input`] when `doorbell` (or any clone of it) is rung.
    pub fn doorbell(&mut self, key: K, doorbell: Doorbell) -> &mut Self {
        self.doorbells.push((key, doorbell));
        self
    }

    /// Wakes with [`Wake::Tick`] every `period`.
    pub fn tick(&mut self, key: K, period: Duration) -> Result<&mut Self> {
        self.ticks.push((key, Ticker::new(period)?));
        Ok(self)
    }

    /// Wakes with [`Wake::ChildExited`] when a child of this process changes state (SIGCHLD).
    /// Blocks SIGCHLD in the calling thread: call it before starting threads that should not
    /// receive it.
    pub fn child_exits(&mut self, key: K) -> Result<&mut Self> {
        self.children = Some((key, ChildExits::new()?));
        Ok(self)
    }

    /// Runs the WaitSet until SIGINT/SIGTERM or [`Flow::Stop`].
    ///
    /// Each notified listener is drained of its events before the handler runs, so a WaitSet
    /// never spins on a pending notification (iceoryx2 FAQ "100% CPU"). After the handler the
    /// listener is asked once more: see [`Self::serve`] for why a wake-up can otherwise be
    /// lost for good.
    pub fn run(&self, on: impl FnMut(Wake<K>) -> Flow) -> Result<Exit> {
        self.run_with(SignalHandlingMode::HandleTerminationRequests, on)
    }

    /// Like [`EventLoop::run`], but signals do not end the loop: for a shutdown sequence that
    /// must finish once started (iceoryx2 latches a termination request, so a loop that honours
    /// signals would return at once after the first one).
    pub fn run_ignoring_signals(&self, on: impl FnMut(Wake<K>) -> Flow) -> Result<Exit> {
        self.run_with(SignalHandlingMode::Disabled, on)
    }

    /// Serves one notified input: consumes its notifications, runs the handler (which drains
    /// the samples), then asks the listener again; if notifications arrived meanwhile it marks
    /// the input `unserved` and rings `recheck`, so the loop wakes once more for them.
    ///
    /// The second question is not only for samples sent during the handler. iceoryx2 0.10's
    /// unix-datagram event (`iceoryx2-cal`, `event/common.rs`) keeps a per-listener state
    /// (idle, pending, notified) beside its socket; a notifier sends a datagram only from idle
    /// or pending, and a listener that finds the state pending reads one datagram, sets idle
    /// and reads again. A notifier that runs between that "set idle" and the second read has
    /// its datagram taken while it then marks the state notified: notified with an empty
    /// socket, so no later notification sends anything and the descriptor never becomes
    /// readable again. That is what a CI soak at 1 kHz showed: 1.2 s into the run its
    /// detector was no longer woken and lived on its 500 ms deadline drain, losing 90 % of the
    /// frames. Asking the listener again resets a notified state to idle (and a deadline miss
    /// asks too); the number of notifications it reports says whether anything was notified
    /// since the first question.
    fn serve(
        input: &InputSource<'a, K>,
        on: &mut impl FnMut(Wake<K>) -> Flow,
        unserved: &mut bool,
        recheck: &Doorbell,
    ) -> Flow {
        let _ = input.listener.try_wait(|_| {});
        let flow = on(Wake::Input(input.key));
        *unserved = flow == Flow::Continue && input.listener.try_wait(|_| {}).unwrap_or(0) > 0;
        if *unserved {
            recheck.ring();
        }
        flow
    }

    fn run_with(
        &self,
        signals: SignalHandlingMode,
        mut on: impl FnMut(Wake<K>) -> Flow,
    ) -> Result<Exit> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(signals)
            .create::<Ipc>()
            .map_err(|e| Error::iox("creating WaitSet", e))?;
        let mut inputs = Vec::with_capacity(self.inputs.len());
        for input in &self.inputs {
            let guard = match input.deadline {
                Some(d) => waitset.attach_deadline(input.listener, d),
                None => waitset.attach_notification(input.listener),
            };
            inputs.push(attach("attaching a listener", guard)?);
        }
        let mut doorbell_fds = Vec::with_capacity(self.doorbells.len());
        for (_, bell) in &self.doorbells {
            doorbell_fds.push(Fd::of(bell.event.as_ref())?);
        }
        let mut doorbells = Vec::with_capacity(doorbell_fds.len());
        for fd in &doorbell_fds {
            doorbells.push(attach(
                "attaching a doorbell",
                waitset.attach_notification(fd),
            )?);
        }
        let mut ticks = Vec::with_capacity(self.ticks.len());
        for (_, ticker) in &self.ticks {
            ticks.push(attach(
                "attaching a tick",
                waitset.attach_notification(&ticker.fd),
            )?);
        }
        let children = match &self.children {
            Some((_, exits)) => Some(attach(
                "attaching the SIGCHLD signalfd",
                waitset.attach_notification(&exits.fd),
            )?),
            None => None,
        };
        let recheck = Doorbell::new()?;
        let recheck_fd = Fd::of(recheck.event.as_ref())?;
        let recheck_guard = attach(
            "attaching the re-check doorbell",
            waitset.attach_notification(&recheck_fd),
        )?;
        let mut unserved = vec![false; self.inputs.len()];
        let progression = |flow| match flow {
            Flow::Continue => CallbackProgression::Continue,
            Flow::Stop => CallbackProgression::Stop,
        };
        let mut dispatch = |id: WaitSetAttachmentId<Ipc>| {
            for (i, (input, guard)) in self.inputs.iter().zip(&inputs).enumerate() {
                if id.has_event_from(guard) {
                    return progression(Self::serve(input, &mut on, &mut unserved[i], &recheck));
                }
                if id.has_missed_deadline(guard) {
                    // A listener left notified with its socket empty (see `serve`) would
                    // never wake the WaitSet again: asking it resets that state, so the
                    // notifications after this deadline wake the loop.
                    let _ = input.listener.try_wait(|_| {});
                    return progression(on(Wake::Silent(input.key)));
                }
            }
            if id.has_event_from(&recheck_guard) {
                recheck.acknowledge();
                for (input, unserved) in self.inputs.iter().zip(&mut unserved) {
                    if *unserved && Self::serve(input, &mut on, unserved, &recheck) == Flow::Stop {
                        return CallbackProgression::Stop;
                    }
                }
                return CallbackProgression::Continue;
            }
            for ((key, bell), guard) in self.doorbells.iter().zip(&doorbells) {
                if id.has_event_from(guard) {
                    bell.acknowledge();
                    return progression(on(Wake::Input(*key)));
                }
            }
            for ((key, ticker), guard) in self.ticks.iter().zip(&ticks) {
                if id.has_event_from(guard) {
                    ticker.acknowledge();
                    return progression(on(Wake::Tick(*key)));
                }
            }
            if let (Some((key, exits)), Some(guard)) = (&self.children, &children)
                && id.has_event_from(guard)
            {
                exits.acknowledge();
                return progression(on(Wake::ChildExited(*key)));
            }
            CallbackProgression::Continue
        };
        loop {
            let result = waitset
                .wait_and_process(&mut dispatch)
                .map_err(|e| Error::iox("WaitSet", e))?;
            match result {
                WaitSetRunResult::TerminationRequest => return Ok(Exit::Signal),
                // Any signal interrupts the wait: SIGCONT after a SIGSTOP, a debugger or strace
                // attaching. Only SIGINT/SIGTERM (which iceoryx2's handler records) end it.
                WaitSetRunResult::Interrupt => {
                    if signals == SignalHandlingMode::HandleTerminationRequests
                        && SignalHandler::termination_requested()
                    {
                        return Ok(Exit::Signal);
                    }
                }
                WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {
                    return Ok(Exit::Stopped);
                }
            }
        }
    }
}

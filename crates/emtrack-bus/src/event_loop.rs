//! The WaitSet loop every process runs: sleep until an input is notified, an input has been
//! silent past its deadline, or a tick is due; never poll, never sleep to synchronize.

use std::os::fd::{AsFd, AsRawFd};
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use iceoryx2::waitset::{WaitSetAttachmentId, WaitSetRunResult};
use iceoryx2_bb_posix::file_descriptor::{FileDescriptor, FileDescriptorBased};
use iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing;
use iceoryx2_bb_posix::signal::SignalHandler;
use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};

use crate::Ipc;
use crate::error::{Error, Result};

/// An input of the loop: a listener, and optionally how long it may stay silent.
pub struct Input<'a> {
    /// The listener (of a [`crate::Receiver`] or [`crate::FrameReceiver`]).
    pub listener: &'a Listener<Ipc>,
    /// Wake with [`Wake::Silent`] when nothing arrived for this long.
    pub deadline: Option<Duration>,
}

/// Why the loop woke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Input `i` was notified (its events are already consumed; drain its samples).
    Input(usize),
    /// Input `i` has been silent past its deadline.
    Silent(usize),
    /// Tick `i` is due.
    Tick(usize),
}

/// What the handler wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep waiting.
    Continue,
    /// Leave the loop.
    Stop,
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// SIGINT or SIGTERM.
    Signal,
    /// The handler returned [`Flow::Stop`].
    Stopped,
}

/// Runs the WaitSet over `inputs` and `ticks` until SIGINT/SIGTERM or [`Flow::Stop`].
///
/// Each notified listener is drained of its events before the handler runs, so a WaitSet never
/// spins on a pending notification (iceoryx2 FAQ "100% CPU").
pub fn run(inputs: &[Input<'_>], ticks: &[Duration], on: impl FnMut(Wake) -> Flow) -> Result<Exit> {
    run_with(
        inputs,
        ticks,
        SignalHandlingMode::HandleTerminationRequests,
        on,
    )
}

/// Like [`run`], but signals do not end the loop: for a shutdown sequence that must finish
/// once started (iceoryx2 latches a termination request, so a loop that honours signals would
/// return at once after the first one).
pub fn run_ignoring_signals(
    inputs: &[Input<'_>],
    ticks: &[Duration],
    on: impl FnMut(Wake) -> Flow,
) -> Result<Exit> {
    run_with(inputs, ticks, SignalHandlingMode::Disabled, on)
}

/// A periodic tick the WaitSet wakes on: a timerfd, exact to the nanosecond. iceoryx2's own
/// `attach_interval` is served through the epoll timeout, which it rounds up to whole
/// milliseconds: a 500 µs tick fired every 1 ms and a 2 kHz camera sent its frames in bursts
/// that overflowed the detector's buffer.
#[derive(Debug)]
struct Ticker {
    timer: TimerFd,
    fd: FileDescriptor,
}

impl Ticker {
    fn new(period: Duration) -> Result<Self> {
        let os = |what: &str, e: nix::Error| Error::Os(format!("{what}: {e}"));
        let timer = TimerFd::new(
            ClockId::CLOCK_MONOTONIC,
            TimerFlags::TFD_NONBLOCK | TimerFlags::TFD_CLOEXEC,
        )
        .map_err(|e| os("creating a timerfd", e))?;
        let period = TimeSpec::from_duration(period.max(Duration::from_micros(1)));
        timer
            .set(Expiration::Interval(period), TimerSetTimeFlags::empty())
            .map_err(|e| os("arming a timerfd", e))?;
        // Not owning: the TimerFd closes it.
        let fd = FileDescriptor::non_owning_new(timer.as_fd().as_raw_fd())
            .ok_or_else(|| Error::Os("the timerfd is not a valid descriptor".into()))?;
        Ok(Self { timer, fd })
    }

    /// Consumes the expirations that made the descriptor readable.
    fn acknowledge(&self) {
        // Non-blocking: EAGAIN when a spurious wake found nothing to read.
        let _ = self.timer.wait();
    }
}

impl FileDescriptorBased for Ticker {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for Ticker {}

fn run_with(
    inputs: &[Input<'_>],
    ticks: &[Duration],
    signals: SignalHandlingMode,
    mut on: impl FnMut(Wake) -> Flow,
) -> Result<Exit> {
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(signals)
        .create::<Ipc>()
        .map_err(|e| Error::iox("creating WaitSet", e))?;
    let mut input_guards = Vec::with_capacity(inputs.len());
    for input in inputs {
        let guard = match input.deadline {
            Some(d) => waitset.attach_deadline(input.listener, d),
            None => waitset.attach_notification(input.listener),
        }
        .map_err(|e| Error::iox("attaching a listener", e))?;
        input_guards.push(guard);
    }
    let tickers = ticks
        .iter()
        .map(|p| Ticker::new(*p))
        .collect::<Result<Vec<_>>>()?;
    let mut tick_guards = Vec::with_capacity(ticks.len());
    for ticker in &tickers {
        tick_guards.push(
            waitset
                .attach_notification(ticker)
                .map_err(|e| Error::iox("attaching a tick", e))?,
        );
    }
    let progression = |flow| match flow {
        Flow::Continue => CallbackProgression::Continue,
        Flow::Stop => CallbackProgression::Stop,
    };
    let mut dispatch = |id: WaitSetAttachmentId<Ipc>| {
        for (i, guard) in input_guards.iter().enumerate() {
            if id.has_event_from(guard) {
                // Consume the notifications; the handler reads the samples.
                let _ = inputs[i].listener.try_wait(|_| {});
                return progression(on(Wake::Input(i)));
            }
            if id.has_missed_deadline(guard) {
                return progression(on(Wake::Silent(i)));
            }
        }
        for (i, guard) in tick_guards.iter().enumerate() {
            if id.has_event_from(guard) {
                tickers[i].acknowledge();
                return progression(on(Wake::Tick(i)));
            }
        }
        CallbackProgression::Continue
    };
    loop {
        let result = waitset
            .wait_and_process(&mut dispatch)
            .map_err(|e| Error::iox("WaitSet", e))?;
        match result {
            WaitSetRunResult::TerminationRequest => return Ok(Exit::Signal),
            // Any signal interrupts the wait: SIGCHLD, SIGCONT after a SIGSTOP, a debugger or
            // strace attaching. Only SIGINT/SIGTERM (which iceoryx2's handler records) end it.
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

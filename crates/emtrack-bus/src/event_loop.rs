//! The WaitSet loop every process runs: sleep until an input is notified, an input has been
//! silent past its deadline, or a tick is due; never poll, never sleep to synchronize.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use iceoryx2::waitset::{WaitSetAttachmentId, WaitSetRunResult};
use iceoryx2_bb_posix::signal::SignalHandler;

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
    let mut tick_guards = Vec::with_capacity(ticks.len());
    for period in ticks {
        tick_guards.push(
            waitset
                .attach_interval(*period)
                .map_err(|e| Error::iox("attaching an interval", e))?,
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

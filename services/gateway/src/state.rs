//! What the gateway decides, without Zenoh or iceoryx2: which liveliness tokens to declare and
//! withdraw, what the health query answers, which commands are rate-limited, refused, forwarded
//! or timed out, and which refusals a flood still gets answered. The event loop in `lib.rs` only
//! moves samples between the transports and carries these decisions out, so every decision is
//! unit-tested here with explicit clocks.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use emtrack_msgs::remote::{CommandReply, Health, ProcessHealth, RemoteCommand, RemoteStatus};
use emtrack_msgs::{CommandAck, Status, TrackerCommand, process_state, str_of};

/// A token bucket: `per_second` commands a second, with a burst of as many (at least 1).
#[derive(Debug, Clone)]
pub struct RateLimit {
    tokens: f64,
    per_second: f64,
    last: Instant,
}

impl RateLimit {
    /// A full bucket at `now`.
    pub fn new(per_second: f64, now: Instant) -> Self {
        Self {
            tokens: per_second.max(1.0),
            per_second,
            last: now,
        }
    }

    /// Whether one more command may pass at `now`.
    pub fn allow(&mut self, now: Instant) -> bool {
        let elapsed = now.saturating_duration_since(self.last).as_secs_f64();
        self.tokens = (self.tokens + elapsed * self.per_second).min(self.per_second.max(1.0));
        self.last = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Refusals answered (and logged) per second on each link; the rest of a flood is counted and
/// dropped unanswered, so a flooding peer costs the gateway a counter increment per query
/// instead of a reply and a log line.
pub const REFUSALS_REPLIED_PER_SECOND: u32 = 20;

/// At most `per_second` answers in each one-second window.
#[derive(Debug, Clone)]
pub struct ReplyBudget {
    per_second: u32,
    window: Instant,
    used: u32,
    dropped: u64,
}

impl ReplyBudget {
    /// A fresh window starting at `now`.
    pub fn new(per_second: u32, now: Instant) -> Self {
        Self {
            per_second,
            window: now,
            used: 0,
            dropped: 0,
        }
    }

    /// Whether a refusal at `now` may be answered. When a window closes with refusals left
    /// unanswered, returns how many too, for one log line per window.
    pub fn take(&mut self, now: Instant) -> (bool, Option<u64>) {
        let mut closed = None;
        if now.saturating_duration_since(self.window) >= Duration::from_secs(1) {
            closed = (self.dropped > 0).then_some(self.dropped);
            self.window = now;
            self.used = 0;
            self.dropped = 0;
        }
        if self.used < self.per_second {
            self.used += 1;
            (true, closed)
        } else {
            self.dropped += 1;
            (false, closed)
        }
    }
}

/// One watched process: its last status, when it was heard, whether its token is declared.
#[derive(Debug, Clone)]
struct Watched {
    name: String,
    last: Option<Status>,
    seen: Option<Instant>,
    alive: bool,
}

/// The liveliness of the watched processes: a token per process that runs and reports.
#[derive(Debug, Clone)]
pub struct Liveliness {
    watched: Vec<Watched>,
    timeout: Duration,
}

impl Liveliness {
    /// Watches `processes`; one silent for `timeout` counts as gone.
    pub fn new(processes: &[String], timeout: Duration) -> Self {
        Self {
            watched: processes
                .iter()
                .map(|name| Watched {
                    name: name.clone(),
                    last: None,
                    seen: None,
                    alive: false,
                })
                .collect(),
            timeout,
        }
    }

    /// The name of watched process `i`.
    pub fn name(&self, i: usize) -> &str {
        &self.watched[i].name
    }

    /// Process `i` published `status` at `now`; returns whether its token should now be
    /// declared (it was not, the process has not stopped, and its pid exists).
    pub fn on_status(
        &mut self,
        i: usize,
        status: &Status,
        now: Instant,
        pid_alive: impl Fn(u32) -> bool,
    ) -> bool {
        let w = &mut self.watched[i];
        w.last = Some(*status);
        w.seen = Some(now);
        !w.alive && status.state != process_state::STOPPED && pid_alive(status.pid)
    }

    /// The token of process `i` was declared.
    pub fn declared(&mut self, i: usize) {
        self.watched[i].alive = true;
    }

    /// The processes whose token must go at `now`: stopped, dead, or silent past the timeout.
    /// They count as not alive from here on.
    pub fn expire(&mut self, now: Instant, pid_alive: impl Fn(u32) -> bool) -> Vec<usize> {
        let mut gone = Vec::new();
        for (i, w) in self.watched.iter_mut().enumerate() {
            let dead = w
                .last
                .is_some_and(|s| s.state == process_state::STOPPED || !pid_alive(s.pid))
                || w.seen
                    .is_some_and(|t| now.saturating_duration_since(t) > self.timeout);
            if dead && w.alive {
                w.alive = false;
                gone.push(i);
            }
        }
        gone
    }

    /// Whether process `i`'s last status said it stopped (a clean exit, as at the end of a run),
    /// rather than dying or going silent.
    pub fn stopped(&self, i: usize) -> bool {
        self.watched[i]
            .last
            .is_some_and(|s| s.state == process_state::STOPPED)
    }

    /// What the health query answers.
    pub fn health(&self, vehicle: &str) -> Health {
        Health {
            vehicle: vehicle.to_owned(),
            processes: self
                .watched
                .iter()
                .map(|w| ProcessHealth {
                    process: w.name.clone(),
                    alive: w.alive,
                    status: w.last.as_ref().map(RemoteStatus::from),
                })
                .collect(),
        }
    }
}

/// What to do with a command query from the authenticated link.
#[derive(Debug, Clone, PartialEq)]
pub enum Admission {
    /// Forward it to the estimator with this id; the reply waits for its acknowledgement.
    Forward(TrackerCommand),
    /// Refuse it with this message.
    Refuse(String),
    /// Rate-limited: refuse it, with this message if the reply budget allows (else drop it).
    RateLimited(Option<&'static str>),
}

/// The commands in flight between the authenticated link and the estimator: rate limiting,
/// parsing, ids, acknowledgements and timeouts. `Q` is what answers a command (a Zenoh query
/// in the gateway, anything in tests).
#[derive(Debug)]
pub struct CommandDesk<Q> {
    limiter: RateLimit,
    limited_replies: ReplyBudget,
    timeout: Duration,
    pending: VecDeque<(u64, Q, Instant)>,
    next_id: u64,
    /// Commands the estimator applied.
    pub applied: u64,
    /// Commands refused: malformed, refused by the estimator, or not answered in time.
    pub refused: u64,
    /// Commands refused by the rate limit.
    pub rate_limited: u64,
}

impl<Q> CommandDesk<Q> {
    /// A desk letting `per_second` commands through and waiting `timeout` for each answer.
    pub fn new(per_second: f64, timeout: Duration, now: Instant) -> Self {
        Self {
            limiter: RateLimit::new(per_second, now),
            limited_replies: ReplyBudget::new(REFUSALS_REPLIED_PER_SECOND, now),
            timeout,
            pending: VecDeque::new(),
            next_id: 1,
            applied: 0,
            refused: 0,
            rate_limited: 0,
        }
    }

    /// Decides on a command query carrying `payload`, at `now`.
    pub fn admit(&mut self, payload: &[u8], now: Instant) -> Admission {
        if !self.limiter.allow(now) {
            self.rate_limited += 1;
            let (answer, _) = self.limited_replies.take(now);
            return Admission::RateLimited(answer.then_some("rate limited: too many commands"));
        }
        match RemoteCommand::parse(payload) {
            Ok(command) => {
                let id = self.next_id;
                self.next_id += 1;
                Admission::Forward(command.to_tracker_command(id))
            }
            Err(why) => {
                self.refused += 1;
                Admission::Refuse(why)
            }
        }
    }

    /// The forwarded command `id` waits for its acknowledgement, to be answered through `q`.
    pub fn wait_for_ack(&mut self, id: u64, q: Q, now: Instant) {
        self.pending.push_back((id, q, now + self.timeout));
    }

    /// The forwarded command could not be sent to the estimator.
    pub fn not_forwarded(&mut self) {
        self.refused += 1;
    }

    /// The estimator answered: the query to reply to and the reply, if the command is pending
    /// (an unknown or late id is ignored).
    pub fn on_ack(&mut self, ack: &CommandAck) -> Option<(Q, CommandReply)> {
        let i = self.pending.iter().position(|(id, _, _)| *id == ack.id)?;
        let (_, q, _) = self.pending.remove(i)?;
        let applied = ack.applied == 1;
        if applied {
            self.applied += 1;
        } else {
            self.refused += 1;
        }
        Some((
            q,
            CommandReply {
                applied,
                message: str_of(&ack.message),
            },
        ))
    }

    /// The commands whose answer did not come in time by `now`, oldest first.
    pub fn expire(&mut self, now: Instant) -> Vec<Q> {
        let mut late = Vec::new();
        while self.pending.front().is_some_and(|(_, _, d)| now > *d) {
            if let Some((_, q, _)) = self.pending.pop_front() {
                self.refused += 1;
                late.push(q);
            }
        }
        late
    }

    /// Commands waiting for the estimator.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::{VERSION, command_kind, fixed_str};

    fn status(state: u32, pid: u32) -> Status {
        let mut s = Status::new("detector", state, 1, &[("frames", 3)]);
        s.pid = pid;
        s
    }

    #[test]
    fn the_rate_limit_lets_a_burst_through_then_the_rate() {
        let t0 = Instant::now();
        let mut r = RateLimit::new(5.0, t0);
        assert_eq!((0..7).filter(|_| r.allow(t0)).count(), 5, "a burst of 5");
        assert!(!r.allow(t0 + Duration::from_millis(100)), "half a token");
        assert!(
            r.allow(t0 + Duration::from_millis(200)),
            "one token after 200 ms"
        );
        // Idle for a minute: the bucket holds at most the burst.
        let later = t0 + Duration::from_secs(60);
        assert_eq!((0..10).filter(|_| r.allow(later)).count(), 5);
    }

    #[test]
    fn a_flood_gets_a_budget_of_answers_per_second_and_one_count_of_the_rest() {
        let t0 = Instant::now();
        let mut b = ReplyBudget::new(3, t0);
        let answered: Vec<bool> = (0..10).map(|_| b.take(t0).0).collect();
        assert_eq!(answered.iter().filter(|a| **a).count(), 3);
        let (answer, closed) = b.take(t0 + Duration::from_secs(1));
        assert!(answer);
        assert_eq!(closed, Some(7), "the window's unanswered refusals, once");
        assert_eq!(b.take(t0 + Duration::from_secs(1)).1, None);
    }

    #[test]
    fn a_token_is_declared_once_for_a_live_process_and_withdrawn_when_it_goes() {
        let t0 = Instant::now();
        let mut l = Liveliness::new(&["detector".into()], Duration::from_millis(2500));
        let alive = |_: u32| true;
        assert!(l.on_status(0, &status(process_state::READY, 7), t0, alive));
        l.declared(0);
        assert!(
            !l.on_status(0, &status(process_state::READY, 7), t0, alive),
            "already declared"
        );
        assert!(l.expire(t0 + Duration::from_secs(1), alive).is_empty());
        assert!(l.health("v").processes[0].alive);
        // Silent past the timeout: withdrawn, once.
        let late = t0 + Duration::from_secs(3);
        assert_eq!(l.expire(late, alive), vec![0]);
        assert!(l.expire(late, alive).is_empty());
        assert!(!l.health("v").processes[0].alive);
        // Heard again: declared again.
        assert!(l.on_status(0, &status(process_state::READY, 8), late, alive));
        l.declared(0);
        // A dead pid or a stopped process loses its token at once, and a stopped one is not
        // declared again.
        assert_eq!(l.expire(late, |_| false), vec![0]);
        assert!(!l.on_status(0, &status(process_state::STOPPED, 8), late, alive));
        assert!(!l.on_status(0, &status(process_state::READY, 9), late, |_| false));
        let health = l.health("v");
        assert_eq!(health.vehicle, "v");
        assert_eq!(health.processes[0].process, "detector");
        assert!(health.processes[0].status.is_some());
    }

    fn ack(id: u64, applied: u32) -> CommandAck {
        CommandAck {
            version: VERSION,
            applied,
            id,
            message: fixed_str("track reset"),
        }
    }

    #[test]
    fn commands_are_parsed_numbered_answered_and_timed_out() {
        let t0 = Instant::now();
        let mut desk: CommandDesk<&str> = CommandDesk::new(5.0, Duration::from_millis(500), t0);
        let Admission::Forward(c) = desk.admit(br#""reset""#, t0) else {
            panic!("a reset is forwarded")
        };
        assert_eq!((c.kind, c.id), (command_kind::RESET, 1));
        desk.wait_for_ack(c.id, "first", t0);
        assert!(matches!(
            desk.admit(b"{\"frobnicate\": 1}", t0),
            Admission::Refuse(_)
        ));
        let Admission::Forward(second) = desk.admit(br#""reset""#, t0) else {
            panic!("forwarded")
        };
        assert_eq!(second.id, 2);
        desk.wait_for_ack(second.id, "second", t0);
        // The estimator answers the second; an unknown id is ignored.
        assert!(desk.on_ack(&ack(99, 1)).is_none());
        let (q, reply) = desk.on_ack(&ack(2, 1)).expect("pending");
        assert_eq!(q, "second");
        assert!(reply.applied && reply.message == "track reset");
        assert_eq!(desk.on_ack(&ack(2, 1)), None, "answered once");
        // The first times out.
        assert!(desk.expire(t0 + Duration::from_millis(400)).is_empty());
        assert_eq!(desk.expire(t0 + Duration::from_millis(600)), vec!["first"]);
        assert_eq!(desk.pending(), 0);
        assert_eq!((desk.applied, desk.refused, desk.rate_limited), (1, 2, 0));
        let (_, reply) = {
            let Admission::Forward(c) = desk.admit(br#""reset""#, t0) else {
                panic!()
            };
            desk.wait_for_ack(c.id, "third", t0);
            desk.on_ack(&ack(c.id, 0)).expect("pending")
        };
        assert!(!reply.applied);
        assert_eq!(desk.refused, 3);
    }

    #[test]
    fn a_command_flood_is_rate_limited_and_only_a_budget_of_it_answered() {
        let t0 = Instant::now();
        let mut desk: CommandDesk<()> = CommandDesk::new(5.0, Duration::from_millis(500), t0);
        let outcomes: Vec<Admission> = (0..100).map(|_| desk.admit(br#""reset""#, t0)).collect();
        let forwarded = outcomes
            .iter()
            .filter(|a| matches!(a, Admission::Forward(_)))
            .count();
        let answered = outcomes
            .iter()
            .filter(|a| matches!(a, Admission::RateLimited(Some(_))))
            .count();
        assert_eq!(forwarded, 5);
        assert_eq!(desk.rate_limited, 95);
        assert_eq!(answered, REFUSALS_REPLIED_PER_SECOND as usize);
    }
}

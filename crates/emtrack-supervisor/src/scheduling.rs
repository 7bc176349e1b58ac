//! Per-process scheduling: the policy, real-time priority, niceness and CPU set the launcher
//! gives a child before it runs, and what the kernel says the child got.
//!
//! Linux keeps all four per thread, and a fork copies them from the forking thread; an exec
//! keeps them. So the launcher forks each child from a fresh thread that has first taken on the
//! child's settings ([`spawn_with`]): the child runs from its first instruction (and every
//! thread it starts) with them, nothing of the launcher's own threads changes, and a refusal is
//! the kernel's answer to the launcher's own call, with its errno, before the child exists. No
//! `unsafe` and no helper executable: the policy is set through `thread-priority`'s
//! `pthread_setschedparam`, the CPU set through nix.
//!
//! `lock_memory` cannot be given that way (`mlockall` does not survive an exec): the child
//! locks itself once it is ready ([`emtrack_bus::lock_memory_if_asked`]), told so by
//! [`emtrack_bus::LOCK_MEMORY_ENV`].
//!
//! The kernel's RT throttling (`kernel.sched_rt_runtime_us`, 950 ms of every second by default)
//! is what keeps a real-time process that spins from owning a core; emtrack leaves it on and
//! warns when it is off ([`rt_throttling`]).

use std::process::{Child, Command};

use anyhow::{Result, bail};
use nix::sched::{CpuSet, sched_setaffinity};
use nix::sys::resource::{Resource, getrlimit};
use nix::unistd::Pid;
use serde::{Deserialize, Serialize};
use thread_priority::{
    NormalThreadSchedulePolicy, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
    ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
};

use crate::procfs;

/// A process's scheduling policy (`sched` in a `[[process]]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Policy {
    /// `SCHED_OTHER`: the fair scheduler, weighted by `nice`.
    #[default]
    Other,
    /// `SCHED_FIFO`: runs until it blocks, ahead of every `SCHED_OTHER` thread and of real-time
    /// threads of lower priority.
    Fifo,
    /// `SCHED_RR`: `SCHED_FIFO` with a time slice among threads of equal priority.
    Rr,
}

impl Policy {
    /// The name `/proc/<pid>/stat`'s policy number stands for.
    fn from_kernel(n: u32) -> &'static str {
        match n {
            0 => "other",
            1 => "fifo",
            2 => "rr",
            3 => "batch",
            5 => "idle",
            6 => "deadline",
            _ => "unknown",
        }
    }

    /// Its name in a config (`other`, `fifo`, `rr`).
    pub fn name(self) -> &'static str {
        match self {
            Policy::Other => "other",
            Policy::Fifo => "fifo",
            Policy::Rr => "rr",
        }
    }

    /// Whether this is a real-time policy (takes a `priority`).
    pub fn realtime(self) -> bool {
        self != Policy::Other
    }
}

/// What a process asks for: its `sched`, `priority`, `nice`, `cpu_affinity`, `lock_memory`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Scheduling {
    /// Policy.
    pub policy: Policy,
    /// Real-time priority, 1 to 99 (0 for `other`).
    pub priority: u8,
    /// Niceness, 0 to 19 (under `other`; kept but unused by the real-time policies).
    pub nice: u8,
    /// Cores it may run on; empty: every core the launcher may use.
    pub cpus: Vec<usize>,
    /// `mlockall` once ready.
    pub lock_memory: bool,
}

impl Scheduling {
    /// The policy as a short text (`fifo 44`, `other nice 10`).
    pub fn policy_text(&self) -> String {
        if self.policy.realtime() {
            format!("{} {}", self.policy.name(), self.priority)
        } else {
            format!("other nice {}", self.nice)
        }
    }
}

/// A setting the system refused a process: what, the kernel's reason, and the fix.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Refusal {
    /// The setting (`sched fifo 44`, `cpu_affinity [3]`, `lock_memory`).
    pub setting: String,
    /// Why, with the kernel's error and what the launcher lacks.
    pub reason: String,
    /// What grants it.
    pub fix: String,
}

/// Forks `command` from a fresh thread that has taken on `s` first (see the module docs), so
/// the child starts with them. A setting the kernel refuses is a [`Refusal`] and the child
/// starts without it (a refused real-time policy leaves it under `other` with its `nice`),
/// unless `required`: then nothing is started and the error lists every refusal.
pub fn spawn_with(
    s: &Scheduling,
    required: bool,
    command: &mut Command,
) -> Result<(Child, Vec<Refusal>)> {
    std::thread::scope(|scope| {
        scope
            .spawn(|| {
                let refusals = take_on(s);
                if required && !refusals.is_empty() {
                    bail!(
                        "refused, and `run.require_scheduling` is set: {}",
                        refusals
                            .iter()
                            .map(|r| format!("{}: {} (fix: {})", r.setting, r.reason, r.fix))
                            .collect::<Vec<_>>()
                            .join("; ")
                    );
                }
                Ok((command.spawn()?, refusals))
            })
            .join()
            .map_err(|_| anyhow::anyhow!("the spawning thread panicked"))?
    })
}

/// Gives the calling thread `s`'s CPU set, niceness and policy; returns what was refused.
pub fn take_on(s: &Scheduling) -> Vec<Refusal> {
    let mut refused = Vec::new();
    if !s.cpus.is_empty()
        && let Err(r) = set_cpus(&s.cpus)
    {
        refused.push(r);
    }
    // `other` at the niceness first: it is also what a refused real-time policy leaves.
    if let Err(r) = set_policy(Policy::Other, 0, s.nice) {
        refused.push(r);
    }
    if s.policy.realtime()
        && let Err(r) = set_policy(s.policy, s.priority, s.nice)
    {
        refused.push(r);
    }
    refused
}

fn set_cpus(cpus: &[usize]) -> std::result::Result<(), Refusal> {
    let setting = format!("cpu_affinity {cpus:?}");
    let mut set = CpuSet::new();
    for &cpu in cpus {
        set.set(cpu).map_err(|e| Refusal {
            setting: setting.clone(),
            reason: format!("core {cpu}: {e}"),
            fix: "list cores this machine has (nproc)".into(),
        })?;
    }
    sched_setaffinity(Pid::from_raw(0), &set).map_err(|e| Refusal {
        setting,
        reason: format!(
            "sched_setaffinity: {e}: none of those cores is in the launcher's own CPU set ({})",
            own_cpus()
        ),
        fix: "list cores the launcher may run on (its cgroup's cpuset, `taskset -p <pid>`)".into(),
    })
}

/// The thread-priority value that its mapping of `other` turns into niceness `nice` (it maps
/// 0–99 onto the niceness range 19 to −20; every niceness 0–19 is reached: the unit test).
fn nice_value(nice: u8) -> Option<ThreadPriority> {
    let policy = ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other);
    (0..=99u8).rev().find_map(|p| {
        let value = ThreadPriority::Crossplatform(ThreadPriorityValue::try_from(p).ok()?);
        (value.to_posix(policy).ok()? == i32::from(nice)).then_some(value)
    })
}

fn set_policy(policy: Policy, priority: u8, nice: u8) -> std::result::Result<(), Refusal> {
    let (setting, value, kind) = match policy {
        Policy::Other => (
            format!("nice {nice}"),
            nice_value(nice),
            ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
        ),
        Policy::Fifo | Policy::Rr => (
            format!("sched {} {priority}", policy.name()),
            ThreadPriorityValue::try_from(priority)
                .ok()
                .map(ThreadPriority::Crossplatform),
            ThreadSchedulePolicy::Realtime(if policy == Policy::Fifo {
                RealtimeThreadSchedulePolicy::Fifo
            } else {
                RealtimeThreadSchedulePolicy::RoundRobin
            }),
        ),
    };
    let Some(value) = value else {
        return Err(Refusal {
            setting,
            reason: "not a value of the policy".into(),
            fix: "`priority` 1 to 99, `nice` 0 to 19".into(),
        });
    };
    set_thread_priority_and_policy(thread_native_id(), value, kind).map_err(|e| {
        let errno = match e {
            thread_priority::Error::OS(n) => Some(n),
            _ => None,
        };
        let error = errno.map_or_else(
            || e.to_string(),
            |n| std::io::Error::from_raw_os_error(n).to_string(),
        );
        let (reason, fix) = if policy.realtime() {
            why_no_realtime(priority, Some(&error))
        } else {
            (
                format!("setpriority: {error}: below the launcher's own niceness"),
                "start the launcher at niceness 0".into(),
            )
        };
        Refusal {
            setting,
            reason,
            fix,
        }
    })
}

/// What the system would refuse a process asking for `s`, judged from this process's own
/// capabilities and limits (for `emtrack run --check`, before anything runs). A kernel that
/// refuses for another reason (a cgroup without real-time budget) shows only at the start.
pub fn preflight(s: &Scheduling) -> Vec<Refusal> {
    let mut refused = Vec::new();
    if s.policy.realtime() {
        let (cap, limit) = realtime_permission();
        if !cap && limit < u64::from(s.priority) {
            let (reason, fix) = why_no_realtime(s.priority, None);
            refused.push(Refusal {
                setting: format!("sched {} {}", s.policy.name(), s.priority),
                reason,
                fix,
            });
        }
    }
    if s.lock_memory {
        refused.extend(why_no_memory_lock());
    }
    refused
}

/// Why the kernel refused (or, without its `error`, would refuse) a real-time policy, and what
/// grants it.
fn why_no_realtime(priority: u8, error: Option<&str>) -> (String, String) {
    let (cap, limit) = realtime_permission();
    let call = error.map_or(String::new(), |e| format!("sched_setscheduler: {e}: "));
    let reason = if cap || limit >= u64::from(priority) {
        format!(
            "{call}although the launcher has {}, the kernel refuses: its cgroup has no \
             real-time budget (cgroup v1 `cpu.rt_runtime_us` 0 with CONFIG_RT_GROUP_SCHED)",
            if cap {
                "CAP_SYS_NICE".to_owned()
            } else {
                format!("RLIMIT_RTPRIO {limit}")
            }
        )
    } else {
        format!(
            "{call}the launcher has no CAP_SYS_NICE and its RLIMIT_RTPRIO is {limit}, below \
             {priority}"
        )
    };
    let fix = if cap || limit >= u64::from(priority) {
        "give the service's cgroup a real-time budget, or run it outside that cgroup".to_owned()
    } else {
        format!(
            "run under config/systemd/emtrack.service (LimitRTPRIO={priority} or more), or raise \
             the user's limit (`emtrack - rtprio {priority}` in /etc/security/limits.d/, or \
             `ulimit -r {priority}` before `emtrack run`)"
        )
    };
    (reason, fix)
}

/// What lets this process give a real-time policy: CAP_SYS_NICE, and its RLIMIT_RTPRIO (the
/// highest priority it may give without the capability).
fn realtime_permission() -> (bool, u64) {
    (
        has_capability(CAP_SYS_NICE),
        getrlimit(Resource::RLIMIT_RTPRIO).map_or(0, |(soft, _)| soft),
    )
}

/// `CAP_SYS_NICE`'s bit in the capability sets.
pub const CAP_SYS_NICE: u32 = 23;
/// `CAP_IPC_LOCK`'s bit.
pub const CAP_IPC_LOCK: u32 = 14;

/// Whether this process has capability `bit` in its effective set (`/proc/self/status`).
pub fn has_capability(bit: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << bit) != 0)
}

/// Why a child will not be able to lock its memory, if it will not: `mlockall(MCL_CURRENT |
/// MCL_FUTURE)` is only asked for with `CAP_IPC_LOCK` or an unlimited `RLIMIT_MEMLOCK`, since
/// under a finite limit every later allocation past it would fail in a running process.
pub fn why_no_memory_lock() -> Option<Refusal> {
    let limit = getrlimit(Resource::RLIMIT_MEMLOCK).map_or(0, |(soft, _)| soft);
    if has_capability(CAP_IPC_LOCK) || limit == nix::sys::resource::RLIM_INFINITY {
        return None;
    }
    Some(Refusal {
        setting: "lock_memory".into(),
        reason: format!(
            "the launcher has no CAP_IPC_LOCK and RLIMIT_MEMLOCK is {} kB, not unlimited",
            limit / 1024
        ),
        fix: "run under config/systemd/emtrack.service (LimitMEMLOCK=infinity), or \
              `ulimit -l unlimited` before `emtrack run`"
            .into(),
    })
}

/// The kernel's RT throttling, `(runtime, period)` µs; runtime −1 is off.
pub fn rt_throttling() -> Option<(i64, i64)> {
    let read = |name: &str| -> Option<i64> {
        std::fs::read_to_string(format!("/proc/sys/kernel/{name}"))
            .ok()?
            .trim()
            .parse()
            .ok()
    };
    Some((read("sched_rt_runtime_us")?, read("sched_rt_period_us")?))
}

fn own_cpus() -> String {
    procfs::status_field(std::process::id(), "Cpus_allowed_list:").unwrap_or_default()
}

/// What the kernel says a process runs with: its main thread's policy, priority and niceness
/// (`/proc/<pid>/stat`), its CPU set and locked memory (`/proc/<pid>/status`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InEffect {
    /// `other`, `fifo`, `rr`, ...
    pub policy: String,
    /// Real-time priority (0 under `other`).
    pub priority: u32,
    /// Niceness.
    pub nice: i32,
    /// `Cpus_allowed_list`, e.g. `0-1`.
    pub cpus: String,
    /// `VmLck`, kB.
    pub memory_locked_kb: u64,
}

impl InEffect {
    /// Reads it for `pid`.
    pub fn of(pid: u32) -> Option<Self> {
        let stat = procfs::Stat::of(pid)?;
        Some(Self {
            policy: Policy::from_kernel(stat.number(41)? as u32).to_owned(),
            priority: stat.number(40)? as u32,
            nice: stat.number(19)? as i32,
            cpus: procfs::status_field(pid, "Cpus_allowed_list:")?,
            memory_locked_kb: procfs::status_kb(pid, "VmLck:").unwrap_or(0),
        })
    }

    /// How it falls short of `asked`, one line per setting; empty when it does not.
    pub fn shortfall(&self, asked: &Scheduling) -> Vec<String> {
        let mut short = Vec::new();
        let policy_ok = self.policy == asked.policy.name()
            && (!asked.policy.realtime() || self.priority == u32::from(asked.priority))
            && (asked.policy.realtime() || self.nice == i32::from(asked.nice));
        if !policy_ok {
            short.push(format!(
                "asked {}, runs {}",
                asked.policy_text(),
                if self.policy == "other" {
                    format!("other nice {}", self.nice)
                } else {
                    format!("{} {}", self.policy, self.priority)
                }
            ));
        }
        if !asked.cpus.is_empty() && parse_cpu_list(&self.cpus) != Some(sorted(&asked.cpus)) {
            short.push(format!(
                "asked cpu_affinity {:?}, runs on {}",
                asked.cpus, self.cpus
            ));
        }
        if asked.lock_memory && self.memory_locked_kb == 0 {
            short.push("asked lock_memory, no memory locked".into());
        }
        short
    }
}

fn sorted(cpus: &[usize]) -> Vec<usize> {
    let mut v = cpus.to_vec();
    v.sort_unstable();
    v.dedup();
    v
}

/// `0-2,4` → `[0, 1, 2, 4]`.
pub(crate) fn parse_cpu_list(list: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in list.split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => cpus.extend(a.parse::<usize>().ok()?..=b.parse().ok()?),
            None => cpus.push(part.parse().ok()?),
        }
    }
    Some(sorted(&cpus))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_niceness_of_a_process_is_reached_exactly() {
        let other = ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other);
        for nice in 0..=19u8 {
            let value = nice_value(nice).unwrap_or_else(|| panic!("nice {nice} unreachable"));
            assert_eq!(value.to_posix(other).ok(), Some(i32::from(nice)));
        }
    }

    #[test]
    fn a_thread_given_a_niceness_has_it_and_its_child_process_inherits_it() {
        let asked = Scheduling {
            nice: 7,
            cpus: vec![0],
            ..Scheduling::default()
        };
        let (mut child, refused) =
            spawn_with(&asked, true, Command::new("sleep").arg("5")).expect("spawned");
        let seen = InEffect::of(child.id()).expect("readable");
        let _ = child.kill();
        let _ = child.wait();
        assert!(refused.is_empty(), "{refused:?}");
        assert_eq!((seen.policy.as_str(), seen.nice), ("other", 7), "{seen:?}");
        assert_eq!(seen.cpus, "0");
        assert!(
            seen.shortfall(&asked).is_empty(),
            "{:?}",
            seen.shortfall(&asked)
        );
        let more = Scheduling { nice: 8, ..asked };
        assert_eq!(
            seen.shortfall(&more),
            ["asked other nice 8, runs other nice 7"]
        );
    }

    #[test]
    fn cpu_lists_are_read_as_the_kernel_writes_them() {
        assert_eq!(parse_cpu_list("0-2,4"), Some(vec![0, 1, 2, 4]));
        assert_eq!(parse_cpu_list("1"), Some(vec![1]));
        assert_eq!(parse_cpu_list("x"), None);
    }
}

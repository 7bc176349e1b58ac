//! A live process's account in the kernel's own words: the numbered fields of
//! `/proc/<pid>/stat` and the named lines of `/proc/<pid>/status` (proc(5)). The launcher's CPU
//! figures, its read-back of each process's scheduling and the bench's memory figures all read
//! them here.

/// The fields of `/proc/<pid>/stat`, numbered as in proc(5) (1: pid, 2: comm, 3: state, ...).
pub struct Stat(Vec<String>);

impl Stat {
    /// Reads it; `None` if the process is gone.
    pub fn of(pid: u32) -> Option<Self> {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        // The fields after the parenthesized command name, which may contain spaces: field 3 on.
        let rest = &stat[stat.rfind(')')? + 2..];
        Some(Self(rest.split_whitespace().map(str::to_owned).collect()))
    }

    /// Field `n` (3 or more) as a number.
    pub fn number(&self, n: usize) -> Option<i64> {
        self.0.get(n.checked_sub(3)?)?.parse().ok()
    }
}

/// The value of line `name` (e.g. `VmLck:`) of `/proc/<pid>/status`, trimmed.
pub fn status_field(pid: u32, name: &str) -> Option<String> {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix(name).map(|v| v.trim().to_owned()))
}

/// A `kB` line of `/proc/<pid>/status` (`VmRSS:`, `VmLck:`, ...), kB.
pub fn status_kb(pid: u32, name: &str) -> Option<u64> {
    status_field(pid, name)?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_reads_as_the_kernel_writes_it() {
        let pid = std::process::id();
        let stat = Stat::of(pid).expect("stat");
        // Field 4 is the parent's pid; field 19 the niceness.
        assert_eq!(
            stat.number(4),
            Some(i64::from(std::os::unix::process::parent_id()))
        );
        assert!(stat.number(19).is_some_and(|n| (-20..=19).contains(&n)));
        assert_eq!(
            stat.number(2),
            None,
            "the command name is not a number field"
        );
        assert!(status_kb(pid, "VmRSS:").is_some_and(|kb| kb > 0));
        assert_eq!(status_field(pid, "Pid:"), Some(pid.to_string()));
    }
}

//! `lock_memory`: a process started by `emtrack run` with `lock_memory = true` locks every page
//! it has and will have in RAM once it is ready, so that no page fault (a first touch, a page
//! reclaimed under memory pressure) stalls a frame on the hot path.
//!
//! The launcher cannot do it for the process: `mlockall` does not survive an exec. It sets
//! [`LOCK_MEMORY_ENV`] only where locking cannot go wrong later (CAP_IPC_LOCK or an unlimited
//! RLIMIT_MEMLOCK: under a finite limit, `MCL_FUTURE` would make every allocation past it fail
//! in the running process) and reads the result back from `/proc/<pid>/status` (`VmLck`).

use nix::sys::mman::{MlockAllFlags, mlockall};

use crate::error::{Error, Result};

/// Environment variable through which `emtrack run` asks a process to lock its memory: `1`
/// (a failure is a warning) or `required` (a failure stops the process).
pub const LOCK_MEMORY_ENV: &str = "EMTRACK_LOCK_MEMORY";

/// Locks the process's memory, current and future, if [`LOCK_MEMORY_ENV`] asks for it; called
/// by [`crate::StatusReporter::ready`], after the ports (and their shared memory) are open.
pub fn lock_memory_if_asked() -> Result<()> {
    let Ok(asked) = std::env::var(LOCK_MEMORY_ENV) else {
        return Ok(());
    };
    match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
        Ok(()) => {
            tracing::info!("memory locked (mlockall): no page fault on the hot path");
            Ok(())
        }
        Err(e) => {
            let why = format!(
                "lock_memory: mlockall refused: {e} (needs CAP_IPC_LOCK or an unlimited \
                 RLIMIT_MEMLOCK: LimitMEMLOCK=infinity in the systemd unit)"
            );
            if asked == "required" {
                return Err(Error::Os(why));
            }
            tracing::warn!("{why}; running unlocked");
            Ok(())
        }
    }
}

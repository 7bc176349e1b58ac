//! Nodes, dead-node cleanup and removal of a finished run's files.

use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::prelude::{CallbackProgression, NodeName, SignalHandlingMode};

use crate::Ipc;
use crate::config::BusConfig;
use crate::error::{Error, Result};

/// Makes the run's iceoryx2 global management segment owner-only. iceoryx2 creates it
/// readable and writable by everyone (0666: it holds the node counter of the whole domain, which
/// processes of other users may share); an emtrack run's processes all run as one user, and a
/// world-writable segment would let any local user corrupt the counter. Every process calls
/// this after creating its node; it is idempotent, and a failure is logged, not fatal.
fn restrict_global_segment(prefix: &str) {
    use std::os::unix::fs::PermissionsExt;
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(prefix) && name.ends_with(".global_mgmt")) {
            continue;
        }
        let path = entry.path();
        let Ok(meta) = entry.metadata() else { continue };
        if meta.permissions().mode() & 0o077 == 0 {
            continue;
        }
        if let Err(e) = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)) {
            tracing::warn!(path = %path.display(), "cannot make the segment owner-only: {e}");
        }
    }
}

/// Creates the node of process `name` on `bus`, after removing the resources of any node of
/// this bus whose process died without cleaning up (a SIGKILLed predecessor, typically), so a
/// restarted process can re-create its ports.
///
/// iceoryx2 handles SIGINT and SIGTERM for the node: a WaitSet loop returns on either, which is
/// how every emtrack process stops cleanly.
pub fn create_node(bus: &BusConfig, name: &str) -> Result<Node<Ipc>> {
    let config = bus.iceoryx2_config()?;
    let cleaned = remove_dead_nodes(bus)?;
    if cleaned > 0 {
        tracing::info!(cleaned, "removed the resources of dead nodes");
    }
    let node_name = NodeName::new(name).map_err(|e| Error::InvalidName {
        what: "node name",
        value: name.to_owned(),
        detail: format!("{e:?}"),
    })?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| Error::iox(format!("creating node {name}"), e))?;
    restrict_global_segment(&bus.iceoryx2_prefix);
    Ok(node)
}

/// Removes every file of a run's prefix from `/dev/shm` and from iceoryx2's root directory
/// (`/tmp/iceoryx2`). Call it only when every process of the run has exited: iceoryx2 itself
/// deliberately keeps a small management segment per prefix, and a crashed process may leave
/// more. Returns the number of files removed.
///
/// A prefix can be shared on purpose (a vehicle's fixed prefix, with a logger or a second planner
/// started outside the launcher). So while any node of the prefix is still alive, or cannot be
/// told dead, nothing is removed: those files are still in use.
pub fn remove_run_files(bus: &BusConfig) -> Result<usize> {
    let config = bus.iceoryx2_config()?;
    let mut in_use = 0usize;
    Node::<Ipc>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => {
                let _ = view.try_remove_stale_resources();
            }
            NodeState::Alive(_) | NodeState::Inaccessible(_) => in_use += 1,
            NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| Error::iox("listing nodes", e))?;
    if in_use > 0 {
        tracing::info!(
            prefix = %bus.iceoryx2_prefix,
            nodes = in_use,
            "iceoryx2 files left in place: other live nodes still use the prefix"
        );
        return Ok(0);
    }
    let prefix = bus.iceoryx2_prefix.as_str();
    let root = std::path::PathBuf::from(config.global.root_path().to_string());
    let mut removed = 0;
    for dir in [std::path::PathBuf::from("/dev/shm"), root] {
        removed += remove_prefixed(&dir, prefix);
    }
    Ok(removed)
}

fn remove_prefixed(dir: &std::path::Path, prefix: &str) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let path = entry.path();
        let Ok(kind) = entry.file_type() else {
            continue;
        };
        if kind.is_dir() {
            removed += remove_prefixed(&path, prefix);
        } else if entry.file_name().to_string_lossy().starts_with(prefix)
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// Removes the resources of every dead node of `bus` (a process of the run that died without
/// cleaning up): its ports disappear from the services, so publishers stop delivering into a
/// dead subscriber's queue. Returns how many nodes were removed.
pub fn remove_dead_nodes(bus: &BusConfig) -> Result<usize> {
    let config = bus.iceoryx2_config()?;
    let mut cleaned = 0usize;
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| Error::iox("listing nodes", e))?;
    Ok(cleaned)
}

//! emtrack's end-to-end tests, one binary: each module starts the real binaries (at most two
//! pipelines at a time, `emtrack_tests::pipeline_slot`, each on its own iceoryx2 prefix and
//! namespace) and checks what they print, count and write. One binary instead of one per
//! file: each links iceoryx2 and the harness once, not nine times (CONTRIBUTING.md, "Build
//! budget").

mod bench;
mod camera;
mod candidates;
mod docs;
mod house;
mod mavlink;
mod multitarget;
mod pipeline;
mod pursuit;
mod recorder;
mod remote;
mod replay;
mod sim_command;
mod stonesoup;

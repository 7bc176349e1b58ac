//! `emtrack-recorder`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "recorder",
        "emtrack flight recorder: every stream of the run into an MCAP file",
        |args, name| emtrack_recorder::run(&args.config, name),
    )
}

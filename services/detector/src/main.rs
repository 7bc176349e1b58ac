//! `emtrack-detector`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "detector",
        "emtrack detector process: flare detection, one measurement per frame",
        |args, name| emtrack_detector::run(&args.config, name),
    )
}

//! `emtrack-estimator`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "estimator",
        "emtrack estimator process: bearing-strength tracking, one estimate per measurement",
        |args, name| emtrack_estimator::run(&args.config, name),
    )
}

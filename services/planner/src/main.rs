//! `emtrack-planner`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "planner",
        "emtrack example consumer: pursuit guidance from the estimates",
        |args, name| emtrack_planner::run(&args.config, name),
    )
}

//! `emtrack-vehicle`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "vehicle",
        "emtrack vehicle process: the sensor pose, and the planner's commands flown",
        |args, name| emtrack_vehicle::run(&args.config, name),
    )
}

//! `emtrack-camera`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "camera",
        "emtrack camera process: frames into shared memory, sensor poses, simulation truth",
        |args, name| emtrack_camera::run(&args.config, name),
    )
}

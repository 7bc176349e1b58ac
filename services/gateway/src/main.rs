//! `emtrack-gateway`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "gateway",
        "emtrack gateway: estimates, status and liveliness on Zenoh; authenticated commands",
        |args, name| emtrack_gateway::run(&args.config, name),
    )
}

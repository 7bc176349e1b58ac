//! `emtrack-vehicle`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service::serve::<emtrack_vehicle::Vehicle>()
}

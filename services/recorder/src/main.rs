//! `emtrack-recorder`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service::serve::<emtrack_recorder::RecorderService>()
}

//! `emtrack-peak-detector`: see the crate docs.

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "peak-detector",
        "emtrack brightest-pixel detector (the paper's): a drop-in replacement of emtrack-detector",
        |args, name| emtrack_peak_detector::run(&args.config, name),
    )
}

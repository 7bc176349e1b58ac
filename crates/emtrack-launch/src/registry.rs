//! The executables of the workspace that run on the service skeleton (`emtrack_bus::service`):
//! the launcher checks their tables by asking them (`--check`), and finds the processes that
//! play a part it observes (the vehicle and the planner of a pursuit) by their executable. A
//! new service is added here, once; a test fails while a service binary of the workspace is
//! missing from the list.

use std::path::Path;

use emtrack_supervisor::{ProcessSpec, RunConfig};

/// The camera.
pub const CAMERA: &str = "emtrack-camera";
/// The detector.
pub const DETECTOR: &str = "emtrack-detector";
/// The paper's brightest-pixel front end.
pub const PEAK_DETECTOR: &str = "emtrack-peak-detector";
/// The estimator.
pub const ESTIMATOR: &str = "emtrack-estimator";
/// The planner.
pub const PLANNER: &str = "emtrack-planner";
/// The gateway.
pub const GATEWAY: &str = "emtrack-gateway";
/// The vehicle.
pub const VEHICLE: &str = "emtrack-vehicle";
/// The flight recorder.
pub const RECORDER: &str = "emtrack-recorder";

/// Every service executable.
pub const SERVICES: [&str; 8] = [
    CAMERA,
    DETECTOR,
    PEAK_DETECTOR,
    ESTIMATOR,
    PLANNER,
    GATEWAY,
    VEHICLE,
    RECORDER,
];

/// The service `executable` (a name or a path to one) is, if it is one.
pub fn service(executable: &str) -> Option<&'static str> {
    let name = Path::new(executable).file_name()?.to_str()?;
    SERVICES.iter().copied().find(|s| *s == name)
}

/// The first process of `config` that runs the service `executable`.
pub fn process_of<'c>(config: &'c RunConfig, executable: &str) -> Option<&'c ProcessSpec> {
    config
        .processes
        .iter()
        .find(|p| service(&p.executable) == Some(executable))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `[[bin]]` of a crate under `services/` is a registered service, and every
    /// registered service is one: a service added without registering it would have its table
    /// go unchecked by `emtrack run --check`.
    #[test]
    fn every_service_binary_of_the_workspace_is_registered() {
        let services = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../services");
        let mut found = Vec::new();
        for entry in std::fs::read_dir(&services).expect("services/") {
            let manifest = entry.expect("an entry").path().join("Cargo.toml");
            let Ok(text) = std::fs::read_to_string(&manifest) else {
                continue;
            };
            let toml: toml::Table = toml::from_str(&text).expect("a manifest");
            for bin in toml
                .get("bin")
                .and_then(|b| b.as_array())
                .into_iter()
                .flatten()
            {
                let name = bin["name"].as_str().expect("a bin name").to_owned();
                assert!(
                    service(&name).is_some(),
                    "{}: binary `{name}` is not in emtrack_launch::registry::SERVICES",
                    manifest.display()
                );
                found.push(name);
            }
        }
        found.sort();
        let mut registered: Vec<String> = SERVICES.iter().map(|s| (*s).to_owned()).collect();
        registered.sort();
        assert_eq!(found, registered, "registered services without a binary");
        assert_eq!(
            service("../target/release/emtrack-detector"),
            Some(DETECTOR)
        );
        assert_eq!(service("python3"), None);
    }
}

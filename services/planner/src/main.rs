//! `emtrack-planner`: see the crate docs. The same binary runs on the vehicle (an iceoryx2
//! service) and on a ground station (`source = "zenoh"`, a Zenoh client of the vehicle).

use std::path::Path;
use std::process::ExitCode;

use emtrack_bus::service::{exit_code, parse_args, serve_args};
use emtrack_planner::{Planner, PlannerConfig, Source, run_remote};

fn main() -> ExitCode {
    let args = parse_args::<Planner>();
    if !args.check
        && let Ok(config) = emtrack_bus::load_config::<PlannerConfig>(&args.config)
        && config.source == Source::Zenoh
        && let Some(remote) = &config.remote
    {
        emtrack_bus::init_logging(args.name.as_deref().unwrap_or("planner"));
        let checked = <Planner as emtrack_bus::service::Service>::check(&config, Path::new("."));
        return exit_code(checked.and_then(|()| run_remote(&config, remote)));
    }
    // Everything else, a config that does not load included, is the service's to run or refuse.
    serve_args::<Planner>(args)
}

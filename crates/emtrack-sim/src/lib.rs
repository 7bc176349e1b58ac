//! emtrack's simulator: the paper's scenarios (and a 3-D pursuit), truth drawn as the paper does
//! or from the filters' own model, the paper's measurement noise, and a seeded Monte Carlo
//! runner that scores every estimator against the truth and the posterior Cramér–Rao bound.
//!
//! It also renders the camera image of the scene ([`render`]) for the simulated camera (its
//! settings: [`camera`]), and runs the pursuit's closed loop as a Monte Carlo ([`closed_loop`]:
//! the estimator's fusion stage, the planner's guidance and the vehicle's gate and multirotor,
//! in one process).
//!
//! Like `emtrack-core` it does no I/O and reads no clock; `emtrack sim` prints and plots what it
//! computes.

#![forbid(unsafe_code)]

pub mod camera;
pub mod closed_loop;
pub mod emitter;
pub mod error;
pub mod image_scene;
pub mod montecarlo;
pub mod render;
pub mod scenario;
pub mod scene;
pub mod scene_study;
pub mod scripted;
pub mod truth;

pub use emitter::EmitterPath;
pub use error::{Error, Result};
pub use montecarlo::{FilterSeries, FilterSummary, MonteCarloConfig, MonteCarloReport, run};
pub use scenario::{Scenario, ScenarioKind};
pub use scripted::{ScriptConfig, ScriptedSensor};
pub use truth::TruthMode;

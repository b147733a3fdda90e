//! Closed-loop navigation evaluation in the generated scenes: the robot renders RGB + depth
//! at its camera, the engine proposes K candidate paths, the geometry module lifts and
//! scores them, the robot tracks the selected one for one planning period, and so on until
//! it reaches the goal, collides or runs out of time. Baselines and ablations run in the
//! same loop. A tool crate: the engine does not depend on it.
//!
//! - [`suite`]: scenario suites as JSON data (scenes, seeds, policies, settings);
//! - [`world`]: one scenario's scene, start and goal, and obstacle clearance;
//! - [`robot`]: the unicycle (ugv) and holonomic (uav) models that integrate the
//!   navigator's velocity commands;
//! - [`sensors`]: depth noise, range and dropout, colour noise and blur, odometry drift and
//!   latency, each off by default (`"sensors": "realistic"` turns them on);
//! - [`oracle`]: A* on the true geometry, the check that a suite is passable;
//! - [`policy`]: which planner proposes (the diffusion model through the navigator, the
//!   baselines: potential field on the teacher map, straight line, oracle);
//! - [`episode`]: the world's loop around the crate's `Navigator` (every decision and
//!   velocity command is the navigator's) and its per-episode metrics;
//! - [`report`]: tables (report.md), per-episode CSV and top-down PNG plots.

pub mod clearance;
pub mod episode;
pub mod oracle;
pub mod policy;
pub mod reach;
pub mod report;
pub mod robot;
pub mod run;
pub mod sensors;
pub mod suite;
pub mod world;

pub use episode::{run_episode, EpisodeResult, Outcome};
pub use run::run_suite;
pub use suite::Suite;

/// Errors of the evaluation: each names what was wrong and what to do.
#[derive(Debug, Clone, PartialEq)]
pub struct Error(pub String);

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Error {}

impl From<embodied_diffusion::Error> for Error {
    fn from(e: embodied_diffusion::Error) -> Self {
        Error(e.to_string())
    }
}

impl From<embodied_diffusion_scenes::Error> for Error {
    fn from(e: embodied_diffusion_scenes::Error) -> Self {
        Error(e.to_string())
    }
}

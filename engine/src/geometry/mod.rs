//! Geometry after the network: heatmaps -> ordered waypoints -> 3D through depth and a
//! pinhole camera -> (optionally) candidates bent clear of obstacles -> candidate scoring by
//! goal progress and an artificial potential field; the traversability map's keep-out
//! points beside the depth's obstacles.
//! Host-side and independent of the GPU; glam for the math.

pub mod camera;
pub mod cloud;
pub mod keep_out;
pub mod plan;
pub mod refine;
pub mod scoring;
pub mod waypoints;

pub use camera::{
    camera_to_base_from_state, camera_to_world, goal_cell, goal_view, map_to_pixel, DepthEncoding,
    DepthImage, DepthLayout, DepthRange, Intrinsics,
};
pub use cloud::{point_cloud, CloudOptions};
pub use keep_out::{keep_out_points, KeepOutOptions};
pub use plan::{
    plan_paths, plan_paths_among, project_cell, CandidatePlan, CandidateStatus, Mobility, Plan,
    PlanOptions, ProjectionOptions,
};
pub use refine::{refine_path, RefineOptions};
pub use scoring::{score_path, CandidateScore, ScoreOptions};
pub use waypoints::{heatmap_waypoints, NoPath, WaypointOptions, Waypoints};

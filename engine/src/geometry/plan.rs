//! From K candidate heatmaps to one chosen 3D path: waypoints per heatmap, projected onto
//! the depth image into the base frame, scored against the obstacle points, best selected.

use glam::{Affine3A, Vec2, Vec3};

use super::camera::{
    map_to_pixel, validate_depth, validate_extrinsics, DepthImage, DepthRange, Intrinsics,
};
use super::cloud::{point_cloud, CloudOptions};
use super::refine::{refine_path, RefineOptions};
use super::scoring::{score_path, CandidateScore, ScoreOptions};
use super::waypoints::{heatmap_waypoints, NoPath, WaypointOptions, Waypoints};
use crate::error::{Error, Result};

/// How the robot moves, which decides what counts as an obstacle and where its path lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum Mobility {
    /// Walks or drives on the floor (quadruped, UGV): the floor is not an obstacle, the path
    /// lies on the floor where the heatmap's pixels see it.
    Ground,
    /// Flies (UAV): everything is an obstacle; each waypoint stops short of the surface its
    /// pixel sees by a standoff.
    Aerial,
}

impl Mobility {
    /// The mobility of the built-in embodiments: `uav` flies, the others walk.
    pub fn of_embodiment(name: &str) -> Mobility {
        if name.eq_ignore_ascii_case("uav") || name.eq_ignore_ascii_case("drone") {
            Mobility::Aerial
        } else {
            Mobility::Ground
        }
    }

    /// Where every path starts, in the base frame: on the floor below the camera for ground
    /// robots, at the camera for drones.
    pub fn path_origin(self, camera_to_base: &Affine3A) -> Vec3 {
        match self {
            Mobility::Ground => Vec3::new(
                camera_to_base.translation.x,
                camera_to_base.translation.y,
                0.0,
            ),
            Mobility::Aerial => camera_to_base.translation.into(),
        }
    }
}

/// How a map cell is lifted to 3D.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct ProjectionOptions {
    /// Radius (pixels) of the window whose median valid depth is taken; doubled up to three
    /// times when the window holds no valid depth.
    pub window_radius: usize,
    /// Depths used.
    pub range: DepthRange,
    /// Pull each point back toward the camera along its ray by this much (metres).
    pub standoff: f32,
}

impl Default for ProjectionOptions {
    fn default() -> Self {
        ProjectionOptions {
            window_radius: 2,
            range: DepthRange::default(),
            standoff: 0.0,
        }
    }
}

/// How candidates are lifted, checked and scored.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields)
)]
pub struct PlanOptions {
    /// Ground robot or drone: which points are obstacles and how waypoints are lifted.
    pub mobility: Mobility,
    /// Drones: every waypoint keeps the camera's height (x and y come from the depth image).
    /// A drone in altitude hold flies its path level; lifted as they are, the waypoints of
    /// a path drawn over the floor ahead would dive to the floor. Ignored for ground robots.
    pub hold_altitude: bool,
    /// How heatmaps become waypoints.
    pub waypoints: WaypointOptions,
    /// How waypoints are lifted through depth.
    pub projection: ProjectionOptions,
    /// Which depth pixels are obstacles.
    pub cloud: CloudOptions,
    /// The body and the score.
    pub score: ScoreOptions,
    /// Bend a candidate that is not safe as drawn away from the obstacles
    /// ([`refine_path`]) and keep the bent path where that makes it safe, or safe for
    /// longer. `None` (the default): candidates are scored as drawn.
    #[cfg_attr(feature = "serde", serde(default))]
    pub refine: Option<RefineOptions>,
}

impl PlanOptions {
    /// Defaults for a ground robot whose body is `body_height` metres tall: floor points
    /// (below 5 cm) and points above the body are not obstacles, clearances are measured in
    /// the floor plane. The body radius is [`ScoreOptions`]' default; see
    /// [`PlanOptions::with_body_radius`].
    pub fn ground(body_height: f32) -> Self {
        PlanOptions {
            mobility: Mobility::Ground,
            hold_altitude: false,
            waypoints: WaypointOptions::default(),
            projection: ProjectionOptions::default(),
            cloud: CloudOptions {
                min_height: Some(0.05),
                max_height: Some(body_height),
                ..Default::default()
            },
            score: ScoreOptions {
                planar: true,
                ..Default::default()
            },
            refine: None,
        }
    }

    /// The same options for a body of `radius` metres.
    pub fn with_body_radius(mut self, radius: f32) -> Self {
        self.score.body_radius = radius;
        self
    }

    /// Defaults for a drone in altitude hold: every point is an obstacle; waypoints keep the
    /// camera's height and stop 0.4 m short of
    /// surfaces (the default body radius and safety margin, and 5 cm to spare: a waypoint
    /// nearer than radius + margin would make its path unsafe).
    pub fn aerial() -> Self {
        PlanOptions {
            mobility: Mobility::Aerial,
            hold_altitude: true,
            waypoints: WaypointOptions::default(),
            projection: ProjectionOptions {
                standoff: 0.4,
                ..Default::default()
            },
            cloud: CloudOptions::default(),
            score: ScoreOptions::default(),
            refine: None,
        }
    }

    /// `ground(0.5)` or `aerial()` by [`Mobility::of_embodiment`].
    pub fn for_embodiment(name: &str) -> Self {
        match Mobility::of_embodiment(name) {
            Mobility::Ground => Self::ground(0.5),
            Mobility::Aerial => Self::aerial(),
        }
    }
}

/// What became of one candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CandidateStatus {
    /// Lifted and scored (see its score).
    Scored,
    /// The heatmap draws no path.
    NoPath(NoPath),
    /// No valid depth around this waypoint's pixel, even in the widest window.
    NoDepth {
        /// Index of the waypoint.
        waypoint: usize,
    },
}

impl std::fmt::Display for CandidateStatus {
    /// `scored`, or why not (the CLI's JSON, the Python package's dicts).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CandidateStatus::Scored => write!(f, "scored"),
            CandidateStatus::NoPath(why) => write!(f, "no path: {why}"),
            CandidateStatus::NoDepth { waypoint } => {
                write!(f, "no valid depth under waypoint {waypoint}")
            }
        }
    }
}

/// One candidate: its waypoints on the map and in 3D, and its score.
#[derive(Debug, Clone, PartialEq)]
pub struct CandidatePlan {
    /// What became of it.
    pub status: CandidateStatus,
    /// Waypoints on the map (cell coordinates), empty without a path.
    pub waypoints_map: Vec<Vec2>,
    /// The same waypoints in the base frame (metres), empty unless all were projected; where
    /// the candidate was [`refined`](Self::refined), the bent path's points instead.
    pub waypoints_base: Vec<Vec3>,
    /// The path was bent away from the obstacles ([`PlanOptions::refine`]).
    pub refined: bool,
    /// The score, when it was lifted.
    pub score: Option<CandidateScore>,
}

/// The candidates, each with its 3D path and score, and the one selected.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Every candidate, in the order of the heatmaps.
    pub candidates: Vec<CandidatePlan>,
    /// Index of the best-scoring safe candidate (its body keeps the safety margin); `None`
    /// when no candidate is safe. Then the robot should not follow any of them: stop or turn
    /// in place, and plan again.
    pub selected: Option<usize>,
    /// The best-scoring candidate whatever its safety (for display, or for a robot that
    /// accepts the risk); `None` when no candidate could be scored.
    pub best_scored: Option<usize>,
    /// Where every path starts: the robot in the base frame (on the floor for ground robots).
    pub robot: Vec3,
    /// The goal in the base frame.
    pub goal_base: Vec3,
    /// False when the goal's pixel had no valid depth and the goal was put at the far end of
    /// the depth range along its ray.
    pub goal_depth_valid: bool,
    /// Obstacle points the clearances were measured against.
    pub obstacle_points: usize,
}

impl Plan {
    /// The selected candidate, if one is safe.
    pub fn selected_candidate(&self) -> Option<&CandidatePlan> {
        self.selected.map(|i| &self.candidates[i])
    }
}

/// Lifts a map cell into the base frame through the depth image; `None` without valid depth.
pub fn project_cell(
    cell: Vec2,
    map_size: usize,
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    camera_to_base: &Affine3A,
    o: &ProjectionOptions,
) -> Option<Vec3> {
    let pixel = map_to_pixel(cell, map_size, intrinsics.width, intrinsics.height);
    let z =
        (0..4).find_map(|k| depth.robust_depth(pixel, o.window_radius.max(1) << k, &o.range))?;
    Some(camera_to_base.transform_point3(pull_back(intrinsics.back_project(pixel, z), o.standoff)))
}

fn pull_back(p: Vec3, standoff: f32) -> Vec3 {
    let length = p.length();
    p * ((length - standoff).max(0.0) / length.max(1e-6))
}

/// Plans over K heatmaps: see the module documentation.
#[allow(clippy::too_many_arguments)]
pub fn plan_paths(
    heatmaps: &[Vec<f32>],
    map_size: usize,
    start: Vec2,
    goal: Vec2,
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    camera_to_base: &Affine3A,
    o: &PlanOptions,
) -> Result<Plan> {
    plan_paths_among(
        heatmaps,
        map_size,
        start,
        goal,
        depth,
        intrinsics,
        camera_to_base,
        &[],
        o,
    )
}

/// [`plan_paths`] with `remembered` obstacle points (base frame) beside the frame's own:
/// what earlier frames saw and this one does not (beside the body after a turn, say),
/// registered by the robot's odometry. They count for safety and repulsion alike.
#[allow(clippy::too_many_arguments)]
pub fn plan_paths_among(
    heatmaps: &[Vec<f32>],
    map_size: usize,
    start: Vec2,
    goal: Vec2,
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    camera_to_base: &Affine3A,
    remembered: &[Vec3],
    o: &PlanOptions,
) -> Result<Plan> {
    if let Some(bad) = remembered.iter().position(|p| !p.is_finite()) {
        return Err(Error::InvalidValue {
            what: "remembered obstacle points".into(),
            detail: format!(
                "point {bad} is {}: pass finite base-frame points",
                remembered[bad]
            ),
        });
    }
    validate_depth(depth, intrinsics, &o.projection.range)?;
    validate_extrinsics(camera_to_base)?;
    o.score.validate()?;
    if let Some(r) = &o.refine {
        r.validate()?;
    }
    if !(o.projection.standoff.is_finite() && o.projection.standoff >= 0.0) {
        return Err(Error::InvalidValue {
            what: "projection standoff".into(),
            detail: format!("{} must be finite and non-negative", o.projection.standoff),
        });
    }
    let mut obstacles = point_cloud(depth, intrinsics, camera_to_base, &o.cloud)?;
    obstacles.extend_from_slice(remembered);
    let robot = o.mobility.path_origin(camera_to_base);
    let (goal_base, goal_depth_valid) = match project_cell(
        goal,
        map_size,
        depth,
        intrinsics,
        camera_to_base,
        &o.projection,
    ) {
        Some(p) => (p, true),
        None => {
            let pixel = map_to_pixel(goal, map_size, intrinsics.width, intrinsics.height);
            let ray = intrinsics.back_project(pixel, 1.0).normalize() * o.projection.range.max;
            (camera_to_base.transform_point3(ray), false)
        }
    };
    let level = o.hold_altitude && o.mobility == Mobility::Aerial;
    let goal_base = if level {
        goal_base.with_z(robot.z)
    } else {
        goal_base
    };
    let mut candidates = Vec::with_capacity(heatmaps.len());
    for heat in heatmaps {
        let waypoints_map = match heatmap_waypoints(heat, map_size, start, goal, &o.waypoints)? {
            Waypoints::Path(p) => p,
            Waypoints::NoPath(why) => {
                candidates.push(CandidatePlan {
                    status: CandidateStatus::NoPath(why),
                    waypoints_map: vec![],
                    waypoints_base: vec![],
                    refined: false,
                    score: None,
                });
                continue;
            }
        };
        let projected: Vec<Option<Vec3>> = waypoints_map
            .iter()
            .map(|&c| {
                project_cell(
                    c,
                    map_size,
                    depth,
                    intrinsics,
                    camera_to_base,
                    &o.projection,
                )
            })
            .collect();
        if let Some(missing) = projected.iter().position(Option::is_none) {
            candidates.push(CandidatePlan {
                status: CandidateStatus::NoDepth { waypoint: missing },
                waypoints_map,
                waypoints_base: vec![],
                refined: false,
                score: None,
            });
            continue;
        }
        let mut waypoints_base: Vec<Vec3> = projected
            .into_iter()
            .flatten()
            .map(|p| if level { p.with_z(robot.z) } else { p })
            .collect();
        let path: Vec<Vec3> = std::iter::once(robot)
            .chain(waypoints_base.iter().copied())
            .collect();
        let mut score = score_path(&path, goal_base, &obstacles, &o.score)?;
        let mut refined = false;
        if let (false, Some(r)) = (score.safe, &o.refine) {
            let bent = refine_path(&path, &obstacles, &o.score, r)?;
            let bent_score = score_path(&bent, goal_base, &obstacles, &o.score)?;
            if bent_score.safe || bent_score.safe_length > score.safe_length {
                (waypoints_base, score, refined) = (bent[1..].to_vec(), bent_score, true);
            }
        }
        candidates.push(CandidatePlan {
            status: CandidateStatus::Scored,
            waypoints_map,
            waypoints_base,
            refined,
            score: Some(score),
        });
    }
    let best = |safe_only: bool| {
        candidates
            .iter()
            .enumerate()
            .filter_map(|(i, c)| c.score.map(|s| (i, s)))
            .filter(|(_, s)| s.safe || !safe_only)
            .fold(None, |best: Option<(usize, f32)>, (i, s)| match best {
                Some((_, b)) if b >= s.score => best,
                _ => Some((i, s.score)),
            })
            .map(|(i, _)| i)
    };
    Ok(Plan {
        selected: best(true),
        best_scored: best(false),
        candidates,
        robot,
        goal_base,
        goal_depth_valid,
        obstacle_points: obstacles.len(),
    })
}

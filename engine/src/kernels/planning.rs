use super::dispatch;
use crate::error::Result;
use crate::gpu::graph::Bind;
use crate::gpu::{Graph, TensorId};
use crate::ops::{planning_check, GoalParams};

pub(crate) const WG: u32 = 256;

/// `shaders/planning.wgsl::select_goal`.
pub fn select_goal(
    g: &mut Graph,
    traversability: &TensorId,
    request: &TensorId,
    p: &GoalParams,
) -> Result<TensorId> {
    planning_check(g.shape_of(*traversability), g.shape_of(*request), None, p)?;
    let goal = g.activation("goal", &[4]);
    dispatch(
        g,
        "planning",
        "select_goal",
        &[("WG", WG as f64)],
        p,
        &[
            (1, Bind::Tensor(*traversability)),
            (2, Bind::Tensor(*request)),
            (3, Bind::Tensor(goal)),
        ],
        [1, 1, 1],
    );
    Ok(goal)
}

/// `shaders/planning.wgsl::start_goal_map`: [1, 2, H, W] conditioning.
pub fn start_goal_map(
    g: &mut Graph,
    traversability: &TensorId,
    request: &TensorId,
    goal: &TensorId,
    p: &GoalParams,
) -> Result<TensorId> {
    planning_check(
        g.shape_of(*traversability),
        g.shape_of(*request),
        Some(g.shape_of(*goal)),
        p,
    )?;
    let cond = g.activation(
        "start_goal_map",
        &[1, 2, p.height as usize, p.width as usize],
    );
    dispatch(
        g,
        "planning",
        "start_goal_map",
        &[("WG", WG as f64)],
        p,
        &[
            (1, Bind::Tensor(*traversability)),
            (2, Bind::Tensor(*request)),
            (4, Bind::Tensor(*goal)),
            (5, Bind::Tensor(cond)),
        ],
        [(p.width * p.height).div_ceil(WG), 1, 1],
    );
    Ok(cond)
}

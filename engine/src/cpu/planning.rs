use crate::ops::{
    GoalParams, REQUEST_BLOB_SIGMA, REQUEST_FLAG, REQUEST_START_GOAL_GAIN, REQUEST_START_X,
    REQUEST_START_Y, REQUEST_TRAVERSABILITY_GAIN, REQUEST_X, REQUEST_Y,
};

/// Box-smoothed traversability at cell (x, y), radius `smooth_radius` (edges average the
/// cells that exist).
pub fn smoothed(p: &GoalParams, trav: &[f32], x: i32, y: i32) -> f32 {
    let r = p.smooth_radius as i32;
    let (mut s, mut n) = (0.0f32, 0.0f32);
    for dy in -r..=r {
        for dx in -r..=r {
            let (xx, yy) = (x + dx, y + dy);
            if xx >= 0 && yy >= 0 && xx < p.width as i32 && yy < p.height as i32 {
                s += trav[yy as usize * p.width as usize + xx as usize];
                n += 1.0;
            }
        }
    }
    s / n
}

/// The goal score of cell `i` for a start in row `start_y`: smoothed T * (1 - w + w * ahead
/// / start_y), where ahead = start_y - y counts the rows between the cell and the start (up the image is forward);
/// `None` fewer than `exclude_radius` rows ahead. A forward distance, not a Euclidean one:
/// the far floor ahead wins over the bottom corners beside the start. The formula of
/// `select_goal`, shared with the trainer's synthetic supervision so that training goals
/// follow the same definition.
pub fn goal_score(p: &GoalParams, trav: &[f32], i: usize, start_y: f32) -> Option<f32> {
    let w = p.width as usize;
    let ahead_max = start_y.max(1.0);
    let y = (i / w) as f32;
    let ahead = start_y - y;
    if ahead < p.exclude_radius {
        return None;
    }
    Some(
        smoothed(p, trav, (i % w) as i32, (i / w) as i32)
            * (1.0 - p.distance_weight + p.distance_weight * ahead / ahead_max),
    )
}

/// The goal score of cell `i` toward a hint in column `hint_x`: smoothed T * (ahead /
/// start_y)^2 * exp(-dx^2 / (2 hint_sigma^2)), dx the column offset; `None` where
/// [`goal_score`] excludes the cell.
pub fn hint_score(
    p: &GoalParams,
    trav: &[f32],
    i: usize,
    hint_x: f32,
    start_y: f32,
) -> Option<f32> {
    let w = p.width as usize;
    let ahead = start_y - (i / w) as f32;
    if ahead < p.exclude_radius {
        return None;
    }
    let a = ahead / start_y.max(1.0);
    let dx = (i % w) as f32 - hint_x;
    let k_hint = -0.5 / (p.hint_sigma * p.hint_sigma);
    Some(smoothed(p, trav, (i % w) as i32, (i / w) as i32) * a * a * (k_hint * dx * dx).exp())
}

/// Words of the reached-floor bit set: maps of up to [`crate::ops::MAX_GOAL_CELLS`] cells.
pub const REACH_WORDS: usize = 512;

/// The robot's floor as `shaders/planning.wgsl::reach_floor` marks it (its rows swept lane
/// by lane in order; the GPU's lanes sweep at once, which changes the sweeps it takes, not
/// the set: the one fixed point of "traversable and next to a reached cell"). Returns
/// whether any cell was seeded.
pub fn reach_floor(p: &GoalParams, trav: &[f32], request: &[f32], reach: &mut [u32; REACH_WORDS]) -> bool {
    let (w, h) = (p.width as usize, p.height as usize);
    let n = w * h;
    let is = |reach: &[u32; REACH_WORDS], i: usize| reach[i / 32] & (1 << (i % 32)) != 0;
    let traversable = |i: usize| trav[i] >= p.floor_threshold;
    reach.fill(0);
    let r = p.floor_seed_radius as f32;
    let mut seeded = false;
    for i in 0..n {
        let dx = (i % w) as f32 - request[REQUEST_START_X];
        let dy = request[REQUEST_START_Y] - (i / w) as f32;
        if dx.abs() <= r && dy >= -0.5 && dy <= r && traversable(i) {
            reach[i / 32] |= 1 << (i % 32);
            seeded = true;
        }
    }
    // shaders/planning.wgsl::reach_cell.
    let reach_cell = |reach: &mut [u32; REACH_WORDS], x: usize, y: usize, from_left: bool| {
        let i = y * w + x;
        if is(reach, i) || !traversable(i) {
            return false;
        }
        let side = if from_left {
            x > 0 && is(reach, i - 1)
        } else {
            x + 1 < w && is(reach, i + 1)
        };
        let next = side || (y > 0 && is(reach, i - w)) || (y + 1 < h && is(reach, i + w));
        if next {
            reach[i / 32] |= 1 << (i % 32);
        }
        next
    };
    for _sweep in 0..n {
        let mut changed = false;
        for y in 0..h {
            let mut grew = false;
            for x in 0..w {
                grew = reach_cell(reach, x, y, true) || grew;
            }
            for x in (0..w).rev() {
                grew = reach_cell(reach, x, y, false) || grew;
            }
            changed |= grew;
        }
        if !changed {
            break;
        }
    }
    seeded
}

/// CPU mirror of `shaders/planning.wgsl::select_goal` (per-lane best, then tree reduce).
pub fn select_goal(p: &GoalParams, trav: &[f32], request: &[f32], goal: &mut [f32]) {
    let wg = crate::kernels::planning::WG as usize;
    let n = (p.width * p.height) as usize;
    let start_y = request[REQUEST_START_Y];
    let hinted = request[REQUEST_FLAG] > 1.5;
    let choose = request[REQUEST_FLAG] < 0.5;
    // The workgroup's shared arrays (fixed arrays: no allocation).
    let mut reach = [0u32; REACH_WORDS];
    let on_floor = choose && p.floor_threshold > 0.0 && reach_floor(p, trav, request, &mut reach);
    let reached = |i: usize| reach[i / 32] & (1 << (i % 32)) != 0;
    // One best per lane, on the floor and anywhere (the fallback).
    let mut best = [(-1.0f32, 0u32); crate::kernels::planning::WG as usize];
    let mut any = best;
    for (lane, (slot, any_slot)) in best.iter_mut().zip(any.iter_mut()).enumerate() {
        let (mut score, mut index) = (-1.0f32, 0u32);
        let (mut any_score, mut any_index) = (-1.0f32, 0u32);
        for i in (lane..n).step_by(wg) {
            let candidate = if hinted {
                hint_score(p, trav, i, request[REQUEST_X], start_y)
            } else {
                goal_score(p, trav, i, start_y)
            };
            let Some(s) = candidate else {
                continue;
            };
            if s > any_score {
                any_score = s;
                any_index = i as u32;
            }
            if s > score && (!on_floor || reached(i)) {
                score = s;
                index = i as u32;
            }
        }
        *slot = (score, index);
        *any_slot = (any_score, any_index);
    }
    let mut s = wg / 2;
    while s > 0 {
        for lid in 0..s {
            for lanes in [&mut best, &mut any] {
                let (other, oi) = lanes[lid + s];
                if other > lanes[lid].0 || (other == lanes[lid].0 && oi < lanes[lid].1) {
                    lanes[lid] = (other, oi);
                }
            }
        }
        s /= 2;
    }
    if best[0].0 < 0.0 {
        // No reached cell may be chosen: any cell may.
        best[0] = any[0];
    }
    let keep_hint = hinted
        && smoothed(
            p,
            trav,
            request[REQUEST_X].round() as i32,
            request[REQUEST_Y].round() as i32,
        ) >= 0.5;
    if (request[REQUEST_FLAG] > 0.5 && !hinted) || keep_hint {
        goal.copy_from_slice(&[request[REQUEST_X], request[REQUEST_Y], 0.0, 1.0]);
    } else if hinted {
        goal.copy_from_slice(&[
            (best[0].1 % p.width) as f32,
            (best[0].1 / p.width) as f32,
            best[0].0,
            2.0,
        ]);
    } else {
        goal.copy_from_slice(&[
            (best[0].1 % p.width) as f32,
            (best[0].1 / p.width) as f32,
            best[0].0,
            0.0,
        ]);
    }
}

/// CPU mirror of `shaders/planning.wgsl::start_goal_map`.
pub fn start_goal_map(
    p: &GoalParams,
    trav: &[f32],
    request: &[f32],
    goal: &[f32],
    cond: &mut [f32],
) {
    let n = (p.width * p.height) as usize;
    let sigma = request[REQUEST_BLOB_SIGMA];
    let k = -0.5 / (sigma * sigma);
    for i in 0..n {
        let (x, y) = ((i % p.width as usize) as f32, (i / p.width as usize) as f32);
        let sx = x - request[REQUEST_START_X];
        let sy = y - request[REQUEST_START_Y];
        let ds = sx * sx + sy * sy;
        let dg = (x - goal[0]) * (x - goal[0]) + (y - goal[1]) * (y - goal[1]);
        cond[i] = request[REQUEST_START_GOAL_GAIN] * (k * ds).exp().max((k * dg).exp());
        cond[n + i] = request[REQUEST_TRAVERSABILITY_GAIN] * trav[i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::GoalRequest;

    /// A corridor as a forward camera sees it: the floor widens toward the bottom, the near
    /// floor is a little more certain (T = 1) than the far floor (T = 0.9). The goal must be
    /// the far floor ahead, not a bottom corner beside the start (what a Euclidean distance
    /// score picks: the corner is as far from the start as the far floor).
    #[test]
    fn the_goal_is_the_far_floor_ahead_not_a_corner_beside_the_start() {
        let (w, h) = (64usize, 64usize);
        let mut t = vec![0.0f32; w * h];
        for y in 20..h {
            let half = 4.0 + (y - 20) as f32 * 0.7;
            for x in 0..w {
                if (x as f32 - 31.5).abs() <= half {
                    t[y * w + x] = if y >= 44 { 1.0 } else { 0.9 };
                }
            }
        }
        let p = GoalParams {
            width: w as u32,
            height: h as u32,
            smooth_radius: 2,
            exclude_radius: 16.0,
            distance_weight: 0.5,
            hint_sigma: 16.0,
            floor_threshold: 0.5,
            floor_seed_radius: 4,
        };
        let request = |r: GoalRequest| r.to_floats();
        let none = request(GoalRequest::new([31.5, 63.0], 2.0));
        let mut goal = [0.0f32; 4];
        select_goal(&p, &t, &none, &mut goal);
        assert!(
            goal[1] <= 30.0 && (goal[0] - 31.5).abs() < 8.0,
            "goal ({}, {}) is not the far floor ahead",
            goal[0],
            goal[1]
        );
        // A caller's goal wins.
        let given = GoalRequest {
            goal: Some([5.0, 60.0]),
            ..GoalRequest::new([31.5, 63.0], 2.0)
        };
        select_goal(&p, &t, &request(given), &mut goal);
        assert_eq!(goal, [5.0, 60.0, 0.0, 1.0]);
    }

    /// A barrier as the camera sees it: floor up to row 37, then a wall up to the ceiling
    /// (T = 0) except through an opening on the right (columns 48-58), where the floor
    /// beyond shows up to row 12. A hint on the wall moves through the opening; a hint on
    /// open floor is kept as it is.
    #[test]
    fn a_hint_on_a_barrier_moves_to_the_opening_and_one_on_floor_is_kept() {
        let (w, h) = (64usize, 64usize);
        let t: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let wall = y <= 37 && !((48..=58).contains(&x) && y >= 12);
                if wall {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        let p = crate::pipeline::goal_params(w);
        let hint = |h: [f32; 2]| {
            GoalRequest {
                hint: Some(h),
                ..GoalRequest::new([31.5, 63.0], 2.0)
            }
            .to_floats()
        };
        let mut goal = [0.0f32; 4];
        select_goal(&p, &t, &hint([31.0, 32.0]), &mut goal);
        assert!(
            (46.0..=60.0).contains(&goal[0]) && goal[1] < 36.0 && goal[3] == 2.0,
            "goal {goal:?}: not through the opening"
        );
        select_goal(&p, &t, &hint([20.0, 45.0]), &mut goal);
        assert_eq!(goal, [20.0, 45.0, 0.0, 1.0], "a traversable hint is kept");
        // Without the hint the goal is the far floor, wherever it is most open.
        let none = GoalRequest::new([31.5, 63.0], 2.0).to_floats();
        select_goal(&p, &t, &none, &mut goal);
        assert_eq!(goal[3], 0.0);
    }

    /// The floor ends in a wall at row 40; a patch of floor-like texture (T = 1) on the
    /// wall, far ahead (rows 8-15), scores higher than the floor by distance. The goal the
    /// planner chooses must lie on the floor the robot stands on; with the rule off, without
    /// floor at the start or with no floor cell far enough ahead, the patch (the old rule).
    #[test]
    fn a_chosen_goal_lies_on_the_robots_floor_not_on_a_patch_beyond_a_wall() {
        let (w, h) = (64usize, 64usize);
        let patch = |x: usize, y: usize| (20..27).contains(&x) && (8..16).contains(&y);
        let map = |floor_from: usize, start_blocked: bool| -> Vec<f32> {
            (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    let near_start = y >= 58 && (26..38).contains(&x);
                    if patch(x, y) || (y >= floor_from && !(start_blocked && near_start)) {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect()
        };
        let p = crate::pipeline::goal_params(w);
        let none = GoalRequest::new([31.5, 63.0], 2.0).to_floats();
        let choose = |p: &GoalParams, t: &[f32]| {
            let mut goal = [0.0f32; 4];
            select_goal(p, t, &none, &mut goal);
            goal
        };
        let goal = choose(&p, &map(40, false));
        assert!(goal[1] >= 40.0 && goal[3] == 0.0, "goal {goal:?} is not on the floor");
        let off = GoalParams {
            floor_threshold: 0.0,
            ..p
        };
        let in_patch = |g: [f32; 4]| patch(g[0] as usize, g[1] as usize);
        assert!(in_patch(choose(&off, &map(40, false))), "the rule off");
        assert!(in_patch(choose(&p, &map(40, true))), "no floor at the start");
        assert!(in_patch(choose(&p, &map(50, false))), "no reached cell far enough ahead");
        // A caller's hint is not restricted (the navigator's goal behind a wall).
        let hint = GoalRequest {
            hint: Some([23.0, 12.0]),
            ..GoalRequest::new([31.5, 63.0], 2.0)
        };
        let mut goal = [0.0f32; 4];
        select_goal(&p, &map(40, false), &hint.to_floats(), &mut goal);
        assert_eq!(goal, [23.0, 12.0, 0.0, 1.0]);
    }
}

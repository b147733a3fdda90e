use crate::ops::GoalParams;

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

/// The goal score of cell `i`: smoothed T * (1 - w + w * d / d_max); `None` within
/// `exclude_radius` of the start. The formula of `select_goal`, shared with the trainer's
/// synthetic supervision so that training goals follow the same definition.
pub fn goal_score(p: &GoalParams, trav: &[f32], i: usize) -> Option<f32> {
    let w = p.width as usize;
    let d_max = ((p.width * p.width + p.height * p.height) as f32).sqrt();
    let (x, y) = ((i % w) as f32, (i / w) as f32);
    let d = ((x - p.start_x) * (x - p.start_x) + (y - p.start_y) * (y - p.start_y)).sqrt();
    if d < p.exclude_radius {
        return None;
    }
    Some(
        smoothed(p, trav, (i % w) as i32, (i / w) as i32)
            * (1.0 - p.distance_weight + p.distance_weight * d / d_max),
    )
}

/// CPU mirror of `shaders/planning.wgsl::select_goal` (per-lane best, then tree reduce).
pub fn select_goal(p: &GoalParams, trav: &[f32], request: &[f32], goal: &mut [f32]) {
    let wg = crate::kernels::planning::WG as usize;
    let n = (p.width * p.height) as usize;
    let mut best: Vec<(f32, u32)> = (0..wg)
        .map(|lane| {
            let (mut score, mut index) = (-1.0f32, 0u32);
            for i in (lane..n).step_by(wg) {
                let Some(s) = goal_score(p, trav, i) else {
                    continue;
                };
                if s > score {
                    score = s;
                    index = i as u32;
                }
            }
            (score, index)
        })
        .collect();
    let mut s = wg / 2;
    while s > 0 {
        for lid in 0..s {
            let (other, oi) = best[lid + s];
            if other > best[lid].0 || (other == best[lid].0 && oi < best[lid].1) {
                best[lid] = (other, oi);
            }
        }
        s /= 2;
    }
    if request[0] > 0.5 {
        goal.copy_from_slice(&[request[1], request[2], 0.0, 1.0]);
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
pub fn start_goal_map(p: &GoalParams, trav: &[f32], goal: &[f32], cond: &mut [f32]) {
    let n = (p.width * p.height) as usize;
    let k = -0.5 / (p.blob_sigma * p.blob_sigma);
    for i in 0..n {
        let (x, y) = ((i % p.width as usize) as f32, (i / p.width as usize) as f32);
        let ds = (x - p.start_x) * (x - p.start_x) + (y - p.start_y) * (y - p.start_y);
        let dg = (x - goal[0]) * (x - goal[0]) + (y - goal[1]) * (y - goal[1]);
        cond[i] = p.start_goal_gain * (k * ds).exp().max((k * dg).exp());
        cond[n + i] = p.traversability_gain * trav[i];
    }
}

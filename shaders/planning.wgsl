// Planning on the traversability map, one workgroup (single map):
// - select_goal: the most traversable distant region: score = box-smoothed T (radius
//   smooth_radius) * (1 - w + w * ahead / start_y), ahead = start_y - y the rows ahead of
//   the start (up the image is forward, toward the horizon), cells fewer than
//   exclude_radius rows ahead excluded; argmax (lowest index on ties). A caller's goal
//   (request flag 1) wins. A caller's hint (request flag 2) is kept where its smoothed T
//   is at least 0.5; else score = smoothed T * (ahead / start_y)^2 * a Gaussian (sigma
//   hint_sigma) of the column offset from the hint: the deepest traversable region in the
//   hint's direction (a goal behind a wall becomes the floor seen through its opening, not
//   the floor in front of the wall below the hint).
//   Writes goal = (x, y, score, source: 0 chosen, 1 the caller's cell, 2 moved from the hint).
// - start_goal_map: cond[0] = max of Gaussian blobs at start and goal, cond[1] = T, each
//   times its gain (1 as trained, 0 ablates the input).
// The plan fixes GoalParams; what changes per inference is the request (ops::GoalRequest):
// [flag (0 none, 1 goal, 2 hint), x, y, start_x, start_y, blob_sigma, start_goal_gain,
// traversability_gain].

struct GoalParams {
    width: u32, height: u32, smooth_radius: u32, exclude_radius: f32,
    distance_weight: f32, hint_sigma: f32, _pad0: u32, _pad1: u32,
}

const REQUEST_FLAG: u32 = 0u;
const REQUEST_X: u32 = 1u;
const REQUEST_Y: u32 = 2u;
const REQUEST_START_X: u32 = 3u;
const REQUEST_START_Y: u32 = 4u;
const REQUEST_BLOB_SIGMA: u32 = 5u;
const REQUEST_START_GOAL_GAIN: u32 = 6u;
const REQUEST_TRAVERSABILITY_GAIN: u32 = 7u;

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: GoalParams;
@group(0) @binding(1) var<storage, read> trav: array<f32>;
@group(0) @binding(2) var<storage, read> request: array<f32>;
@group(0) @binding(3) var<storage, read_write> goal: array<f32>;
@group(0) @binding(4) var<storage, read> goal_in: array<f32>;
@group(0) @binding(5) var<storage, read_write> cond: array<f32>;

var<workgroup> best_score: array<f32, WG>;
var<workgroup> best_index: array<u32, WG>;

fn smoothed(x: i32, y: i32) -> f32 {
    let r = i32(p.smooth_radius);
    var s = 0.0;
    var n = 0.0;
    for (var dy = -r; dy <= r; dy++) {
        for (var dx = -r; dx <= r; dx++) {
            let xx = x + dx;
            let yy = y + dy;
            if (xx >= 0 && yy >= 0 && xx < i32(p.width) && yy < i32(p.height)) {
                s += trav[u32(yy) * p.width + u32(xx)];
                n += 1.0;
            }
        }
    }
    return s / n;
}

@compute @workgroup_size(WG)
fn select_goal(@builtin(local_invocation_index) lid: u32) {
    let n = p.width * p.height;
    let start_y = request[REQUEST_START_Y];
    let ahead_max = max(start_y, 1.0);
    let hinted = request[REQUEST_FLAG] > 1.5;
    let k_hint = -0.5 / (p.hint_sigma * p.hint_sigma);
    var score = -1.0;
    var index = 0u;
    for (var i = lid; i < n; i += WG) {
        let x = f32(i % p.width);
        let y = f32(i / p.width);
        let ahead = start_y - y;
        if (ahead < p.exclude_radius) { continue; }
        let t = smoothed(i32(i % p.width), i32(i / p.width));
        let a = ahead / ahead_max;
        var s = t * (1.0 - p.distance_weight + p.distance_weight * a);
        if (hinted) {
            let dx = x - request[REQUEST_X];
            s = t * a * a * exp(k_hint * dx * dx);
        }
        if (s > score) { score = s; index = i; }
    }
    best_score[lid] = score;
    best_index[lid] = index;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if (lid < s) {
            let other = best_score[lid + s];
            let other_index = best_index[lid + s];
            if (other > best_score[lid] || (other == best_score[lid] && other_index < best_index[lid])) {
                best_score[lid] = other;
                best_index[lid] = other_index;
            }
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        let keep_hint = hinted
            && smoothed(i32(round(request[REQUEST_X])), i32(round(request[REQUEST_Y]))) >= 0.5;
        if ((request[REQUEST_FLAG] > 0.5 && !hinted) || keep_hint) {
            goal[0] = request[REQUEST_X];
            goal[1] = request[REQUEST_Y];
            goal[2] = 0.0;
            goal[3] = 1.0;
        } else if (hinted) {
            goal[0] = f32(best_index[0] % p.width);
            goal[1] = f32(best_index[0] / p.width);
            goal[2] = best_score[0];
            goal[3] = 2.0;
        } else {
            goal[0] = f32(best_index[0] % p.width);
            goal[1] = f32(best_index[0] / p.width);
            goal[2] = best_score[0];
            goal[3] = 0.0;
        }
    }
}

@compute @workgroup_size(WG)
fn start_goal_map(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let n = p.width * p.height;
    if (i >= n) { return; }
    let x = f32(i % p.width);
    let y = f32(i / p.width);
    let sigma = request[REQUEST_BLOB_SIGMA];
    let k = -0.5 / (sigma * sigma);
    let sx = x - request[REQUEST_START_X];
    let sy = y - request[REQUEST_START_Y];
    let ds = sx * sx + sy * sy;
    let dg = (x - goal_in[0]) * (x - goal_in[0]) + (y - goal_in[1]) * (y - goal_in[1]);
    cond[i] = request[REQUEST_START_GOAL_GAIN] * max(exp(k * ds), exp(k * dg));
    cond[n + i] = request[REQUEST_TRAVERSABILITY_GAIN] * trav[i];
}

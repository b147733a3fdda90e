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
//   Chosen without a caller's goal or hint, the goal lies on the robot's own floor: cells
//   with T >= floor_threshold 4-connected to the traversable cells within
//   floor_seed_radius of the start (a patch of floor-like texture behind a wall or a gap
//   is not a goal). Where no cell is reached, or no reached cell may be chosen, every
//   cell may (the rule off: floor_threshold 0).
//   The reached set is the one fixed point of "traversable and next to a reached cell", so
//   the order the lanes sweep their rows in changes the iterations it takes, not the set.
// - start_goal_map: cond[0] = max of Gaussian blobs at start and goal, cond[1] = T, each
//   times its gain (1 as trained, 0 ablates the input).
// The plan fixes GoalParams; what changes per inference is the request (ops::GoalRequest):
// [flag (0 none, 1 goal, 2 hint), x, y, start_x, start_y, blob_sigma, start_goal_gain,
// traversability_gain].

struct GoalParams {
    width: u32, height: u32, smooth_radius: u32, exclude_radius: f32,
    distance_weight: f32, hint_sigma: f32, floor_threshold: f32, floor_seed_radius: u32,
}

// One bit per cell of the reached floor: maps of up to 128 x 128 cells (ops::MAX_GOAL_CELLS).
const REACH_WORDS: u32 = 512u;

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
// The same without the floor rule (its fallback).
var<workgroup> any_score: array<f32, WG>;
var<workgroup> any_index: array<u32, WG>;
var<workgroup> reach: array<atomic<u32>, REACH_WORDS>;
var<workgroup> reach_changed: atomic<u32>;
var<workgroup> reach_seeded: atomic<u32>;
var<workgroup> reach_more: u32;

fn reached(i: u32) -> bool {
    return (atomicLoad(&reach[i / 32u]) & (1u << (i % 32u))) != 0u;
}

// Marks cell (x, y) reached if it is traversable, not yet reached and next to a reached
// cell (left, right, above or below as given); returns whether it did.
fn reach_cell(x: u32, y: u32, from_left: bool) -> bool {
    let w = p.width;
    let i = y * w + x;
    if (reached(i) || !(trav[i] >= p.floor_threshold)) { return false; }
    var next = false;
    if (from_left) { next = x > 0u && reached(i - 1u); } else { next = x + 1u < w && reached(i + 1u); }
    next = next || (y > 0u && reached(i - w)) || (y + 1u < p.height && reached(i + w));
    if (next) { atomicOr(&reach[i / 32u], 1u << (i % 32u)); }
    return next;
}

// The robot's floor (see the header), into `reach`; returns whether any cell was seeded.
fn reach_floor(lid: u32) -> bool {
    let n = p.width * p.height;
    for (var word = lid; word < REACH_WORDS; word += WG) { atomicStore(&reach[word], 0u); }
    if (lid == 0u) { atomicStore(&reach_seeded, 0u); }
    workgroupBarrier();
    let r = f32(p.floor_seed_radius);
    for (var i = lid; i < n; i += WG) {
        let dx = f32(i % p.width) - request[REQUEST_START_X];
        let dy = request[REQUEST_START_Y] - f32(i / p.width);
        if (abs(dx) <= r && dy >= -0.5 && dy <= r && trav[i] >= p.floor_threshold) {
            atomicOr(&reach[i / 32u], 1u << (i % 32u));
            atomicStore(&reach_seeded, 1u);
        }
    }
    workgroupBarrier();
    // Each sweep grows the set along whole rows (left to right, then back) and one row up
    // and down; at most one sweep per cell, as every sweep but the last adds one.
    for (var sweep = 0u; sweep < n; sweep++) {
        if (lid == 0u) { atomicStore(&reach_changed, 0u); }
        workgroupBarrier();
        for (var y = lid; y < p.height; y += WG) {
            var grew = false;
            for (var x = 0u; x < p.width; x++) { grew = reach_cell(x, y, true) || grew; }
            for (var x = p.width; x > 0u; x--) { grew = reach_cell(x - 1u, y, false) || grew; }
            if (grew) { atomicStore(&reach_changed, 1u); }
        }
        workgroupBarrier();
        if (lid == 0u) { reach_more = atomicLoad(&reach_changed); }
        if (workgroupUniformLoad(&reach_more) == 0u) { break; }
    }
    return atomicLoad(&reach_seeded) != 0u;
}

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
    let choose = request[REQUEST_FLAG] < 0.5;
    var on_floor = false;
    if (choose && p.floor_threshold > 0.0) { on_floor = reach_floor(lid); }
    var score = -1.0;
    var index = 0u;
    var any = -1.0;
    var any_i = 0u;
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
        if (s > any) { any = s; any_i = i; }
        if (s > score && (!on_floor || reached(i))) { score = s; index = i; }
    }
    best_score[lid] = score;
    best_index[lid] = index;
    any_score[lid] = any;
    any_index[lid] = any_i;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if (lid < s) {
            let other = best_score[lid + s];
            let other_index = best_index[lid + s];
            if (other > best_score[lid] || (other == best_score[lid] && other_index < best_index[lid])) {
                best_score[lid] = other;
                best_index[lid] = other_index;
            }
            let other_any = any_score[lid + s];
            let other_any_index = any_index[lid + s];
            if (other_any > any_score[lid] || (other_any == any_score[lid] && other_any_index < any_index[lid])) {
                any_score[lid] = other_any;
                any_index[lid] = other_any_index;
            }
        }
        workgroupBarrier();
    }
    if (lid == 0u && best_score[0] < 0.0) {
        // No reached cell may be chosen: any cell may.
        best_score[0] = any_score[0];
        best_index[0] = any_index[0];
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

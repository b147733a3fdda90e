//! Heatmaps -> waypoints -> 3D -> selection on analytic scenes whose answers are known: a
//! flat floor, a box in front, a gap between two boxes, a wall ahead of a drone. Depth is
//! ray cast here from planes and axis-aligned boxes; candidate heatmaps are drawn from
//! known 3D paths projected into the image, the way a trained model would draw them.

use embodied_diffusion::geometry::*;
use embodied_diffusion::{Error, Prediction};
use glam::{Affine3A, Vec2, Vec3};

const W: usize = 128;
const H: usize = 96;
const MAP: usize = 64;

fn intrinsics() -> Intrinsics {
    Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: 63.5,
        cy: 47.5,
        width: W,
        height: H,
    }
}

/// An axis-aligned box in the base frame.
struct Aabb {
    min: Vec3,
    max: Vec3,
}

/// Ray cast: z-depth of each pixel against the floor (z = 0, when `floor`), a wall at
/// x = `wall` and the boxes.
fn render_depth(
    camera_to_base: &Affine3A,
    floor: bool,
    wall: Option<f32>,
    boxes: &[Aabb],
) -> DepthImage {
    let k = intrinsics();
    let origin: Vec3 = camera_to_base.translation.into();
    let mut metres = vec![0.0; W * H];
    for v in 0..H {
        for u in 0..W {
            // Direction with optical z = 1, so the ray parameter is the z-depth.
            let d = camera_to_base
                .transform_vector3(k.back_project(Vec2::new(u as f32, v as f32), 1.0));
            let mut t = f32::INFINITY;
            if floor && d.z < 0.0 {
                t = t.min(-origin.z / d.z);
            }
            if let Some(x) = wall {
                if d.x > 0.0 {
                    t = t.min((x - origin.x) / d.x);
                }
            }
            for b in boxes {
                let (t0, t1) = (0..3).fold((0.0f32, f32::INFINITY), |(lo, hi), a| {
                    let (o, dir) = (origin[a], d[a]);
                    let (p, q) = ((b.min[a] - o) / dir, (b.max[a] - o) / dir);
                    (lo.max(p.min(q)), hi.min(p.max(q)))
                });
                if t0 <= t1 {
                    t = t.min(t0);
                }
            }
            metres[v * W + u] = if t.is_finite() { t } else { 0.0 };
        }
    }
    DepthImage::from_metres(W, H, metres).unwrap()
}

/// The map cell where a base-frame point appears.
fn cell_of(p: Vec3, camera_to_base: &Affine3A) -> Vec2 {
    let pixel = intrinsics()
        .project(camera_to_base.inverse().transform_point3(p))
        .expect("point in front of the camera");
    (pixel + 0.5) * MAP as f32 / Vec2::new(W as f32, H as f32) - 0.5
}

/// A heatmap tracing a base-frame polyline: the max of Gaussian splats along it.
fn heatmap_of(path: &[Vec3], camera_to_base: &Affine3A) -> Vec<f32> {
    let mut heat = vec![0.0f32; MAP * MAP];
    for pair in path.windows(2) {
        for i in 0..=200 {
            let c = cell_of(pair[0].lerp(pair[1], i as f32 / 200.0), camera_to_base);
            for y in 0..MAP {
                for x in 0..MAP {
                    let d2 = (Vec2::new(x as f32, y as f32) - c).length_squared();
                    heat[y * MAP + x] = heat[y * MAP + x].max((-d2 / (2.0 * 0.8f32 * 0.8)).exp());
                }
            }
        }
    }
    heat
}

/// A ground robot's camera, 0.5 m up, looking 0.35 rad down.
fn ground_camera() -> Affine3A {
    camera_to_base_from_state(&[0.0, 0.0, 0.5, 0.0, 0.35, 0.0]).unwrap()
}

fn prediction(paths: &[Vec<Vec3>], goal: Vec3, camera_to_base: &Affine3A) -> Prediction {
    Prediction {
        map_size: MAP,
        traversability: vec![1.0; MAP * MAP],
        heatmaps: paths
            .iter()
            .map(|p| heatmap_of(p, camera_to_base))
            .collect(),
        start: [31.5, 63.0],
        goal: cell_of(goal, camera_to_base).into(),
        goal_from_caller: true,
        timings: Default::default(),
        backend: "test".into(),
    }
}

fn floor(x: f32, y: f32) -> Vec3 {
    Vec3::new(x, y, 0.0)
}

#[test]
fn camera_pixels_and_rays_round_trip() {
    let k = intrinsics();
    for (u, v, z) in [(0.0, 0.0, 1.0), (127.0, 95.0, 3.5), (40.2, 70.9, 0.4)] {
        let p = k.back_project(Vec2::new(u, v), z);
        let back = k.project(p).unwrap();
        assert!(
            (back - Vec2::new(u, v)).length() < 1e-4,
            "{back} vs ({u}, {v})"
        );
        assert!((p.z - z).abs() < 1e-6);
    }
    // The map's corner cells map to the frame's corner pixel centres' neighbourhood, the
    // map centre to the frame centre.
    let centre = map_to_pixel(Vec2::new(31.5, 31.5), MAP, W, H);
    assert!((centre - Vec2::new(63.5, 47.5)).length() < 1e-4, "{centre}");
    let corner = map_to_pixel(Vec2::ZERO, MAP, W, H);
    assert!((corner - Vec2::new(0.5, 0.25)).length() < 1e-4, "{corner}");
    // A level camera looks along base +x, its image's right along -y and down along -z.
    let level = camera_to_base_from_state(&[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]).unwrap();
    assert!(level
        .transform_point3(Vec3::new(0.0, 0.0, 2.0))
        .abs_diff_eq(Vec3::new(2.0, 0.0, 1.0), 1e-6));
    assert!(level.transform_vector3(Vec3::X).abs_diff_eq(-Vec3::Y, 1e-6));
    assert!(level.transform_vector3(Vec3::Y).abs_diff_eq(-Vec3::Z, 1e-6));
    // Positive pitch looks down.
    let down = camera_to_base_from_state(&[0.0, 0.0, 1.0, 0.0, 0.3, 0.0]).unwrap();
    assert!(down.transform_vector3(Vec3::Z).z < -0.29);
}

#[test]
fn robust_depth_ignores_holes_and_speckle() {
    let mut metres = vec![2.0; 25];
    metres[12] = 0.0; // a hole under the pixel itself
    metres[0] = 50.0; // out of range
    metres[1] = f32::NAN;
    metres[2] = 1.9;
    let d = DepthImage::from_metres(5, 5, metres).unwrap();
    let range = DepthRange::default();
    assert_eq!(d.robust_depth(Vec2::new(2.0, 2.0), 2, &range), Some(2.0));
    assert_eq!(
        d.robust_depth(Vec2::new(2.2, 1.8), 0, &range),
        None,
        "a hole with radius 0 has no depth"
    );
    assert_eq!(d.robust_depth(Vec2::new(f32::NAN, 1.0), 2, &range), None);
    let mm = DepthImage::from_millimetres(2, 1, &[1500, 0]).unwrap();
    assert_eq!(mm.metres, vec![1.5, 0.0]);
}

#[test]
fn flat_floor_lifts_onto_the_floor_and_has_no_obstacles() {
    let cam = ground_camera();
    let depth = render_depth(&cam, true, None, &[]);
    let k = intrinsics();
    let o = PlanOptions::ground(0.5);
    for cell in [
        Vec2::new(31.5, 63.0),
        Vec2::new(10.0, 40.0),
        Vec2::new(50.0, 20.0),
    ] {
        let p = project_cell(cell, MAP, &depth, &k, &cam, &o.projection).unwrap();
        assert!(p.z.abs() < 1e-2, "floor cell {cell} lifted to {p}");
        assert!(
            cell_of(p, &cam).distance(cell) < 0.05,
            "{cell} -> {p} -> {}",
            cell_of(p, &cam)
        );
    }
    assert!(
        point_cloud(&depth, &k, &cam, &o.cloud).unwrap().is_empty(),
        "the floor is not an obstacle for a ground robot"
    );
    // Without floor removal the floor is all there is.
    let all = point_cloud(&depth, &k, &cam, &CloudOptions::default()).unwrap();
    assert!(all.len() > 100 && all.iter().all(|p| p.z.abs() < 1e-3));

    let goal = floor(3.0, 0.0);
    let p = prediction(
        &[
            vec![floor(0.5, 0.0), goal],
            vec![floor(0.5, 0.0), floor(1.5, 0.6)],
        ],
        goal,
        &cam,
    );
    let plan = p.plan(&depth, &k, &cam, &o).unwrap();
    assert_eq!(plan.selected, Some(0), "{plan:#?}");
    let best = plan.selected_candidate().unwrap();
    let s = best.score.unwrap();
    assert!(s.progress > 0.75, "{s:?}");
    assert!(
        s.min_clearance.is_infinite() && s.safe_fraction == 1.0 && s.repulsion == 0.0,
        "{s:?}"
    );
    // Waypoints run from the start toward the goal, on the floor, in order.
    assert_eq!(best.waypoints_base.len(), o.waypoints.count);
    for w in best.waypoints_base.windows(2) {
        assert!(
            w[1].x > w[0].x && w[0].y.abs() < 0.05 && w[0].z.abs() < 1e-2,
            "{:?}",
            best.waypoints_base
        );
    }
    // Bins are uniform on the map, so the last waypoint sits half a bin before the goal cell.
    let last = *best.waypoints_map.last().unwrap();
    assert!(
        last.distance(Vec2::from(p.goal)) < 4.0,
        "{last} vs goal {:?}",
        p.goal
    );
    assert!(
        plan.goal_depth_valid && plan.goal_base.distance(goal) < 0.05,
        "{}",
        plan.goal_base
    );
}

/// A low box ahead of a ground camera and two candidates: straight through it, and around
/// it on the left. The goal is seen over the box; the way around stays in view (a path
/// hidden behind the box would be lifted onto the box, as any image-space path is).
fn box_ahead_and_a_way_around() -> (Affine3A, DepthImage, Prediction) {
    let cam = ground_camera();
    let boxes = [Aabb {
        min: Vec3::new(1.5, -0.4, 0.0),
        max: Vec3::new(1.8, 0.4, 0.2),
    }];
    let depth = render_depth(&cam, true, None, &boxes);
    let goal = floor(3.5, 0.6);
    let start = floor(0.5, 0.0);
    let straight = vec![start, goal];
    let left = vec![start, floor(1.4, 0.9), goal];
    let p = prediction(&[straight, left], goal, &cam);
    (cam, depth, p)
}

#[test]
fn box_in_front_is_avoided() {
    let (cam, depth, p) = box_ahead_and_a_way_around();
    let plan = p
        .plan(&depth, &intrinsics(), &cam, &PlanOptions::ground(0.5))
        .unwrap();
    assert!(plan.obstacle_points > 10, "the box is seen: {plan:#?}");
    let through = plan.candidates[0].score.unwrap();
    let around = plan.candidates[1].score.unwrap();
    assert_eq!(
        plan.selected,
        Some(1),
        "straight {through:?}, around {around:?}"
    );
    assert!(
        through.min_clearance < 0.1,
        "the straight path runs into the box: {through:?}"
    );
    assert!(
        around.min_clearance > 0.2 && around.safe_fraction > 0.95,
        "{around:?} {:?}",
        plan.candidates[1].waypoints_base
    );
    assert!(through.safe_fraction < around.safe_fraction);
}

/// A post the frame does not show (beside the body after a turn, say) but an earlier frame
/// did: passed as a remembered point on the way around, it makes that path unsafe too, and
/// no candidate is selected; a non-finite point is an error that names it.
#[test]
fn remembered_obstacles_count_like_seen_ones() {
    let (cam, depth, p) = box_ahead_and_a_way_around();
    let k = intrinsics();
    let o = PlanOptions::ground(0.5);
    let seen = p.plan_among(&depth, &k, &cam, &[], &o).unwrap();
    assert_eq!(seen.selected, Some(1), "the way around, as without memory");
    // At the way around's corner, within the safety horizon (1.3 m from the start).
    let post: Vec<Vec3> = (0..4)
        .map(|i| Vec3::new(1.4, 0.9 + 0.02 * i as f32, 0.2))
        .collect();
    let remembered = p.plan_among(&depth, &k, &cam, &post, &o).unwrap();
    assert_eq!(
        remembered.selected, None,
        "the post on the way around: {:?}",
        remembered.candidates[1].score
    );
    assert_eq!(
        remembered.obstacle_points,
        seen.obstacle_points + post.len()
    );
    let e = p
        .plan_among(&depth, &k, &cam, &[Vec3::NAN], &o)
        .unwrap_err()
        .to_string();
    assert!(e.contains("remembered obstacle points"), "{e}");
}

#[test]
fn gap_between_two_boxes_is_taken() {
    let cam = ground_camera();
    let boxes = [
        Aabb {
            min: Vec3::new(1.5, 0.35, 0.0),
            max: Vec3::new(1.9, 1.2, 0.6),
        },
        Aabb {
            min: Vec3::new(1.5, -1.2, 0.0),
            max: Vec3::new(1.9, -0.35, 0.6),
        },
    ];
    let depth = render_depth(&cam, true, None, &boxes);
    let k = intrinsics();
    let goal = floor(3.5, 0.0);
    let start = floor(0.5, 0.0);
    let paths = [
        vec![start, floor(1.7, 0.75), goal],
        vec![start, goal],
        vec![start, floor(1.7, -0.75), goal],
    ];
    let p = prediction(&paths, goal, &cam);
    let plan = p.plan(&depth, &k, &cam, &PlanOptions::ground(0.5)).unwrap();
    let scores: Vec<CandidateScore> = plan.candidates.iter().map(|c| c.score.unwrap()).collect();
    assert_eq!(plan.selected, Some(1), "{scores:#?}");
    let gap = scores[1];
    // The gap is 0.7 m wide: the centre line keeps about 0.35 m from both boxes (the cloud
    // is subsampled, so a little more).
    assert!((0.3..0.45).contains(&gap.min_clearance), "{gap:?}");
    assert!(gap.safe_fraction == 1.0, "{gap:?}");
    for side in [scores[0], scores[2]] {
        assert!(
            side.min_clearance < 0.1 && side.score < gap.score,
            "{side:?} vs {gap:?}"
        );
    }
}

#[test]
fn drone_waypoints_stop_short_of_a_wall() {
    let cam = camera_to_base_from_state(&[0.0, 0.0, 1.2, 0.0, 0.0, 0.0]).unwrap();
    let depth = render_depth(&cam, true, Some(3.0), &[]);
    let k = intrinsics();
    let o = PlanOptions::aerial();
    // A path drawn up the image's middle column toward the wall at eye level.
    let mut heat = vec![0.0f32; MAP * MAP];
    for y in 32..=63 {
        heat[y * MAP + 31] = 1.0;
        heat[y * MAP + 32] = 1.0;
    }
    let p = Prediction {
        heatmaps: vec![heat],
        goal: [31.5, 32.0],
        ..prediction(&[], floor(3.0, 0.0), &cam)
    };
    let plan = p.plan(&depth, &k, &cam, &o).unwrap();
    assert_eq!(plan.selected, Some(0), "{plan:#?}");
    assert_eq!(
        plan.robot,
        Vec3::new(0.0, 0.0, 1.2),
        "a drone's path starts at the camera"
    );
    let end = *plan.candidates[0].waypoints_base.last().unwrap();
    assert!(
        end.x < 3.0 - 0.35 && end.x > 3.0 - 0.5,
        "the last waypoint stops about 0.4 m before the wall: {end}"
    );
    // The floor counts as an obstacle for a drone: points near the image bottom are on it.
    assert!(plan.obstacle_points > 100);
}

#[test]
fn heatmaps_without_a_path_are_reported_not_scored() {
    let cam = ground_camera();
    let depth = render_depth(&cam, true, None, &[]);
    let goal = floor(3.0, 0.0);
    let mut p = prediction(&[vec![floor(0.5, 0.0), goal]], goal, &cam);
    p.heatmaps.push(vec![0.0; MAP * MAP]);
    p.heatmaps.push(vec![0.6; MAP * MAP]);
    let plan = p
        .plan(&depth, &intrinsics(), &cam, &PlanOptions::ground(0.5))
        .unwrap();
    assert_eq!(
        plan.selected,
        Some(0),
        "{:?} goal {:?}",
        plan.candidates[0],
        p.goal
    );
    assert!(
        matches!(
            plan.candidates[1].status,
            CandidateStatus::NoPath(NoPath::Empty { .. })
        ),
        "{:?}",
        plan.candidates[1].status
    );
    assert!(
        matches!(
            plan.candidates[2].status,
            CandidateStatus::NoPath(NoPath::Flat { .. })
        ),
        "{:?}",
        plan.candidates[2].status
    );
    assert!(plan.candidates[1].score.is_none() && plan.candidates[2].score.is_none());
    // Only unusable heatmaps: nothing selected, still not an error.
    p.heatmaps.remove(0);
    assert_eq!(
        p.plan(&depth, &intrinsics(), &cam, &PlanOptions::ground(0.5))
            .unwrap()
            .selected,
        None
    );
}

#[test]
fn bad_geometry_input_is_a_clear_error() {
    let cam = ground_camera();
    let depth = render_depth(&cam, true, None, &[]);
    let goal = floor(3.0, 0.0);
    let p = prediction(&[vec![floor(0.5, 0.0), goal]], goal, &cam);
    let o = PlanOptions::ground(0.5);
    let k = intrinsics();

    let small = DepthImage::from_metres(64, 48, vec![1.0; 64 * 48]).unwrap();
    let e = p.plan(&small, &k, &cam, &o).unwrap_err();
    assert!(
        matches!(e, Error::Shape { .. }) && e.to_string().contains("128x96"),
        "{e}"
    );

    let holes = DepthImage::from_metres(W, H, vec![0.0; W * H]).unwrap();
    let e = p.plan(&holes, &k, &cam, &o).unwrap_err();
    assert!(
        matches!(e, Error::InvalidValue { .. }) && e.to_string().contains("units"),
        "{e}"
    );
    let nan = DepthImage::from_metres(W, H, vec![f32::NAN; W * H]).unwrap();
    assert!(p.plan(&nan, &k, &cam, &o).is_err());

    for bad in [
        Intrinsics { fx: f32::NAN, ..k },
        Intrinsics {
            cy: f32::INFINITY,
            ..k
        },
        Intrinsics { fy: 0.0, ..k },
    ] {
        let e = p.plan(&depth, &bad, &cam, &o).unwrap_err();
        assert!(e.to_string().contains("intrinsics"), "{e}");
    }
    let skewed = Affine3A::from_scale(Vec3::splat(2.0));
    assert!(p
        .plan(&depth, &k, &skewed, &o)
        .unwrap_err()
        .to_string()
        .contains("extrinsics"));
    assert!(camera_to_base_from_state(&[0.0, 0.0, f32::NAN, 0.0, 0.0, 0.0]).is_err());
    assert!(DepthImage::from_metres(W, H, vec![1.0; 3]).is_err());

    let mut short = p.clone();
    short.heatmaps[0].truncate(100);
    assert!(matches!(
        short.plan(&depth, &k, &cam, &o).unwrap_err(),
        Error::Shape { .. }
    ));
    let mut poisoned = p.clone();
    poisoned.heatmaps[0][7] = f32::NAN;
    assert!(poisoned
        .plan(&depth, &k, &cam, &o)
        .unwrap_err()
        .to_string()
        .contains("not finite"));
    let bad_score = PlanOptions {
        score: ScoreOptions {
            influence: f32::NAN,
            ..o.score
        },
        ..o
    };
    assert!(p.plan(&depth, &k, &cam, &bad_score).is_err());
}

/// A box ahead of a ground camera and two candidates: one (first) whose centre line passes
/// 0.1-0.2 m from the box's corner on its way to the goal, one that detours around it and
/// stops short of the goal (less progress, a lower score for a point body).
fn grazing_path_and_detour() -> (Affine3A, DepthImage, Prediction) {
    let cam = ground_camera();
    let box_ = Aabb {
        min: Vec3::new(1.5, -0.4, 0.0),
        max: Vec3::new(1.8, 0.3, 0.2),
    };
    let depth = render_depth(&cam, true, None, &[box_]);
    let goal = floor(3.5, 0.6);
    let start = floor(0.5, 0.0);
    let graze = vec![start, floor(1.65, 0.53), goal];
    let detour = vec![start, floor(1.5, 1.0), floor(2.5, 1.0)];
    let p = prediction(&[graze, detour], goal, &cam);
    (cam, depth, p)
}

/// The CI check of body-aware selection: a path that grazes a box edge (its centre line
/// passes 0.1-0.2 m from the box, closer than the 0.25 m body radius) scores higher on goal
/// progress than a detour around it, and a point-body score picks it; with the body's
/// radius the detour is taken, and the grazing path is flagged unsafe. Over randomised
/// boxes and candidates, the selected path never brings the body within the safety margin
/// of an obstacle point while some candidate keeps it.
#[test]
fn selection_never_picks_a_grazing_path_while_a_safe_one_exists() {
    let (cam, depth, p) = grazing_path_and_detour();
    let k = intrinsics();
    let mut body = PlanOptions::ground(0.5).with_body_radius(0.25);
    // Judge whole paths here (the receding-horizon prefix is tested below).
    body.score.safety_horizon = f32::INFINITY;
    let plan = p.plan(&depth, &k, &cam, &body).unwrap();
    let (g, d) = (
        plan.candidates[0].score.unwrap(),
        plan.candidates[1].score.unwrap(),
    );
    assert!(
        g.min_clearance < 0.25 && d.min_clearance > 0.35,
        "graze {g:?}, detour {d:?}"
    );
    assert!(!g.safe && d.safe, "graze {g:?}, detour {d:?}");
    assert_eq!(plan.selected, Some(1), "graze {g:?}, detour {d:?}");
    let mut point_body = PlanOptions::ground(0.5).with_body_radius(0.0);
    point_body.score.safety_margin = 0.0;
    let point = p.plan(&depth, &k, &cam, &point_body).unwrap();
    assert_eq!(
        point.selected,
        Some(0),
        "a point body takes the grazing path (the check above can fail): {:#?}",
        point.candidates.iter().map(|c| c.score).collect::<Vec<_>>()
    );

    let (with_safe, none_safe) = selection_over_random_boxes(&body);
    assert!(
        with_safe >= 10 && none_safe >= 1,
        "{with_safe} with a safe candidate, {none_safe} without"
    );
}

/// Randomised boxes and three candidates through random floor points: the selected path
/// never brings the body within the safety margin of an obstacle point, and one is selected
/// whenever some candidate keeps it. Returns how many plans had a safe candidate and how
/// many had none.
fn selection_over_random_boxes(body: &PlanOptions) -> (usize, usize) {
    let cam = ground_camera();
    let k = intrinsics();
    let start = floor(0.5, 0.0);
    let mut state = 0x2545_f491_u32;
    let mut rand = || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        state as f32 / u32::MAX as f32
    };
    let keep = body.score.body_radius + body.score.safety_margin;
    let (mut with_safe, mut none_safe) = (0, 0);
    for _ in 0..40 {
        let (bx, by) = (1.2 + 1.2 * rand(), -0.6 + 1.2 * rand());
        let boxes = [Aabb {
            min: Vec3::new(bx, by, 0.0),
            max: Vec3::new(bx + 0.2 + 0.3 * rand(), by + 0.2 + 0.4 * rand(), 0.4),
        }];
        let depth = render_depth(&cam, true, None, &boxes);
        let goal = floor(3.4, -0.5 + rand());
        let paths: Vec<Vec<Vec3>> = (0..3)
            .map(|_| vec![start, floor(1.0 + 1.5 * rand(), -1.0 + 2.0 * rand()), goal])
            .collect();
        let plan = prediction(&paths, goal, &cam)
            .plan(&depth, &k, &cam, body)
            .unwrap();
        let scores: Vec<CandidateScore> = plan.candidates.iter().filter_map(|c| c.score).collect();
        let any_safe = scores.iter().any(|s| s.min_clearance >= keep);
        match plan.selected_candidate() {
            Some(c) => {
                let s = c.score.unwrap();
                assert!(
                    s.safe && s.min_clearance >= keep,
                    "selected {s:?} among {scores:#?}"
                );
                with_safe += 1;
            }
            None => {
                assert!(
                    !any_safe,
                    "a safe candidate exists but none was selected: {scores:#?}"
                );
                none_safe += 1;
            }
        }
    }
    (with_safe, none_safe)
}

/// With refinement on, the grazing path above is bent clear of the box instead of dropped:
/// it keeps the body's margin. Over the randomised boxes the selected path still never
/// comes within the margin.
#[test]
fn refinement_bends_a_grazing_path_clear_and_selection_stays_safe() {
    let (cam, depth, p) = grazing_path_and_detour();
    let k = intrinsics();
    let mut body = PlanOptions::ground(0.5).with_body_radius(0.25);
    body.score.safety_horizon = f32::INFINITY;
    body.refine = Some(RefineOptions::default());
    let plan = p.plan(&depth, &k, &cam, &body).unwrap();
    let (g, d) = (&plan.candidates[0], &plan.candidates[1]);
    let gs = g.score.unwrap();
    assert!(g.refined && !d.refined, "only the unsafe candidate is bent");
    assert!(gs.safe && gs.min_clearance >= 0.35, "bent graze {gs:?}");
    // Both are safe now; the score (progress against repulsion) chooses between them.
    let chosen = plan
        .selected_candidate()
        .expect("a safe candidate is selected");
    assert!(chosen.score.unwrap().safe);
    let (with_safe, _) = selection_over_random_boxes(&body);
    assert!(with_safe >= 10, "{with_safe} plans with a safe candidate");
}

/// A receding-horizon planner needs only the part of a path it drives before it plans again:
/// a straight path that passes 0.2 m from an obstacle point 2 m ahead is unsafe as a whole,
/// safe over a 1.5 m horizon, and its safe prefix ends where the body comes within the margin.
#[test]
fn the_safe_prefix_ends_where_the_body_comes_within_the_margin() {
    let path = [Vec3::ZERO, Vec3::new(4.0, 0.0, 0.0)];
    let obstacles = [Vec3::new(2.0, 0.2, 0.1)];
    let o = ScoreOptions {
        planar: true,
        ..Default::default()
    };
    let s = score_path(&path, Vec3::new(4.0, 0.0, 0.0), &obstacles, &o).unwrap();
    // keep = 0.25 + 0.1: the centre line comes within 0.35 m at x = 2 - sqrt(0.35^2 - 0.2^2).
    let edge = 2.0 - (0.35f32 * 0.35 - 0.2 * 0.2).sqrt();
    assert!(
        (s.safe_length - edge).abs() <= o.sample_spacing + 1e-4,
        "{s:?} vs {edge}"
    );
    assert!(s.safe, "safe over the 1.5 m horizon: {s:?}");
    let whole = ScoreOptions {
        safety_horizon: f32::INFINITY,
        ..o
    };
    assert!(
        !score_path(&path, Vec3::new(4.0, 0.0, 0.0), &obstacles, &whole)
            .unwrap()
            .safe
    );
    let short = ScoreOptions {
        safety_horizon: 2.0,
        ..o
    };
    assert!(
        !score_path(&path, Vec3::new(4.0, 0.0, 0.0), &obstacles, &short)
            .unwrap()
            .safe
    );
    // A path shorter than the horizon only needs to be safe where it goes.
    let stub = [Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0)];
    let s = score_path(&stub, Vec3::new(4.0, 0.0, 0.0), &obstacles, &o).unwrap();
    assert!(s.safe && (s.safe_length - 1.0).abs() < 1e-4, "{s:?}");
}

/// Camera depth bytes: u16 millimetres and f32 metres, either byte order, rows with padding,
/// each decoded to the same metres as the packed image; bad layouts are errors that say
/// what is wrong.
#[test]
fn depth_bytes_with_a_row_stride_decode_to_metres() {
    let (w, h) = (5usize, 3usize);
    let mm: Vec<u16> = (0..w * h).map(|i| 500 + 137 * i as u16).collect();
    let want: Vec<f32> = mm.iter().map(|&v| v as f32 / 1000.0).collect();
    for encoding in [DepthEncoding::MillimetresU16, DepthEncoding::MetresF32] {
        for big_endian in [false, true] {
            for pad in [0usize, 3, 8] {
                let bpp = encoding.bytes_per_pixel();
                let stride = w * bpp + pad;
                let mut bytes = vec![0xAAu8; stride * h];
                for (i, &v) in mm.iter().enumerate() {
                    let at = (i / w) * stride + (i % w) * bpp;
                    let px: Vec<u8> = match (encoding, big_endian) {
                        (DepthEncoding::MillimetresU16, false) => v.to_le_bytes().to_vec(),
                        (DepthEncoding::MillimetresU16, true) => v.to_be_bytes().to_vec(),
                        (DepthEncoding::MetresF32, false) => {
                            (v as f32 / 1000.0).to_le_bytes().to_vec()
                        }
                        (DepthEncoding::MetresF32, true) => {
                            (v as f32 / 1000.0).to_be_bytes().to_vec()
                        }
                    };
                    bytes[at..at + bpp].copy_from_slice(&px);
                }
                let layout = DepthLayout {
                    row_stride: stride,
                    big_endian,
                    ..DepthLayout::packed(w, h, encoding)
                };
                // The last row needs no padding after it.
                let d = DepthImage::from_bytes(&layout, &bytes[..stride * h - pad]).unwrap();
                assert_eq!((d.width, d.height), (w, h));
                assert_eq!(
                    d.metres, want,
                    "{encoding:?} big-endian {big_endian} pad {pad}"
                );
                let mut reused = DepthImage::from_metres(1, 1, vec![0.0]).unwrap();
                reused.fill_from_bytes(&layout, &bytes).unwrap();
                assert_eq!(reused, d);
            }
        }
    }
    let layout = DepthLayout::packed(w, h, DepthEncoding::MillimetresU16);
    let short = DepthLayout {
        row_stride: 9,
        ..layout
    };
    let e = DepthImage::from_bytes(&short, &[0; 100])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("stride") && e.contains("shorter than a row"),
        "{e}"
    );
    let e = DepthImage::from_bytes(&layout, &[0; 29])
        .unwrap_err()
        .to_string();
    assert!(e.contains("at least 30 bytes"), "{e}");
    let huge = DepthLayout {
        row_stride: usize::MAX,
        ..layout
    };
    assert!(DepthImage::from_bytes(&huge, &[0; 30]).is_err());
    let e = DepthEncoding::from_ros("rgb8").unwrap_err().to_string();
    assert!(e.contains("16UC1") && e.contains("32FC1"), "{e}");
    assert_eq!(
        DepthEncoding::from_ros("16UC1").unwrap(),
        DepthEncoding::MillimetresU16
    );
}

//! Scenes, renderer, teacher, supervision and datasets: determinism, analytic geometry,
//! per-embodiment teacher semantics at a gate, supervision properties, bad input.

use embodied_diffusion_scenes::dataset::{generate_sample, write_dataset, Dataset, DatasetOptions};
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::scene::*;
use embodied_diffusion_scenes::teacher::{area_resample, teacher_pixels, TeacherTables};
use embodied_diffusion_scenes::trajectory::{natural_spline, supervise, SupervisionOptions};
use embodied_diffusion_scenes::{generate, Embodiment, Render};
use glam::{Vec2, Vec3};
use rand::SeedableRng;

fn plain(seed: u32) -> Material {
    Material {
        albedo: [0.5, 0.5, 0.5],
        pattern: Pattern::Plain,
        scale: 0.5,
        noise: 0.05,
        seed,
    }
}

/// A big empty room (walls far away) with optional solids.
fn empty_room(solids: Vec<Solid>) -> Scene {
    Scene {
        kind: SceneKind::Room,
        seed: 0,
        room: Room {
            min: Vec3::new(-50.0, -50.0, 0.0),
            max: Vec3::new(50.0, 50.0, 10.0),
            floor_material: 0,
            wall_material: 1,
            ceiling_material: 2,
        },
        solids,
        portals: vec![],
        materials: vec![plain(1), plain(2), plain(3), plain(4)],
        light: Light {
            direction: Vec3::new(0.3, 0.2, 1.0),
            ambient: 0.4,
            diffuse: 0.6,
        },
    }
}

#[test]
fn scenes_and_renders_are_deterministic_and_replayable() {
    let k = intrinsics_for(96, 96, 70.0);
    for kind in SceneKind::ALL {
        let a = generate(kind, 42);
        assert_eq!(a, generate(kind, 42), "{kind:?}");
        assert_ne!(
            a,
            generate(kind, 43),
            "{kind:?}: another seed, another scene"
        );
        let replayed = Scene::from_json(&a.to_json()).unwrap();
        assert_eq!(replayed, a);
        let pose = [0.0, 0.0, 0.3, 0.0, 0.1, 0.0];
        let r = render(&a, &pose, &k);
        assert_eq!(
            r,
            render(&replayed, &pose, &k),
            "{kind:?}: replayed scene renders the same bytes"
        );
        assert!(
            r.depth.iter().all(|&d| d > 0.0 && d.is_finite()),
            "{kind:?}: closed rooms: every ray hits"
        );
    }
    assert!(Scene::from_json("{}").is_err());
}

#[test]
fn floor_depth_matches_the_plane_analytically() {
    let scene = empty_room(vec![]);
    let k = intrinsics_for(64, 48, 70.0);
    let (h, pitch) = (0.8f32, 0.3f32);
    let r = render(&scene, &[0.0, 0.0, h, 0.0, pitch, 0.0], &k);
    let mut checked = 0;
    for v in 0..48 {
        // The optical ray (0, (v - cy)/fy, 1) rotated by the pitch: its downward component.
        let down = (v as f32 - k.cy) / k.fy * pitch.cos() + pitch.sin();
        if down <= 0.05 {
            continue;
        }
        let expected = h / down;
        if expected > 40.0 {
            continue;
        }
        for u in [0usize, 31, 63] {
            let got = r.depth[v * 64 + u];
            assert!(
                (got - expected).abs() <= 1e-4 * expected,
                "row {v} col {u}: depth {got}, plane gives {expected}"
            );
            assert_eq!(Class::from_id(r.class[v * 64 + u]), Class::Floor);
            checked += 1;
        }
    }
    assert!(checked > 40, "{checked} pixels checked");
}

#[test]
fn a_box_edge_lands_where_the_camera_model_puts_it() {
    let m = 3;
    let solid = Solid {
        class: Class::Box,
        shape: Obb::from_bounds(Vec3::new(2.0, -0.5, 0.0), Vec3::new(3.0, 0.5, 3.0)),
        material: m,
    };
    let scene = empty_room(vec![solid]);
    let k = intrinsics_for(101, 101, 70.0);
    let r = render(&scene, &[0.0, 0.0, 1.0, 0.0, 0.0, 0.0], &k);
    // The box's left face edge y = 0.5 at depth 2 is at u = cx - fx * 0.5 / 2.
    let edge = k.cx - k.fx * 0.25;
    let row = 50;
    let inside = (edge + 1.0).ceil() as usize;
    let outside = (edge - 1.0).floor() as usize;
    assert!(
        (r.depth[row * 101 + inside] - 2.0).abs() < 1e-5,
        "inside the edge: {}",
        r.depth[row * 101 + inside]
    );
    assert_eq!(Class::from_id(r.class[row * 101 + inside]), Class::Box);
    assert!(
        r.depth[row * 101 + outside] > 10.0,
        "outside the edge the far wall: {}",
        r.depth[row * 101 + outside]
    );
    assert_eq!(Class::from_id(r.class[row * 101 + outside]), Class::Wall);
    // The box spans exactly the columns between its two edges.
    let box_cols = (0..101)
        .filter(|&u| Class::from_id(r.class[row * 101 + u]) == Class::Box)
        .count() as f32;
    assert!(
        (box_cols - k.fx * 0.5).abs() <= 1.0,
        "{box_cols} columns, expected {}",
        k.fx * 0.5
    );
}

/// A camera at height `z` (pitched down by `pitch`) in front of the (first) gate barrier,
/// looking at its opening of class `opening`.
fn gate_view(seed: u64, opening: PortalClass, z: f32, pitch: f32) -> (Scene, [f32; 6], Portal) {
    let scene = generate(SceneKind::Gate, seed);
    let portal = *scene.portals.iter().find(|p| p.class == opening).unwrap();
    let c = portal.shape.center;
    let pose = [0.0, 0.0, z, 0.0, pitch, (c.y).atan2(c.x)];
    (scene, pose, portal)
}

/// Both embodiments' teacher pixels of a gate view and the pixels that see `opening`.
fn teacher_at_gate(
    seed: u64,
    opening: PortalClass,
    z: f32,
    pitch: f32,
) -> (Render, Vec<f32>, Vec<f32>, Vec<usize>) {
    let tables = TeacherTables::builtin();
    let (ugv, uav) = (
        Embodiment::named("ugv").unwrap(),
        Embodiment::named("uav").unwrap(),
    );
    let (scene, pose, _) = gate_view(seed, opening, z, pitch);
    let r = render(&scene, &pose, &intrinsics_for(96, 96, 70.0));
    let t_ugv = teacher_pixels(&r, &scene, &ugv, pose[2], tables.get("ugv").unwrap());
    let t_uav = teacher_pixels(&r, &scene, &uav, pose[2], tables.get("uav").unwrap());
    let seen = (0..r.portals.len())
        .filter(|&i| r.portals[i] & opening.bit() != 0)
        .collect();
    (r, t_ugv, t_uav, seen)
}

#[test]
fn teacher_at_a_gate_ugv_cannot_uav_can() {
    for seed in 0..5 {
        let pose_z = 1.25;
        let (r, t_ugv, t_uav, opening) =
            teacher_at_gate(seed, PortalClass::GateOpening, pose_z, 0.0);
        assert!(
            opening.len() > 50,
            "seed {seed}: the window is in view ({} pixels)",
            opening.len()
        );
        assert!(
            opening.iter().all(|&i| t_ugv[i] == 0.0),
            "seed {seed}: a quadruped cannot pass the gate opening"
        );
        assert!(
            opening.iter().all(|&i| t_uav[i] == 1.0),
            "seed {seed}: a drone flies through it"
        );
        // The barrier's panels around the window at flight height are obstacles for both.
        let panel_at_flight: Vec<usize> = (0..r.class.len())
            .filter(|&i| {
                Class::from_id(r.class[i]) == Class::Gate
                    && r.portals[i] == 0
                    && (r.points[i].z - pose_z).abs() < 0.1
            })
            .collect();
        assert!(!panel_at_flight.is_empty());
        assert!(
            panel_at_flight
                .iter()
                .all(|&i| t_uav[i] == 0.0 && t_ugv[i] == 0.0),
            "seed {seed}"
        );
        // A drone does not fly through the low passage.
        for (i, (&portals, &t)) in r.portals.iter().zip(&t_uav).enumerate() {
            if portals & PortalClass::Passage.bit() != 0 {
                assert_eq!(t, 0.0, "seed {seed}: pixel {i}");
            }
        }
    }
}

/// The low passage is the ground robot's way through a barrier: the whole opening is free
/// space for it (as the window is for the drone), not only the floor seen through it, which
/// is a sliver no path fits through, so the supervision never went through it.
#[test]
fn teacher_at_the_low_passage_ugv_can_uav_cannot() {
    for seed in 0..5 {
        let (_, t_ugv, t_uav, seen) = teacher_at_gate(seed, PortalClass::Passage, 0.3, 0.1);
        assert!(
            seen.len() > 50,
            "seed {seed}: the passage is in view ({} pixels)",
            seen.len()
        );
        assert!(
            seen.iter().all(|&i| t_ugv[i] == 1.0),
            "seed {seed}: a quadruped walks through the passage"
        );
        assert!(
            seen.iter().all(|&i| t_uav[i] == 0.0),
            "seed {seed}: a drone does not fly through it"
        );
    }
}

#[test]
fn teacher_floor_respects_the_body_and_the_tables_are_checked() {
    let tables = TeacherTables::builtin();
    let ugv = Embodiment::named("ugv").unwrap();
    // A box right ahead: floor within the body radius of it is not traversable.
    let solid = Solid {
        class: Class::Box,
        shape: Obb::from_bounds(Vec3::new(2.0, -0.3, 0.0), Vec3::new(2.4, 0.3, 0.3)),
        material: 3,
    };
    let scene = empty_room(vec![solid]);
    let k = intrinsics_for(96, 96, 70.0);
    let r = render(&scene, &[0.0, 0.0, 0.3, 0.0, 0.15, 0.0], &k);
    let t = teacher_pixels(&r, &scene, &ugv, 0.3, tables.get("ugv").unwrap());
    for ((&t, &p), &class) in t.iter().zip(&r.points).zip(&r.class) {
        if Class::from_id(class) == Class::Floor {
            let near_box = p.x > 2.0 - 0.25 && p.x < 2.4 + 0.25 && p.y.abs() < 0.3 + 0.25;
            assert_eq!(t, if near_box { 0.0 } else { 1.0 }, "floor point {p}");
        } else {
            assert_eq!(t, 0.0);
        }
    }
    // Tables are data and are checked.
    assert!(
        TeacherTables::from_json(r#"{"ugv": {"classes": {"floor": 1.0}, "portals": {}}}"#)
            .unwrap_err()
            .to_string()
            .contains("missing")
    );
    let bad =
        embodied_diffusion_scenes::teacher::BUILTIN_TABLES.replace("\"rug\": 0.8", "\"rug\": 1.8");
    assert!(TeacherTables::from_json(&bad)
        .unwrap_err()
        .to_string()
        .contains("[0, 1]"));
    assert!(tables.get("tank").is_err());
    // Area resampling keeps means.
    let img: Vec<f32> = (0..224 * 224)
        .map(|i| ((i % 224) < 112) as u8 as f32)
        .collect();
    let m = area_resample(&img, 224, 224, 64);
    assert!((m.iter().sum::<f32>() / m.len() as f32 - 0.5).abs() < 1e-5);
}

#[test]
fn supervision_starts_at_the_bottom_ends_at_the_goal_and_stays_on_traversable_cells() {
    // Traversable: the lower half plus a corridor up the right side.
    let n = 64;
    let teacher: Vec<f32> = (0..n * n)
        .map(|i| {
            let (x, y) = (i % n, i / n);
            (y >= 36 || (44..56).contains(&x)) as u8 as f32
        })
        .collect();
    let o = SupervisionOptions::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let s = supervise(&teacher, n, 40, &mut rng, &o).unwrap();
    // Some goals up the corridor cannot be reached by a near-straight path without cutting
    // the corner: those draws are rejected and counted, every attempt.
    assert!(s.paths.len() >= 30, "{} paths", s.paths.len());
    assert!(
        s.rejected >= (40 - s.paths.len()) * o.attempts,
        "{} rejections",
        s.rejected
    );
    for p in &s.paths {
        assert!(
            p.start.y >= 61.0 && (p.start.x - 31.5).abs() < 8.0,
            "start {}",
            p.start
        );
        assert_eq!(*p.control.first().unwrap(), p.start);
        assert_eq!(*p.control.last().unwrap(), p.goal);
        assert_eq!(p.control.len(), o.waypoints + 2);
        assert!(p.goal.distance(p.start) >= o.goal_min_distance);
        assert!(
            p.goal.y < 20.0,
            "the most distant traversable region is up the corridor: goal {}",
            p.goal
        );
        let cell = |c: Vec2| c.y.round() as usize * n + c.x.round() as usize;
        assert_eq!(p.trace[cell(p.start)], 1);
        assert_eq!(p.trace[cell(p.goal)], 1);
        let on: Vec<usize> = (0..n * n).filter(|&i| p.trace[i] == 1).collect();
        let off = on.iter().filter(|&&i| teacher[i] < 0.5).count();
        assert!(
            off as f32 <= o.max_off_fraction * on.len() as f32,
            "{off} of {} trace cells off the traversable region",
            on.len()
        );
        // A thin, connected trace: every cell has an 8-neighbour on the trace.
        for &i in &on {
            let (x, y) = ((i % n) as i64, (i / n) as i64);
            let neighbours = (-1..=1)
                .flat_map(|dy| (-1..=1).map(move |dx| (dx, dy)))
                .filter(|&(dx, dy)| (dx, dy) != (0, 0))
                .filter(|&(dx, dy)| {
                    let (xx, yy) = (x + dx, y + dy);
                    xx >= 0
                        && yy >= 0
                        && xx < n as i64
                        && yy < n as i64
                        && p.trace[(yy as usize) * n + xx as usize] == 1
                })
                .count();
            assert!(
                (1..=4).contains(&neighbours),
                "cell ({x}, {y}) has {neighbours} neighbours"
            );
        }
    }
    // No traversable region: no paths, not an error.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    assert!(supervise(&vec![0.0; n * n], n, 3, &mut rng, &o)
        .unwrap()
        .paths
        .is_empty());
    assert!(supervise(&teacher[1..], n, 3, &mut rng, &o).is_err());
}

#[test]
fn the_spline_interpolates_and_is_smooth() {
    let pts = [
        Vec2::new(0.0, 0.0),
        Vec2::new(5.0, 3.0),
        Vec2::new(10.0, -1.0),
        Vec2::new(15.0, 2.0),
    ];
    let curve = natural_spline(&pts, 0.1);
    for p in pts {
        assert!(
            curve.iter().any(|c| c.distance(p) < 1e-4),
            "{p} on the curve"
        );
    }
    // Smooth: consecutive steps turn by small angles.
    for w in curve.windows(3) {
        let (a, b) = ((w[1] - w[0]).normalize(), (w[2] - w[1]).normalize());
        assert!(a.dot(b) > 0.95, "kink at {}", w[1]);
    }
}

#[test]
fn datasets_are_deterministic_and_read_back() {
    let dir = std::env::temp_dir().join(format!("ed-dataset-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 6, 11);
    o.size = 64;
    o.shard_size = 4;
    o.paths_per_frame = 2;
    let m = write_dataset(&dir.join("a"), &o, &|_| {}).unwrap();
    assert_eq!((m.count, m.shards.len()), (6, 2));
    assert_eq!(m.per_embodiment["ugv"], 3);
    write_dataset(&dir.join("b"), &o, &|_| {}).unwrap();
    for f in [
        "shard-00000.safetensors",
        "shard-00001.safetensors",
        "shard-00000.scenes.jsonl",
    ] {
        assert_eq!(
            std::fs::read(dir.join("a").join(f)).unwrap(),
            std::fs::read(dir.join("b").join(f)).unwrap(),
            "{f}: same seed, same bytes"
        );
    }
    assert!(image::open(dir.join("a/preview.png")).is_ok());
    let mut ds = Dataset::open(dir.join("a")).unwrap();
    assert_eq!(ds.len(), 6);
    for i in [0, 5, 3] {
        let mut generated = generate_sample(i, &o).unwrap();
        (generated.rejected_paths, generated.rejected_frames) = (0, 0);
        assert_eq!(
            ds.get(i).unwrap(),
            generated,
            "sample {i} reads back as generated"
        );
    }
    assert!(ds.get(6).is_err());
    o.seed = 12;
    assert_ne!(
        generate_sample(0, &o).unwrap().rgb,
        generate_sample(
            0,
            &DatasetOptions {
                seed: 11,
                ..o.clone()
            }
        )
        .unwrap()
        .rgb
    );
    assert!(Dataset::open(dir.join("missing"))
        .unwrap_err()
        .to_string()
        .contains("dataset folder"));
}

#[test]
fn roaming_poses_cover_the_route_keep_the_body_clear_and_only_when_asked() {
    use embodied_diffusion_scenes::embodiment::{ROAM_CLEARANCE_M, ROAM_END_M};
    for name in ["ugv", "uav"] {
        let e = Embodiment::named(name).unwrap();
        for (i, kind) in [SceneKind::Gate, SceneKind::TwoGates, SceneKind::Room]
            .into_iter()
            .enumerate()
        {
            let scene = generate(kind, 40 + i as u64);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let poses: Vec<[f32; 6]> = (0..300)
                .map(|_| e.sample_roaming_pose(&scene, &mut rng))
                .collect();
            let end = scene.room.max.x - ROAM_END_M;
            for p in &poses {
                let (z0, z1) = e.body_band(p[2]);
                let fits =
                    scene.body_fits(Vec2::new(p[0], p[1]), e.radius + ROAM_CLEARANCE_M, z0, z1);
                assert!(fits && p[0] <= end + 1e-4, "{name} {kind:?}: pose {p:?}");
            }
            let far = poses.iter().filter(|p| p[0] > 1.0).count();
            let last = poses.iter().map(|p| p[0]).fold(f32::MIN, f32::max);
            assert!(
                far > poses.len() / 3 && last > end - 1.0,
                "{name} {kind:?}: {far} of {} poses beyond 1 m, the farthest at {last} of {end}",
                poses.len()
            );
            let yaw_sd = (poses.iter().map(|p| p[5] * p[5]).sum::<f32>() / 300.0).sqrt();
            assert!(
                (0.45..0.75).contains(&yaw_sd),
                "{name} {kind:?}: yaw sd {yaw_sd}"
            );
        }
    }
    // In a dataset only at the asked fraction: none by default, every frame at 1.
    let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 24, 3);
    o.size = 64;
    let xs = |o: &DatasetOptions| -> Vec<f32> {
        (0..o.count)
            .map(|i| generate_sample(i, o).unwrap().state[0])
            .collect()
    };
    assert!(xs(&o).iter().all(|x| x.abs() <= 0.4), "{:?}", xs(&o));
    o.roam_fraction = 1.0;
    let roaming = xs(&o);
    assert!(
        roaming.iter().filter(|&&x| x > 1.0).count() >= 6,
        "{roaming:?}"
    );
    o.roam_fraction = -0.1;
    assert!(o
        .validate()
        .unwrap_err()
        .to_string()
        .contains("roam fraction"));
}

#[test]
fn bad_dataset_requests_are_clear_errors() {
    let e = Embodiment::named("tank").unwrap_err().to_string();
    assert!(
        e.contains("tank") && e.contains("ugv") && e.contains("uav"),
        "{e}"
    );
    assert!(DatasetOptions::parse_embodiments("wheelchair").is_err());
    let o = DatasetOptions::new(DatasetOptions::parse_embodiments("ugv").unwrap(), 0, 0);
    assert!(o.validate().unwrap_err().to_string().contains("count is 0"));
    let o = DatasetOptions {
        size: 4,
        ..DatasetOptions::new(DatasetOptions::parse_embodiments("ugv").unwrap(), 1, 0)
    };
    assert!(o.validate().is_err());
}

#[test]
fn real_frames_with_external_teacher_maps_make_a_dataset() {
    let dir = std::env::temp_dir().join(format!("ed-external-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // A 100x80 frame, its teacher map (lower 60% traversable) at another size, and a depth.
    image::RgbImage::from_fn(100, 80, |x, y| image::Rgb([x as u8, y as u8, 90]))
        .save(dir.join("f.png"))
        .unwrap();
    image::GrayImage::from_fn(50, 40, |_, y| image::Luma([if y >= 16 { 255 } else { 0 }]))
        .save(dir.join("t.png"))
        .unwrap();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(100, 80, image::Luma([1234]))
        .save(dir.join("d.png"))
        .unwrap();
    std::fs::write(
        dir.join("list.jsonl"),
        "{\"image\": \"f.png\", \"teacher\": \"t.png\", \"state\": [0, 0, 0.3, 0, 0.1, 0], \"embodiment\": \"ugv\", \"depth\": \"d.png\"}\n\
         {\"image\": \"f.png\", \"teacher\": \"t.png\", \"state\": [0, 0, 1.2, 0, 0, 0], \"embodiment\": \"uav\"}\n",
    )
    .unwrap();
    let frames =
        embodied_diffusion_scenes::dataset::ExternalFrame::read_list(&dir.join("list.jsonl"))
            .unwrap();
    let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 0, 3);
    o.size = 64;
    let m = embodied_diffusion_scenes::dataset::write_external_dataset(
        &dir.join("ds"),
        &frames,
        &o,
        &|_| {},
    )
    .unwrap();
    assert_eq!(m.count, 2);
    let mut ds = Dataset::open(dir.join("ds")).unwrap();
    let s0 = ds.get(0).unwrap();
    assert_eq!((s0.embodiment, s0.state[2]), (0, 0.3));
    assert!(s0.depth_mm.iter().all(|&d| d == 1234));
    assert!(s0.scene.is_none());
    // Teacher resampled to 64x64: rows 0-25 not traversable (40% of the height), the rest yes.
    assert_eq!(s0.teacher[10 * 64 + 5], 0.0);
    assert_eq!(s0.teacher[40 * 64 + 5], 1.0);
    assert!(
        s0.goal[0][1] >= 25.0,
        "goal on the traversable part: {:?}",
        s0.goal
    );
    let s1 = ds.get(1).unwrap();
    assert_eq!(s1.embodiment, 1);
    assert!(s1.depth_mm.iter().all(|&d| d == 0));
    std::fs::write(dir.join("bad.jsonl"), "{\"image\": \"f.png\"}\n").unwrap();
    assert!(
        embodied_diffusion_scenes::dataset::ExternalFrame::read_list(&dir.join("bad.jsonl"))
            .unwrap_err()
            .to_string()
            .contains("line 1")
    );
}

#[test]
fn passable_finds_a_gap_the_body_fits_and_generated_scenes_keep_a_route() {
    let mut room = empty_room(vec![]);
    room.room.min = Vec3::new(-1.0, -2.0, 0.0);
    room.room.max = Vec3::new(6.0, 2.0, 2.5);
    // A wall across x = 3 with a gap of 0.8 m between y = 0.2 and y = 1.0.
    let wall = |y0: f32, y1: f32| Solid {
        class: Class::Wall,
        shape: Obb::from_bounds(Vec3::new(2.95, y0, 0.0), Vec3::new(3.05, y1, 2.5)),
        material: 0,
    };
    let mut s = room.clone();
    s.solids = vec![wall(-2.0, 0.2), wall(1.0, 2.0)];
    let passes = |s: &Scene, radius: f32| s.passable(Vec2::ZERO, 5.2, radius, 0.05, 0.4, 0.05);
    assert!(passes(&s, 0.3), "a 0.6 m body through a 0.8 m gap");
    assert!(!passes(&s, 0.45), "a 0.9 m body through a 0.8 m gap");
    // Above the band the gap does not matter: a lintel over it at 1 m blocks only drones.
    s.solids.push(Solid {
        class: Class::Wall,
        shape: Obb::from_bounds(Vec3::new(2.95, 0.2, 1.0), Vec3::new(3.05, 1.0, 2.5)),
        material: 0,
    });
    assert!(passes(&s, 0.3));
    assert!(!s.passable(Vec2::ZERO, 5.2, 0.3, 1.05, 1.35, 0.05));
    // Every generated scene of the evaluation's families keeps a route for every body of
    // the generator's rule (narrow gaps and overhangs may be built closed for some bodies;
    // their scattered boxes still close no route).
    for kind in [
        SceneKind::Gate,
        SceneKind::TwoGates,
        SceneKind::GateObstacle,
        SceneKind::Corridor,
        SceneKind::Room,
        SceneKind::HazardFloor,
    ] {
        for seed in 0..20 {
            let g = generate(kind, seed);
            let to_x = g.room.max.x - embodied_diffusion_scenes::generate::PASSABLE_TO_FAR_WALL;
            for (r, z0, z1) in embodied_diffusion_scenes::generate::PASSABLE_BODIES {
                assert!(
                    g.passable(Vec2::ZERO, to_x, r, z0, z1, 0.05),
                    "{kind:?} seed {seed}: no route for radius {r} in [{z0}, {z1}]"
                );
            }
        }
    }
}

/// A floor hazard is level with the floor, lies across the way (the straight line from the
/// start area crosses it at the room's centre line), keeps a ground body out of it while a
/// drone's band passes over, and the teacher labels it by embodiment: not traversable for
/// the ugv, traversable for the uav; beside it the floor stays as it is.
#[test]
fn floor_hazards_are_flat_across_the_way_and_labelled_by_embodiment() {
    let tables = TeacherTables::builtin();
    let (ugv, uav) = (
        Embodiment::named("ugv").unwrap(),
        Embodiment::named("uav").unwrap(),
    );
    let k = intrinsics_for(96, 96, 70.0);
    for seed in 0..10 {
        let scene = generate(SceneKind::HazardFloor, seed);
        let hazards: Vec<&Solid> = scene
            .solids
            .iter()
            .filter(|s| s.class == Class::Hazard)
            .collect();
        assert!(!hazards.is_empty(), "seed {seed}: no hazard");
        for h in &hazards {
            let (lo, hi) = h.shape.z_range();
            assert!(
                lo >= 0.0 && hi <= 0.005,
                "seed {seed}: not flat: {lo}..{hi}"
            );
        }
        let pool = hazards[0].shape;
        assert!(
            scene.on_hazard(Vec2::new(pool.center.x, pool.center.y), 0.0)
                && !scene.body_stands(Vec2::new(pool.center.x, pool.center.y), 0.25, 0.05, 0.4)
                && scene.body_stands(Vec2::new(pool.center.x, pool.center.y), 0.25, 1.05, 1.35),
            "seed {seed}: the ground body must stay out, the drone may pass"
        );
        // The way ahead is cut for a ground body that ignores the gap beside the hazard.
        let across = (0..=40).any(|i| {
            let y = -0.3 + 0.6 * i as f32 / 40.0;
            scene.on_hazard(Vec2::new(pool.center.x, y), 0.25)
        });
        assert!(across, "seed {seed}: the hazard misses the centre line");
        // Looking at the hazard from the start, at the ugv's camera height.
        let target = Vec3::new(pool.center.x, pool.center.y, 0.0);
        let yaw = (target.y).atan2(target.x);
        let pitch = (0.3f32).atan2(target.x);
        let pose = [0.0, 0.0, 0.3, 0.0, pitch, yaw];
        let r = render(&scene, &pose, &k);
        let t_ugv = teacher_pixels(&r, &scene, &ugv, 0.3, tables.get("ugv").unwrap());
        let t_uav = teacher_pixels(&r, &scene, &uav, 1.2, tables.get("uav").unwrap());
        let on: Vec<usize> = (0..r.class.len())
            .filter(|&i| Class::from_id(r.class[i]) == Class::Hazard)
            .collect();
        assert!(on.len() > 20, "seed {seed}: {} hazard pixels", on.len());
        assert!(on.iter().all(|&i| t_ugv[i] == 0.0));
        // The drone: wherever its body fits over the point (not at a wall).
        let fits = |i: &&usize| {
            let p = r.points[**i];
            scene.body_fits(Vec2::new(p.x, p.y), uav.radius, 1.05, 1.35)
        };
        assert!(on.iter().filter(fits).count() > 10);
        assert!(on.iter().filter(fits).all(|&i| t_uav[i] == 1.0));
        assert!(
            on.iter().all(|&i| r.points[i].z < 0.005),
            "seed {seed}: depth sees the hazard as floor"
        );
    }
}

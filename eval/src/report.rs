//! What an evaluation writes: `report.md` (tables per embodiment and scenario, baselines and
//! ablations beside the method), `episodes.csv` (one row per episode), `replans.csv` (one
//! row per replan: what became of the candidates, what the loop did) and a top-down PNG per
//! episode (scene, trajectory, candidates at the first planning steps).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use embodied_diffusion_scenes::scene::{Class, Obb};
use glam::{Vec2, Vec3};
use image::{Rgb, RgbImage};

use embodied_diffusion::geometry::CandidateStatus;

use crate::episode::{EpisodeResult, Outcome};
use crate::suite::Suite;
use crate::world::Scenario;
use crate::Error;
use embodied_diffusion::navigator::CandidateNote;

/// Aggregates of one (embodiment, scenario, policy) cell, as the method reports them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aggregate {
    pub episodes: usize,
    pub success: f64,
    pub collision: f64,
    /// Share of episodes that ended in a floor hazard (a failure like a collision).
    pub hazard: f64,
    pub timeout: f64,
    /// Mean over episodes of the per-episode minimum clearance (metres).
    pub clearance_m: f64,
    /// Smallest and largest per-episode fraction of trajectory points with a safe margin.
    pub safe_min: f64,
    pub safe_max: f64,
    /// Means over successful episodes (`None` without one).
    pub path_length_m: Option<f64>,
    pub time_to_goal_s: Option<f64>,
    pub inference_ms: Option<f64>,
}

pub fn aggregate(episodes: &[&EpisodeResult]) -> Aggregate {
    let n = episodes.len().max(1) as f64;
    let frac = |o: Outcome| episodes.iter().filter(|e| e.outcome == o).count() as f64 / n;
    let ok: Vec<&&EpisodeResult> = episodes
        .iter()
        .filter(|e| e.outcome == Outcome::Success)
        .collect();
    let mean_ok = |f: fn(&EpisodeResult) -> f64| {
        (!ok.is_empty()).then(|| ok.iter().map(|e| f(e)).sum::<f64>() / ok.len() as f64)
    };
    let inf: Vec<f64> = episodes
        .iter()
        .filter_map(|e| e.mean_inference_ms)
        .collect();
    Aggregate {
        episodes: episodes.len(),
        success: frac(Outcome::Success),
        collision: frac(Outcome::Collision),
        hazard: frac(Outcome::Hazard),
        timeout: frac(Outcome::Timeout),
        clearance_m: episodes
            .iter()
            .map(|e| e.min_clearance_m as f64)
            .sum::<f64>()
            / n,
        safe_min: episodes
            .iter()
            .map(|e| e.safe_fraction as f64)
            .fold(f64::INFINITY, f64::min),
        safe_max: episodes
            .iter()
            .map(|e| e.safe_fraction as f64)
            .fold(f64::NEG_INFINITY, f64::max),
        path_length_m: mean_ok(|e| e.path_length_m as f64),
        time_to_goal_s: mean_ok(|e| e.time_s as f64),
        inference_ms: (!inf.is_empty()).then(|| inf.iter().sum::<f64>() / inf.len() as f64),
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}

/// The markdown report.
pub fn markdown(suite: &Suite, results: &[EpisodeResult], header: &str) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Closed-loop evaluation: suite `{}`\n", suite.name);
    if !suite.description.is_empty() {
        let _ = writeln!(md, "{}\n", suite.description);
    }
    let _ = writeln!(md, "{header}\n");
    let st = &suite.settings;
    let _ = writeln!(
        md,
        "Settings: {0}x{0} frames, hfov {1} deg, planning period {2} s{9}, dt {3} s, goal radius {4} m, time limit {5}; camera-planning policies: {7}; Safe = share of trajectory points whose body surface keeps {6} m from every obstacle (Safe_min / Safe_max: smallest / largest over episodes); clearance = mean over episodes of the smallest body-centre-to-obstacle distance; path length and time to goal over successful episodes. Sensors: {8}.\n",
        st.frame_size, st.hfov_degrees, st.planning_period_s, st.dt_s, st.goal_radius_m,
        st.time_limit_s.map_or(format!("{} x straight distance / speed + 10 s", st.time_limit_factor), |t| format!("{t} s")),
        st.safe_margin_m,
        loop_rules(st),
        st.sensor_models().describe(),
        st.replan_when_idle_s.map_or(String::new(), |g| format!(" (sooner when the robot is done with its step, at least {g} s after its frame)"))
    );
    let policies: Vec<&str> = suite.policies.iter().map(|p| p.name.as_str()).collect();
    let group_of: BTreeMap<&str, &str> = suite
        .policies
        .iter()
        .map(|p| (p.name.as_str(), p.group.as_str()))
        .collect();
    for e in &suite.embodiments {
        let _ = writeln!(md, "## {e}\n");
        // Summary: success per scenario and overall, one row per policy.
        let _ = write!(md, "| policy | group |");
        for s in &suite.scenarios {
            let _ = write!(md, " {} |", s.name);
        }
        let _ = writeln!(md, " all | clearance (m) | inference (ms) |");
        let _ = writeln!(
            md,
            "|---|---|{}---|---|---|",
            "---|".repeat(suite.scenarios.len())
        );
        for p in &policies {
            let _ = write!(md, "| {p} | {} |", group_of[p]);
            for s in &suite.scenarios {
                let cell: Vec<&EpisodeResult> = results
                    .iter()
                    .filter(|r| &r.embodiment == e && r.scenario == s.name && r.policy == *p)
                    .collect();
                let _ = write!(
                    md,
                    " {} |",
                    if cell.is_empty() {
                        "-".into()
                    } else {
                        format!("{:.0}%", 100.0 * aggregate(&cell).success)
                    }
                );
            }
            let all: Vec<&EpisodeResult> = results
                .iter()
                .filter(|r| &r.embodiment == e && r.policy == *p)
                .collect();
            let a = aggregate(&all);
            let _ = writeln!(
                md,
                " {:.0}% | {:.2} | {} |",
                100.0 * a.success,
                a.clearance_m,
                opt(a.inference_ms, 0)
            );
        }
        let _ = writeln!(md);
        for s in &suite.scenarios {
            let _ = writeln!(
                md,
                "### {e}, {} ({}, seeds {:?})\n",
                s.name, s.kind, s.seeds
            );
            let _ = writeln!(md, "| policy | episodes | success | collision | hazard | timeout | clearance (m) | Safe_min | Safe_max | path length (m) | time to goal (s) | inference (ms) |");
            let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|");
            for p in &policies {
                let cell: Vec<&EpisodeResult> = results
                    .iter()
                    .filter(|r| &r.embodiment == e && r.scenario == s.name && r.policy == *p)
                    .collect();
                if cell.is_empty() {
                    continue;
                }
                let a = aggregate(&cell);
                let _ = writeln!(
                    md,
                    "| {p} | {} | {:.0}% | {:.0}% | {:.0}% | {:.0}% | {:.2} | {:.2} | {:.2} | {} | {} | {} |",
                    a.episodes, 100.0 * a.success, 100.0 * a.collision, 100.0 * a.hazard, 100.0 * a.timeout, a.clearance_m, a.safe_min, a.safe_max,
                    opt(a.path_length_m, 2), opt(a.time_to_goal_s, 1), opt(a.inference_ms, 0)
                );
            }
            let _ = writeln!(md);
        }
    }
    md
}

/// One CSV row per episode.
pub fn csv(results: &[EpisodeResult]) -> String {
    let mut s = String::from("embodiment,scenario,kind,seed,policy,group,outcome,time_s,path_length_m,min_clearance_m,safe_fraction,replans,no_path,mean_inference_ms,final_goal_distance_m\n");
    for r in results {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{:?},{:.2},{:.3},{:.3},{:.3},{},{},{},{:.3}",
            r.embodiment,
            r.scenario,
            r.kind,
            r.seed,
            r.policy.replace(',', ";"),
            r.group,
            r.outcome,
            r.time_s,
            r.path_length_m,
            r.min_clearance_m,
            r.safe_fraction,
            r.replans,
            r.no_path,
            r.mean_inference_ms
                .map_or(String::new(), |v| format!("{v:.1}")),
            r.final_goal_distance_m
        );
    }
    s
}

/// One CSV row per replan: where the robot stood, how many candidates were safe, unsafe
/// (with the longest safe prefix among them), not drawn or without depth, how many were
/// bent clear of obstacles, and what the loop did.
pub fn replans_csv(results: &[EpisodeResult]) -> String {
    let mut s = String::from("embodiment,scenario,seed,policy,replan,time_s,x,y,yaw,goal_distance_m,safe,unsafe,no_path,no_depth,longest_safe_prefix_m,refined,action,path_m\n");
    for r in results {
        for (i, p) in r.replan_log.iter().enumerate() {
            let count =
                |f: &dyn Fn(&CandidateNote) -> bool| p.candidates.iter().filter(|c| f(c)).count();
            let longest = p
                .candidates
                .iter()
                .filter(|c| !c.safe)
                .filter_map(|c| c.safe_length)
                .reduce(f32::max);
            let _ = writeln!(
                s,
                "{},{},{},{},{i},{:.2},{:.3},{:.3},{:.3},{:.3},{},{},{},{},{},{},{},{}",
                r.embodiment,
                r.scenario,
                r.seed,
                r.policy.replace(',', ";"),
                p.time_s,
                p.position.x,
                p.position.y,
                p.yaw,
                p.goal_distance_m,
                count(&|c| c.safe),
                count(&|c| c.status == CandidateStatus::Scored && !c.safe),
                count(&|c| matches!(c.status, CandidateStatus::NoPath(_))),
                count(&|c| matches!(c.status, CandidateStatus::NoDepth { .. })),
                longest.map_or(String::new(), |l| format!("{l:.3}")),
                count(&|c| c.refined),
                p.action.name(),
                p.path_m.map_or(String::new(), |l| format!("{l:.3}"))
            );
        }
    }
    s
}

/// A file-name-safe form of a policy name.
pub fn slug(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '-'
            }
        })
        .collect()
}

/// World (x, y) to pixels: x grows to the right, y up; `scale` pixels per metre.
struct Canvas {
    img: RgbImage,
    min: Vec2,
    scale: f32,
}

impl Canvas {
    fn px(&self, p: Vec2) -> Vec2 {
        Vec2::new(
            (p.x - self.min.x) * self.scale,
            self.img.height() as f32 - 1.0 - (p.y - self.min.y) * self.scale,
        )
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }

    fn fill_obb(&mut self, o: &Obb, c: [u8; 3]) {
        let reach = o.half.x.hypot(o.half.y);
        let (a, b) = (
            self.px(o.center.truncate() - Vec2::splat(reach)),
            self.px(o.center.truncate() + Vec2::splat(reach)),
        );
        for y in b.y.floor() as i64..=a.y.ceil() as i64 {
            for x in a.x.floor() as i64..=b.x.ceil() as i64 {
                let w = Vec2::new(
                    x as f32 / self.scale + self.min.x,
                    (self.img.height() as f32 - 1.0 - y as f32) / self.scale + self.min.y,
                );
                if o.footprint_covers(w, 0.0) {
                    self.put(x, y, c);
                }
            }
        }
    }

    fn line(&mut self, p: Vec2, q: Vec2, c: [u8; 3], width: i64) {
        let (a, b) = (self.px(p), self.px(q));
        let n = (a.distance(b) * 2.0).ceil().max(1.0) as usize;
        for i in 0..=n {
            let m = a.lerp(b, i as f32 / n as f32);
            for dy in -(width / 2)..=(width / 2) {
                for dx in -(width / 2)..=(width / 2) {
                    self.put(m.x.round() as i64 + dx, m.y.round() as i64 + dy, c);
                }
            }
        }
    }

    fn polyline(&mut self, points: &[Vec3], c: [u8; 3], width: i64) {
        for w in points.windows(2) {
            self.line(w[0].truncate(), w[1].truncate(), c, width);
        }
    }

    fn circle(&mut self, centre: Vec2, radius_m: f32, c: [u8; 3]) {
        let p = self.px(centre);
        let r = (radius_m * self.scale).max(1.0);
        for y in (p.y - r).floor() as i64..=(p.y + r).ceil() as i64 {
            for x in (p.x - r).floor() as i64..=(p.x + r).ceil() as i64 {
                if Vec2::new(x as f32, y as f32).distance(p) <= r {
                    self.put(x, y, c);
                }
            }
        }
    }
}

/// Top-down plot of an episode: solids in the body's height band dark, others (above or
/// below the body, rugs) light; goal region green; candidates of the first planning steps
/// light blue, the chosen ones blue; the trajectory red (black cross at a collision).
pub fn plot(s: &Scenario, r: &EpisodeResult, goal_radius: f32) -> RgbImage {
    let room = &s.scene.room;
    let scale = 60.0;
    let (w, h) = (
        ((room.max.x - room.min.x) * scale).ceil() as u32 + 1,
        ((room.max.y - room.min.y) * scale).ceil() as u32 + 1,
    );
    let mut c = Canvas {
        img: RgbImage::from_pixel(w, h, Rgb([255, 255, 255])),
        min: room.min.truncate(),
        scale,
    };
    let band = s.body_band(&s.start);
    let (lo, hi) = (room.min.truncate(), room.max.truncate());
    for (a, b) in [
        (lo, Vec2::new(hi.x, lo.y)),
        (Vec2::new(hi.x, lo.y), hi),
        (hi, Vec2::new(lo.x, hi.y)),
        (Vec2::new(lo.x, hi.y), lo),
    ] {
        c.line(a, b, [0, 0, 0], 1);
    }
    // Out-of-band solids first, so that a barrier's in-band panel stays dark where a panel
    // above or below the body shares its footprint.
    let in_band = |solid: &embodied_diffusion_scenes::scene::Solid| {
        let (lo, hi) = solid.shape.z_range();
        !matches!(solid.class, Class::Rug | Class::Hazard) && lo < band.1 && hi > band.0
    };
    for solid in s.scene.solids.iter().filter(|o| !in_band(o)) {
        c.fill_obb(
            &solid.shape,
            match solid.class {
                Class::Rug => [235, 215, 180],
                // Blue where it keeps this body out, pale blue where it flies over.
                Class::Hazard if crate::clearance::on_floor(band) => [90, 150, 230],
                Class::Hazard => [200, 220, 245],
                _ => [200, 200, 200],
            },
        );
    }
    for solid in s.scene.solids.iter().filter(|o| in_band(o)) {
        c.fill_obb(&solid.shape, [70, 70, 70]);
    }
    c.circle(s.goal.truncate(), goal_radius, [120, 220, 120]);
    for snap in &r.snapshots {
        for cand in &snap.candidates {
            c.polyline(cand, [150, 190, 255], 1);
        }
    }
    for snap in &r.snapshots {
        if let Some(p) = &snap.chosen {
            c.polyline(p, [30, 60, 220], 1);
        }
    }
    c.polyline(&r.trace, [220, 30, 30], 3);
    c.circle(s.start.position.truncate(), 0.08, [0, 0, 0]);
    if matches!(r.outcome, Outcome::Collision | Outcome::Hazard) {
        let end = r.trace.last().expect("a trajectory").truncate();
        c.line(
            end - Vec2::splat(0.15),
            end + Vec2::splat(0.15),
            [0, 0, 0],
            2,
        );
        c.line(
            end + Vec2::new(-0.15, 0.15),
            end + Vec2::new(0.15, -0.15),
            [0, 0, 0],
            2,
        );
    }
    c.img
}

/// Writes report.md, episodes.csv, replans.csv and plots/*.png into `out`.
pub fn write_all(
    out: &Path,
    suite: &Suite,
    results: &[EpisodeResult],
    header: &str,
) -> Result<(), Error> {
    let io = |p: &Path, e: std::io::Error| Error(format!("{}: {e}", p.display()));
    std::fs::create_dir_all(out.join("plots")).map_err(|e| io(out, e))?;
    let md = out.join("report.md");
    std::fs::write(&md, markdown(suite, results, header)).map_err(|e| io(&md, e))?;
    let csv_path = out.join("episodes.csv");
    std::fs::write(&csv_path, csv(results)).map_err(|e| io(&csv_path, e))?;
    let replans_path = out.join("replans.csv");
    std::fs::write(&replans_path, replans_csv(results)).map_err(|e| io(&replans_path, e))?;
    for r in results {
        let kind = embodied_diffusion_scenes::SceneKind::parse(&r.kind)
            .expect("episodes come from valid scene kinds");
        let s = Scenario::new(&r.scenario, kind, r.seed, &r.embodiment)?;
        let path = out.join("plots").join(format!(
            "{}_{}_{}_{}.png",
            r.embodiment,
            slug(&r.scenario),
            r.seed,
            slug(&r.policy)
        ));
        plot(&s, r, suite.settings.goal_radius_m)
            .save(&path)
            .map_err(|e| Error(format!("{}: {e}", path.display())))?;
    }
    Ok(())
}

/// The loop rules a report's settings line names (docs/evaluation.md).
fn loop_rules(st: &crate::suite::Settings) -> String {
    let approach = if st.final_approach_m > 0.0 {
        format!("final approach within {} m", st.final_approach_m)
    } else {
        "no final approach".into()
    };
    let away = st
        .away_fraction
        .map_or("paths leading away followed".into(), |f| {
            format!("paths leading away (by more than {f} of their length) not followed")
        });
    let memory = match (st.obstacle_memory, st.memory_range_m) {
        (true, None) => "obstacle memory".to_string(),
        (true, Some(m)) => format!("obstacle memory of points within {m} m"),
        (false, _) => "current frame's obstacles only".to_string(),
    };
    let partial = st.partial_prefix_m.map_or(String::new(), |m| {
        format!("the safe prefix (at least {m} m) of the candidate nearest the goal when none is safe, ")
    });
    let refine = if st.refine_candidates {
        "unsafe candidates bent clear of obstacles, "
    } else {
        ""
    };
    let narrow = st.narrow_margin_m.map_or(String::new(), |m| {
        format!("a {m} m margin where none keeps the full one, ")
    });
    let short = if st.min_path_m > 0.0 {
        format!("paths under {} m not followed, ", st.min_path_m)
    } else {
        String::new()
    };
    let recovery = if st.back_off {
        "back off at the margin, else scan"
    } else {
        "scan when no path is usable"
    };
    let sweep = if st.sweep_reset_m > 0.0 {
        format!(
            ", the sweep restarted {} m from where it began",
            st.sweep_reset_m
        )
    } else {
        String::new()
    };
    let cut = if st.cut_turning_back {
        "paths cut where they turn back, "
    } else {
        ""
    };
    let seen = if st.seen_space {
        "paths cut where the body would enter unseen space, "
    } else {
        ""
    };
    let arrival = st.arrival_radius_m.map_or(String::new(), |m| {
        format!("arrival within {m} m by odometry, ")
    });
    format!(
        "{arrival}{approach}, {away}, {memory}, safety margin {} m, {narrow}{refine}{partial}{cut}{seen}{short}{recovery}{sweep}",
        st.safety_margin_m
    )
}

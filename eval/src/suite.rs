//! Scenario suites as JSON: which scenes (kind and seeds), which embodiments, which policies
//! (the method, baselines, ablations) and the loop's settings. `eval/suites/` holds the
//! smoke suite (CI) and the full suite; a user adds their own file in the same format.
//! The loop settings are the navigator's options ([`NavigatorOptions`], the same defaults)
//! plus the simulator's own (frame, time step, limits, scoring).

use std::path::Path;

use embodied_diffusion::navigator::NavigatorOptions;
use embodied_diffusion_scenes::{Embodiment, SceneKind};
use serde::{Deserialize, Serialize};

use crate::policy::PolicySpec;
use crate::sensors::{
    ColourModel, DepthDropout, DepthNoise, DepthRange, Latency, OdometryDrift, SensorModels,
    SensorPreset, Switch,
};
use crate::world::Scenario;
use crate::Error;

/// Settings of the loop; every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Settings {
    /// Side of the square rendered frame (pixels).
    pub frame_size: usize,
    pub hfov_degrees: f32,
    /// Seconds the robot tracks one plan before the next.
    pub planning_period_s: f32,
    /// A robot done with its step sooner plans again then, no sooner than this many seconds
    /// after its last frame (`NavigatorOptions::replan_when_idle_s`); `null`: every
    /// period only.
    pub replan_when_idle_s: Option<f32>,
    /// Integration step (seconds).
    pub dt_s: f32,
    /// Fixed time limit; `None`: time_limit_factor x straight distance / speed + 10 s.
    pub time_limit_s: Option<f32>,
    pub time_limit_factor: f32,
    /// Success: the body centre within this horizontal distance of the goal.
    pub goal_radius_m: f32,
    /// The navigator declares arrival and stops within this distance of the goal by its
    /// own pose (odometry); `null`: `goal_radius_m`. Under odometry drift a robot that
    /// stops on entering the success radius by its estimate is outside it about half the
    /// time; arriving within a smaller radius leaves room for the drift.
    pub arrival_radius_m: Option<f32>,
    /// Safe_min / Safe_max count trajectory points whose body surface keeps this margin.
    pub safe_margin_m: f32,
    /// Planning steps per episode kept for the plots.
    pub snapshots: usize,
    /// How the robot follows its path.
    pub tracking: Tracking,
    /// Final approach: within this distance (metres) of a goal the camera sees, the robot
    /// drives the straight segment to it when that keeps the body's safety margin from
    /// every seen obstacle (0: never). Applies to the perception policies (diffusion and
    /// PF + teacher) alike.
    pub final_approach_m: f32,
    /// A perception policy's path whose end is farther from the goal than its start by more
    /// than this fraction of its length leads away from the goal (heading more than about
    /// 120 degrees off at 0.5) and is not followed: the robot scans instead. `null`: every
    /// path is followed. (At 0.3, about 107 degrees, a ground robot searching a barrier
    /// for its passage could not follow the barrier away from the goal's side.)
    pub away_fraction: Option<f32>,
    /// The diffusion planner's candidates and the final approach keep clear of what
    /// earlier frames of the episode saw ([`embodied_diffusion::navigator::ObstacleMemory`]), not only the current frame.
    pub obstacle_memory: bool,
    /// For ground robots, floor the traversability map marks as not traversable becomes
    /// obstacle points beside the depth cloud's (`NavigatorOptions::keep_out` with its
    /// default options; drones never use it); false (the navigator's default): depth alone.
    pub keep_out: bool,
    /// Obstacle points farther than this from the camera (metres) are not remembered
    /// (`NavigatorOptions::memory_range_m`); `null`: all are.
    pub memory_range_m: Option<f32>,
    /// The planner's safety margin (metres): a perception policy's candidates and final
    /// approach keep the body surface this far from every obstacle point it knows of (the
    /// engine's `ScoreOptions::safety_margin`). A collision is a margin below 0.
    pub safety_margin_m: f32,
    /// Recovery of a perception policy that finds no usable path while it stands at or
    /// inside its safety margin (a followed safe prefix ends where the margin does; from
    /// there every candidate comes closer within its first centimetres): it backs off,
    /// straight away from the obstacles near it, to 0.15 m beyond the margin
    /// ([`embodied_diffusion::navigator::rules::back_off`]), then scans on. False: it only scans.
    pub back_off: bool,
    /// Where no candidate is safe over the horizon, a perception policy's diffusion
    /// planner follows the safe prefix of the candidate that ends nearest the goal when
    /// that prefix is at least this long (metres): a receding-horizon step toward what it
    /// cannot yet see well. `null`: it scans instead.
    pub partial_prefix_m: Option<f32>,
    /// The diffusion planner bends a candidate that is not safe as drawn away from the
    /// obstacles it knows of (the engine's `PlanOptions::refine`, default options) and
    /// keeps the bent path where that makes it safe or safe for longer. Not in the
    /// method's paper (which scores candidates as drawn); false: scored as drawn.
    pub refine_candidates: bool,
    /// A perception policy's path shorter than this (metres) is no usable path: the robot
    /// scans instead of following it (candidates that collapse onto the robot at a barrier
    /// would hold it in place until the time runs out). 0: every path is followed.
    pub min_path_m: f32,
    /// Where no candidate of the diffusion planner keeps the safety margin, one that keeps
    /// this smaller margin (metres) is accepted: an opening narrower than 2 x (radius +
    /// safety margin) has no candidate that keeps the full margin through it (the ugv's
    /// passage is 0.7-1.0 m wide, 2 x 0.35 m at the defaults). Ignored where it is not below
    /// `safety_margin_m`; `null`: the full margin only.
    pub narrow_margin_m: Option<f32>,
    /// A scan's sweep (+45, -45, +90, -90, +135, -135 degrees around the goal's bearing)
    /// starts again from its first heading only once the robot has moved this far (metres)
    /// from where the sweep began; short paths followed in between do not restart it (a
    /// drone crawling 0.2 m paths in front of a barrier looked at +45 degrees only, never to
    /// the side of the opening). 0: any usable path restarts it.
    pub sweep_reset_m: f32,
    /// A perception policy's path is cut at its point farthest from the robot before the
    /// rules above judge it ([`embodied_diffusion::navigator::path::cut_turning_back`]): a candidate bent onto a
    /// barrier's face ran out along it and back, and a 0.25 m path of that shape moved the
    /// drone nowhere. False: followed whole.
    pub cut_turning_back: bool,
    /// A perception policy's path is cut where the body would enter space no frame has
    /// seen, and the robot turns to look along a path cut short
    /// ([`embodied_diffusion::navigator::SeenSpace`]). False: unseen space counts as free.
    pub seen_space: bool,
    /// Sensor and timing models ([`crate::sensors`]): `"perfect"` (the default: exact
    /// depth, the true pose, no delay) or `"realistic"` (every model below on at its
    /// typical values). Each model's own field overrides the preset: `true` (typical
    /// values), `false` (off) or an object of its fields.
    pub sensors: SensorPreset,
    pub depth_noise: Option<Switch<DepthNoise>>,
    pub depth_range: Option<Switch<DepthRange>>,
    pub depth_dropout: Option<Switch<DepthDropout>>,
    pub colour: Option<Switch<ColourModel>>,
    pub odometry_drift: Option<Switch<OdometryDrift>>,
    pub latency: Option<Switch<Latency>>,
}

/// How the controller follows its path (the navigator's).
pub use embodied_diffusion::navigator::Tracking;

impl Default for Settings {
    /// The navigator's defaults (the loop rules live there), and the simulator's own.
    fn default() -> Self {
        let n = NavigatorOptions::for_embodiment("ugv");
        Settings {
            frame_size: 112,
            hfov_degrees: 70.0,
            planning_period_s: n.planning_period_s,
            replan_when_idle_s: n.replan_when_idle_s,
            dt_s: 0.05,
            time_limit_s: None,
            time_limit_factor: 3.0,
            goal_radius_m: n.goal_radius_m,
            arrival_radius_m: None,
            safe_margin_m: 0.2,
            snapshots: 4,
            tracking: n.tracking,
            final_approach_m: n.final_approach_m,
            away_fraction: n.away_fraction,
            obstacle_memory: n.obstacle_memory,
            keep_out: n.keep_out.is_some(),
            memory_range_m: n.memory_range_m,
            safety_margin_m: n.plan.score.safety_margin,
            back_off: n.back_off,
            partial_prefix_m: n.partial_prefix_m,
            refine_candidates: n.plan.refine.is_some(),
            min_path_m: n.min_path_m,
            narrow_margin_m: n.narrow_margin_m,
            sweep_reset_m: n.sweep_reset_m,
            cut_turning_back: n.cut_turning_back,
            seen_space: n.seen_space.is_some(),
            sensors: SensorPreset::Perfect,
            depth_noise: None,
            depth_range: None,
            depth_dropout: None,
            colour: None,
            odometry_drift: None,
            latency: None,
        }
    }
}

impl Settings {
    /// The sensor and timing models in effect: the preset, then each model's own field.
    pub fn sensor_models(&self) -> SensorModels {
        SensorModels::resolve(
            self.sensors,
            &self.depth_noise,
            &self.depth_range,
            &self.depth_dropout,
            &self.colour,
            &self.odometry_drift,
            &self.latency,
        )
    }

    /// The episode's time limit (seconds): `time_limit_s`, else `time_limit_factor` x the
    /// straight distance at `speed` + 10 s.
    pub fn time_limit(&self, s: &Scenario, speed: f32) -> f32 {
        let straight = s.start.position.truncate().distance(s.goal.truncate());
        self.time_limit_s
            .unwrap_or(self.time_limit_factor * straight / speed + 10.0)
    }

    /// The navigator's options for a scenario's body and a policy under these settings.
    pub fn navigator_options(&self, s: &Scenario, policy: &PolicySpec) -> NavigatorOptions {
        let st = self;
        let e = &s.embodiment;
        let mut o = NavigatorOptions::for_body(e.name, e.mobility, e.body_height, e.radius);
        o.plan.score.safety_margin = st.safety_margin_m;
        if !st.refine_candidates {
            o.plan.refine = None;
        }
        o.seed = (s.seed as u32).wrapping_mul(7919);
        o.planning_period_s = st.planning_period_s;
        o.replan_when_idle_s = st.replan_when_idle_s;
        o.goal_radius_m = st.arrival_radius_m.unwrap_or(st.goal_radius_m);
        o.final_approach_m = st.final_approach_m;
        o.away_fraction = st.away_fraction;
        o.obstacle_memory = st.obstacle_memory;
        o.set_keep_out(st.keep_out);
        o.memory_range_m = st.memory_range_m;
        o.narrow_margin_m = st.narrow_margin_m;
        o.min_path_m = st.min_path_m;
        o.sweep_reset_m = st.sweep_reset_m;
        o.cut_turning_back = st.cut_turning_back;
        if !st.seen_space {
            o.seen_space = None;
        }
        o.back_off = st.back_off;
        o.partial_prefix_m = st.partial_prefix_m;
        o.tracking = st.tracking;
        if let crate::policy::PolicyKind::Diffusion {
            candidates,
            steps,
            sampler,
            selection,
            start_goal,
            traversability,
            goal,
        } = &policy.kind
        {
            o.candidates = *candidates;
            o.steps = *steps;
            o.sampler = *sampler;
            o.selection = *selection;
            o.conditioning = embodied_diffusion::Conditioning {
                start_goal: *start_goal,
                traversability: *traversability,
            };
            o.goal_use = *goal;
        }
        if let crate::policy::PolicyKind::TeacherPotentialField { goal } = &policy.kind {
            o.goal_use = *goal;
        }
        o
    }
}

/// A named group of scenes: one scene kind over several seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    /// Short name in the report ("G", "2G", "GO", ...).
    pub name: String,
    /// A scene kind of the generator (room, corridor, gate, two_gates, gate_obstacle, ...).
    pub kind: String,
    pub seeds: Vec<u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Suite {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub embodiments: Vec<String>,
    pub scenarios: Vec<ScenarioSpec>,
    pub policies: Vec<PolicySpec>,
    #[serde(default)]
    pub settings: Settings,
}

impl Suite {
    pub fn from_json(text: &str, what: &str) -> Result<Suite, Error> {
        let suite: Suite = serde_json::from_str(text).map_err(|e| {
            Error(format!(
                "{what}: not a valid suite: {e} (see eval/suites/smoke.json for the format)"
            ))
        })?;
        suite
            .validate()
            .map_err(|e| Error(format!("{what}: {}", e.0)))?;
        Ok(suite)
    }

    pub fn load(path: &Path) -> Result<Suite, Error> {
        let text =
            std::fs::read_to_string(path).map_err(|e| Error(format!("{}: {e}", path.display())))?;
        Suite::from_json(&text, &path.display().to_string())
    }

    pub fn validate(&self) -> Result<(), Error> {
        if self.embodiments.is_empty() || self.scenarios.is_empty() || self.policies.is_empty() {
            return Err(Error(
                "a suite needs at least one embodiment, one scenario and one policy".into(),
            ));
        }
        for e in &self.embodiments {
            Embodiment::named(e)?;
        }
        for s in &self.scenarios {
            if SceneKind::parse(&s.kind).is_none() {
                let known: Vec<&str> = SceneKind::ALL.iter().map(|k| k.name()).collect();
                return Err(Error(format!(
                    "scenario `{}`: unknown scene kind `{}`; known: {}",
                    s.name,
                    s.kind,
                    known.join(", ")
                )));
            }
            if s.seeds.is_empty() {
                return Err(Error(format!("scenario `{}` lists no seeds", s.name)));
            }
        }
        let mut names = std::collections::BTreeSet::new();
        for p in &self.policies {
            p.validate()?;
            if !names.insert(&p.name) {
                return Err(Error(format!("two policies are named `{}`", p.name)));
            }
        }
        let st = &self.settings;
        let positive = [
            ("planning_period_s", st.planning_period_s),
            ("dt_s", st.dt_s),
            ("goal_radius_m", st.goal_radius_m),
            ("hfov_degrees", st.hfov_degrees),
            ("time_limit_factor", st.time_limit_factor),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Err(Error(format!(
                "settings.{name} = {v} must be a positive number"
            )));
        }
        if st.hfov_degrees >= 170.0
            || st.frame_size < 8
            || st.time_limit_s.is_some_and(|t| !(t.is_finite() && t > 0.0))
        {
            return Err(Error(format!("settings: hfov_degrees {} must be below 170, frame_size {} at least 8, time_limit_s {:?} positive", st.hfov_degrees, st.frame_size, st.time_limit_s)));
        }
        let non_negative = |v: f32| v.is_finite() && v >= 0.0;
        if !non_negative(st.final_approach_m)
            || !non_negative(st.safety_margin_m)
            || !non_negative(st.min_path_m)
            || !non_negative(st.sweep_reset_m)
            || st.away_fraction.is_some_and(|f| !non_negative(f))
        {
            return Err(Error(format!("settings: final_approach_m {}, safety_margin_m {}, min_path_m {} and sweep_reset_m {} must be distances >= 0 (metres) and away_fraction {:?} a fraction >= 0 or null", st.final_approach_m, st.safety_margin_m, st.min_path_m, st.sweep_reset_m, st.away_fraction)));
        }
        if let Some(m) = st.narrow_margin_m.filter(|&m| !non_negative(m)) {
            return Err(Error(format!(
                "settings.narrow_margin_m = {m} must be a distance >= 0 (metres) or null"
            )));
        }
        for (name, v) in [
            ("arrival_radius_m", st.arrival_radius_m),
            ("memory_range_m", st.memory_range_m),
            ("replan_when_idle_s", st.replan_when_idle_s),
        ] {
            if let Some(m) = v.filter(|&m| !(m.is_finite() && m > 0.0)) {
                return Err(Error(format!(
                    "settings.{name} = {m} must be a positive number (metres, seconds) or null"
                )));
            }
        }
        if let Some(m) = st.partial_prefix_m.filter(|&m| !(m.is_finite() && m > 0.0)) {
            return Err(Error(format!(
                "settings.partial_prefix_m = {m} must be a positive distance (metres) or null"
            )));
        }
        st.sensor_models().validate(st.planning_period_s)?;
        Ok(())
    }

    pub fn needs_engine(&self) -> bool {
        self.policies.iter().any(PolicySpec::uses_engine)
    }

    /// Episodes in the order they run: embodiment, scenario, seed, policy.
    pub fn episode_count(&self) -> usize {
        self.embodiments.len()
            * self.scenarios.iter().map(|s| s.seeds.len()).sum::<usize>()
            * self.policies.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_suites_parse_and_bad_ones_say_what_is_wrong() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("suites");
        let mut shipped = 0;
        let files = std::fs::read_dir(&dir)
            .unwrap()
            .chain(std::fs::read_dir(dir.join("sensors")).unwrap());
        for entry in files {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "json") {
                let s = Suite::load(&path).unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
                assert!(s.episode_count() > 0, "{}", path.display());
                shipped += 1;
            }
        }
        assert!(shipped >= 3, "{shipped} suites in {}", dir.display());
        let full =
            Suite::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("suites/full.json")).unwrap();
        assert!(
            full.scenarios.iter().all(|s| s.seeds.len() >= 5),
            "the full suite runs at least 5 seeds per scenario"
        );
        let err = |text: &str| Suite::from_json(text, "t").unwrap_err().0;
        let base = r#"{"name":"x","embodiments":["ugv"],"scenarios":[{"name":"G","kind":"gate","seeds":[0]}],"policies":[{"name":"s","type":"straight_line"}]}"#;
        Suite::from_json(base, "t").unwrap();
        assert!(err(&base.replace("gate", "castle")).contains("unknown scene kind `castle`"));
        assert!(err(&base.replace("\"ugv\"", "\"boat\"")).contains("unknown embodiment `boat`"));
        assert!(err(&base.replace("[0]", "[]")).contains("lists no seeds"));
        assert!(err(&base.replace("straight_line", "teleport")).contains("not a valid suite"));
        assert!(err(&base.replace(
            r#""type":"straight_line""#,
            r#""type":"diffusion","candidates":0"#
        ))
        .contains("must be at least 1"));
        assert!(
            err(&base.replace(r#""name":"x","#, r#""name":"x","settings":{"dt_s":-1},"#))
                .contains("settings.dt_s")
        );
        // Goal use and tracking are options with defaults; the oracle's margin is checked.
        let exact = Suite::from_json(
            &base.replace(
                r#""type":"straight_line""#,
                r#""type":"diffusion","goal":"exact""#,
            ),
            "t",
        )
        .unwrap();
        assert!(matches!(
            exact.policies[0].kind,
            crate::policy::PolicyKind::Diffusion {
                goal: crate::policy::GoalUse::Exact,
                ..
            }
        ));
        let pf = Suite::from_json(
            &base.replace("straight_line", "teacher_potential_field"),
            "t",
        )
        .unwrap();
        assert!(matches!(
            pf.policies[0].kind,
            crate::policy::PolicyKind::TeacherPotentialField {
                goal: crate::policy::GoalUse::Hint
            }
        ));
        assert!(err(&base.replace(
            r#""type":"straight_line""#,
            r#""type":"oracle","margin":-1"#
        ))
        .contains("oracle margin"));
        let pursuit = Suite::from_json(
            &base.replace(
                r#""name":"x","#,
                r#""name":"x","settings":{"tracking":"pursuit"},"#,
            ),
            "t",
        )
        .unwrap();
        assert_eq!(pursuit.settings.tracking, Tracking::Pursuit);
        // The base suite with one loop setting.
        let setting = |key: &str, value: &str| {
            base.replace(
                r#""name":"x","#,
                &format!(r#""name":"x","settings":{{"{key}":{value}}},"#),
            )
        };
        let small = Suite::from_json(&setting("safety_margin_m", "0.05"), "t").unwrap();
        assert_eq!(small.settings.safety_margin_m, 0.05);
        assert!(err(&setting("safety_margin_m", "-0.1")).contains("safety_margin_m"));
        let none = Suite::from_json(&setting("narrow_margin_m", "null"), "t").unwrap();
        assert_eq!(none.settings.narrow_margin_m, None);
        assert!(err(&setting("narrow_margin_m", "-0.01")).contains("narrow_margin_m"));
        let sweep = Suite::from_json(&setting("sweep_reset_m", "0"), "t").unwrap();
        assert_eq!(sweep.settings.sweep_reset_m, 0.0);
        assert!(err(&setting("sweep_reset_m", "-0.5")).contains("sweep_reset_m"));
        let some = Suite::from_json(&setting("partial_prefix_m", "0.3"), "t").unwrap();
        assert_eq!(some.settings.partial_prefix_m, Some(0.3));
        assert!(err(&setting("partial_prefix_m", "0")).contains("partial_prefix_m"));
        // Sensor models: the preset, a model's own fields beside it, errors naming the field.
        let real = Suite::from_json(&setting("sensors", r#""realistic""#), "t").unwrap();
        let m = real.settings.sensor_models();
        assert!(m.depth_noise.is_some() && m.latency.is_some(), "{m:?}");
        assert_eq!(Settings::default().sensor_models(), SensorModels::default());
        let tuned = Suite::from_json(
            &base.replace(
                r#""name":"x","#,
                r#""name":"x","settings":{"sensors":"realistic","depth_noise":{"a_per_m":0.02},"latency":false},"#,
            ),
            "t",
        )
        .unwrap()
        .settings
        .sensor_models();
        assert_eq!(tuned.depth_noise.unwrap().a_per_m, 0.02);
        assert_eq!(tuned.latency, None);
        assert!(tuned.odometry_drift.is_some());
        assert!(err(&setting("latency", r#"{"seconds":5}"#)).contains("latency.seconds"));
        assert!(err(&setting("depth_range", r#"{"min_m":2,"max_m":1}"#)).contains("depth_range"));
        assert!(err(&setting("sensors", r#""lidar""#)).contains("not a valid suite"));
    }
}

//! The node's parameters, set as ROS 2 does on the command line: `--ros-args -p name:=value`
//! (topic names are parameters too). Every parameter has a default; an unknown name or a
//! bad value is an error that says which and what is accepted.

use embodied_diffusion::geometry::camera_to_world;
use embodied_diffusion::glam::Affine3A;
use embodied_diffusion::BackendChoice;

/// What the node runs with.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    pub image_topic: String,
    pub depth_topic: String,
    pub camera_info_topic: String,
    pub odom_topic: String,
    pub goal_topic: String,
    pub path_topic: String,
    pub traversability_topic: String,
    pub candidates_topic: String,
    pub diagnostics_topic: String,
    /// Velocity commands out (`geometry_msgs/Twist`, base frame).
    pub cmd_vel_topic: String,
    /// The navigator's status out (`diagnostic_msgs/DiagnosticStatus`: action, distance to
    /// the goal, goal reached).
    pub status_topic: String,
    /// The static transforms in (`tf2_msgs/TFMessage`): the camera's mount.
    pub tf_static_topic: String,
    /// Simulation time in (`rosgraph_msgs/Clock`), read under `use_sim_time`.
    pub clock_topic: String,
    /// "ugv" or "uav": the state normalisation and the path lifting rules.
    pub embodiment: String,
    pub candidates: usize,
    pub steps: usize,
    pub backend: BackendChoice,
    /// The weights file (the shipped one by default).
    pub weights: String,
    /// The camera's mount when `/tf_static` has none for the camera's frame: x, y, z (m),
    /// roll, pitch, yaw (rad) of the camera *body* frame (x forward, y left, z up) in the
    /// base frame, as `static_transform_publisher` takes it.
    pub camera_to_base: [f32; 6],
    /// The base frame's name (the published path's `frame_id`).
    pub base_frame: String,
    /// Seconds between plans (the navigator's `planning_period_s`: also how much of a path
    /// must be safe). The node plans on the latest RGB-D pair once this much time has passed
    /// and the engine is free; it never queues frames.
    pub planning_period_s: f32,
    /// A robot done with its step (at its path's end, facing its scan heading) plans again
    /// this many seconds after its last frame rather than at the period's end
    /// (`NavigatorOptions::replan_when_idle_s`; 0: at the period's end only).
    pub replan_when_idle_s: f32,
    /// The largest stamp difference of an RGB and a depth image paired together.
    pub max_pair_skew_s: f32,
    pub seed: u32,
    /// Rate of the velocity commands between plans (Hz).
    pub control_rate_hz: f32,
    /// Time from `/clock` instead of the wall clock (stamps, the control rate, staleness).
    pub use_sim_time: bool,
    /// The camera's optical frame in TF; empty: the colour images' `frame_id`.
    pub camera_frame: String,
    /// Log every step (action, distance to the goal, path length, latency) to stderr.
    pub log_steps: bool,
    /// The navigator arrives and stops within this distance of the goal by odometry
    /// (metres). Under odometry drift a radius inside the tolerance you need leaves room
    /// for the drift (eval/RESULTS.md, "Sensors a robot has").
    pub goal_radius_m: f32,
    /// Cut paths where the body would enter space no frame has seen, and turn to look
    /// along a path cut short (`NavigatorOptions::seen_space`).
    pub seen_space: bool,
    /// For a ground robot, floor the traversability map marks as not traversable (water,
    /// mud, keep-out paint: flat in depth) is kept out of like an obstacle
    /// (`NavigatorOptions::keep_out`, off by default; drones fly over and never use it).
    pub keep_out: bool,
    /// Obstacle points farther than this from the camera (metres) are not remembered
    /// (`NavigatorOptions::memory_range_m`; 0: all are). 3 m under stereo depth noise.
    pub memory_range_m: f32,
}

impl Default for Params {
    fn default() -> Self {
        let navigator = embodied_diffusion::NavigatorOptions::for_embodiment("ugv");
        Params {
            image_topic: "/camera/color/image_raw".into(),
            depth_topic: "/camera/aligned_depth_to_color/image_raw".into(),
            camera_info_topic: "/camera/color/camera_info".into(),
            odom_topic: "/odom".into(),
            goal_topic: "/goal_pose".into(),
            path_topic: "/embodied_diffusion/path".into(),
            traversability_topic: "/embodied_diffusion/traversability".into(),
            candidates_topic: "/embodied_diffusion/candidates".into(),
            diagnostics_topic: "/diagnostics".into(),
            cmd_vel_topic: "/cmd_vel".into(),
            status_topic: "/embodied_diffusion/status".into(),
            tf_static_topic: "/tf_static".into(),
            clock_topic: "/clock".into(),
            embodiment: "ugv".into(),
            candidates: 4,
            steps: 20,
            backend: BackendChoice::Auto,
            weights: concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../weights/default.safetensors"
            )
            .into(),
            camera_to_base: [0.0, 0.0, 0.3, 0.0, 0.0, 0.0],
            base_frame: "base_link".into(),
            planning_period_s: navigator.planning_period_s,
            replan_when_idle_s: navigator.replan_when_idle_s.unwrap_or(0.0),
            max_pair_skew_s: 0.05,
            seed: 0,
            control_rate_hz: 20.0,
            use_sim_time: false,
            camera_frame: String::new(),
            log_steps: false,
            goal_radius_m: navigator.goal_radius_m,
            seen_space: navigator.seen_space.is_some(),
            keep_out: navigator.keep_out.is_some(),
            memory_range_m: navigator.memory_range_m.unwrap_or(0.0),
        }
    }
}

const NAMES: &[&str] = &[
    "image_topic",
    "depth_topic",
    "camera_info_topic",
    "odom_topic",
    "goal_topic",
    "path_topic",
    "traversability_topic",
    "candidates_topic",
    "diagnostics_topic",
    "cmd_vel_topic",
    "status_topic",
    "tf_static_topic",
    "clock_topic",
    "embodiment",
    "candidates",
    "steps",
    "backend",
    "weights",
    "camera_to_base",
    "base_frame",
    "planning_period_s",
    "replan_when_idle_s",
    "max_pair_skew_s",
    "seed",
    "control_rate_hz",
    "use_sim_time",
    "camera_frame",
    "log_steps",
    "goal_radius_m",
    "seen_space",
    "keep_out",
    "memory_range_m",
];

impl Params {
    /// Reads `-p name:=value` pairs after `--ros-args` (other ROS arguments are ignored).
    pub fn from_args(args: impl IntoIterator<Item = String>) -> Result<Params, String> {
        let mut p = Params::default();
        let mut args = args.into_iter().skip_while(|a| a != "--ros-args").skip(1);
        while let Some(a) = args.next() {
            if a == "-p" || a == "--param" {
                let kv = args.next().ok_or("`-p` needs `name:=value` after it")?;
                let (k, v) = kv
                    .split_once(":=")
                    .ok_or_else(|| format!("parameter `{kv}`: write it as name:=value"))?;
                p.set(k, v)?;
            }
        }
        Ok(p)
    }

    /// Sets one parameter from its text.
    pub fn set(&mut self, name: &str, value: &str) -> Result<(), String> {
        let number = |what: &str| format!("parameter {name}: `{value}` is not {what}");
        match name {
            "image_topic" => self.image_topic = topic(name, value)?,
            "depth_topic" => self.depth_topic = topic(name, value)?,
            "camera_info_topic" => self.camera_info_topic = topic(name, value)?,
            "odom_topic" => self.odom_topic = topic(name, value)?,
            "goal_topic" => self.goal_topic = topic(name, value)?,
            "path_topic" => self.path_topic = topic(name, value)?,
            "traversability_topic" => self.traversability_topic = topic(name, value)?,
            "candidates_topic" => self.candidates_topic = topic(name, value)?,
            "diagnostics_topic" => self.diagnostics_topic = topic(name, value)?,
            "cmd_vel_topic" => self.cmd_vel_topic = topic(name, value)?,
            "status_topic" => self.status_topic = topic(name, value)?,
            "tf_static_topic" => self.tf_static_topic = topic(name, value)?,
            "clock_topic" => self.clock_topic = topic(name, value)?,
            "control_rate_hz" => {
                self.control_rate_hz = parsed(
                    name,
                    value,
                    |r: &f32| r.is_finite() && *r > 0.0,
                    "a rate above 0 Hz",
                )?
            }
            "use_sim_time" => self.use_sim_time = boolean(name, value)?,
            "log_steps" => self.log_steps = boolean(name, value)?,
            "seen_space" => self.seen_space = boolean(name, value)?,
            "keep_out" => self.keep_out = boolean(name, value)?,
            "replan_when_idle_s" => {
                self.replan_when_idle_s = parsed(
                    name,
                    value,
                    |r: &f32| r.is_finite() && *r >= 0.0,
                    "a number of seconds >= 0 (0: plan at the period's end only)",
                )?
            }
            "memory_range_m" => {
                self.memory_range_m = parsed(
                    name,
                    value,
                    |r: &f32| r.is_finite() && *r >= 0.0,
                    "a distance >= 0 in metres (0: remember every point)",
                )?
            }
            "goal_radius_m" => {
                self.goal_radius_m = parsed(
                    name,
                    value,
                    |r: &f32| r.is_finite() && *r > 0.0,
                    "a positive distance in metres",
                )?
            }
            "camera_frame" => self.camera_frame = value.trim_start_matches('/').to_string(),
            "embodiment" => self.embodiment = value.to_string(),
            "candidates" => {
                self.candidates = parsed(name, value, |&k| k > 0, "a count of at least 1")?
            }
            "steps" => self.steps = parsed(name, value, |&n| n > 0, "a step count of at least 1")?,
            "backend" => self.backend = BackendChoice::parse(value).map_err(|e| e.to_string())?,
            "weights" => self.weights = value.to_string(),
            "camera_to_base" => {
                let v: Vec<f32> = value
                    .trim_matches(|c| c == '[' || c == ']')
                    .split(',')
                    .map(|s| s.trim().parse::<f32>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| number("six numbers [x, y, z, roll, pitch, yaw]"))?;
                self.camera_to_base = v
                    .try_into()
                    .ok()
                    .filter(|v: &[f32; 6]| v.iter().all(|x| x.is_finite()))
                    .ok_or_else(|| number("six finite numbers [x, y, z, roll, pitch, yaw]"))?;
            }
            "base_frame" => self.base_frame = value.to_string(),
            "planning_period_s" => {
                self.planning_period_s = parsed(
                    name,
                    value,
                    |r: &f32| r.is_finite() && *r > 0.0,
                    "a positive number of seconds",
                )?
            }
            "max_pair_skew_s" => {
                self.max_pair_skew_s = parsed(
                    name,
                    value,
                    |s: &f32| s.is_finite() && *s >= 0.0,
                    "a non-negative number of seconds",
                )?
            }
            "seed" => self.seed = parsed(name, value, |_| true, "an unsigned integer")?,
            other => {
                return Err(format!(
                    "unknown parameter `{other}`; the node's parameters are: {}",
                    NAMES.join(", ")
                ))
            }
        }
        Ok(())
    }

    /// The camera's *optical* frame (x right, y down, z forward) in the base frame: the
    /// engine's camera rule ([`camera_to_world`]) with the mount as the pose.
    pub fn camera_to_base(&self) -> Affine3A {
        camera_to_world(&self.camera_to_base)
    }
}

/// `value` as a `T` that `ok` accepts, else an error naming the parameter and `what` it
/// must be.
fn parsed<T: std::str::FromStr>(
    name: &str,
    value: &str,
    ok: impl Fn(&T) -> bool,
    what: &str,
) -> Result<T, String> {
    value
        .parse()
        .ok()
        .filter(ok)
        .ok_or_else(|| format!("parameter {name}: `{value}` is not {what}"))
}

fn boolean(name: &str, value: &str) -> Result<bool, String> {
    match value.to_ascii_lowercase().as_str() {
        "true" | "1" => Ok(true),
        "false" | "0" => Ok(false),
        _ => Err(format!("parameter {name}: `{value}` is not true or false")),
    }
}

fn topic(name: &str, value: &str) -> Result<String, String> {
    let ok = !value.is_empty()
        && value
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/' || c == '~');
    if ok {
        Ok(value.to_string())
    } else {
        Err(format!(
            "parameter {name}: `{value}` is not a topic name (letters, digits, _ and /)"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embodied_diffusion::glam::Vec3;

    #[test]
    fn ros_style_parameters_set_and_bad_ones_are_named() {
        let args = [
            "node",
            "--ros-args",
            "-p",
            "candidates:=2",
            "-p",
            "image_topic:=/cam/image",
            "-p",
            "backend:=cpu",
            "-p",
            "camera_to_base:=[0.1, 0, 0.4, 0, 0.2, 0]",
        ]
        .map(String::from);
        let p = Params::from_args(args).unwrap();
        assert_eq!(p.candidates, 2);
        assert_eq!(p.image_topic, "/cam/image");
        assert_eq!(p.backend, BackendChoice::Cpu);
        assert_eq!(p.camera_to_base, [0.1, 0.0, 0.4, 0.0, 0.2, 0.0]);
        let e = Params::default().set("candidate", "2").unwrap_err();
        assert!(
            e.contains("unknown parameter `candidate`") && e.contains("candidates"),
            "{e}"
        );
        assert!(Params::default().set("steps", "0").is_err());
        assert!(Params::default().set("camera_to_base", "1,2").is_err());
        assert!(Params::default().set("image_topic", "a b").is_err());
        let mut sim = Params::default();
        sim.set("use_sim_time", "true").unwrap();
        sim.set("control_rate_hz", "50").unwrap();
        assert!(sim.use_sim_time && sim.control_rate_hz == 50.0);
        assert!(sim.set("use_sim_time", "yes please").is_err());
        assert!(sim.set("control_rate_hz", "0").is_err());
        sim.set("goal_radius_m", "0.3").unwrap();
        sim.set("seen_space", "true").unwrap();
        let o = crate::node::navigator_options(&sim);
        assert_eq!(o.goal_radius_m, 0.3);
        assert!(o.seen_space.is_some());
        sim.set("seen_space", "false").unwrap();
        assert!(crate::node::navigator_options(&sim).seen_space.is_none());
        assert!(crate::node::navigator_options(&Params::default())
            .seen_space
            .is_some());
        // Keep-out points: off by default, on by parameter for a ground robot, never for a
        // drone.
        assert!(crate::node::navigator_options(&Params::default())
            .keep_out
            .is_none());
        sim.set("keep_out", "true").unwrap();
        assert!(crate::node::navigator_options(&sim).keep_out.is_some());
        sim.set("keep_out", "false").unwrap();
        assert!(crate::node::navigator_options(&sim).keep_out.is_none());
        let mut drone = Params {
            embodiment: "uav".into(),
            ..Params::default()
        };
        drone.set("keep_out", "true").unwrap();
        assert!(crate::node::navigator_options(&drone).keep_out.is_none());
        assert!(sim.set("goal_radius_m", "-1").is_err());
        assert_eq!(crate::node::navigator_options(&sim).memory_range_m, None);
        sim.set("memory_range_m", "3").unwrap();
        assert_eq!(
            crate::node::navigator_options(&sim).memory_range_m,
            Some(3.0)
        );
        assert!(sim.set("memory_range_m", "-3").is_err());
        let idle = |p: &Params| crate::node::navigator_options(p).replan_when_idle_s;
        assert_eq!(idle(&Params::default()), Some(0.5));
        sim.set("replan_when_idle_s", "0").unwrap();
        assert_eq!(idle(&sim), None);
        sim.set("replan_when_idle_s", "0.25").unwrap();
        assert_eq!(idle(&sim), Some(0.25));
        assert!(sim.set("replan_when_idle_s", "-1").is_err());
    }

    #[test]
    fn a_level_forward_camera_looks_along_base_x() {
        let p = Params::default();
        let t = p.camera_to_base();
        // Optical +z (forward) is base +x; optical +x (right) is base -y; the camera 0.3 m up.
        let forward = t.transform_vector3(Vec3::Z);
        let right = t.transform_vector3(Vec3::X);
        assert!((forward - Vec3::X).length() < 1e-6, "{forward}");
        assert!((right + Vec3::Y).length() < 1e-6, "{right}");
        assert!((t.translation.z - 0.3).abs() < 1e-6);
    }
}

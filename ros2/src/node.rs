//! The navigation node: camera, depth, camera info, odometry, the camera's mount
//! (`/tf_static`) and a goal in; velocity commands (`/cmd_vel`), the path, the navigator's
//! status, the traversability map, every candidate and diagnostics out. Every decision is
//! the crate's [`Navigator`] (the loop the evaluation measures): it plans on the latest
//! RGB-D pair whenever the engine is free (`submit` / `try_collect`: the loop never blocks
//! on inference, so a camera faster than the planner costs dropped frames, never a queue),
//! and between plans it sends the navigator's velocity command at a fixed control rate.

use std::time::{Duration, Instant};

use embodied_diffusion::glam::{Affine3A, Vec2, Vec3};
use embodied_diffusion::navigator::{Action, Navigator, NavigatorOptions, Pose, Step, View};
use embodied_diffusion::{DepthImage, Engine, EngineOptions, Pending, Prediction, Velocity};
use ros2_client::{NodeName, NodeOptions, Publisher, Subscription};

use crate::convert;
use crate::dds::{
    advertise, advertise_with, subscribe, subscribe_with, Discovery, COMMAND_QOS, LATCHED_QOS,
};
use crate::msg::{
    CameraInfo, Clock, ColorRgba, DiagnosticArray, DiagnosticStatus, Header, Image, KeyValue,
    Marker, MarkerArray, Odometry, Path, Point, Pose as PoseMsg, PoseStamped, Quaternion,
    TfMessage, Time, Twist, Vector3,
};
use crate::odometry::OdometryHistory;
use crate::pairing::Pairing;
use crate::params::Params;
use crate::tf::StaticTree;

/// Counters the diagnostics report.
#[derive(Debug, Default, Clone)]
pub struct Counters {
    pub colour: u64,
    pub depth: u64,
    pub malformed: u64,
    pub plans: u64,
    pub commands: u64,
    pub last_latency_ms: f64,
}

/// An inference in flight and what its result needs.
struct InFlight {
    pending: Pending,
    header: Header,
    depth: DepthImage,
    intrinsics: embodied_diffusion::Intrinsics,
    pose: Pose,
    received: Instant,
}

/// The latest odometry: the base frame's pose in the odometry frame.
struct Odom {
    base_to_world: Affine3A,
    frame_id: String,
    /// The node's clock when it arrived (seconds).
    at: f64,
}

/// Odometry older than this (node clock) stops the robot: it no longer knows where it is.
const ODOMETRY_TIMEOUT_S: f64 = 0.5;

fn log(msg: impl std::fmt::Display) {
    eprintln!("[embodied_diffusion] {msg}");
}

/// The node's clock: `/clock` under `use_sim_time` (none before the first message), else
/// the wall clock.
fn now(params: &Params, clock: Option<Time>) -> Option<f64> {
    if params.use_sim_time {
        clock.map(Time::seconds)
    } else {
        Some(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        )
    }
}

/// The navigator's options for the node's parameters: the evaluation's defaults for the
/// embodiment, with the node's candidate count, steps, seed, period (and when an idle robot
/// plans sooner), arrival radius,
/// seen-space rule, keep-out points and memory range.
pub fn navigator_options(params: &Params) -> NavigatorOptions {
    let mut o = NavigatorOptions::for_embodiment(&params.embodiment);
    o.candidates = params.candidates;
    o.steps = params.steps;
    o.seed = params.seed;
    o.planning_period_s = params.planning_period_s;
    o.replan_when_idle_s = (params.replan_when_idle_s > 0.0).then_some(params.replan_when_idle_s);
    o.goal_radius_m = params.goal_radius_m;
    o.memory_range_m = (params.memory_range_m > 0.0).then_some(params.memory_range_m);
    if !params.seen_space {
        o.seen_space = None;
    }
    o.set_keep_out(params.keep_out);
    o
}

/// Runs the node until `stop` returns true.
pub fn run(params: &Params, discovery: Discovery, stop: impl Fn() -> bool) -> Result<(), String> {
    let mut engine = Engine::load(
        &params.weights,
        &EngineOptions {
            backend: params.backend,
            ..Default::default()
        },
    )
    .map_err(|e| format!("weights {}: {e}", params.weights))?;
    log(format!("backend: {}", engine.selection));
    if let Some(w) = engine.network().config.steps_warning(params.steps) {
        log(format!(
            "warning: parameter steps: {w} (set steps to the weights' count)"
        ));
    }
    let map = engine.network().config.student.map_size;
    if !engine
        .network()
        .config
        .embodiments
        .contains_key(&params.embodiment)
    {
        return Err(format!(
            "embodiment `{}` is not in the weights (they hold: {})",
            params.embodiment,
            engine
                .network()
                .config
                .embodiments
                .keys()
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let mut navigator = Navigator::new(navigator_options(params)).map_err(|e| e.to_string())?;

    let context = discovery.context()?;
    let mut node = context
        .new_node(
            NodeName::new("/", "embodied_diffusion").map_err(|e| format!("{e:?}"))?,
            NodeOptions::new(),
        )
        .map_err(|e| format!("ROS 2 node: {e:?}"))?;
    let colour_sub: Subscription<Image> =
        subscribe(&mut node, &params.image_topic, "sensor_msgs", "Image")?;
    let depth_sub: Subscription<Image> =
        subscribe(&mut node, &params.depth_topic, "sensor_msgs", "Image")?;
    let info_sub: Subscription<CameraInfo> = subscribe(
        &mut node,
        &params.camera_info_topic,
        "sensor_msgs",
        "CameraInfo",
    )?;
    let odom_sub: Subscription<Odometry> =
        subscribe(&mut node, &params.odom_topic, "nav_msgs", "Odometry")?;
    let goal_sub: Subscription<PoseStamped> = subscribe(
        &mut node,
        &params.goal_topic,
        "geometry_msgs",
        "PoseStamped",
    )?;
    let tf_sub: Subscription<TfMessage> = subscribe_with(
        &mut node,
        &params.tf_static_topic,
        "tf2_msgs",
        "TFMessage",
        LATCHED_QOS,
    )?;
    let clock_sub: Subscription<Clock> =
        subscribe(&mut node, &params.clock_topic, "rosgraph_msgs", "Clock")?;
    let path_pub: Publisher<Path> = advertise(&mut node, &params.path_topic, "nav_msgs", "Path")?;
    let trav_pub: Publisher<Image> = advertise(
        &mut node,
        &params.traversability_topic,
        "sensor_msgs",
        "Image",
    )?;
    let cand_pub: Publisher<MarkerArray> = advertise(
        &mut node,
        &params.candidates_topic,
        "visualization_msgs",
        "MarkerArray",
    )?;
    let diag_pub: Publisher<DiagnosticArray> = advertise(
        &mut node,
        &params.diagnostics_topic,
        "diagnostic_msgs",
        "DiagnosticArray",
    )?;
    let cmd_pub: Publisher<Twist> = advertise_with(
        &mut node,
        &params.cmd_vel_topic,
        "geometry_msgs",
        "Twist",
        COMMAND_QOS,
    )?;
    let status_pub: Publisher<DiagnosticStatus> = advertise(
        &mut node,
        &params.status_topic,
        "diagnostic_msgs",
        "DiagnosticStatus",
    )?;

    let fallback_mount = params.camera_to_base();
    let control_period = 1.0 / params.control_rate_hz as f64;
    let skew_ns = (params.max_pair_skew_s as f64 * 1e9) as i64;

    let mut pairing = Pairing::default();
    let mut info: Option<CameraInfo> = None;
    let mut tree = StaticTree::default();
    let mut warned_mount = false;
    let mut clock: Option<Time> = None;
    let mut odom: Option<Odom> = None;
    // Odometry by stamp, to register each frame with the pose at its own stamp.
    let mut history = OdometryHistory::default();
    let mut counters = Counters::default();
    let mut in_flight: Option<InFlight> = None;
    let mut prediction = Prediction::default();
    // The depth of the frame in flight, reused from plan to plan.
    let mut depth_buffer: Option<DepthImage> = None;
    // The node clock when the last frame was submitted.
    let mut last_submit: Option<f64> = None;
    let mut last_diagnostics = Instant::now();
    let mut last_command: Option<f64> = None;
    let mut last_status: Option<f64> = None;
    let mut last_step: Option<(Action, Option<f32>)> = None;
    let malformed = |what: &str, e: String, counters: &mut Counters| {
        counters.malformed += 1;
        log(format!("skipped a {what} message: {e}"));
    };

    while !stop() {
        while let Ok(Some((m, _))) = clock_sub.take() {
            clock = Some(m.clock);
        }
        while let Ok(Some((m, _))) = colour_sub.take() {
            counters.colour += 1;
            pairing.push_colour(m);
        }
        while let Ok(Some((m, _))) = depth_sub.take() {
            counters.depth += 1;
            pairing.push_depth(m);
        }
        while let Ok(Some((m, _))) = info_sub.take() {
            info = Some(m);
        }
        while let Ok(Some((m, _))) = tf_sub.take() {
            if let Err(e) = tree.add(&m) {
                malformed("tf_static", e, &mut counters);
            }
        }
        while let Ok(Some((m, _))) = odom_sub.take() {
            match convert::pose(&m.pose.pose, "odometry") {
                Ok(base_to_world) => {
                    history.push(m.header.stamp.nanos(), base_to_world);
                    odom = Some(Odom {
                        base_to_world,
                        frame_id: m.header.frame_id,
                        at: now(params, clock).unwrap_or(0.0),
                    })
                }
                Err(e) => malformed("odometry", e, &mut counters),
            }
        }
        while let Ok(Some((m, _))) = goal_sub.take() {
            let frames = odom.as_ref().map(|o| o.frame_id.trim_start_matches('/'));
            let goal_frame = m.header.frame_id.trim_start_matches('/');
            let result = match frames {
                Some(f) if !f.is_empty() && !goal_frame.is_empty() && f != goal_frame => {
                    Err(format!(
                        "the goal is in frame `{goal_frame}` but odometry in `{f}`: send the \
                         goal in `{f}` (the node does not transform between frames)"
                    ))
                }
                _ => convert::pose(&m.pose, "goal").and_then(|t| {
                    navigator
                        .set_goal(t.translation.into())
                        .map_err(|e| e.to_string())
                }),
            };
            if let Err(e) = result {
                malformed("goal", e, &mut counters);
            }
        }

        // The engine is free and the navigator wants a plan (the period is over, or the
        // robot is done with its step); a clock that went back (a simulator restarted)
        // plans at once. Asked only when a plan could start.
        let due = in_flight.is_none()
            && navigator.goal().is_some()
            && odom
                .as_ref()
                .zip(now(params, clock))
                .is_some_and(|(o, t)| match last_submit {
                    Some(s) if t >= s => {
                        let (p, yaw) = Pose::planar_of(&o.base_to_world);
                        navigator.wants_plan(p, yaw, Some((t - s) as f32))
                    }
                    _ => true,
                });
        if due {
            if let (Some(ci), Some(o)) = (&info, &odom) {
                if let Some((colour, depth_msg)) = pairing.take_pair(skew_ns) {
                    let camera_frame = if params.camera_frame.is_empty() {
                        colour.header.frame_id.as_str()
                    } else {
                        params.camera_frame.as_str()
                    };
                    let mount = tree.lookup(&params.base_frame, camera_frame);
                    if mount.is_none() && !warned_mount {
                        warned_mount = true;
                        log(format!(
                            "no /tf_static transform {} -> {camera_frame}: using the \
                             camera_to_base parameter",
                            params.base_frame
                        ));
                    }
                    let started = (|| -> Result<InFlight, String> {
                        let frame = convert::frame(&colour)?;
                        let k = convert::intrinsics(ci, frame.layout.width, frame.layout.height)?;
                        let mut depth = match depth_buffer.take() {
                            Some(d) => d,
                            None => DepthImage::from_metres(1, 1, vec![0.0])
                                .map_err(|e| e.to_string())?,
                        };
                        convert::depth(&depth_msg, &mut depth)?;
                        // The pose at the frame's own stamp, not the latest.
                        let at_frame = history
                            .at(colour.header.stamp.nanos())
                            .unwrap_or(o.base_to_world);
                        let pose = Pose::from_odometry(at_frame, mount.unwrap_or(fallback_mount))
                            .map_err(|e| e.to_string())?;
                        let view = View {
                            depth: &depth,
                            intrinsics: k,
                            pose,
                        };
                        let options = navigator
                            .infer_options(&view, map)
                            .map_err(|e| e.to_string())?;
                        let pending = engine
                            .submit(&frame, &navigator.robot_state(&view), &options)
                            .map_err(|e| e.to_string())?;
                        Ok(InFlight {
                            pending,
                            header: colour.header.clone(),
                            depth,
                            intrinsics: k,
                            pose,
                            received: Instant::now(),
                        })
                    })();
                    match started {
                        Ok(f) => {
                            in_flight = Some(f);
                            last_submit = now(params, clock);
                        }
                        Err(e) => malformed("camera", e, &mut counters),
                    }
                }
            }
        }

        if let Some(f) = in_flight.take() {
            match engine.try_collect(&f.pending, &mut prediction) {
                Ok(false) => in_flight = Some(f),
                Ok(true) => {
                    counters.plans += 1;
                    counters.last_latency_ms = f.received.elapsed().as_secs_f64() * 1e3;
                    let view = View {
                        depth: &f.depth,
                        intrinsics: f.intrinsics,
                        pose: f.pose,
                    };
                    match navigator.step_predicted(&view, &prediction) {
                        Ok(step) => {
                            let header = Header {
                                stamp: f.header.stamp,
                                frame_id: params.base_frame.clone(),
                            };
                            let _ = path_pub.publish(path_message(&header, &step));
                            if let Some(plan) = &step.plan {
                                let _ = cand_pub.publish(candidate_markers(&header, plan));
                                let _ = trav_pub.publish(traversability_image(
                                    &f.header,
                                    &prediction.traversability,
                                    prediction.map_size,
                                ));
                            }
                            if params.log_steps {
                                log(format!(
                                    "step {}: {} at {:.2} m from the goal, path {} m, latency {:.0} ms",
                                    counters.plans,
                                    step.action.name(),
                                    step.goal_distance_m,
                                    step.path_world.as_deref().map_or("-".into(), |p| format!(
                                        "{:.2}",
                                        embodied_diffusion::navigator::path::path_length(p)
                                    )),
                                    counters.last_latency_ms
                                ));
                            }
                            last_step = Some((step.action, Some(step.goal_distance_m)));
                            last_status = None;
                        }
                        Err(e) => malformed("depth", e.to_string(), &mut counters),
                    }
                    depth_buffer = Some(f.depth);
                }
                Err(e) => log(format!("inference failed: {e}")),
            }
        }

        // The velocity command at the control rate, and the status twice a second.
        if let Some(t) = now(params, clock) {
            if last_command.is_none_or(|c| t - c >= control_period || t < c) {
                last_command = Some(t);
                let fresh = odom.as_ref().filter(|o| t - o.at <= ODOMETRY_TIMEOUT_S);
                let (v, here) = match fresh {
                    Some(o) => {
                        let (p, yaw) = Pose::planar_of(&o.base_to_world);
                        (navigator.command(p, yaw, control_period as f32), Some(p))
                    }
                    None => (Velocity::ZERO, None),
                };
                let _ = cmd_pub.publish(twist(v));
                counters.commands += 1;
                if last_status.is_none_or(|s| t - s >= 0.5 || t < s) {
                    last_status = Some(t);
                    let _ = status_pub.publish(status(&navigator, here, last_step));
                }
            }
        }

        if last_diagnostics.elapsed() >= Duration::from_secs(1) {
            last_diagnostics = Instant::now();
            let _ = diag_pub.publish(diagnostics(&engine, &counters, pairing.dropped));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// A velocity command as `geometry_msgs/Twist` (base frame).
pub fn twist(v: Velocity) -> Twist {
    Twist {
        linear: Vector3 {
            x: v.linear.x as f64,
            y: v.linear.y as f64,
            z: 0.0,
        },
        angular: Vector3 {
            x: 0.0,
            y: 0.0,
            z: v.angular as f64,
        },
    }
}

/// The navigator's status: its last action (`arrived` once the robot stands within the goal
/// radius), the distance to the goal and whether it is reached.
pub fn status(
    navigator: &Navigator,
    here: Option<Vec2>,
    last: Option<(Action, Option<f32>)>,
) -> DiagnosticStatus {
    let kv = |k: &str, v: String| KeyValue {
        key: k.into(),
        value: v,
    };
    let goal = navigator.goal();
    let reached = here.is_some_and(|p| navigator.arrived_at(p));
    let action = match (goal, reached, last) {
        (None, _, _) => "waiting_for_goal",
        (Some(_), true, _) => Action::Arrived.name(),
        (Some(_), false, Some((a, _))) => a.name(),
        (Some(_), false, None) => "waiting_for_frames",
    };
    let distance = match (goal, here) {
        (Some(g), Some(p)) => Some(p.distance(g.truncate())),
        _ => last.and_then(|l| l.1),
    };
    DiagnosticStatus {
        level: DiagnosticStatus::OK,
        name: "embodied_diffusion: navigator".into(),
        message: action.into(),
        hardware_id: String::new(),
        values: vec![
            kv("action", action.into()),
            kv(
                "goal_distance_m",
                distance.map_or(String::new(), |d| format!("{d:.3}")),
            ),
            kv("goal_reached", reached.to_string()),
        ],
    }
}

/// The path the navigator follows as a `nav_msgs/Path` in the base frame of the step's
/// frame (empty while it scans, backs off along no path, or has arrived: the velocity
/// command says what the robot does then).
pub fn path_message(header: &Header, step: &Step) -> Path {
    let poses = step.path_base.as_deref().unwrap_or_default();
    Path {
        header: header.clone(),
        poses: poses_along(header, poses),
    }
}

/// Poses at the waypoints, each facing the next one.
fn poses_along(header: &Header, points: &[Vec3]) -> Vec<PoseStamped> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let next = points.get(i + 1).or(i.checked_sub(1).map(|j| &points[j]));
            let yaw = match next {
                Some(n) if i + 1 < points.len() => (n.y - p.y).atan2(n.x - p.x),
                Some(prev) => (p.y - prev.y).atan2(p.x - prev.x),
                None => 0.0,
            } as f64;
            PoseStamped {
                header: header.clone(),
                pose: PoseMsg {
                    position: (*p).into(),
                    orientation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: (yaw / 2.0).sin(),
                        w: (yaw / 2.0).cos(),
                    },
                },
            }
        })
        .collect()
}

/// Every candidate as a line strip (the selected one green, safe ones blue, unsafe red).
pub fn candidate_markers(header: &Header, plan: &embodied_diffusion::Plan) -> MarkerArray {
    let mut markers = vec![Marker {
        header: header.clone(),
        ns: "candidates".into(),
        action: Marker::DELETE_ALL,
        ..Default::default()
    }];
    for (i, c) in plan.candidates.iter().enumerate() {
        let safe = c.score.as_ref().is_some_and(|s| s.safe);
        let color = if plan.selected == Some(i) {
            ColorRgba {
                r: 0.1,
                g: 0.9,
                b: 0.2,
                a: 1.0,
            }
        } else if safe {
            ColorRgba {
                r: 0.2,
                g: 0.4,
                b: 1.0,
                a: 0.8,
            }
        } else {
            ColorRgba {
                r: 1.0,
                g: 0.2,
                b: 0.1,
                a: 0.6,
            }
        };
        markers.push(Marker {
            header: header.clone(),
            ns: "candidates".into(),
            id: i as i32,
            kind: Marker::LINE_STRIP,
            action: Marker::ADD,
            pose: PoseMsg::default(),
            scale: Point {
                x: if plan.selected == Some(i) { 0.05 } else { 0.02 },
                y: 0.0,
                z: 0.0,
            },
            color,
            points: c.waypoints_base.iter().map(|&p| p.into()).collect(),
            ..Default::default()
        });
    }
    MarkerArray { markers }
}

/// The traversability map as a `32FC1` image, stamped with its frame.
pub fn traversability_image(header: &Header, t: &[f32], size: usize) -> Image {
    Image {
        header: header.clone(),
        height: size as u32,
        width: size as u32,
        encoding: "32FC1".into(),
        is_bigendian: 0,
        step: 4 * size as u32,
        data: t.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

fn diagnostics(engine: &Engine, c: &Counters, dropped: u64) -> DiagnosticArray {
    let kv = |k: &str, v: String| KeyValue {
        key: k.into(),
        value: v,
    };
    DiagnosticArray {
        header: Header::default(),
        status: vec![DiagnosticStatus {
            level: if c.malformed == 0 {
                DiagnosticStatus::OK
            } else {
                DiagnosticStatus::WARN
            },
            name: "embodied_diffusion: planner".into(),
            message: format!("{} paths", c.plans),
            hardware_id: engine.backend_name(),
            values: vec![
                kv("backend", engine.backend_name()),
                kv("latency_ms", format!("{:.1}", c.last_latency_ms)),
                kv("colour_frames", c.colour.to_string()),
                kv("depth_frames", c.depth.to_string()),
                kv("dropped_frames", dropped.to_string()),
                kv("malformed_messages", c.malformed.to_string()),
                kv("paths", c.plans.to_string()),
                kv("velocity_commands", c.commands.to_string()),
            ],
        }],
    }
}

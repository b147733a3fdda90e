//! The navigation node: camera, depth, camera info, odometry and a goal in; the selected
//! path, the traversability map, every candidate and diagnostics out. It plans on the
//! latest RGB-D pair whenever the engine is free (`submit` / `try_collect`: the loop never
//! blocks on inference), so a camera faster than the planner costs dropped frames, never a
//! queue.

use std::net::Ipv4Addr;
use std::time::{Duration, Instant};

use embodied_diffusion::geometry::camera::optical_to_body;
use embodied_diffusion::geometry::{goal_view, PlanOptions};
use embodied_diffusion::glam::{Affine3A, Vec3};
use embodied_diffusion::{
    DepthImage, Engine, EngineOptions, InferOptions, Pending, Prediction, RobotState,
};
use ros2_client::dds::rustdds::{DomainParticipantBuilder, Topic};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
};
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::convert;
use crate::msg::{
    CameraInfo, ColorRgba, DiagnosticArray, DiagnosticStatus, Header, Image, KeyValue, Marker,
    MarkerArray, Odometry, Path, Point, Pose, PoseStamped, Quaternion,
};
use crate::pairing::Pairing;
use crate::params::Params;

/// Where DDS may talk, from ROS 2's own switches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Discovery {
    pub domain_id: u16,
    /// `ROS_LOCALHOST_ONLY=1` or `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`: 127.0.0.1 only.
    pub localhost_only: bool,
}

impl Discovery {
    pub fn from_env() -> Result<Self, String> {
        let var = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
        let domain_id = match var("ROS_DOMAIN_ID") {
            None => 0,
            Some(v) => v
                .parse::<u16>()
                .ok()
                .filter(|&d| d <= 232)
                .ok_or_else(|| format!("ROS_DOMAIN_ID `{v}`: need 0 to 232"))?,
        };
        let localhost_only = var("ROS_LOCALHOST_ONLY").as_deref() == Some("1")
            || var("ROS_AUTOMATIC_DISCOVERY_RANGE")
                .is_some_and(|v| v.eq_ignore_ascii_case("localhost"));
        Ok(Discovery {
            domain_id,
            localhost_only,
        })
    }

    pub fn context(&self) -> Result<Context, String> {
        let mut builder = DomainParticipantBuilder::new(self.domain_id);
        if self.localhost_only {
            builder = builder.with_only_networks([Ipv4Addr::LOCALHOST]);
        }
        let participant = builder
            .build()
            .map_err(|e| format!("DDS participant on domain {}: {e:?}", self.domain_id))?;
        Context::from_domain_participant(participant).map_err(|e| format!("ROS 2 context: {e:?}"))
    }
}

/// Sensor streams: best effort, the latest few samples.
const SENSOR_QOS: QosProfile = QosProfile::subscription_default()
    .reliability_best_effort()
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 2 });

/// Outputs: reliable, as navigation stacks subscribe to paths.
const OUTPUT_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 5 });

/// A topic of `package/kind` messages by its ROS name (`/a/b/c`: namespace `/a/b`, base `c`).
fn ros_topic(
    node: &Node,
    topic: &str,
    package: &str,
    kind: &str,
    qos: &QosProfile,
) -> Result<Topic, String> {
    let t = topic.trim_start_matches('/');
    let (ns, base) = match t.rsplit_once('/') {
        Some((ns, base)) => (format!("/{ns}"), base),
        None => ("/".to_string(), t),
    };
    let name = Name::new(&ns, base).map_err(|e| format!("topic `{topic}`: {e:?}"))?;
    node.create_topic(&name, MessageTypeName::new(package, kind), qos)
        .map_err(|e| format!("topic {topic}: {e:?}"))
}

fn subscribe<M: DeserializeOwned + 'static>(
    node: &mut Node,
    topic: &str,
    package: &str,
    kind: &str,
) -> Result<Subscription<M>, String> {
    let t = ros_topic(node, topic, package, kind, &SENSOR_QOS)?;
    node.create_subscription::<M>(&t, Some(SENSOR_QOS))
        .map_err(|e| format!("subscribing to {topic}: {e:?}"))
}

fn advertise<M: Serialize>(
    node: &mut Node,
    topic: &str,
    package: &str,
    kind: &str,
) -> Result<Publisher<M>, String> {
    let t = ros_topic(node, topic, package, kind, &OUTPUT_QOS)?;
    node.create_publisher::<M>(&t, Some(OUTPUT_QOS))
        .map_err(|e| format!("publishing {topic}: {e:?}"))
}

/// Counters the diagnostics report.
#[derive(Debug, Default, Clone)]
pub struct Counters {
    pub colour: u64,
    pub depth: u64,
    pub malformed: u64,
    pub plans: u64,
    pub last_latency_ms: f64,
}

/// An inference in flight and what its result needs.
struct InFlight {
    pending: Pending,
    header: Header,
    depth: Image,
    intrinsics: embodied_diffusion::Intrinsics,
    received: Instant,
}

fn log(msg: impl std::fmt::Display) {
    eprintln!("[embodied_diffusion] {msg}");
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

    let camera_to_base = params.camera_to_base();
    let camera_body_in_base = camera_to_base * Affine3A::from_mat3(optical_to_body()).inverse();
    let plan_options = PlanOptions::for_embodiment(&params.embodiment);
    let period = Duration::from_secs_f32(1.0 / params.planning_rate_hz);
    let skew_ns = (params.max_pair_skew_s as f64 * 1e9) as i64;

    let mut pairing = Pairing::default();
    let mut info: Option<CameraInfo> = None;
    // The camera state of the latest odometry, computed once per message.
    let mut camera_pose: Option<[f32; 6]> = None;
    let mut goal: Option<Vec3> = None;
    let mut counters = Counters::default();
    let mut in_flight: Option<InFlight> = None;
    let mut prediction = Prediction::default();
    let mut depth = DepthImage::from_metres(1, 1, vec![0.0]).map_err(|e| e.to_string())?;
    let mut last_submit = Instant::now() - period;
    let mut last_diagnostics = Instant::now();
    let malformed = |what: &str, e: String, counters: &mut Counters| {
        counters.malformed += 1;
        log(format!("skipped a {what} message: {e}"));
    };

    while !stop() {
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
        while let Ok(Some((m, _))) = odom_sub.take() {
            match convert::camera_state(&m, &camera_body_in_base) {
                Ok(pose) => camera_pose = Some(pose),
                Err(e) => malformed("odometry", e, &mut counters),
            }
        }
        while let Ok(Some((m, _))) = goal_sub.take() {
            match convert::pose(&m.pose, "goal") {
                Ok(t) => goal = Some(t.translation.into()),
                Err(e) => malformed("goal", e, &mut counters),
            }
        }

        if in_flight.is_none() && last_submit.elapsed() >= period {
            if let (Some(ci), Some(pose)) = (&info, camera_pose) {
                if let Some((colour, depth_msg)) = pairing.take_pair(skew_ns) {
                    let started = (|| -> Result<InFlight, String> {
                        let frame = convert::frame(&colour)?;
                        let k = convert::intrinsics(ci, frame.layout.width, frame.layout.height)?;
                        let hint = goal.map(|g| <[f32; 2]>::from(goal_view(g, &pose, &k, map).0));
                        let o = InferOptions {
                            candidates: params.candidates,
                            steps: params.steps,
                            seed: params.seed,
                            goal_hint: hint,
                            ..Default::default()
                        };
                        let state = RobotState {
                            pose,
                            embodiment: &params.embodiment,
                        };
                        let pending = engine
                            .submit(&frame, &state, &o)
                            .map_err(|e| e.to_string())?;
                        Ok(InFlight {
                            pending,
                            header: colour.header.clone(),
                            depth: depth_msg,
                            intrinsics: k,
                            received: Instant::now(),
                        })
                    })();
                    match started {
                        Ok(f) => {
                            in_flight = Some(f);
                            last_submit = Instant::now();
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
                    let published = convert::depth(&f.depth, &mut depth).and_then(|()| {
                        prediction
                            .plan(&depth, &f.intrinsics, &camera_to_base, &plan_options)
                            .map_err(|e| e.to_string())
                    });
                    match published {
                        Ok(plan) => {
                            let header = Header {
                                stamp: f.header.stamp,
                                frame_id: params.base_frame.clone(),
                            };
                            let _ = path_pub.publish(path_message(&header, &plan));
                            let _ = cand_pub.publish(candidate_markers(&header, &plan));
                            let _ = trav_pub.publish(traversability_image(
                                &f.header,
                                &prediction.traversability,
                                prediction.map_size,
                            ));
                        }
                        Err(e) => malformed("depth", e, &mut counters),
                    }
                }
                Err(e) => log(format!("inference failed: {e}")),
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

/// The selected candidate as a `nav_msgs/Path` in the base frame (empty when none is safe:
/// the robot should stop and plan again).
pub fn path_message(header: &Header, plan: &embodied_diffusion::Plan) -> Path {
    let poses = plan
        .selected_candidate()
        .map(|c| c.waypoints_base.as_slice())
        .unwrap_or_default();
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
                pose: Pose {
                    position: Point {
                        x: p.x as f64,
                        y: p.y as f64,
                        z: p.z as f64,
                    },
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
            pose: Pose::default(),
            scale: Point {
                x: if plan.selected == Some(i) { 0.05 } else { 0.02 },
                y: 0.0,
                z: 0.0,
            },
            color,
            points: c
                .waypoints_base
                .iter()
                .map(|p| Point {
                    x: p.x as f64,
                    y: p.y as f64,
                    z: p.z as f64,
                })
                .collect(),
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
            ],
        }],
    }
}

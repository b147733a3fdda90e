//! `embodied-diffusion-sim --kind gate --seed 731 --embodiment ugv [--real-time-factor F]
//! [--time-limit S]`: one episode of the evaluation's world served over ROS 2, so that the
//! node (or any navigation stack) can be run and tested without a robot.
//!
//! It renders the procedural scene at the robot's camera and publishes colour (`rgb8`),
//! aligned depth (`32FC1`, metres), camera info, odometry (`odom` -> `base_link`), the
//! camera's mount on `/tf_static` and the simulation time on `/clock`; it sends the goal on
//! `/goal_pose` (frame `odom`), integrates `/cmd_vel` with the evaluation's robot models
//! (unicycle ugv, holonomic uav) and judges success, collision and timeout exactly as `eval`
//! does ([`Judge`], the same time limit). `base_link` is the footprint on the floor below
//! the camera for both embodiments (the evaluation's base frame).
//!
//! `--sensors realistic` puts the evaluation's sensor models between the world and the
//! messages (noisy, holed depth, noisy colour, drifting odometry); success is judged on
//! the true pose.
//!
//! The episode's clock starts at the first non-zero velocity command (the node's first plan
//! builds its inference plan and waits for discovery), or after `--start-timeout` seconds
//! of wall time. The last line printed is the outcome (`success`, `collision`, `timeout`)
//! with the time, path length and smallest clearance; the exit status is 0 on success and 1
//! otherwise (2 for bad arguments or a DDS failure). `ROS_DOMAIN_ID` and
//! `ROS_LOCALHOST_ONLY` are honoured as by the node.

use std::time::{Duration, Instant};

use clap::Parser;
use embodied_diffusion::geometry::camera_to_base_from_state;
use embodied_diffusion::glam::{Affine3A, Quat, Vec2};
use embodied_diffusion::navigator::path::path_length;
use embodied_diffusion::Velocity;
use embodied_diffusion_eval::episode::{Judge, Outcome};
use embodied_diffusion_eval::sensors::{SensorPreset, Sensors, Switch};
use embodied_diffusion_eval::suite::Settings;
use embodied_diffusion_eval::world::Scenario;
use embodied_diffusion_ros2::dds::{
    advertise, advertise_with, subscribe_with, Discovery, COMMAND_QOS, LATCHED_QOS,
};
use embodied_diffusion_ros2::msg::{
    CameraInfo, Clock, Header, Image, Odometry, Point, Pose, PoseStamped, PoseWithCovariance,
    Quaternion, RegionOfInterest, TfMessage, Time, Transform, TransformStamped, Twist,
    TwistWithCovariance,
};
use embodied_diffusion_scenes::render::{intrinsics_for, render};
use embodied_diffusion_scenes::SceneKind;
use ros2_client::{NodeName, NodeOptions, Publisher, Subscription};

#[derive(Parser)]
#[command(
    name = "embodied-diffusion-sim",
    about = "One judged episode of the evaluation's world over ROS 2"
)]
struct Args {
    /// Scene kind: room, corridor, gate, two_gates, gate_obstacle, ...
    #[arg(long)]
    kind: String,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// `ugv` or `uav`.
    #[arg(long, default_value = "ugv")]
    embodiment: String,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    real_time_factor: f32,
    /// Episode time limit (simulated seconds); default: the evaluation's (3 x the straight
    /// distance at the robot's speed + 10 s).
    #[arg(long)]
    time_limit: Option<f32>,
    /// Camera frames per simulated second.
    #[arg(long, default_value_t = 10.0)]
    camera_rate: f32,
    /// Wall seconds to wait for the first non-zero velocity command before the episode's
    /// clock starts anyway.
    #[arg(long, default_value_t = 120.0)]
    start_timeout: f32,
    /// Write the trajectory here (CSV: episode time, x, y, yaw, the command's v_x, v_y, w).
    #[arg(long)]
    trace: Option<std::path::PathBuf>,
    /// Sensor models (the evaluation's, eval/src/sensors.rs): `perfect` (exact depth, the
    /// true pose on /odom) or `realistic` (depth noise, range and dropout, colour noise and
    /// blur, odometry drift). Latency is not modelled here: the node's own is real.
    #[arg(long, default_value = "perfect", value_parser = ["perfect", "realistic"])]
    sensors: String,
}

const CAMERA_FRAME: &str = "camera_color_optical_frame";

fn main() {
    let a = Args::parse();
    match run(&a) {
        Ok(outcome) => std::process::exit(if outcome == Outcome::Success { 0 } else { 1 }),
        Err(e) => {
            eprintln!("embodied-diffusion-sim: {e}");
            std::process::exit(2);
        }
    }
}

fn stamp(t: f64) -> Time {
    Time::from_nanos((t * 1e9).round() as i64)
}

fn run(a: &Args) -> Result<Outcome, String> {
    let kind = SceneKind::parse(&a.kind).ok_or_else(|| {
        let known: Vec<&str> = SceneKind::ALL.iter().map(|k| k.name()).collect();
        format!(
            "unknown scene kind `{}`; known: {}",
            a.kind,
            known.join(", ")
        )
    })?;
    if !(a.real_time_factor.is_finite() && a.real_time_factor > 0.0) {
        return Err(format!(
            "--real-time-factor {}: need a positive number",
            a.real_time_factor
        ));
    }
    if !(a.camera_rate.is_finite() && a.camera_rate > 0.0) {
        return Err(format!(
            "--camera-rate {}: need a positive rate",
            a.camera_rate
        ));
    }
    let s = Scenario::new("sim", kind, a.seed, &a.embodiment).map_err(|e| e.0)?;
    let settings = Settings {
        time_limit_s: a.time_limit,
        sensors: if a.sensors == "realistic" {
            SensorPreset::Realistic
        } else {
            SensorPreset::Perfect
        },
        // The pipeline's own latency is real over ROS 2.
        latency: Some(Switch::Flag(false)),
        ..Settings::default()
    };
    let mut sensors = Sensors::for_scenario(settings.sensor_models(), &s);
    let mobility = s.embodiment.mobility;
    let speed = embodied_diffusion::navigator::MotionLimits::for_mobility(mobility).speed;
    let limit = settings.time_limit(&s, speed) as f64;
    let k = intrinsics_for(
        settings.frame_size,
        settings.frame_size,
        settings.hfov_degrees,
    );
    let pitch = s.embodiment.pitch.0;
    let mount =
        camera_to_base_from_state(&s.start.camera_state(pitch)).map_err(|e| e.to_string())?;

    let discovery = Discovery::from_env()?;
    let context = discovery.context()?;
    let mut node = context
        .new_node(
            NodeName::new("/", "embodied_diffusion_sim").map_err(|e| format!("{e:?}"))?,
            NodeOptions::new(),
        )
        .map_err(|e| format!("ROS 2 node: {e:?}"))?;
    let colour_pub: Publisher<Image> =
        advertise(&mut node, "/camera/color/image_raw", "sensor_msgs", "Image")?;
    let depth_pub: Publisher<Image> = advertise(
        &mut node,
        "/camera/aligned_depth_to_color/image_raw",
        "sensor_msgs",
        "Image",
    )?;
    let info_pub: Publisher<CameraInfo> = advertise(
        &mut node,
        "/camera/color/camera_info",
        "sensor_msgs",
        "CameraInfo",
    )?;
    let odom_pub: Publisher<Odometry> = advertise(&mut node, "/odom", "nav_msgs", "Odometry")?;
    let clock_pub: Publisher<Clock> = advertise(&mut node, "/clock", "rosgraph_msgs", "Clock")?;
    let tf_pub: Publisher<TfMessage> = advertise_with(
        &mut node,
        "/tf_static",
        "tf2_msgs",
        "TFMessage",
        LATCHED_QOS,
    )?;
    let goal_pub: Publisher<PoseStamped> = advertise_with(
        &mut node,
        "/goal_pose",
        "geometry_msgs",
        "PoseStamped",
        LATCHED_QOS,
    )?;
    let cmd_sub: Subscription<Twist> =
        subscribe_with(&mut node, "/cmd_vel", "geometry_msgs", "Twist", COMMAND_QOS)?;

    let (_, mount_rotation, mount_t) = mount.to_scale_rotation_translation();
    let tf = TfMessage {
        transforms: vec![TransformStamped {
            header: Header {
                stamp: Time::default(),
                frame_id: "base_link".into(),
            },
            child_frame_id: CAMERA_FRAME.into(),
            transform: Transform {
                translation: Point::from(mount_t),
                rotation: Quaternion::from(mount_rotation),
            },
        }],
    };
    let goal = PoseStamped {
        header: Header {
            stamp: Time::default(),
            frame_id: "odom".into(),
        },
        pose: Pose {
            position: Point::from(s.goal),
            orientation: Quaternion::default(),
        },
    };
    let info = CameraInfo {
        header: Header {
            stamp: Time::default(),
            frame_id: CAMERA_FRAME.into(),
        },
        height: k.height as u32,
        width: k.width as u32,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [
            k.fx as f64,
            0.0,
            k.cx as f64,
            0.0,
            k.fy as f64,
            k.cy as f64,
            0.0,
            0.0,
            1.0,
        ],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            k.fx as f64,
            0.0,
            k.cx as f64,
            0.0,
            0.0,
            k.fy as f64,
            k.cy as f64,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
        ],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    };

    let dt = settings.dt_s as f64;
    let camera_period = 1.0 / a.camera_rate as f64;
    let mut robot = s.start;
    let mut judge = Judge::new(robot.position);
    let mut command = Velocity::ZERO;
    // Simulated time of the latest command: older than this stops the robot.
    let mut command_at = f64::NEG_INFINITY;
    let mut t = 0.0f64;
    let mut next_camera = 0.0f64;
    let mut next_announce = 0.0f64;
    let mut started: Option<f64> = None;
    let wall = Instant::now();
    let mut trace = String::from("time_s,x,y,yaw,v_x,v_y,w\n");
    let outcome = loop {
        while let Ok(Some((m, _))) = cmd_sub.take() {
            command = Velocity {
                linear: Vec2::new(m.linear.x as f32, m.linear.y as f32),
                angular: m.angular.z as f32,
            };
            command_at = t;
            let moving = command.linear.length() > 1e-6 || command.angular.abs() > 1e-6;
            if started.is_none() && moving {
                started = Some(t);
                eprintln!("[sim] first command at {t:.2} s: the episode's clock starts");
            }
        }
        if started.is_none() && wall.elapsed().as_secs_f32() > a.start_timeout {
            started = Some(t);
            eprintln!(
                "[sim] no command in {} s: the episode's clock starts",
                a.start_timeout
            );
        }
        let _ = clock_pub.publish(Clock { clock: stamp(t) });
        if t >= next_announce {
            // Latched as well; sent again each second for peers that do not ask for history.
            next_announce = t + 1.0;
            let _ = tf_pub.publish(tf.clone());
            let _ = goal_pub.publish(PoseStamped {
                header: Header {
                    stamp: stamp(t),
                    ..goal.header.clone()
                },
                ..goal.clone()
            });
        }
        // Odometry as the sensors report it (the true pose without drift).
        let believed = sensors.odometry();
        let base = Affine3A::from_rotation_translation(
            Quat::from_rotation_z(believed.yaw),
            believed.position.with_z(0.0),
        );
        let (_, q, p) = base.to_scale_rotation_translation();
        let _ = odom_pub.publish(Odometry {
            header: Header {
                stamp: stamp(t),
                frame_id: "odom".into(),
            },
            child_frame_id: "base_link".into(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point::from(p),
                    orientation: Quaternion::from(q),
                },
                covariance: [0.0; 36],
            },
            twist: TwistWithCovariance {
                twist: Twist::default(),
                covariance: [0.0; 36],
            },
        });
        if t >= next_camera {
            next_camera += camera_period;
            let mut r = render(&s.scene, &robot.camera_state(pitch), &k);
            sensors.degrade(&mut r, &k, command);
            let header = Header {
                stamp: stamp(t),
                frame_id: CAMERA_FRAME.into(),
            };
            let _ = colour_pub.publish(Image {
                header: header.clone(),
                height: r.height as u32,
                width: r.width as u32,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: 3 * r.width as u32,
                data: r.rgb,
            });
            let _ = depth_pub.publish(Image {
                header: header.clone(),
                height: r.height as u32,
                width: r.width as u32,
                encoding: "32FC1".into(),
                is_bigendian: 0,
                step: 4 * r.width as u32,
                data: r.depth.iter().flat_map(|v| v.to_le_bytes()).collect(),
            });
            let _ = info_pub.publish(CameraInfo {
                header,
                ..info.clone()
            });
        }
        // Physics: the latest command, zero once it is stale (as a robot's watchdog does).
        if let Some(from) = started {
            let v = if t - command_at <= 0.5 {
                command
            } else {
                Velocity::ZERO
            };
            let before = robot;
            robot.integrate(v, dt as f32, mobility);
            sensors.moved(&before, &robot);
            if a.trace.is_some() {
                trace.push_str(&format!(
                    "{:.2},{:.4},{:.4},{:.4},{:.3},{:.3},{:.3}\n",
                    t + dt - from,
                    robot.position.x,
                    robot.position.y,
                    robot.yaw,
                    v.linear.x,
                    v.linear.y,
                    v.angular
                ));
            }
            if let Some(o) = judge.observe(&s, &robot, &settings) {
                break (o, t + dt - from);
            }
            if t + dt - from >= limit {
                break (Outcome::Timeout, t + dt - from);
            }
        }
        t += dt;
        let due = Duration::from_secs_f64(t / a.real_time_factor as f64);
        if let Some(wait) = due.checked_sub(wall.elapsed()) {
            std::thread::sleep(wait);
        }
    };
    if let Some(path) = &a.trace {
        std::fs::write(path, trace).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    // Stop the robot's node from chasing a finished episode.
    let _ = clock_pub.publish(Clock { clock: stamp(t) });
    let name = match outcome.0 {
        Outcome::Success => "success",
        Outcome::Collision => "collision",
        Outcome::Hazard => "hazard",
        Outcome::Timeout => "timeout",
    };
    println!(
        "{name} time_s={:.2} path_length_m={:.2} min_clearance_m={:.3} final_goal_distance_m={:.2}",
        outcome.1,
        path_length(&judge.trace),
        judge.min_clearance,
        robot.position.truncate().distance(s.goal.truncate())
    );
    Ok(outcome.0)
}

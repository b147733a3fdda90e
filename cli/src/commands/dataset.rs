//! `dataset`: procedural scenes, teacher maps and trajectories on disk.

use std::path::PathBuf;

use crate::error::{CliError, Result};

#[derive(clap::Args)]
pub(crate) struct DatasetArgs {
    /// `ugv`, `uav` or `both` (alternating); with --from-bag, the robot that recorded it.
    #[arg(long, required_unless_present = "from_list")]
    embodiment: Option<String>,
    #[arg(long, required_unless_present_any = ["from_list", "from_bag"])]
    count: Option<usize>,
    /// Real frames with external teacher maps instead of generated scenes: a JSON Lines
    /// file, one {"image", "teacher", "state", "embodiment", optional "depth"} per line.
    #[arg(long, conflicts_with_all = ["embodiment", "count", "kinds", "appearance"])]
    from_list: Option<PathBuf>,
    /// A robot's recording instead of generated scenes: a rosbag2 MCAP bag (its folder or
    /// one .mcap file) with colour, depth aligned to it, camera info, odometry and
    /// /tf_static on the ROS 2 node's topics (docs/training.md).
    #[arg(long, conflicts_with_all = ["count", "kinds", "from_list", "roam_fraction", "paths_per_frame", "appearance"])]
    from_bag: Option<PathBuf>,
    /// With --from-bag: a node parameter as `--ros-args -p` takes it, NAME:=VALUE
    /// (image_topic, depth_topic, camera_info_topic, odom_topic, tf_static_topic,
    /// base_frame, camera_frame, camera_to_base, max_pair_skew_s); repeatable.
    #[arg(long = "param", value_name = "NAME:=VALUE", requires = "from_bag")]
    params: Vec<String>,
    /// With --from-bag: a frame every this many metres the base travelled.
    #[arg(long, default_value_t = 0.5, requires = "from_bag")]
    every: f32,
    /// With --from-bag: metres of the path driven after a frame that supervise it.
    #[arg(long, default_value_t = 5.0, requires = "from_bag")]
    horizon: f32,
    /// With --from-bag: external teacher maps, DIR/<frame stamp in ns>.png (0 = not
    /// traversable, 255 = traversable); default: a geometric teacher over the depth.
    #[arg(long, requires = "from_bag")]
    teacher_dir: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Frame width and height in pixels.
    #[arg(long, default_value_t = 224)]
    size: usize,
    /// Synthetic trajectories per frame.
    #[arg(long, default_value_t = 1)]
    paths_per_frame: usize,
    #[arg(long, default_value_t = 256)]
    shard_size: usize,
    /// Scene kinds, comma-separated (default: all): room, corridor, gate, two_gates,
    /// gate_obstacle, narrow_gap, overhang.
    #[arg(long, value_delimiter = ',')]
    kinds: Vec<String>,
    /// Teacher tables JSON (default: the built-in scenes/teacher_tables.json).
    #[arg(long)]
    tables: Option<PathBuf>,
    /// Fraction of frames (0-1) posed anywhere along the route with headings spread (where
    /// a robot in closed loop stands: before a barrier, turned by a scan) instead of near
    /// the start looking down the room.
    #[arg(long, default_value_t = 0.0)]
    roam_fraction: f32,
    /// The frames' look: `training` (the generators' materials and light) or `unseen`
    /// (the same scenes, poses and maps as `training` of this seed, restyled with patterns,
    /// colours, light and camera exposure no training scene has: a held-out set for how
    /// far the learned map carries; docs/training.md).
    #[arg(long, default_value = "training")]
    appearance: String,
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn run(a: &DatasetArgs) -> Result<()> {
    use embodied_diffusion_scenes::teacher::TeacherTables;
    use embodied_diffusion_scenes::{DatasetOptions, SceneKind};
    if let Some(bag) = &a.from_bag {
        return crate::commands::from_bag::run(&crate::commands::from_bag::FromBag {
            bag,
            embodiment: a.embodiment.as_deref().unwrap_or_default(),
            params: &a.params,
            every_m: a.every,
            horizon_m: a.horizon,
            teacher_dir: a.teacher_dir.as_ref(),
            size: a.size,
            shard_size: a.shard_size,
            seed: a.seed,
            out: &a.out,
        });
    }
    let embodiments = DatasetOptions::parse_embodiments(a.embodiment.as_deref().unwrap_or("both"))?;
    let frames = match &a.from_list {
        Some(list) => Some(embodied_diffusion_scenes::dataset::ExternalFrame::read_list(list)?),
        None => None,
    };
    let count = frames.as_ref().map_or(a.count.unwrap_or(0), Vec::len);
    let mut o = DatasetOptions::new(embodiments, count, a.seed);
    o.size = a.size;
    o.paths_per_frame = a.paths_per_frame;
    o.shard_size = a.shard_size;
    o.roam_fraction = a.roam_fraction;
    o.appearance = embodied_diffusion_scenes::appearance::Appearance::parse(&a.appearance)
        .map_err(|e| CliError::Input(e.to_string()))?;
    if !a.kinds.is_empty() {
        o.kinds = a
            .kinds
            .iter()
            .map(|k| {
                SceneKind::parse(k).ok_or_else(|| {
                    CliError::Input(format!(
                        "unknown scene kind `{k}`; known: {}",
                        SceneKind::ALL.map(|k| k.name()).join(", ")
                    ))
                })
            })
            .collect::<Result<_>>()?;
    }
    if let Some(path) = &a.tables {
        let text = std::fs::read_to_string(path).map_err(|e| CliError::file(path.display(), e))?;
        o.tables =
            TeacherTables::from_json(&text).map_err(|e| CliError::file(path.display(), e))?;
    }
    o.validate()?;
    let bar = crate::progress::Progress::new(
        count as u64,
        "samples",
        "{bar:40} {pos}/{len} samples, {per_sec}, ETA {eta}",
    );
    let progress = |done: usize| bar.set_position(done as u64);
    let m = match &frames {
        Some(f) => {
            embodied_diffusion_scenes::dataset::write_external_dataset(&a.out, f, &o, &progress)
        }
        None => embodied_diffusion_scenes::dataset::write_dataset(&a.out, &o, &progress),
    }?;
    bar.finish_and_clear();
    println!(
        "{} samples ({}) in {:.1} s ({:.0} samples/s), {} shards, {} paths and {} frames redrawn -> {}",
        m.count,
        m.per_embodiment.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "),
        m.seconds, m.count as f64 / m.seconds, m.shards.len(), m.rejected_paths, m.rejected_frames, a.out.display()
    );
    Ok(())
}

//! `dataset --from-bag`: a robot's rosbag2 MCAP recording as a dataset (the bag reader is
//! the ROS 2 member's `bag`, the samples `scenes::recording`'s).

use std::path::{Path, PathBuf};

use embodied_diffusion_ros2::bag::{read_bag, BagOptions};
use embodied_diffusion_scenes::recording::{recorded_sample, RecordedFrame, RecordingOptions};
use embodied_diffusion_scenes::{DatasetOptions, Embodiment};

use crate::error::{CliError, Result};

/// What `--from-bag` needs from the `dataset` command line.
pub(crate) struct FromBag<'a> {
    pub bag: &'a Path,
    pub embodiment: &'a str,
    /// `NAME:=VALUE` node parameters.
    pub params: &'a [String],
    pub every_m: f32,
    pub horizon_m: f32,
    pub teacher_dir: Option<&'a PathBuf>,
    pub size: usize,
    pub shard_size: usize,
    pub seed: u64,
    pub out: &'a Path,
}

pub(crate) fn run(a: &FromBag<'_>) -> Result<()> {
    let e = Embodiment::named(a.embodiment).map_err(|_| {
        CliError::Input(format!(
            "--embodiment `{}`: a recording is of one robot, `ugv` or `uav`",
            a.embodiment
        ))
    })?;
    let mut o = BagOptions {
        every_m: a.every_m,
        horizon_m: a.horizon_m,
        ..Default::default()
    };
    for p in a.params {
        let (name, value) = p.split_once(":=").ok_or_else(|| {
            CliError::Input(format!(
                "--param `{p}`: NAME:=VALUE, e.g. image_topic:=/camera/image_raw"
            ))
        })?;
        o.params.set(name, value).map_err(CliError::Input)?;
    }
    let started = std::time::Instant::now();
    let (frames, summary) = read_bag(a.bag, &o).map_err(CliError::Input)?;
    let ro = RecordingOptions {
        size: a.size,
        ..Default::default()
    };
    let taken = frames.len();
    // Intrinsics at the dataset's frame size, from the first frame's calibration.
    let k = frames.first().map(|f| f.intrinsics);
    let (mut samples, mut skipped) = (Vec::new(), 0);
    for f in frames {
        let teacher = match a.teacher_dir {
            Some(dir) => {
                let path = dir.join(format!("{}.png", f.stamp_ns));
                if !path.is_file() {
                    return Err(CliError::Input(format!(
                        "{}: no teacher map for the frame stamped {} ns (--teacher-dir holds one PNG per frame, named by its stamp in nanoseconds)",
                        path.display(),
                        f.stamp_ns
                    )));
                }
                Some(embodied_diffusion_scenes::teacher::load_teacher_png(
                    &path,
                    ro.map_size,
                )?)
            }
            None => None,
        };
        let frame = RecordedFrame {
            rgb: f.rgb,
            width: f.width,
            height: f.height,
            depth_m: f.depth_m,
            intrinsics: f.intrinsics,
            camera_to_world: f.camera_to_world,
            state: f.pose.camera_state,
            future: f.future,
            teacher,
        };
        let what = format!("the frame stamped {} ns", f.stamp_ns);
        match recorded_sample(&frame, &e, &ro)
            .map_err(|err| CliError::Input(format!("{what}: {err}")))?
        {
            Some(s) => samples.push(s),
            None => skipped += 1,
        }
    }
    if samples.is_empty() {
        return Err(CliError::Input(format!(
            "{}: no frame with a path ahead in view ({} frames taken over {:.1} m, {} without one): \
             a recording needs the robot to drive forward with the camera looking along its way",
            a.bag.display(),
            taken,
            summary.travelled_m,
            skipped
        )));
    }
    let mut d = DatasetOptions::new(vec![e], samples.len(), a.seed);
    d.size = a.size;
    d.shard_size = a.shard_size;
    d.map_size = ro.map_size;
    let k = k.expect("a sample has a frame");
    let k = embodied_diffusion_ros2::convert::rescaled(
        [k.fx, k.fy, k.cx, k.cy].map(f64::from),
        (k.width, k.height),
        a.size,
        a.size,
    )
    .map_err(CliError::Input)?;
    let intrinsics = [k.fx, k.fy, k.cx, k.cy];
    let m = embodied_diffusion_scenes::dataset::write_recorded_dataset(
        a.out,
        &samples,
        intrinsics,
        &d,
        &|_| {},
    )?;
    println!(
        "{}: {} messages ({}), {:.1} m driven; {} frames taken every {} m ({} sample points without an RGB-D pair), {} without a path ahead in view skipped; camera mount from {}; teacher: {} -> {} samples in {:.1} s -> {}",
        a.bag.display(),
        summary.messages.values().sum::<usize>(),
        summary.messages.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "),
        summary.travelled_m,
        taken,
        a.every_m,
        summary.unpaired,
        skipped,
        if summary.mount_from_tf { "/tf_static" } else { "the camera_to_base parameter" },
        if a.teacher_dir.is_some() { "external maps" } else { "geometric (depth)" },
        m.count,
        started.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(())
}

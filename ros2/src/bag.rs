//! A robot's recordings as training data: a rosbag2 MCAP file (rosbag2's default storage
//! since Iron: `ros2 bag record -s mcap`) with CDR-encoded `sensor_msgs/Image` (colour and
//! depth aligned to it), `sensor_msgs/CameraInfo`, `nav_msgs/Odometry` and
//! `tf2_msgs/TFMessage` on `/tf_static`, on the node's topics ([`Params`]).
//!
//! Frames are taken every `every_m` metres the base travelled (by odometry), each paired
//! with the depth image nearest in stamp (within the node's `max_pair_skew_s`); a frame's
//! camera pose is the node's (odometry at the frame's stamp, interpolated, times the
//! camera's mount from `/tf_static`, else the `camera_to_base` parameter), and its future is
//! where the base went next, up to `horizon_m` of path. The base frame is taken to stand on
//! the floor, as the node takes it (use `base_footprint` where `base_link` does not).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use embodied_diffusion::glam::{Affine3A, Vec3};
use embodied_diffusion::{DepthImage, Pose};
use serde::Deserialize;

use crate::convert;
use crate::msg::{CameraInfo, Image, Odometry, TfMessage};
use crate::params::Params;
use crate::tf::StaticTree;

/// How frames are chosen.
#[derive(Debug, Clone, PartialEq)]
pub struct BagOptions {
    /// Topics, frames, the camera mount fallback and the pairing skew: the node's.
    pub params: Params,
    /// A frame every this many metres of base travel.
    pub every_m: f32,
    /// How much of the path after a frame is its future (metres).
    pub horizon_m: f32,
}

impl Default for BagOptions {
    fn default() -> Self {
        BagOptions {
            params: Params::default(),
            every_m: 0.5,
            horizon_m: 5.0,
        }
    }
}

/// One chosen frame, decoded.
#[derive(Debug, Clone)]
pub struct BagFrame {
    pub stamp_ns: i64,
    /// RGB8, rows packed.
    pub rgb: Vec<u8>,
    pub width: usize,
    pub height: usize,
    /// Metres, aligned to the colour image (resampled to its size when the depth image's
    /// differs).
    pub depth_m: Vec<f32>,
    pub intrinsics: embodied_diffusion::Intrinsics,
    pub pose: Pose,
    /// The camera's optical frame in the odometry frame.
    pub camera_to_world: Affine3A,
    /// The base's later positions, up to the horizon.
    pub future: Vec<Vec3>,
}

/// What a bag held and what was taken.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BagSummary {
    /// Messages per topic read.
    pub messages: BTreeMap<String, usize>,
    /// Metres the base travelled.
    pub travelled_m: f32,
    /// Sample points along the path without a colour frame and a depth image near them.
    pub unpaired: usize,
    /// Whether the camera mount came from `/tf_static` (else the parameter).
    pub mount_from_tf: bool,
}

/// A sample point along the path takes the colour frame nearest to it within this (a
/// 5 Hz camera's frames are 0.1 s from the point at most): the frame's pose is odometry
/// interpolated at the frame's own stamp, so this bounds only how far apart frames fall.
const MAX_FRAME_TO_SAMPLE_NS: i64 = 100_000_000;

/// A CDR message body (the 4-byte encapsulation header first, then the data in the byte
/// order it names).
fn decode<'de, T: Deserialize<'de>>(data: &'de [u8], what: &str) -> Result<T, String> {
    let body = data
        .get(4..)
        .ok_or_else(|| format!("{what}: a message shorter than its CDR header"))?;
    let r = match data[1] {
        0 => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        1 => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        k => {
            return Err(format!(
            "{what}: CDR encapsulation kind {k} (only plain CDR, big- or little-endian, is read)"
        ))
        }
    };
    r.map(|(v, _)| v)
        .map_err(|e| format!("{what}: not a valid CDR message of its type ({e})"))
}

struct Topic<'a> {
    name: &'a str,
    schema: &'static str,
}

/// Reads the frames of a bag.
pub fn read_bag(path: &Path, o: &BagOptions) -> Result<(Vec<BagFrame>, BagSummary), String> {
    if !(o.every_m > 0.0 && o.every_m.is_finite() && o.horizon_m > 0.0 && o.horizon_m.is_finite()) {
        return Err(format!(
            "frame spacing {} m and horizon {} m must be positive",
            o.every_m, o.horizon_m
        ));
    }
    let files = bag_files(path)?;
    let maps = files
        .iter()
        .map(|f| {
            let file = std::fs::File::open(f).map_err(|e| format!("{}: {e}", f.display()))?;
            // SAFETY: read-only, and the file is not changed while it is read (a bag being
            // recorded into is the user's to avoid, as for any reader).
            unsafe { memmap2::Mmap::map(&file) }.map_err(|e| format!("{}: {e}", f.display()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let p = &o.params;
    let topics = [
        Topic {
            name: &p.image_topic,
            schema: "sensor_msgs/msg/Image",
        },
        Topic {
            name: &p.depth_topic,
            schema: "sensor_msgs/msg/Image",
        },
        Topic {
            name: &p.camera_info_topic,
            schema: "sensor_msgs/msg/CameraInfo",
        },
        Topic {
            name: &p.odom_topic,
            schema: "nav_msgs/msg/Odometry",
        },
        Topic {
            name: &p.tf_static_topic,
            schema: "tf2_msgs/msg/TFMessage",
        },
    ];
    let bad_file =
        |f: &Path, e: mcap::McapError| format!("{}: not a readable MCAP file ({e})", f.display());
    let mut summary = BagSummary::default();
    // Every topic of the bag, with its type (named when the node's topics are missing).
    let mut seen = BTreeMap::new();
    // Pass 1: odometry, calibration, the mount, and the stamps of the images.
    let (mut odometry, mut colour_stamps, mut depth_stamps) = (Vec::new(), Vec::new(), Vec::new());
    let (mut info, mut tree) = (None::<CameraInfo>, StaticTree::default());
    // Messages one at a time, file after file (a bag can be many GB).
    for (f, bytes) in files.iter().zip(&maps) {
        for m in mcap::MessageStream::new(bytes).map_err(|e| bad_file(f, e))? {
            let m = m.map_err(|e| bad_file(f, e))?;
            if !seen.contains_key(&m.channel.topic) {
                let schema = m
                    .channel
                    .schema
                    .as_ref()
                    .map_or("no schema", |s| s.name.as_str());
                seen.insert(m.channel.topic.clone(), schema.to_string());
            }
            let Some(t) = topics.iter().position(|t| t.name == m.channel.topic) else {
                continue;
            };
            let schema = m.channel.schema.as_ref().map_or("", |s| s.name.as_str());
            if schema != topics[t].schema || m.channel.message_encoding != "cdr" {
                return Err(format!(
                "{}: topic {} carries {} encoded as `{}`; the converter reads {} in CDR (set the topic with --param)",
                path.display(),
                topics[t].name,
                if schema.is_empty() { "no schema" } else { schema },
                m.channel.message_encoding,
                topics[t].schema
            ));
            }
            *summary.messages.entry(m.channel.topic.clone()).or_default() += 1;
            let what = format!("{} message {}", m.channel.topic, m.sequence);
            match t {
                0 | 1 => {
                    // The header only: an image decodes in full in pass 2, when chosen.
                    let header: crate::msg::Header = decode(&m.data, &what)?;
                    let stamp = header.stamp.nanos();
                    if t == 0 {
                        colour_stamps.push(stamp)
                    } else {
                        depth_stamps.push(stamp)
                    }
                }
                2 => info = Some(decode(&m.data, &what)?),
                3 => {
                    let odom: Odometry = decode(&m.data, &what)?;
                    odometry.push((
                        odom.header.stamp.nanos(),
                        convert::pose(&odom.pose.pose, &what)?,
                    ));
                }
                _ => tree
                    .add(&decode::<TfMessage>(&m.data, &what)?)
                    .map_err(|e| format!("{what}: {e}"))?,
            }
        }
    }
    let missing: Vec<&str> = [
        (0, colour_stamps.is_empty()),
        (1, depth_stamps.is_empty()),
        (2, info.is_none()),
        (3, odometry.len() < 2),
    ]
    .into_iter()
    .filter(|&(_, gone)| gone)
    .map(|(t, _)| topics[t].name)
    .collect();
    if !missing.is_empty() {
        return Err(format!(
            "{}: no messages on {} (the bag's topics: {}); set the topics with --param image_topic:=... and the like",
            path.display(),
            missing.join(", "),
            seen.iter().map(|(t, s)| format!("{t} ({s})")).collect::<Vec<_>>().join(", ")
        ));
    }
    let info = info.expect("checked");
    odometry.sort_by_key(|&(t, _)| t);
    colour_stamps.sort_unstable();
    depth_stamps.sort_unstable();
    // Distance along the path at each odometry message.
    let mut along = vec![0.0f32];
    for w in odometry.windows(2) {
        let d = Vec3::from(w[1].1.translation).distance(w[0].1.translation.into());
        along.push(along.last().expect("one") + d);
    }
    summary.travelled_m = *along.last().expect("one");
    // The sample points: every `every_m` of travel, the colour frame nearest in time.
    let skew = (p.max_pair_skew_s as f64 * 1e9) as i64;
    let nearest = |stamps: &[i64], t: i64| -> Option<i64> {
        let i = stamps.partition_point(|&s| s < t);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| stamps.get(j).copied())
            .min_by_key(|s| (s - t).abs())
    };
    let mut chosen: Vec<(i64, i64)> = Vec::new(); // colour stamp, depth stamp
    let mut next = 0.0f32;
    for (i, &(t, _)) in odometry.iter().enumerate() {
        if along[i] + 1e-6 < next
            || along[i] + o.horizon_m.min(2.0 * o.every_m) > summary.travelled_m + 1e-6
        {
            continue;
        }
        next = along[i] + o.every_m;
        let pair = nearest(&colour_stamps, t)
            .filter(|c| (c - t).abs() <= MAX_FRAME_TO_SAMPLE_NS)
            .and_then(|c| {
                nearest(&depth_stamps, c)
                    .filter(|d| (d - c).abs() <= skew)
                    .map(|d| (c, d))
            });
        match pair {
            Some((c, d)) if chosen.last().is_none_or(|l| l.0 != c) => chosen.push((c, d)),
            Some(_) => {}
            None => summary.unpaired += 1,
        }
    }
    // Pass 2: decode the chosen images.
    let (mut colour, mut depth) = (BTreeMap::new(), BTreeMap::new());
    let wanted_colour: std::collections::BTreeSet<i64> = chosen.iter().map(|c| c.0).collect();
    let wanted_depth: std::collections::BTreeSet<i64> = chosen.iter().map(|c| c.1).collect();
    for (f, bytes) in files.iter().zip(&maps) {
        for m in mcap::MessageStream::new(bytes).map_err(|e| bad_file(f, e))? {
            let m = m.map_err(|e| bad_file(f, e))?;
            let is_colour = m.channel.topic == p.image_topic;
            if !is_colour && m.channel.topic != p.depth_topic {
                continue;
            }
            let what = format!("{} message {}", m.channel.topic, m.sequence);
            let image: Image = decode(&m.data, &what)?;
            let stamp = image.header.stamp.nanos();
            if is_colour && wanted_colour.contains(&stamp) {
                colour.entry(stamp).or_insert(image);
            } else if !is_colour && wanted_depth.contains(&stamp) {
                depth.entry(stamp).or_insert(image);
            }
        }
    }
    let history = {
        let mut h = crate::odometry::OdometryHistory::unbounded();
        for &(t, pose) in &odometry {
            h.push(t, pose);
        }
        h
    };
    let mut frames = Vec::with_capacity(chosen.len());
    let mut depth_image = DepthImage::from_metres(1, 1, vec![0.0]).map_err(|e| e.to_string())?;
    for (c, d) in chosen {
        let (image, depth_msg) = (&colour[&c], &depth[&d]);
        let what = format!("the frame at {:.3} s", c as f64 * 1e-9);
        let camera = if p.camera_frame.is_empty() {
            &image.header.frame_id
        } else {
            &p.camera_frame
        };
        let mount = tree.lookup(&p.base_frame, camera);
        summary.mount_from_tf |= mount.is_some();
        let base = history
            .at(c)
            .ok_or_else(|| format!("{what}: no odometry"))?;
        let pose = Pose::from_odometry(base, mount.unwrap_or_else(|| p.camera_to_base()))
            .map_err(|e| format!("{what}: {e}"))?;
        let frame = convert::frame(image).map_err(|e| format!("{what}: {e}"))?;
        let (w, h) = (frame.layout.width, frame.layout.height);
        let k = convert::intrinsics(&info, w, h).map_err(|e| format!("{what}: {e}"))?;
        let rgb = packed_rgb(&frame);
        convert::depth(depth_msg, &mut depth_image).map_err(|e| format!("{what}: {e}"))?;
        let depth_m = resample_nearest(&depth_image, w, h);
        // Where the base went after the frame's own stamp, up to the horizon.
        let first = odometry.partition_point(|&(t, _)| t <= c);
        let start = along[first.saturating_sub(1)];
        let future = (first..odometry.len())
            .take_while(|&j| along[j] - start <= o.horizon_m)
            .map(|j| Vec3::from(odometry[j].1.translation))
            .collect();
        frames.push(BagFrame {
            stamp_ns: c,
            rgb,
            width: w,
            height: h,
            depth_m,
            intrinsics: k,
            camera_to_world: base * pose.camera_to_base,
            pose,
            future,
        });
    }
    Ok((frames, summary))
}

/// The MCAP files of a bag: the file itself, or a rosbag2 folder's `*.mcap` in name order.
fn bag_files(path: &Path) -> Result<Vec<PathBuf>, String> {
    if !path.is_dir() {
        return if path.is_file() {
            Ok(vec![path.to_path_buf()])
        } else {
            Err(format!(
                "{}: no such bag (a rosbag2 folder or an .mcap file)",
                path.display()
            ))
        };
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| format!("{}: {e}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(format!(
            "{}: no .mcap file in the bag folder (record with `ros2 bag record -s mcap`; a .db3 bag converts with `ros2 bag convert`)",
            path.display()
        ));
    }
    Ok(files)
}

/// RGB8 rows packed, from any of the engine's pixel formats.
fn packed_rgb(f: &embodied_diffusion::Frame<'_>) -> Vec<u8> {
    let l = f.layout;
    let (bpp, bgr) = (l.format.bytes_per_pixel(), l.format.blue_first());
    let mut out = Vec::with_capacity(l.width * l.height * 3);
    for y in 0..l.height {
        for x in 0..l.width {
            let px = &f.data[y * l.row_stride + x * bpp..][..3];
            if bgr {
                out.extend([px[2], px[1], px[0]]);
            } else {
                out.extend_from_slice(px);
            }
        }
    }
    out
}

/// Depth at `w` x `h`, nearest neighbour (a depth camera's own resolution may differ from
/// the colour image it is aligned to only by a scale).
fn resample_nearest(d: &DepthImage, w: usize, h: usize) -> Vec<f32> {
    (0..w * h)
        .map(|i| d.metres[(i / w * d.height / h) * d.width + i % w * d.width / w])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Header, Time};

    fn cdr<T: serde::Serialize>(v: &T) -> Vec<u8> {
        let mut out = vec![0, 1, 0, 0];
        out.extend(cdr_encoding::to_vec::<T, byteorder::LittleEndian>(v).unwrap());
        out
    }

    /// An MCAP file (the mcap crate's writer) with the given (topic, schema, messages).
    fn bag(dir: &Path, channels: &[(&str, &str, Vec<Vec<u8>>)]) -> PathBuf {
        let path = dir.join("test.mcap");
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&path).unwrap(),
        ))
        .unwrap();
        for (topic, schema, messages) in channels {
            let s = w.add_schema(schema, "ros2msg", b"").unwrap();
            let c = w.add_channel(s, topic, "cdr", &BTreeMap::new()).unwrap();
            for (i, m) in messages.iter().enumerate() {
                let header = mcap::records::MessageHeader {
                    channel_id: c,
                    sequence: i as u32,
                    log_time: i as u64,
                    publish_time: i as u64,
                };
                w.write_to_known_channel(&header, m).unwrap();
            }
        }
        w.finish().unwrap();
        path
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("ed-bag-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn big_and_little_endian_cdr_decode_alike() {
        let h = Header {
            stamp: Time {
                sec: 12,
                nanosec: 345,
            },
            frame_id: "camera".into(),
        };
        let mut be = vec![0, 0, 0, 0];
        be.extend(cdr_encoding::to_vec::<Header, byteorder::BigEndian>(&h).unwrap());
        assert_eq!(decode::<Header>(&cdr(&h), "le").unwrap(), h);
        assert_eq!(decode::<Header>(&be, "be").unwrap(), h);
        let e = decode::<Header>(&[0, 9, 0, 0, 1], "odd").unwrap_err();
        assert!(e.contains("encapsulation kind 9"), "{e}");
        assert!(decode::<Header>(&cdr(&h)[..7], "cut")
            .unwrap_err()
            .contains("cut"));
    }

    /// A bag without the node's topics, or with one of another type, is an error that
    /// names the topics and says how to set them.
    #[test]
    fn missing_and_mistyped_topics_are_named() {
        let dir = temp("topics");
        let chatter = bag(
            &dir,
            &[(
                "/chatter",
                "std_msgs/msg/String",
                vec![vec![0, 1, 0, 0, 1, 0, 0, 0, 0]],
            )],
        );
        let e = read_bag(&chatter, &BagOptions::default()).unwrap_err();
        assert!(
            e.contains("/camera/color/image_raw")
                && e.contains("/odom")
                && e.contains("the bag's topics: /chatter (std_msgs/msg/String)"),
            "{e}"
        );
        let mut o = BagOptions::default();
        o.params.set("odom_topic", "/chatter").unwrap();
        let e = read_bag(&chatter, &o).unwrap_err();
        assert!(
            e.contains("/chatter carries std_msgs/msg/String")
                && e.contains("nav_msgs/msg/Odometry"),
            "{e}"
        );
        let e = read_bag(&dir.join("none.mcap"), &o).unwrap_err();
        assert!(e.contains("no such bag"), "{e}");
        std::fs::write(dir.join("junk.mcap"), b"not an mcap file").unwrap();
        let e = read_bag(&dir.join("junk.mcap"), &o).unwrap_err();
        assert!(e.contains("not a readable MCAP file"), "{e}");
        let empty = dir.join("empty-bag");
        std::fs::create_dir_all(&empty).unwrap();
        assert!(read_bag(&empty, &o).unwrap_err().contains("no .mcap file"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}

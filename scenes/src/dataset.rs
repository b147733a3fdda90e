//! Datasets: generate samples (scene -> pose -> render -> teacher -> supervision), write them
//! as safetensors shards with a manifest and a preview, and read them back.
//!
//! Layout of a dataset folder:
//! - `manifest.json`: [`Manifest`];
//! - `shard-NNNNN.safetensors`: tensors over the shard's n samples, S paths per frame:
//!   `rgb` u8 [n, H, W, 3], `depth_mm` u16 [n, H, W] (z-depth in millimetres, 0 = none),
//!   `state` f32 [n, 6] ([x, y, z, roll, pitch, yaw] of the camera), `embodiment` u8 [n]
//!   (index into the manifest's `embodiments`), `teacher` f32 [n, M, M], `trajectories` u8
//!   [n, S, M, M] (0/1 traces), `start` f32 [n, S, 2], `goal` f32 [n, S, 2] (map cells);
//! - `shard-NNNNN.scenes.jsonl`: one line per sample: its scene (replayable; null for real
//!   frames) and pose;
//! - `preview.png`: frame | teacher map | traces over the frame, for the first samples.
//!
//! Sample i draws from its own random stream (ChaCha8, stream i of the dataset seed), so a
//! dataset's bytes depend only on its options, not on threads or shard size.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use embodied_diffusion::geometry::Intrinsics;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use crate::appearance::{expose_unseen, restyle_unseen, Appearance};
use crate::embodiment::{Embodiment, EMBODIMENTS};
use crate::generate::generate;
use crate::render::{intrinsics_for, render};
pub use crate::sample::Sample;
use crate::scene::{Scene, SceneKind};
use crate::teacher::{teacher_map, TeacherTables};
use crate::trajectory::{supervise, SupervisionOptions};
use crate::Error;

pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug, Clone)]
pub struct DatasetOptions {
    /// Embodiments, used in turn (sample i gets embodiments[i % len]).
    pub embodiments: Vec<Embodiment>,
    pub count: usize,
    pub seed: u64,
    /// Frame width and height (square).
    pub size: usize,
    pub hfov_degrees: f32,
    pub map_size: usize,
    pub paths_per_frame: usize,
    pub shard_size: usize,
    pub kinds: Vec<SceneKind>,
    pub supervision: SupervisionOptions,
    pub tables: TeacherTables,
    /// Fraction of frames whose pose roams along the route
    /// ([`Embodiment::sample_roaming_pose`]) instead of standing near the start; 0 (the
    /// default) draws every frame as datasets before this option did, byte for byte.
    pub roam_fraction: f32,
    /// The frames' look ([`Appearance::Unseen`]: the same scenes, poses, teacher maps and
    /// trajectories as the training look's dataset of this seed, restyled; a look of its
    /// own random stream, so the pairing holds frame for frame).
    pub appearance: Appearance,
}

impl DatasetOptions {
    pub fn new(embodiments: Vec<Embodiment>, count: usize, seed: u64) -> Self {
        DatasetOptions {
            embodiments,
            count,
            seed,
            size: 224,
            hfov_degrees: 70.0,
            map_size: 64,
            paths_per_frame: 1,
            shard_size: 256,
            kinds: SceneKind::ALL.to_vec(),
            supervision: SupervisionOptions::default(),
            tables: TeacherTables::builtin(),
            roam_fraction: 0.0,
            appearance: Appearance::Training,
        }
    }

    /// `ugv`, `uav` or `both`.
    pub fn parse_embodiments(name: &str) -> Result<Vec<Embodiment>, Error> {
        match name {
            "both" => EMBODIMENTS.iter().map(|n| Embodiment::named(n)).collect(),
            one => Ok(vec![Embodiment::named(one)?]),
        }
    }

    pub fn validate(&self) -> Result<(), Error> {
        let bad = |m: String| Err(Error::Invalid(m));
        if self.count == 0 {
            return bad("count is 0: ask for at least one sample".into());
        }
        if self.embodiments.is_empty() || self.kinds.is_empty() {
            return bad("need at least one embodiment and one scene kind".into());
        }
        if self.size < 8 || self.size > 4096 || self.map_size < 8 || self.map_size > self.size {
            return bad(format!(
                "frame size {} must be 8-4096 and the map size {} between 8 and the frame size",
                self.size, self.map_size
            ));
        }
        if self.paths_per_frame == 0 || self.shard_size == 0 {
            return bad("paths per frame and shard size must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.roam_fraction) {
            return bad(format!(
                "roam fraction {} must be between 0 and 1 (the share of frames posed along the route)",
                self.roam_fraction
            ));
        }
        if !(self.hfov_degrees > 1.0 && self.hfov_degrees < 170.0) {
            return bad(format!(
                "horizontal field of view {} degrees must be in (1, 170)",
                self.hfov_degrees
            ));
        }
        for e in &self.embodiments {
            self.tables.get(e.name)?;
        }
        Ok(())
    }

    pub fn intrinsics(&self) -> Intrinsics {
        intrinsics_for(self.size, self.size, self.hfov_degrees)
    }
}

/// Frames redrawn at most this many times when a frame has no distant traversable goal.
const FRAME_ATTEMPTS: usize = 50;
/// Mixed into the dataset seed for the unseen look's own random stream.
const UNSEEN_LOOK_SEED: u64 = 0x5EE1_0C0C_A11E_0001;

/// Generates sample `index` of a dataset.
pub fn generate_sample(index: usize, o: &DatasetOptions) -> Result<Sample, Error> {
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    rng.set_stream(index as u64);
    let e = &o.embodiments[index % o.embodiments.len()];
    let table = o.tables.get(e.name)?;
    let k = o.intrinsics();
    let mut rejected_paths = 0;
    for frame_attempt in 0..FRAME_ATTEMPTS {
        let kind = o.kinds[rng.random_range(0..o.kinds.len())];
        let mut scene = generate(kind, rng.random());
        let mut look = (o.appearance == Appearance::Unseen).then(|| {
            let mut look = ChaCha8Rng::seed_from_u64(o.seed ^ UNSEEN_LOOK_SEED);
            look.set_stream((index * FRAME_ATTEMPTS + frame_attempt) as u64);
            look
        });
        if let Some(look) = &mut look {
            restyle_unseen(&mut scene, look);
        }
        // No draw for the choice at fraction 0: older datasets keep their bytes.
        let roams = o.roam_fraction > 0.0 && rng.random::<f32>() < o.roam_fraction;
        let state = if roams {
            e.sample_roaming_pose(&scene, &mut rng)
        } else {
            e.sample_pose(&scene, &mut rng)
        };
        let mut r = render(&scene, &state, &k);
        if let Some(look) = &mut look {
            expose_unseen(&mut r.rgb, look);
        }
        let teacher = teacher_map(&r, &scene, e, state[2], table, o.map_size);
        let sup = supervise(
            &teacher,
            o.map_size,
            o.paths_per_frame,
            &mut rng,
            &o.supervision,
        )?;
        rejected_paths += sup.rejected;
        if sup.paths.len() < o.paths_per_frame {
            continue;
        }
        return Ok(Sample {
            embodiment: e.index(),
            state,
            rgb: r.rgb,
            depth_mm: crate::render::depth_millimetres(&r.depth),
            teacher,
            start: sup.paths.iter().map(|p| p.start.into()).collect(),
            goal: sup.paths.iter().map(|p| p.goal.into()).collect(),
            trajectories: sup.paths.into_iter().map(|p| p.trace).collect(),
            scene: Some(scene),
            rejected_paths,
            rejected_frames: frame_attempt,
        });
    }
    Err(Error::Invalid(format!("sample {index}: no frame with a distant traversable goal in {FRAME_ATTEMPTS} draws; check the teacher tables and scene kinds")))
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardInfo {
    pub file: String,
    pub first: usize,
    pub count: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format_version: u32,
    pub count: usize,
    pub seed: u64,
    pub width: usize,
    pub height: usize,
    /// fx, fy, cx, cy of every frame.
    pub intrinsics: [f32; 4],
    pub map_size: usize,
    pub paths_per_frame: usize,
    /// Names indexed by the `embodiment` tensor.
    pub embodiments: Vec<String>,
    pub kinds: Vec<SceneKind>,
    pub shards: Vec<ShardInfo>,
    pub rejected_paths: usize,
    pub rejected_frames: usize,
    /// Samples per embodiment name.
    pub per_embodiment: BTreeMap<String, usize>,
    /// [`DatasetOptions::roam_fraction`] (0 in manifests written before it existed).
    #[serde(default)]
    pub roam_fraction: f32,
    /// [`DatasetOptions::appearance`]'s name (`training` in manifests written before it
    /// existed).
    #[serde(default = "training_look")]
    pub appearance: String,
    pub seconds: f64,
}

fn training_look() -> String {
    Appearance::Training.name().to_string()
}

fn view<'a>(dtype: Dtype, shape: Vec<usize>, bytes: &'a [u8]) -> Result<TensorView<'a>, Error> {
    TensorView::new(dtype, shape, bytes).map_err(|e| Error::Invalid(format!("tensor view: {e}")))
}

fn write_shard(
    dir: &Path,
    file: &str,
    samples: &[Sample],
    o: &DatasetOptions,
) -> Result<(), Error> {
    let (n, s, m, hw) = (samples.len(), o.paths_per_frame, o.map_size, o.size);
    let cat_u8 = |f: &dyn Fn(&Sample) -> Vec<u8>| samples.iter().flat_map(f).collect::<Vec<u8>>();
    let f32s = |v: Vec<f32>| bytemuck::cast_slice::<f32, u8>(&v).to_vec();
    let rgb = cat_u8(&|x| x.rgb.clone());
    let depth: Vec<u8> = samples
        .iter()
        .flat_map(|x| x.depth_mm.iter().flat_map(|d| d.to_le_bytes()))
        .collect();
    let state = f32s(samples.iter().flat_map(|x| x.state).collect());
    let emb: Vec<u8> = samples.iter().map(|x| x.embodiment).collect();
    let teacher = f32s(
        samples
            .iter()
            .flat_map(|x| x.teacher.iter().copied())
            .collect(),
    );
    let traj = cat_u8(&|x| x.trajectories.concat());
    let start = f32s(
        samples
            .iter()
            .flat_map(|x| x.start.iter().flatten().copied())
            .collect(),
    );
    let goal = f32s(
        samples
            .iter()
            .flat_map(|x| x.goal.iter().flatten().copied())
            .collect(),
    );
    let tensors = vec![
        ("rgb", view(Dtype::U8, vec![n, hw, hw, 3], &rgb)?),
        ("depth_mm", view(Dtype::U16, vec![n, hw, hw], &depth)?),
        ("state", view(Dtype::F32, vec![n, 6], &state)?),
        ("embodiment", view(Dtype::U8, vec![n], &emb)?),
        ("teacher", view(Dtype::F32, vec![n, m, m], &teacher)?),
        ("trajectories", view(Dtype::U8, vec![n, s, m, m], &traj)?),
        ("start", view(Dtype::F32, vec![n, s, 2], &start)?),
        ("goal", view(Dtype::F32, vec![n, s, 2], &goal)?),
    ];
    let bytes = safetensors::serialize(tensors, None)
        .map_err(|e| Error::Invalid(format!("{file}: {e}")))?;
    let io = |p: PathBuf, e: std::io::Error| Error::Io(format!("{}: {e}", p.display()));
    let path = dir.join(file);
    std::fs::write(&path, bytes).map_err(|e| io(path.clone(), e))?;
    let scenes: String = samples
        .iter()
        .map(|x| {
            serde_json::json!({ "state": x.state, "embodiment": x.embodiment, "scene": x.scene })
                .to_string()
                + "\n"
        })
        .collect();
    let path = dir.join(file.replace(".safetensors", ".scenes.jsonl"));
    std::fs::write(&path, scenes).map_err(|e| io(path.clone(), e))
}

/// Generates and writes a dataset; `progress` is called with the number of samples done.
pub fn write_dataset(
    dir: &Path,
    o: &DatasetOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Manifest, Error> {
    write_samples(dir, o, &|i| generate_sample(i, o), progress)
}

/// Writes a dataset of real frames with external teacher maps (`o.count` is ignored: one
/// sample per frame); supervision is drawn from the teacher maps as for generated scenes.
pub fn write_external_dataset(
    dir: &Path,
    frames: &[ExternalFrame],
    o: &DatasetOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Manifest, Error> {
    let o = DatasetOptions {
        count: frames.len(),
        ..o.clone()
    };
    write_samples(dir, &o, &|i| external_sample(i, &frames[i], &o), progress)
}

/// Writes a dataset of samples made elsewhere (a robot's recording:
/// [`crate::recording::recorded_sample`]), taken by their cameras' `intrinsics` (fx, fy,
/// cx, cy at the dataset's frame size); `o.count` is ignored.
pub fn write_recorded_dataset(
    dir: &Path,
    samples: &[Sample],
    intrinsics: [f32; 4],
    o: &DatasetOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Manifest, Error> {
    let o = DatasetOptions {
        count: samples.len(),
        ..o.clone()
    };
    let mut manifest = write_samples(dir, &o, &|i| Ok(samples[i].clone()), progress)?;
    manifest.intrinsics = intrinsics;
    let text = serde_json::to_string_pretty(&manifest).expect("manifest serialises");
    std::fs::write(dir.join("manifest.json"), text)
        .map_err(|e| Error::Io(format!("{}: {e}", dir.join("manifest.json").display())))?;
    Ok(manifest)
}

fn write_samples(
    dir: &Path,
    o: &DatasetOptions,
    make: &(dyn Fn(usize) -> Result<Sample, Error> + Sync),
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Manifest, Error> {
    o.validate()?;
    std::fs::create_dir_all(dir).map_err(|e| Error::Io(format!("{}: {e}", dir.display())))?;
    let started = std::time::Instant::now();
    let done = AtomicUsize::new(0);
    let mut shards = Vec::new();
    let (mut rejected_paths, mut rejected_frames) = (0, 0);
    let mut per_embodiment = BTreeMap::new();
    let mut preview = Vec::new();
    for (shard, first) in (0..o.count).step_by(o.shard_size).enumerate() {
        let last = (first + o.shard_size).min(o.count);
        let samples: Vec<Sample> = (first..last)
            .into_par_iter()
            .map(|i| {
                let s = make(i);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1);
                s
            })
            .collect::<Result<_, _>>()?;
        for s in &samples {
            rejected_paths += s.rejected_paths;
            rejected_frames += s.rejected_frames;
            *per_embodiment
                .entry(EMBODIMENTS[s.embodiment as usize].to_string())
                .or_insert(0) += 1;
        }
        preview.extend(
            samples
                .iter()
                .take(PREVIEW_ROWS.saturating_sub(preview.len()))
                .cloned(),
        );
        let file = format!("shard-{shard:05}.safetensors");
        write_shard(dir, &file, &samples, o)?;
        shards.push(ShardInfo {
            file,
            first,
            count: samples.len(),
        });
    }
    let k = o.intrinsics();
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        count: o.count,
        seed: o.seed,
        width: o.size,
        height: o.size,
        intrinsics: [k.fx, k.fy, k.cx, k.cy],
        map_size: o.map_size,
        paths_per_frame: o.paths_per_frame,
        embodiments: EMBODIMENTS.iter().map(|s| s.to_string()).collect(),
        kinds: o.kinds.clone(),
        shards,
        rejected_paths,
        rejected_frames,
        per_embodiment,
        roam_fraction: o.roam_fraction,
        appearance: o.appearance.name().to_string(),
        seconds: started.elapsed().as_secs_f64(),
    };
    let text = serde_json::to_string_pretty(&manifest).expect("manifest serialises");
    std::fs::write(dir.join("manifest.json"), text)
        .map_err(|e| Error::Io(format!("{}: {e}", dir.join("manifest.json").display())))?;
    crate::preview::preview_grid(&preview, o.size, o.map_size)
        .save(dir.join("preview.png"))
        .map_err(|e| Error::Io(format!("preview.png: {e}")))?;
    Ok(manifest)
}

const PREVIEW_ROWS: usize = 8;

/// One real frame with an external teacher map (for example a VLM teacher's output).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ExternalFrame {
    /// RGB frame (PNG or JPEG), any size: resized to the dataset's size.
    pub image: PathBuf,
    /// Teacher map PNG (0 = not traversable, 255 = traversable), any size.
    pub teacher: PathBuf,
    /// Camera state [x, y, z, roll, pitch, yaw].
    pub state: [f32; 6],
    pub embodiment: String,
    /// Optional 16-bit depth PNG in millimetres, the frame's size; zeros when absent.
    #[serde(default)]
    pub depth: Option<PathBuf>,
}

impl ExternalFrame {
    /// A JSON Lines list: one object per line (`image`, `teacher`, `state`, `embodiment`,
    /// optional `depth`); relative paths are relative to the list's folder.
    pub fn read_list(path: &Path) -> Result<Vec<ExternalFrame>, Error> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::Io(format!("{}: {e}", path.display())))?;
        let base = path.parent().unwrap_or(Path::new("."));
        text.lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| {
                let mut f: ExternalFrame = serde_json::from_str(l).map_err(|e| {
                    Error::Invalid(format!("{} line {}: {e}", path.display(), i + 1))
                })?;
                for p in [Some(&mut f.image), Some(&mut f.teacher), f.depth.as_mut()]
                    .into_iter()
                    .flatten()
                {
                    if p.is_relative() {
                        *p = base.join(&*p);
                    }
                }
                if f.state.iter().any(|v| !v.is_finite()) {
                    return Err(Error::Invalid(format!(
                        "{} line {}: state {:?} is not finite",
                        path.display(),
                        i + 1,
                        f.state
                    )));
                }
                Ok(f)
            })
            .collect()
    }
}

fn external_sample(index: usize, f: &ExternalFrame, o: &DatasetOptions) -> Result<Sample, Error> {
    let e = Embodiment::named(&f.embodiment)?;
    let open =
        |p: &Path| image::open(p).map_err(|err| Error::Invalid(format!("{}: {err}", p.display())));
    let size = o.size as u32;
    let rgb = image::imageops::resize(
        &open(&f.image)?.to_rgb8(),
        size,
        size,
        image::imageops::FilterType::Triangle,
    )
    .into_raw();
    let depth_mm = match &f.depth {
        Some(p) => match open(p)? {
            image::DynamicImage::ImageLuma16(d) => {
                image::imageops::resize(&d, size, size, image::imageops::FilterType::Nearest)
                    .into_raw()
            }
            _ => {
                return Err(Error::Invalid(format!(
                    "{}: depth must be a 16-bit grayscale PNG in millimetres",
                    p.display()
                )))
            }
        },
        None => vec![0; o.size * o.size],
    };
    let teacher = crate::teacher::load_teacher_png(&f.teacher, o.map_size)?;
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    rng.set_stream(index as u64);
    let sup = supervise(
        &teacher,
        o.map_size,
        o.paths_per_frame,
        &mut rng,
        &o.supervision,
    )?;
    if sup.paths.len() < o.paths_per_frame {
        return Err(Error::Invalid(format!(
            "{}: the teacher map has no distant traversable region to put a goal in",
            f.teacher.display()
        )));
    }
    Ok(Sample {
        embodiment: e.index(),
        state: f.state,
        rgb,
        depth_mm,
        teacher,
        start: sup.paths.iter().map(|p| p.start.into()).collect(),
        goal: sup.paths.iter().map(|p| p.goal.into()).collect(),
        trajectories: sup.paths.into_iter().map(|p| p.trace).collect(),
        scene: None,
        rejected_paths: sup.rejected,
        rejected_frames: 0,
    })
}

/// A dataset on disk.
#[derive(Debug)]
pub struct Dataset {
    dir: PathBuf,
    pub manifest: Manifest,
    loaded: Option<(usize, Vec<u8>, Vec<String>)>,
}

impl Dataset {
    pub fn open(dir: impl AsRef<Path>) -> Result<Dataset, Error> {
        let dir = dir.as_ref().to_path_buf();
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(|e| {
            Error::Io(format!(
                "{}: {e} (is this a dataset folder?)",
                path.display()
            ))
        })?;
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        if manifest.format_version != FORMAT_VERSION {
            return Err(Error::Invalid(format!(
                "{}: format version {} (this build reads {FORMAT_VERSION})",
                path.display(),
                manifest.format_version
            )));
        }
        Ok(Dataset {
            dir,
            manifest,
            loaded: None,
        })
    }

    pub fn len(&self) -> usize {
        self.manifest.count
    }

    pub fn is_empty(&self) -> bool {
        self.manifest.count == 0
    }

    /// Sample `index` (its shard is read once and kept until another shard is needed).
    pub fn get(&mut self, index: usize) -> Result<Sample, Error> {
        let m = &self.manifest;
        let shard = m
            .shards
            .iter()
            .position(|s| index >= s.first && index < s.first + s.count)
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "sample {index} is out of range (dataset has {})",
                    m.count
                ))
            })?;
        if self.loaded.as_ref().is_none_or(|l| l.0 != shard) {
            let path = self.dir.join(&m.shards[shard].file);
            let bytes =
                std::fs::read(&path).map_err(|e| Error::Io(format!("{}: {e}", path.display())))?;
            let scenes_path = path.with_file_name(
                m.shards[shard]
                    .file
                    .replace(".safetensors", ".scenes.jsonl"),
            );
            let scenes = std::fs::read_to_string(&scenes_path)
                .map_err(|e| Error::Io(format!("{}: {e}", scenes_path.display())))?
                .lines()
                .map(str::to_string)
                .collect();
            self.loaded = Some((shard, bytes, scenes));
        }
        let (_, bytes, scenes) = self.loaded.as_ref().expect("loaded above");
        let info = &m.shards[shard];
        let j = index - info.first;
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| Error::Invalid(format!("{}: {e}", info.file)))?;
        let (hw, mm, s) = (
            m.width * m.height,
            m.map_size * m.map_size,
            m.paths_per_frame,
        );
        let row = |name: &str, dtype: Dtype, per: usize, elem: usize| -> Result<Vec<u8>, Error> {
            let t = st
                .tensor(name)
                .map_err(|e| Error::Invalid(format!("{}: tensor `{name}`: {e}", info.file)))?;
            let n: usize = t.shape().iter().product();
            if t.dtype() != dtype || n != info.count * per {
                return Err(Error::Invalid(format!(
                    "{}: tensor `{name}` is {:?} {:?}, expected {dtype:?} with {} values",
                    info.file,
                    t.dtype(),
                    t.shape(),
                    info.count * per
                )));
            }
            Ok(t.data()[j * per * elem..(j + 1) * per * elem].to_vec())
        };
        let f32s = |b: Vec<u8>| {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect::<Vec<f32>>()
        };
        let pairs = |v: Vec<f32>| v.chunks_exact(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>();
        let state: [f32; 6] = f32s(row("state", Dtype::F32, 6, 4)?)
            .try_into()
            .expect("6 values");
        let line = scenes
            .get(j)
            .ok_or_else(|| Error::Invalid(format!("{}: scenes file has no line {j}", info.file)))?;
        let doc: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| Error::Invalid(format!("{}: scenes line {j}: {e}", info.file)))?;
        let scene = if doc["scene"].is_null() {
            None
        } else {
            Some(Scene::from_json(&doc["scene"].to_string())?)
        };
        Ok(Sample {
            embodiment: row("embodiment", Dtype::U8, 1, 1)?[0],
            state,
            rgb: row("rgb", Dtype::U8, hw * 3, 1)?,
            depth_mm: row("depth_mm", Dtype::U16, hw, 2)?
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
            teacher: f32s(row("teacher", Dtype::F32, mm, 4)?),
            trajectories: row("trajectories", Dtype::U8, s * mm, 1)?
                .chunks(mm)
                .map(<[u8]>::to_vec)
                .collect(),
            start: pairs(f32s(row("start", Dtype::F32, s * 2, 4)?)),
            goal: pairs(f32s(row("goal", Dtype::F32, s * 2, 4)?)),
            scene,
            rejected_paths: 0,
            rejected_frames: 0,
        })
    }
}

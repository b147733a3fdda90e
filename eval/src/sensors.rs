//! The simulator's sensor and timing models: what a real depth camera, colour camera,
//! odometry and compute budget do to what the navigator is given. Each model is off by
//! default (the renderer's exact frame, the true pose, no delay); the preset
//! `"sensors": "realistic"` turns every one on at the typical values below, and a model's
//! own setting beside it overrides the preset (`true`: its typical values, `false`: off,
//! an object: those fields, the rest typical).
//!
//! Where the typical values come from:
//! - depth noise, range and dropout: an Intel RealSense D435-class active stereo camera.
//!   Intel's depth-quality note gives the RMS error as z^2 x subpixel / (focal_px x
//!   baseline) and the datasheet "under 2% at 2 m" (sigma = 0.01 z^2: 4 cm, 2%, at 2 m);
//!   minimum depth about 0.28 m at 848x480, the recommended range 0.3-3 m; the 50 mm
//!   baseline leaves a band without depth left of every nearer surface (the left imager
//!   sees background the right one does not); matching fails at depth edges, on dark and
//!   textureless surfaces, and in scattered holes.
//! - colour: a few 8-bit levels of sensor noise indoors, auto-exposure varying by a fraction
//!   of a stop from frame to frame, 10-30 ms exposures (motion blur while turning).
//! - odometry: wheel and visual-inertial odometry drift of the order of 1-2% of the distance
//!   travelled, modelled as a random walk in x, y and yaw per metre: 0.01 m and 0.5 degrees
//!   per sqrt(metre) leave about 0.15 m (1.6%) of error after the suite's 9 m.
//! - latency: the engine's inference at the method's settings takes 0.5-0.8 s on a 2-core
//!   CPU (BENCHMARKS.md) and the ROS 2 loop measured 1.0-1.4 s from image to plan; the
//!   paper's 90 ms is on a Jetson Orin's GPU.

use embodied_diffusion::geometry::Intrinsics;
use embodied_diffusion::Velocity;
use embodied_diffusion_scenes::Render;
use glam::Vec2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::robot::RobotPose;
use crate::world::Scenario;
use crate::Error;

/// Which sensor models are on where a model's own setting does not say.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorPreset {
    /// Exact depth at every pixel, the true pose, no delay.
    #[default]
    Perfect,
    /// Every model on at its typical values.
    Realistic,
}

/// One model's setting: `true` (its typical values), `false` (off) or its fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Switch<T> {
    Flag(bool),
    With(T),
}

/// Depth noise that grows with the square of range, as stereo depth's does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthNoise {
    /// sigma(z) = a z^2 (1/metre). Independent per pixel: at the simulator's 112 px one pixel
    /// spans about 7 of the D435's 848, about its stereo matching window.
    pub a_per_m: f32,
}

impl Default for DepthNoise {
    fn default() -> Self {
        DepthNoise { a_per_m: 0.01 }
    }
}

/// The depth camera's valid range: nearer or farther returns are missing (0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthRange {
    pub min_m: f32,
    pub max_m: f32,
}

impl Default for DepthRange {
    fn default() -> Self {
        DepthRange {
            min_m: 0.3,
            max_m: 4.0,
        }
    }
}

/// Pixels without depth: the stereo occlusion band, depth edges, random holes, dark
/// surfaces.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthDropout {
    /// Stereo baseline (metres; the right imager sits this far right of the depth frame's
    /// left imager): a pixel whose surface the right imager cannot see, because a nearer
    /// surface to its right covers it there, has no depth. 0: no occlusion band.
    pub baseline_m: f32,
    /// A pixel with a 4-neighbour nearer or farther by more than this fraction of its
    /// depth lies on a depth edge ...
    pub edge_jump_fraction: f32,
    /// ... and is lost with this probability.
    pub edge_probability: f32,
    /// Share of the image lost in random round holes ...
    pub hole_fraction: f32,
    /// ... of this radius (pixels).
    pub hole_radius_px: f32,
    /// A pixel whose colour (mean of the linear R, G, B, 0-1) is darker than this ...
    pub dark_below: f32,
    /// ... is lost with this probability.
    pub dark_probability: f32,
}

impl Default for DepthDropout {
    fn default() -> Self {
        DepthDropout {
            baseline_m: 0.05,
            edge_jump_fraction: 0.05,
            edge_probability: 0.5,
            hole_fraction: 0.02,
            hole_radius_px: 2.0,
            dark_below: 0.03,
            dark_probability: 0.5,
        }
    }
}

/// The colour camera: sensor noise, frame-to-frame exposure, motion blur.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColourModel {
    /// Gaussian noise per channel (8-bit levels).
    pub noise_sigma: f32,
    /// Exposure gain per frame: 2^N(0, this) (stops).
    pub exposure_stops: f32,
    /// Exposure time (seconds): the image blurs sideways over the pixels the view turns
    /// through meanwhile (yaw rate x time x focal length).
    pub exposure_time_s: f32,
}

impl Default for ColourModel {
    fn default() -> Self {
        ColourModel {
            noise_sigma: 2.0,
            exposure_stops: 0.2,
            exposure_time_s: 0.02,
        }
    }
}

/// Odometry that drifts: a random walk in x, y and yaw per metre travelled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryDrift {
    /// Position error grows by N(0, this^2 x metres) per axis.
    pub xy_m_per_sqrt_m: f32,
    /// Heading error grows by N(0, this^2 x metres) (degrees); it turns every later step.
    pub yaw_deg_per_sqrt_m: f32,
}

impl Default for OdometryDrift {
    fn default() -> Self {
        OdometryDrift {
            xy_m_per_sqrt_m: 0.01,
            yaw_deg_per_sqrt_m: 0.5,
        }
    }
}

/// The time from a frame to its plan: the navigator decides on the frame (and the pose)
/// of this long ago while the robot goes on following its previous path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Latency {
    pub seconds: f32,
}

impl Default for Latency {
    fn default() -> Self {
        Latency { seconds: 0.5 }
    }
}

/// The models in effect: the preset with each model's own setting applied.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SensorModels {
    pub depth_noise: Option<DepthNoise>,
    pub depth_range: Option<DepthRange>,
    pub depth_dropout: Option<DepthDropout>,
    pub colour: Option<ColourModel>,
    pub odometry_drift: Option<OdometryDrift>,
    pub latency: Option<Latency>,
}

fn resolve<T: Copy + Default>(preset: SensorPreset, own: &Option<Switch<T>>) -> Option<T> {
    match own {
        None => (preset == SensorPreset::Realistic).then(T::default),
        Some(Switch::Flag(on)) => on.then(T::default),
        Some(Switch::With(m)) => Some(*m),
    }
}

impl SensorModels {
    /// The preset, then each model's own setting (`None`: the preset decides).
    #[allow(clippy::too_many_arguments)]
    pub fn resolve(
        preset: SensorPreset,
        depth_noise: &Option<Switch<DepthNoise>>,
        depth_range: &Option<Switch<DepthRange>>,
        depth_dropout: &Option<Switch<DepthDropout>>,
        colour: &Option<Switch<ColourModel>>,
        odometry_drift: &Option<Switch<OdometryDrift>>,
        latency: &Option<Switch<Latency>>,
    ) -> SensorModels {
        SensorModels {
            depth_noise: resolve(preset, depth_noise),
            depth_range: resolve(preset, depth_range),
            depth_dropout: resolve(preset, depth_dropout),
            colour: resolve(preset, colour),
            odometry_drift: resolve(preset, odometry_drift),
            latency: resolve(preset, latency),
        }
    }

    /// Every field in its range, else an error naming it; `planning_period_s` bounds the
    /// latency (a plan must arrive before the next frame is taken).
    pub fn validate(&self, planning_period_s: f32) -> Result<(), Error> {
        let bad = |name: &str, v: f32, want: &str| {
            Err(Error(format!(
                "settings.{name} = {v}: must be {want} (see eval/src/sensors.rs)"
            )))
        };
        let distance = |v: f32| v.is_finite() && v >= 0.0;
        let probability = |v: f32| (0.0..=1.0).contains(&v);
        if let Some(n) = self.depth_noise {
            if !distance(n.a_per_m) {
                return bad("depth_noise.a_per_m", n.a_per_m, "a number >= 0 (1/m)");
            }
        }
        if let Some(r) = self.depth_range {
            if !(distance(r.min_m) && r.max_m.is_finite() && r.max_m > r.min_m) {
                return bad(
                    "depth_range.max_m",
                    r.max_m,
                    &format!("a distance beyond min_m = {} >= 0 (metres)", r.min_m),
                );
            }
        }
        if let Some(d) = self.depth_dropout {
            for (name, v) in [
                ("baseline_m", d.baseline_m),
                ("edge_jump_fraction", d.edge_jump_fraction),
                ("hole_radius_px", d.hole_radius_px),
            ] {
                if !distance(v) {
                    return bad(&format!("depth_dropout.{name}"), v, "a number >= 0");
                }
            }
            for (name, v) in [
                ("edge_probability", d.edge_probability),
                ("hole_fraction", d.hole_fraction),
                ("dark_below", d.dark_below),
                ("dark_probability", d.dark_probability),
            ] {
                if !probability(v) {
                    return bad(&format!("depth_dropout.{name}"), v, "between 0 and 1");
                }
            }
        }
        if let Some(c) = self.colour {
            for (name, v) in [
                ("noise_sigma", c.noise_sigma),
                ("exposure_stops", c.exposure_stops),
                ("exposure_time_s", c.exposure_time_s),
            ] {
                if !distance(v) {
                    return bad(&format!("colour.{name}"), v, "a number >= 0");
                }
            }
        }
        if let Some(o) = self.odometry_drift {
            for (name, v) in [
                ("xy_m_per_sqrt_m", o.xy_m_per_sqrt_m),
                ("yaw_deg_per_sqrt_m", o.yaw_deg_per_sqrt_m),
            ] {
                if !distance(v) {
                    return bad(&format!("odometry_drift.{name}"), v, "a number >= 0");
                }
            }
        }
        if let Some(l) = self.latency {
            if !(distance(l.seconds) && l.seconds <= planning_period_s) {
                return bad(
                    "latency.seconds",
                    l.seconds,
                    &format!("between 0 and the planning period ({planning_period_s} s)"),
                );
            }
        }
        Ok(())
    }

    /// The models in effect, for the report's settings line.
    pub fn describe(&self) -> String {
        let mut on = Vec::new();
        if let Some(n) = self.depth_noise {
            on.push(format!("depth noise {} z^2", n.a_per_m));
        }
        if let Some(r) = self.depth_range {
            on.push(format!("depth {}-{} m", r.min_m, r.max_m));
        }
        if let Some(d) = self.depth_dropout {
            on.push(format!(
                "depth dropout (baseline {} m, edges {} at {}, holes {}, dark {} below {})",
                d.baseline_m,
                d.edge_probability,
                d.edge_jump_fraction,
                d.hole_fraction,
                d.dark_probability,
                d.dark_below
            ));
        }
        if let Some(c) = self.colour {
            on.push(format!(
                "colour noise {} levels, exposure {} stops, {} s blur",
                c.noise_sigma, c.exposure_stops, c.exposure_time_s
            ));
        }
        if let Some(o) = self.odometry_drift {
            on.push(format!(
                "odometry drift {} m and {} deg per sqrt(m)",
                o.xy_m_per_sqrt_m, o.yaw_deg_per_sqrt_m
            ));
        }
        if let Some(l) = self.latency {
            on.push(format!("latency {} s", l.seconds));
        }
        if on.is_empty() {
            "perfect sensors (exact depth, true pose, no latency)".into()
        } else {
            on.join(", ")
        }
    }
}

/// One episode's sensors: the models, their random state and the odometry's error.
#[derive(Debug, Clone)]
pub struct Sensors {
    models: SensorModels,
    rng: ChaCha8Rng,
    /// What odometry reports; it starts at the true start pose.
    odometry: RobotPose,
    /// Heading error: odometry turns each true step by it.
    yaw_error: f32,
}

impl Sensors {
    /// The sensors of a scenario's episode: its start, and noise seeded by the scene's seed
    /// and the embodiment (the same for every policy, so that they are compared on it).
    pub fn for_scenario(models: SensorModels, s: &Scenario) -> Sensors {
        Sensors::new(
            models,
            s.seed ^ ((s.embodiment.index() as u64) << 32),
            s.start,
        )
    }

    /// Sensors for an episode starting at `start`; `seed` makes the noise repeatable.
    pub fn new(models: SensorModels, seed: u64, start: RobotPose) -> Sensors {
        Sensors {
            models,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5E45_0125),
            odometry: start,
            yaw_error: 0.0,
        }
    }

    /// The pose odometry reports (the true one without drift).
    pub fn odometry(&self) -> RobotPose {
        self.odometry
    }

    /// The robot moved from `before` to `after` (true poses): odometry integrates the
    /// step turned by its heading error, and its errors walk on by the distance.
    pub fn moved(&mut self, before: &RobotPose, after: &RobotPose) {
        let Some(d) = self.models.odometry_drift else {
            // Without drift odometry is the truth, bit for bit.
            self.odometry = *after;
            return;
        };
        let step = (after.position - before.position).truncate();
        let turned = Vec2::from_angle(self.yaw_error).rotate(step);
        self.odometry.position.x += turned.x;
        self.odometry.position.y += turned.y;
        self.odometry.position.z = after.position.z;
        let root = step.length().sqrt();
        let xy = d.xy_m_per_sqrt_m * root;
        self.odometry.position.x += xy * self.normal();
        self.odometry.position.y += xy * self.normal();
        self.yaw_error += d.yaw_deg_per_sqrt_m.to_radians() * root * self.normal();
        self.odometry.yaw =
            embodied_diffusion::navigator::control::wrap_angle(after.yaw + self.yaw_error);
    }

    /// Seconds from a frame to its plan (0 without the latency model).
    pub fn latency_s(&self) -> f32 {
        self.models.latency.map_or(0.0, |l| l.seconds)
    }

    /// Turns the renderer's exact frame into what the cameras deliver. `velocity` is the
    /// robot's command while the frame was exposed (motion blur).
    pub fn degrade(&mut self, render: &mut Render, k: &Intrinsics, velocity: Velocity) {
        if let Some(d) = self.models.depth_dropout {
            self.drop_depth(render, k, &d);
        }
        if let Some(n) = self.models.depth_noise {
            for z in render.depth.iter_mut().filter(|z| **z > 0.0) {
                let sigma = n.a_per_m * *z * *z;
                *z = (*z + sigma * self.normal()).max(0.0);
            }
        }
        if let Some(r) = self.models.depth_range {
            for z in render.depth.iter_mut() {
                if *z < r.min_m || *z > r.max_m {
                    *z = 0.0;
                }
            }
        }
        if let Some(c) = self.models.colour {
            self.degrade_colour(render, k, &c, velocity.angular);
        }
    }

    fn normal(&mut self) -> f32 {
        StandardNormal.sample(&mut self.rng)
    }

    fn drop_depth(&mut self, render: &mut Render, k: &Intrinsics, d: &DepthDropout) {
        let (w, h) = (render.width, render.height);
        let exact = render.depth.clone();
        let mut lost = vec![false; w * h];
        // The occlusion band: pixel u's surface appears at u - f B / z in the right imager;
        // a nearer surface at u' > u that lands there or beyond covers it.
        if d.baseline_m > 0.0 {
            let fb = k.fx * d.baseline_m;
            for v in 0..h {
                let row = &exact[v * w..(v + 1) * w];
                let nearest = row
                    .iter()
                    .copied()
                    .filter(|&z| z > 0.0)
                    .fold(f32::INFINITY, f32::min);
                let reach = (fb / nearest).ceil() as usize;
                for u in 0..w {
                    if row[u] <= 0.0 {
                        continue;
                    }
                    let at = u as f32 - fb / row[u];
                    let covered = (u + 1..(u + 1 + reach).min(w))
                        .any(|q| row[q] > 0.0 && row[q] < row[u] && q as f32 - fb / row[q] <= at);
                    lost[v * w + u] |= covered;
                }
            }
        }
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let z = exact[i];
                if z <= 0.0 {
                    continue;
                }
                let jump = [(0, -1), (0, 1), (-1, 0), (1, 0)].iter().any(|&(dv, du)| {
                    let (nv, nu) = (v as i64 + dv, u as i64 + du);
                    nv >= 0
                        && nu >= 0
                        && (nv as usize) < h
                        && (nu as usize) < w
                        && (exact[nv as usize * w + nu as usize] - z).abs()
                            > d.edge_jump_fraction * z
                });
                if jump && self.rng.random::<f32>() < d.edge_probability {
                    lost[i] = true;
                }
                let rgb = &render.rgb[3 * i..3 * i + 3];
                let linear = rgb
                    .iter()
                    .map(|&c| (c as f32 / 255.0).powf(2.2))
                    .sum::<f32>()
                    / 3.0;
                if linear < d.dark_below && self.rng.random::<f32>() < d.dark_probability {
                    lost[i] = true;
                }
            }
        }
        if d.hole_fraction > 0.0 && d.hole_radius_px > 0.0 {
            let r = d.hole_radius_px;
            let holes = (d.hole_fraction * (w * h) as f32 / (std::f32::consts::PI * r * r)).round();
            for _ in 0..holes as usize {
                let c = Vec2::new(
                    self.rng.random_range(0.0..w as f32),
                    self.rng.random_range(0.0..h as f32),
                );
                let (u0, u1) = (
                    (c.x - r).max(0.0) as usize,
                    ((c.x + r).ceil() as usize).min(w),
                );
                let (v0, v1) = (
                    (c.y - r).max(0.0) as usize,
                    ((c.y + r).ceil() as usize).min(h),
                );
                for v in v0..v1 {
                    for u in u0..u1 {
                        if Vec2::new(u as f32 + 0.5, v as f32 + 0.5).distance(c) <= r {
                            lost[v * w + u] = true;
                        }
                    }
                }
            }
        }
        for (z, gone) in render.depth.iter_mut().zip(lost) {
            if gone {
                *z = 0.0;
            }
        }
    }

    fn degrade_colour(
        &mut self,
        render: &mut Render,
        k: &Intrinsics,
        c: &ColourModel,
        yaw_rate: f32,
    ) {
        let (w, h) = (render.width, render.height);
        // Motion blur: the mean over the pixels the view turned through during exposure.
        let blur = (yaw_rate.abs() * c.exposure_time_s * k.fx).round() as usize;
        if blur >= 1 {
            let exact = render.rgb.clone();
            for v in 0..h {
                for u in 0..w {
                    let (lo, hi) = (u.saturating_sub(blur / 2), (u + blur - blur / 2).min(w - 1));
                    for ch in 0..3 {
                        let sum: u32 = (lo..=hi).map(|q| exact[3 * (v * w + q) + ch] as u32).sum();
                        render.rgb[3 * (v * w + u) + ch] =
                            (sum as f32 / (hi - lo + 1) as f32).round() as u8;
                    }
                }
            }
        }
        let gain = 2f32.powf(c.exposure_stops * self.normal());
        for x in render.rgb.iter_mut() {
            let linear = (*x as f32 / 255.0).powf(2.2) * gain;
            let level =
                linear.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0 + c.noise_sigma * self.normal();
            *x = level.round().clamp(0.0, 255.0) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embodied_diffusion_scenes::render::intrinsics_for;
    use glam::Vec3;

    /// A frame of `depth(u, v)` metres, mid-grey.
    fn frame(size: usize, depth: impl Fn(usize, usize) -> f32) -> (Render, Intrinsics) {
        let n = size * size;
        let render = Render {
            width: size,
            height: size,
            rgb: vec![128; 3 * n],
            depth: (0..n).map(|i| depth(i % size, i / size)).collect(),
            class: vec![0; n],
            portals: vec![0; n],
            points: vec![Vec3::ZERO; n],
        };
        (render, intrinsics_for(size, size, 70.0))
    }

    fn only(models: SensorModels) -> Sensors {
        Sensors::new(
            models,
            7,
            RobotPose {
                position: Vec3::ZERO,
                yaw: 0.0,
            },
        )
    }

    fn std_dev(xs: &[f32], mean: f32) -> f32 {
        (xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / xs.len() as f32).sqrt()
    }

    #[test]
    fn depth_noise_has_the_set_sigma_at_two_metres_and_range_drops_the_rest() {
        let (mut r, k) = frame(112, |_, _| 2.0);
        let mut sensors = only(SensorModels {
            depth_noise: Some(DepthNoise::default()),
            ..Default::default()
        });
        sensors.degrade(&mut r, &k, Velocity::default());
        let sigma = std_dev(&r.depth, 2.0);
        let want = 0.01 * 2.0 * 2.0;
        assert!(
            (sigma - want).abs() < 0.2 * want,
            "sigma {sigma} at 2 m, set {want}"
        );
        let (mut r, k) = frame(16, |u, _| [0.2, 1.0, 5.0][u % 3]);
        let mut sensors = only(SensorModels {
            depth_range: Some(DepthRange::default()),
            ..Default::default()
        });
        sensors.degrade(&mut r, &k, Velocity::default());
        for (i, z) in r.depth.iter().enumerate() {
            assert_eq!(*z, if i % 16 % 3 == 1 { 1.0 } else { 0.0 }, "pixel {i}");
        }
    }

    #[test]
    fn dropout_leaves_the_stereo_band_left_of_a_nearer_surface_holes_and_dark_pixels() {
        // Background at 3 m, a nearer surface at 1 m from column 60 on.
        let (mut r, k) = frame(112, |u, _| if u >= 60 { 1.0 } else { 3.0 });
        let band = DepthDropout {
            edge_probability: 0.0,
            hole_fraction: 0.0,
            dark_probability: 0.0,
            ..Default::default()
        };
        let mut sensors = only(SensorModels {
            depth_dropout: Some(band),
            ..Default::default()
        });
        sensors.degrade(&mut r, &k, Velocity::default());
        // The band is f B (1/1 - 1/3) = 79.97 x 0.05 x 2/3 = 2.67 pixels wide: columns
        // 57.33-60 (the right imager sees column 57's surface just beside the nearer one).
        let lost: Vec<usize> = (0..112).filter(|&u| r.depth[40 * 112 + u] == 0.0).collect();
        assert_eq!(lost, vec![58, 59], "occluded columns");
        // Holes: about the set share of the image.
        let (mut r, k) = frame(112, |_, _| 2.0);
        let holes = DepthDropout {
            baseline_m: 0.0,
            edge_probability: 0.0,
            dark_probability: 0.0,
            hole_fraction: 0.05,
            ..Default::default()
        };
        let mut sensors = only(SensorModels {
            depth_dropout: Some(holes),
            ..Default::default()
        });
        sensors.degrade(&mut r, &k, Velocity::default());
        let share = r.depth.iter().filter(|&&z| z == 0.0).count() as f32 / r.depth.len() as f32;
        assert!((0.035..0.06).contains(&share), "holes cover {share}");
        // Dark pixels, half of them.
        let (mut r, k) = frame(112, |_, _| 2.0);
        r.rgb.iter_mut().for_each(|c| *c = 20);
        let dark = DepthDropout {
            baseline_m: 0.0,
            edge_probability: 0.0,
            hole_fraction: 0.0,
            ..Default::default()
        };
        let mut sensors = only(SensorModels {
            depth_dropout: Some(dark),
            ..Default::default()
        });
        sensors.degrade(&mut r, &k, Velocity::default());
        let share = r.depth.iter().filter(|&&z| z == 0.0).count() as f32 / r.depth.len() as f32;
        assert!((0.45..0.55).contains(&share), "dark pixels lost: {share}");
    }

    #[test]
    fn colour_noise_has_its_sigma_and_turning_blurs_an_edge() {
        let (mut r, k) = frame(112, |_, _| 2.0);
        let model = ColourModel {
            exposure_stops: 0.0,
            ..Default::default()
        };
        let mut sensors = only(SensorModels {
            colour: Some(model),
            ..Default::default()
        });
        sensors.degrade(&mut r, &k, Velocity::default());
        let values: Vec<f32> = r.rgb.iter().map(|&c| c as f32).collect();
        let sigma = std_dev(&values, 128.0);
        assert!((sigma - 2.0).abs() < 0.4, "colour noise sigma {sigma}");
        // A black-white edge, turning at 2 rad/s: 2 x 0.02 s x 80 px = 3 px of blur.
        let (mut r, k) = frame(112, |_, _| 2.0);
        for i in 0..112 * 112 {
            let c = if i % 112 < 56 { 0 } else { 255 };
            r.rgb[3 * i..3 * i + 3].fill(c);
        }
        let model = ColourModel {
            noise_sigma: 0.0,
            exposure_stops: 0.0,
            ..Default::default()
        };
        let mut sensors = only(SensorModels {
            colour: Some(model),
            ..Default::default()
        });
        let turning = Velocity {
            angular: 2.0,
            ..Default::default()
        };
        sensors.degrade(&mut r, &k, turning);
        let grey = (0..112)
            .filter(|&u| (1..255).contains(&r.rgb[3 * (50 * 112 + u)]))
            .count();
        assert!(
            (2..=4).contains(&grey),
            "{grey} columns between black and white"
        );
    }

    #[test]
    fn odometry_drifts_as_a_random_walk_per_metre() {
        // 10 m straight ahead in 0.1 m steps, 300 runs: heading error sigma 0.5 deg x sqrt(10).
        let mut yaw = Vec::new();
        let mut lateral = Vec::new();
        for seed in 0..300 {
            let start = RobotPose {
                position: Vec3::new(0.0, 0.0, 0.3),
                yaw: 0.0,
            };
            let mut s = Sensors::new(
                SensorModels {
                    odometry_drift: Some(OdometryDrift::default()),
                    ..Default::default()
                },
                seed,
                start,
            );
            let mut truth = start;
            for _ in 0..100 {
                let before = truth;
                truth.position.x += 0.1;
                s.moved(&before, &truth);
            }
            yaw.push(s.odometry().yaw.to_degrees());
            lateral.push(s.odometry().position.y);
            assert_eq!(s.odometry().position.z, 0.3);
        }
        let want = 0.5 * 10f32.sqrt();
        let sigma = std_dev(&yaw, 0.0);
        assert!((sigma - want).abs() < 0.2 * want, "yaw sigma {sigma} deg");
        // Position: its own walk (0.01 sqrt(10) = 0.032 m) plus the heading error turning
        // every step (about 10 m x 1.6 deg / sqrt(3) = 0.16 m): well above the walk alone.
        let sigma = std_dev(&lateral, 0.0);
        assert!((0.11..0.22).contains(&sigma), "lateral sigma {sigma} m");
    }

    #[test]
    fn the_realistic_preset_turns_every_model_on_and_own_settings_override_it() {
        let all = SensorModels::resolve(
            SensorPreset::Realistic,
            &None,
            &None,
            &None,
            &None,
            &None,
            &None,
        );
        assert!(
            all.depth_noise.is_some() && all.depth_range.is_some() && all.depth_dropout.is_some()
        );
        assert!(all.colour.is_some() && all.odometry_drift.is_some() && all.latency.is_some());
        assert_eq!(
            SensorModels::resolve(
                SensorPreset::Perfect,
                &None,
                &None,
                &None,
                &None,
                &None,
                &None
            ),
            SensorModels::default()
        );
        let over = SensorModels::resolve(
            SensorPreset::Realistic,
            &Some(Switch::With(DepthNoise { a_per_m: 0.03 })),
            &None,
            &None,
            &None,
            &None,
            &Some(Switch::Flag(false)),
        );
        assert_eq!(over.depth_noise, Some(DepthNoise { a_per_m: 0.03 }));
        assert_eq!(over.latency, None);
        let one = SensorModels::resolve(
            SensorPreset::Perfect,
            &None,
            &None,
            &None,
            &None,
            &Some(Switch::Flag(true)),
            &None,
        );
        assert_eq!(
            one,
            SensorModels {
                odometry_drift: Some(OdometryDrift::default()),
                ..Default::default()
            }
        );
        let e = SensorModels {
            latency: Some(Latency { seconds: 3.0 }),
            ..Default::default()
        }
        .validate(2.0)
        .unwrap_err();
        assert!(e.0.contains("latency.seconds"), "{e}");
    }
}

//! Looks no training scene has, for a held-out set that measures how far the learned map
//! carries beyond the renderer's training appearance. The same scene and pose as the
//! training look's sample of that index (geometry, classes, teacher map and trajectories
//! unchanged); only the look differs: every surface but the floor hazards re-drawn with
//! patterns the generators never use (tiles with grout, dots, marble veins, diagonal
//! boards) in vivid colours (saturation 0.8-1, above the training's 0.05-0.8; floors avoid
//! the hazards' hues), a low, harsh light (ambient 0.1-0.25, diffuse 0.9-1.3, elevation
//! 0.2-0.5 rad; training 0.3-0.6, 0.4-0.8, 0.5-1.3), then the camera's exposure (gain
//! 0.55-0.8 or 1.3-1.6), gamma (0.75-1.3) and sensor noise (sigma 2-8 levels of 255).

use rand::Rng;

use crate::generate::hsv;
use crate::scene::{Class, Light, Material, Pattern, Scene};
use crate::Error;

/// Which look a dataset's frames have.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Appearance {
    /// The generators' own materials and light, as every training set has them.
    #[default]
    Training,
    /// [`restyle_unseen`] and [`expose_unseen`]: patterns, colours, light and camera
    /// response that no training scene has.
    Unseen,
}

impl Appearance {
    pub fn parse(name: &str) -> Result<Appearance, Error> {
        match name {
            "training" => Ok(Appearance::Training),
            "unseen" => Ok(Appearance::Unseen),
            other => Err(Error::Invalid(format!(
                "appearance `{other}`: expected `training` (the generators' looks) or `unseen` \
                 (patterns, colours, light and exposure no training scene has)"
            ))),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Appearance::Training => "training",
            Appearance::Unseen => "unseen",
        }
    }
}

/// The patterns of the unseen look; no generator draws them.
pub const UNSEEN_PATTERNS: [Pattern; 4] = [
    Pattern::Tiles,
    Pattern::Dots,
    Pattern::Marble,
    Pattern::Diagonal,
];

/// Re-draws every material but the floor hazards' (whose look is what tells them apart)
/// and the light.
pub fn restyle_unseen(scene: &mut Scene, rng: &mut impl Rng) {
    let materials_of = |class: Class| -> Vec<usize> {
        let solids = scene.solids.iter().filter(|s| s.class == class);
        solids.map(|s| s.material).collect()
    };
    let (hazard, rug) = (materials_of(Class::Hazard), materials_of(Class::Rug));
    let floor = scene.room.floor_material;
    for (i, m) in scene.materials.iter_mut().enumerate() {
        if hazard.contains(&i) {
            continue;
        }
        // Floors and rugs keep clear of the hazards' hues (water 0.5-0.62, mud and paint
        // 0.05-0.16): what is new is the look, not a hazard's colour on the floor.
        let hue = if i == floor || rug.contains(&i) {
            // Uniform over [0, 0.05) + [0.16, 0.45) + [0.65, 1).
            let h = rng.random_range(0.0..0.69f32);
            if h < 0.05 {
                h
            } else if h < 0.34 {
                0.16 + (h - 0.05)
            } else {
                0.65 + (h - 0.34)
            }
        } else {
            rng.random::<f32>()
        };
        *m = Material {
            albedo: hsv(
                hue.min(0.999),
                rng.random_range(0.8..1.0),
                rng.random_range(0.3..0.9),
            ),
            pattern: UNSEEN_PATTERNS[rng.random_range(0..UNSEEN_PATTERNS.len())],
            scale: rng.random_range(0.15..0.9),
            noise: rng.random_range(0.05..0.3),
            seed: rng.random(),
        };
    }
    let azimuth = rng.random_range(0.0..std::f32::consts::TAU);
    let elevation = rng.random_range(0.2..0.5f32);
    scene.light = Light::from_angles(
        azimuth,
        elevation,
        rng.random_range(0.1..0.25),
        rng.random_range(0.9..1.3),
    );
}

/// The camera's response on a rendered sRGB frame: exposure gain, gamma, sensor noise.
pub fn expose_unseen(rgb: &mut [u8], rng: &mut impl Rng) {
    let gain = if rng.random::<bool>() {
        rng.random_range(0.55..0.8f32)
    } else {
        rng.random_range(1.3..1.6f32)
    };
    let gamma = rng.random_range(0.75..1.3f32);
    let sigma = rng.random_range(2.0..8.0f32);
    for v in rgb.iter_mut() {
        // Noise as a sum of three uniforms (about Gaussian, sigma as drawn).
        let n: f32 = (0..3).map(|_| rng.random_range(-1.0..1.0f32)).sum::<f32>() * sigma;
        let x = (gain * *v as f32 / 255.0).clamp(0.0, 1.0).powf(gamma) * 255.0 + n;
        *v = x.round().clamp(0.0, 255.0) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{intrinsics_for, render};
    use crate::scene::SceneKind;
    use rand::SeedableRng;

    /// The unseen look keeps the scene's geometry and classes (so its teacher map) and the
    /// hazards' materials, uses only patterns no generator draws elsewhere, and changes the
    /// frame.
    #[test]
    fn the_unseen_look_changes_the_frame_not_the_scene() {
        let scene = crate::generate(SceneKind::HazardFloor, 3);
        let mut unseen = scene.clone();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        restyle_unseen(&mut unseen, &mut rng);
        assert_eq!(unseen.solids, scene.solids);
        assert_eq!(unseen.room, scene.room);
        for (i, (a, b)) in scene.materials.iter().zip(&unseen.materials).enumerate() {
            let hazard = scene
                .solids
                .iter()
                .any(|s| s.class == Class::Hazard && s.material == i);
            if hazard {
                assert_eq!(a, b, "hazard material {i} kept");
            } else {
                assert!(UNSEEN_PATTERNS.contains(&b.pattern), "material {i}: {b:?}");
                assert!(
                    !UNSEEN_PATTERNS.contains(&a.pattern),
                    "generators never draw {a:?}"
                );
            }
        }
        let k = intrinsics_for(64, 64, 70.0);
        let pose = [0.0, 0.0, 0.3, 0.0, 0.1, 0.0];
        let (r0, mut r1) = (render(&scene, &pose, &k), render(&unseen, &pose, &k));
        assert_eq!(r0.class, r1.class);
        assert_eq!(r0.depth, r1.depth);
        expose_unseen(&mut r1.rgb, &mut rng);
        let moved = r0
            .rgb
            .iter()
            .zip(&r1.rgb)
            .filter(|(a, b)| a.abs_diff(**b) > 16)
            .count();
        assert!(
            moved > r0.rgb.len() / 2,
            "{moved} of {} values changed by more than 16",
            r0.rgb.len()
        );
        assert!(Appearance::parse("glossy")
            .unwrap_err()
            .to_string()
            .contains("unseen"));
    }

    /// A dataset in the unseen look pairs with the training look's of the same seed frame
    /// for frame: the same states, teacher maps and trajectories, other pixels.
    #[test]
    fn an_unseen_dataset_pairs_with_the_training_one() {
        use crate::dataset::{generate_sample, DatasetOptions};
        let mut o = DatasetOptions::new(DatasetOptions::parse_embodiments("both").unwrap(), 4, 11);
        o.size = 96;
        let mut unseen = o.clone();
        unseen.appearance = Appearance::Unseen;
        for i in 0..4 {
            let (a, b) = (
                generate_sample(i, &o).unwrap(),
                generate_sample(i, &unseen).unwrap(),
            );
            assert_eq!(
                (a.state, &a.teacher, &a.trajectories),
                (b.state, &b.teacher, &b.trajectories)
            );
            assert_eq!(a.depth_mm, b.depth_mm);
            assert_ne!(a.rgb, b.rgb, "sample {i}");
        }
    }
}

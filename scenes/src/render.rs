//! CPU ray casting of a scene from a 6-DoF camera: RGB8 (Lambert shading, patterned and
//! noisy textures), z-depth in metres, the semantic class and the portals each ray crossed.
//! Rows are rendered in parallel (rayon); every pixel is a pure function of the scene and
//! the camera, so the output does not depend on the thread count.

pub use embodied_diffusion::geometry::camera_to_world;
use embodied_diffusion::geometry::Intrinsics;
use glam::{Vec2, Vec3};
use rayon::prelude::*;

use crate::scene::*;

/// z-depth in metres to 16-bit millimetres (the RealSense convention: 0 = no return).
pub fn depth_millimetres(metres: &[f32]) -> Vec<u16> {
    metres
        .iter()
        .map(|&z| (z * 1000.0).round().clamp(0.0, u16::MAX as f32) as u16)
        .collect()
}

/// Square pinhole intrinsics with a horizontal field of view, principal point at the centre.
pub fn intrinsics_for(width: usize, height: usize, hfov_degrees: f32) -> Intrinsics {
    let f = width as f32 * 0.5 / (hfov_degrees.to_radians() * 0.5).tan();
    Intrinsics {
        fx: f,
        fy: f,
        cx: (width as f32 - 1.0) * 0.5,
        cy: (height as f32 - 1.0) * 0.5,
        width,
        height,
    }
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Render {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
    /// z-depth (along the optical axis) in metres; 0 where the ray hit nothing.
    pub depth: Vec<f32>,
    /// [`Class`] id per pixel.
    pub class: Vec<u8>,
    /// Bitmask of [`PortalClass::bit`] of the portals the ray crossed before its hit.
    pub portals: Vec<u8>,
    /// World-frame hit point per pixel (the camera position where nothing was hit).
    pub points: Vec<Vec3>,
}

/// The nearest hit of a ray.
struct Hit {
    t: f32,
    normal: Vec3,
    class: Class,
    material: usize,
    /// Texture coordinates (metres on the surface).
    uv: Vec2,
}

/// Entry distance and entry-face axis (0, 1, 2) and sign of a ray into a box in its frame.
fn slab(o: Vec3, d: Vec3, half: Vec3) -> Option<(f32, usize, f32)> {
    let (mut t0, mut t1, mut axis, mut sign) = (f32::NEG_INFINITY, f32::INFINITY, 0, 0.0);
    for a in 0..3 {
        let inv = 1.0 / d[a];
        let (mut near, mut far) = ((-half[a] - o[a]) * inv, (half[a] - o[a]) * inv);
        let mut s = -1.0;
        if near > far {
            std::mem::swap(&mut near, &mut far);
            s = 1.0;
        }
        if near > t0 {
            t0 = near;
            axis = a;
            sign = s;
        }
        t1 = t1.min(far);
    }
    (t0 <= t1 && t0 > 1e-4).then_some((t0, axis, sign))
}

/// Surface coordinates on the face with normal axis `axis` of a point `p` (in the frame
/// where the face is axis aligned).
fn face_uv(p: Vec3, axis: usize) -> Vec2 {
    match axis {
        0 => Vec2::new(p.y, p.z),
        1 => Vec2::new(p.x, p.z),
        _ => Vec2::new(p.x, p.y),
    }
}

fn cast(scene: &Scene, o: Vec3, d: Vec3) -> (Option<Hit>, u8) {
    let r = &scene.room;
    // Leaving the room's interior: the smallest positive exit distance.
    let mut best: Option<Hit> = None;
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            continue;
        }
        let (bound, sign) = if d[a] > 0.0 {
            (r.max[a], 1.0)
        } else {
            (r.min[a], -1.0)
        };
        let t = (bound - o[a]) / d[a];
        if t > 0.0 && best.as_ref().is_none_or(|h| t < h.t) {
            let (class, material) = match (a, sign > 0.0) {
                (2, false) => (Class::Floor, r.floor_material),
                (2, true) => (Class::Ceiling, r.ceiling_material),
                _ => (Class::Wall, r.wall_material),
            };
            let mut normal = Vec3::ZERO;
            normal[a] = -sign;
            best = Some(Hit {
                t,
                normal,
                class,
                material,
                uv: face_uv(o + d * t, a),
            });
        }
    }
    for s in &scene.solids {
        let lo = s.shape.to_local(o);
        let ld = s.shape.to_local_dir(d);
        if let Some((t, axis, sign)) = slab(lo, ld, s.shape.half) {
            if best.as_ref().is_none_or(|h| t < h.t) {
                let mut n = Vec3::ZERO;
                n[axis] = sign;
                best = Some(Hit {
                    t,
                    normal: s.shape.to_world_dir(n),
                    class: s.class,
                    material: s.material,
                    uv: face_uv(lo + ld * t, axis),
                });
            }
        }
    }
    let limit = best.as_ref().map_or(f32::INFINITY, |h| h.t);
    let mut crossed = 0u8;
    for p in &scene.portals {
        if let Some((t, _, _)) = slab(p.shape.to_local(o), p.shape.to_local_dir(d), p.shape.half) {
            if t < limit {
                crossed |= p.class.bit();
            }
        }
    }
    (best, crossed)
}

/// Integer hash (lowbias32) for value noise.
fn hash(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^ (x >> 16)
}

fn lattice(seed: u32, i: i32, j: i32) -> f32 {
    hash(seed ^ hash((i as u32).wrapping_mul(0x9E37_79B1) ^ hash(j as u32))) as f32
        / u32::MAX as f32
}

/// Bilinear value noise in [0, 1].
fn value_noise(seed: u32, p: Vec2) -> f32 {
    let (i, j) = (p.x.floor(), p.y.floor());
    let (fx, fy) = (p.x - i, p.y - j);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (i, j) = (i as i32, j as i32);
    let a = lattice(seed, i, j) + (lattice(seed, i + 1, j) - lattice(seed, i, j)) * sx;
    let b = lattice(seed, i, j + 1) + (lattice(seed, i + 1, j + 1) - lattice(seed, i, j + 1)) * sx;
    a + (b - a) * sy
}

/// Brightness factor of a material's pattern and noise at surface coordinates `uv`.
fn texture(m: &Material, uv: Vec2) -> f32 {
    let q = uv / m.scale;
    let pattern = match m.pattern {
        Pattern::Plain => 1.0,
        Pattern::Checker => {
            if (q.x.floor() as i64 + q.y.floor() as i64) & 1 == 0 {
                1.0
            } else {
                0.8
            }
        }
        Pattern::Stripes => {
            if (q.x.floor() as i64) & 1 == 0 {
                1.0
            } else {
                0.85
            }
        }
        Pattern::Planks => 0.85 + 0.15 * lattice(m.seed, q.x.floor() as i32, 0),
        Pattern::Ripples => {
            let wobble = 0.35 * (std::f32::consts::TAU * 0.5 * q.y).sin();
            0.75 + 0.25 * (std::f32::consts::TAU * (q.x + wobble)).sin()
        }
        Pattern::Blotches => {
            let n = value_noise(m.seed.wrapping_add(7), q * 1.5);
            0.55 + 0.45 * ((n - 0.35) * 4.0).clamp(0.0, 1.0)
        }
        Pattern::HazardStripes => {
            if ((q.x + q.y).floor() as i64) & 1 == 0 {
                1.0
            } else {
                0.12
            }
        }
        Pattern::Tiles => {
            let (fx, fy) = (q.x - q.x.floor(), q.y - q.y.floor());
            if fx < 0.06 || fy < 0.06 {
                0.45
            } else {
                1.0
            }
        }
        Pattern::Dots => {
            let c = q - q.floor() - Vec2::splat(0.5);
            if c.length() < 0.28 {
                0.6
            } else {
                1.0
            }
        }
        Pattern::Marble => {
            let vein = (std::f32::consts::TAU
                * (q.x + 2.0 * value_noise(m.seed.wrapping_add(3), q * 0.7)))
            .sin();
            0.7 + 0.3 * vein
        }
        Pattern::Diagonal => {
            if ((q.x - q.y).floor() as i64) & 1 == 0 {
                1.0
            } else {
                0.75
            }
        }
    };
    let fine = value_noise(m.seed, uv * 12.0) - 0.5;
    let coarse = value_noise(m.seed.wrapping_add(1), uv * 2.0) - 0.5;
    pattern * (1.0 + m.noise * (fine + coarse))
}

fn srgb(linear: f32) -> u8 {
    (linear.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0 + 0.5) as u8
}

/// Renders `scene` from the camera at `pose` ([x, y, z, roll, pitch, yaw], world frame).
pub fn render(scene: &Scene, pose: &[f32; 6], k: &Intrinsics) -> Render {
    let to_world = camera_to_world(pose);
    let origin: Vec3 = to_world.translation.into();
    let light = scene.light.direction.normalize_or_zero();
    let rows: Vec<_> = (0..k.height)
        .into_par_iter()
        .map(|v| {
            let mut row = (
                Vec::with_capacity(k.width * 3),
                Vec::with_capacity(k.width),
                Vec::with_capacity(k.width),
                Vec::with_capacity(k.width),
                Vec::with_capacity(k.width),
            );
            for u in 0..k.width {
                // Ray direction with optical z = 1, so that the hit distance is the z-depth.
                let d =
                    to_world.transform_vector3(k.back_project(Vec2::new(u as f32, v as f32), 1.0));
                let (hit, crossed) = cast(scene, origin, d);
                match hit {
                    Some(h) => {
                        let m = &scene.materials[h.material];
                        let n = if h.normal.dot(d) > 0.0 {
                            -h.normal
                        } else {
                            h.normal
                        };
                        let shade =
                            scene.light.ambient + scene.light.diffuse * n.dot(light).max(0.0);
                        // Mild falloff with distance, as indoor lights give.
                        let falloff = 1.0 / (1.0 + 0.03 * h.t);
                        let f = texture(m, h.uv) * shade * falloff;
                        row.0.extend(m.albedo.map(|c| srgb(c * f)));
                        row.1.push(h.t);
                        row.2.push(h.class as u8);
                        row.4.push(origin + d * h.t);
                    }
                    None => {
                        row.0.extend([0, 0, 0]);
                        row.1.push(0.0);
                        row.2.push(Class::None as u8);
                        row.4.push(origin);
                    }
                }
                row.3.push(crossed);
            }
            row
        })
        .collect();
    let mut out = Render {
        width: k.width,
        height: k.height,
        rgb: Vec::with_capacity(k.width * k.height * 3),
        depth: Vec::new(),
        class: Vec::new(),
        portals: Vec::new(),
        points: Vec::new(),
    };
    for (rgb, depth, class, portals, points) in rows {
        out.rgb.extend(rgb);
        out.depth.extend(depth);
        out.class.extend(class);
        out.portals.extend(portals);
        out.points.extend(points);
    }
    out
}

//! Seeded scene generators, one per [`SceneKind`]. The same (kind, seed) always gives the
//! same scene; appearance (materials, colours, light) is drawn independently of the class,
//! so that colour alone never tells floor from wall.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scene::*;

/// The area around the robot's start that generators keep clear (x, |y| in metres).
pub const START_CLEAR_X: f32 = 1.2;

/// Bodies (radius with a margin, height band) that scattered objects never cut off: an
/// object that would close the last route from the start (x = 0) to within
/// [`PASSABLE_TO_FAR_WALL`] of the far wall for one of them is not placed. The ground band is the built-in
/// ground robots', the flight band spans every drone flight height (1.0-1.5 m) with its body.
pub const PASSABLE_BODIES: [(f32, f32, f32); 2] = [(0.3, 0.05, 0.4), (0.3, 0.85, 1.65)];
pub const PASSABLE_TO_FAR_WALL: f32 = 0.8;

/// Height of a floor hazard's top (metres): level with the floor for every depth sensor.
pub const HAZARD_TOP_M: f32 = 0.004;

struct Builder {
    rng: ChaCha8Rng,
    /// Set before anything is scattered (routes are checked against its walls).
    room: Option<Room>,
    materials: Vec<Material>,
    solids: Vec<Solid>,
    portals: Vec<Portal>,
}

/// HSV to linear RGB.
pub(crate) fn hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let c = v * s;
    let x = c * (1.0 - ((h * 6.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (h * 6.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

impl Builder {
    fn material(&mut self, patterns: &[Pattern]) -> usize {
        let r = &mut self.rng;
        let albedo = hsv(
            r.random::<f32>(),
            r.random_range(0.05..0.8),
            r.random_range(0.25..0.95),
        );
        let pattern = patterns[r.random_range(0..patterns.len())];
        let m = Material {
            albedo,
            pattern,
            scale: r.random_range(0.2..0.8),
            noise: r.random_range(0.02..0.2),
            seed: r.random(),
        };
        self.materials.push(m);
        self.materials.len() - 1
    }

    /// A floor hazard's look, one of three, each unlike any floor, rug or wall the other
    /// materials draw (a hazard is told apart by its look alone): water (blue-green,
    /// rippled), mud (dark brown, blotched), keep-out paint (yellow and black stripes).
    fn hazard_material(&mut self) -> usize {
        let r = &mut self.rng;
        let (albedo, pattern, scale, noise) = match r.random_range(0..3) {
            0 => (
                hsv(
                    r.random_range(0.5..0.62),
                    r.random_range(0.5..0.9),
                    r.random_range(0.35..0.7),
                ),
                Pattern::Ripples,
                r.random_range(0.15..0.35),
                r.random_range(0.02..0.08),
            ),
            1 => (
                hsv(
                    r.random_range(0.05..0.11),
                    r.random_range(0.45..0.75),
                    r.random_range(0.18..0.4),
                ),
                Pattern::Blotches,
                r.random_range(0.3..0.7),
                r.random_range(0.1..0.25),
            ),
            _ => (
                hsv(
                    r.random_range(0.11..0.16),
                    r.random_range(0.7..1.0),
                    r.random_range(0.75..0.95),
                ),
                Pattern::HazardStripes,
                r.random_range(0.15..0.3),
                r.random_range(0.02..0.08),
            ),
        };
        let m = Material {
            albedo,
            pattern,
            scale,
            noise,
            seed: r.random(),
        };
        self.materials.push(m);
        self.materials.len() - 1
    }

    fn solid(&mut self, class: Class, min: Vec3, max: Vec3, material: usize) {
        self.solids.push(Solid {
            class,
            shape: Obb::from_bounds(min, max),
            material,
        });
    }

    fn rotated(&mut self, class: Class, center: Vec3, half: Vec3, yaw: f32, material: usize) {
        self.solids.push(Solid {
            class,
            shape: Obb::new(center, half, yaw),
            material,
        });
    }

    /// Scatter `n` objects of a class with footprint half sizes in `half_xy` and heights in
    /// `height`, inside x in `xs` and y in `ys`, away from the start area; best effort (gives
    /// up on an object after a few tries where it would overlap another).
    #[allow(clippy::too_many_arguments)]
    fn scatter(
        &mut self,
        class: Class,
        n: usize,
        half_xy: (f32, f32),
        height: (f32, f32),
        xs: (f32, f32),
        ys: (f32, f32),
        z0: f32,
    ) {
        if xs.0 >= xs.1 || ys.0 >= ys.1 {
            return;
        }
        let patterns = [Pattern::Plain, Pattern::Stripes, Pattern::Checker];
        for _ in 0..n {
            let open = self.open_routes();
            for _try in 0..8 {
                let r = &mut self.rng;
                let half = Vec3::new(
                    r.random_range(half_xy.0..half_xy.1),
                    r.random_range(half_xy.0..half_xy.1),
                    0.0,
                );
                let h = r.random_range(height.0..height.1);
                let half = Vec3::new(half.x, half.y, h * 0.5);
                let center = Vec3::new(
                    r.random_range(xs.0..xs.1),
                    r.random_range(ys.0..ys.1),
                    z0 + h * 0.5,
                );
                let yaw = r.random_range(-0.6..0.6f32);
                let reach = half.x.hypot(half.y);
                let clear_of_start = center.x - reach > START_CLEAR_X;
                let overlaps = self.solids.iter().any(|s| {
                    (s.shape.center.truncate() - center.truncate()).length()
                        < reach + s.shape.half.x.hypot(s.shape.half.y)
                        && class != Class::Rug
                        && s.class != Class::Rug
                });
                if clear_of_start && !overlaps {
                    let m = if class == Class::Hazard {
                        self.hazard_material()
                    } else {
                        self.material(&patterns)
                    };
                    self.rotated(class, center, half, yaw, m);
                    if class == Class::Rug || self.open_routes() == open {
                        break;
                    }
                    // It closed the way for some body: take it back (its material stays
                    // drawn, so that the random stream does not depend on the geometry test).
                    self.solids.pop();
                }
            }
        }
    }

    /// Which [`PASSABLE_BODIES`] get from the start to the far wall. A scattered object may
    /// not close a route; the fixed structure (a narrow gap) may have closed one already.
    fn open_routes(&self) -> [bool; PASSABLE_BODIES.len()] {
        let room = self
            .room
            .expect("the room is built before anything is scattered in it");
        let scene = Scene {
            kind: SceneKind::Room,
            seed: 0,
            room,
            solids: self.solids.clone(),
            portals: vec![],
            materials: vec![],
            light: Light {
                direction: Vec3::Z,
                ambient: 0.0,
                diffuse: 0.0,
            },
        };
        let to_x = room.max.x - PASSABLE_TO_FAR_WALL;
        PASSABLE_BODIES
            .map(|(radius, z0, z1)| scene.passable(glam::Vec2::ZERO, to_x, radius, z0, z1, 0.05))
    }

    fn rugs(&mut self, n: usize, xs: (f32, f32), ys: (f32, f32)) {
        if xs.0 >= xs.1 || ys.0 >= ys.1 {
            return;
        }
        for _ in 0..n {
            let r = &mut self.rng;
            let half = Vec3::new(r.random_range(0.4..1.2), r.random_range(0.3..0.9), 0.005);
            let center = Vec3::new(
                r.random_range(xs.0..xs.1),
                r.random_range(ys.0..ys.1),
                0.005,
            );
            let yaw = r.random_range(-0.5..0.5f32);
            let m = self.material(&[Pattern::Plain, Pattern::Stripes, Pattern::Checker]);
            self.rotated(Class::Rug, center, half, yaw, m);
        }
    }

    /// A barrier across the room at x = `x` (thickness 0.1 m, up to the ceiling) with an
    /// elevated gate opening and a low passage on the other side.
    fn gate_barrier(&mut self, x: f32, width: f32, ceiling: f32) {
        let r = &mut self.rng;
        let half_w = width * 0.5;
        let window_w = r.random_range(0.8..1.3f32);
        // Openings from 0.6-0.8 m to 1.75-2.0 m: every flight height 1.0-1.5 m fits with a
        // 0.15 m half-height body band.
        let (zb, zt) = (
            r.random_range(0.6..0.8f32),
            r.random_range(1.75..2.0f32).min(ceiling - 0.2),
        );
        let passage_w = r.random_range(0.7..1.0f32);
        let passage_h = r.random_range(0.5..0.7f32);
        let window_left = r.random_bool(0.5);
        let side = if window_left { 1.0 } else { -1.0 };
        // Window on one side of the centre line, passage on the other, a panel between.
        // At least 0.3 m of panel between them, at least 0.1 m of panel at the walls.
        let near_w = window_w * 0.5 + 0.15;
        let near_p = passage_w * 0.5 + 0.15;
        let yw = side * r.random_range(near_w..=(half_w - window_w * 0.5 - 0.1).max(near_w));
        let yp = -side * r.random_range(near_p..=(half_w - passage_w * 0.5 - 0.1).max(near_p));
        let window = (yw - window_w * 0.5, yw + window_w * 0.5);
        let passage = (yp - passage_w * 0.5, yp + passage_w * 0.5);
        let m = self.material(&[Pattern::Plain, Pattern::Stripes]);
        let mut cuts = [-half_w, window.0, window.1, passage.0, passage.1, half_w];
        cuts.iter_mut().for_each(|c| *c = c.clamp(-half_w, half_w));
        cuts.sort_by(f32::total_cmp);
        for pair in cuts.windows(2) {
            let (y0, y1) = (pair[0], pair[1]);
            if y1 - y0 < 1e-3 {
                continue;
            }
            let mid = 0.5 * (y0 + y1);
            let opening = if mid > window.0 && mid < window.1 {
                Some((zb, zt))
            } else if mid > passage.0 && mid < passage.1 {
                Some((0.0, passage_h))
            } else {
                None
            };
            let (lo, hi) = (
                Vec3::new(x - 0.05, y0, 0.0),
                Vec3::new(x + 0.05, y1, ceiling),
            );
            match opening {
                None => self.solid(Class::Gate, lo, hi, m),
                Some((a, b)) => {
                    if a > 0.0 {
                        self.solid(Class::Gate, lo, Vec3::new(hi.x, hi.y, a), m);
                    }
                    self.solid(Class::Gate, Vec3::new(lo.x, lo.y, b), hi, m);
                }
            }
        }
        let portal = |class, y: (f32, f32), z: (f32, f32)| Portal {
            class,
            shape: Obb::from_bounds(Vec3::new(x - 0.06, y.0, z.0), Vec3::new(x + 0.06, y.1, z.1)),
        };
        self.portals
            .push(portal(PortalClass::GateOpening, window, (zb, zt)));
        self.portals
            .push(portal(PortalClass::Passage, passage, (0.0, passage_h)));
    }
}

/// A scene of the given kind; same (kind, seed), same scene.
pub fn generate(kind: SceneKind, seed: u64) -> Scene {
    let mut b = Builder {
        rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_5CE9E),
        room: None,
        materials: Vec::new(),
        solids: Vec::new(),
        portals: Vec::new(),
    };
    let ceiling = b.rng.random_range(2.4..3.2f32);
    let (length, width) = match kind {
        SceneKind::Room => (
            b.rng.random_range(6.0..10.0f32),
            b.rng.random_range(4.0..7.0f32),
        ),
        SceneKind::Corridor => (
            b.rng.random_range(8.0..14.0f32),
            b.rng.random_range(1.6..2.6f32),
        ),
        SceneKind::Gate | SceneKind::GateObstacle => (
            b.rng.random_range(6.0..9.0f32),
            b.rng.random_range(3.0..5.0f32),
        ),
        SceneKind::TwoGates => (
            b.rng.random_range(9.0..12.0f32),
            b.rng.random_range(3.0..5.0f32),
        ),
        SceneKind::NarrowGap | SceneKind::Overhang | SceneKind::HazardFloor => (
            b.rng.random_range(6.0..9.0f32),
            b.rng.random_range(3.0..5.5f32),
        ),
    };
    let floor_material = b.material(&[
        Pattern::Plain,
        Pattern::Checker,
        Pattern::Planks,
        Pattern::Stripes,
    ]);
    let wall_material = b.material(&[Pattern::Plain, Pattern::Stripes, Pattern::Plain]);
    let ceiling_material = b.material(&[Pattern::Plain]);
    let hw = width * 0.5;
    let room = Room {
        min: Vec3::new(-1.0, -hw, 0.0),
        max: Vec3::new(length, hw, ceiling),
        floor_material,
        wall_material,
        ceiling_material,
    };
    b.room = Some(room);
    let far = length - 0.4;
    match kind {
        SceneKind::Room => {
            let (nf, nb, nr) = (
                b.rng.random_range(2..5),
                b.rng.random_range(2..6),
                b.rng.random_range(0..3),
            );
            b.rugs(nr, (1.5, far - 0.5), (-hw + 0.6, hw - 0.6));
            b.scatter(
                Class::Furniture,
                nf,
                (0.2, 0.6),
                (1.0, 2.0),
                (2.0, far),
                (-hw + 0.4, hw - 0.4),
                0.0,
            );
            b.scatter(
                Class::Box,
                nb,
                (0.1, 0.3),
                (0.15, 0.6),
                (1.5, far),
                (-hw + 0.3, hw - 0.3),
                0.0,
            );
        }
        SceneKind::Corridor => {
            let (nb, nr) = (b.rng.random_range(2..6), b.rng.random_range(0..2));
            b.rugs(nr, (1.5, far - 0.5), (-0.2, 0.2));
            let side = hw - 0.35;
            for _ in 0..nb {
                let y = if b.rng.random_bool(0.5) {
                    (side - 0.1, side)
                } else {
                    (-side, -side + 0.1)
                };
                b.scatter(Class::Box, 1, (0.1, 0.25), (0.2, 0.8), (1.5, far), y, 0.0);
            }
            if b.rng.random_bool(0.5) {
                b.scatter(
                    Class::Furniture,
                    1,
                    (0.2, 0.3),
                    (1.2, 2.0),
                    (3.0, far),
                    (hw - 0.35, hw - 0.3),
                    0.0,
                );
            }
        }
        SceneKind::Gate | SceneKind::GateObstacle | SceneKind::TwoGates => {
            let x1 = b.rng.random_range(2.5..3.8f32);
            b.gate_barrier(x1, width, ceiling);
            if kind == SceneKind::TwoGates {
                let x2 = x1 + b.rng.random_range(2.2..3.2f32);
                b.gate_barrier(x2, width, ceiling);
            }
            if kind == SceneKind::GateObstacle {
                b.scatter(
                    Class::Box,
                    1,
                    (0.15, 0.3),
                    (0.3, 0.7),
                    (1.6, x1 - 0.6),
                    (-hw + 0.5, hw - 0.5),
                    0.0,
                );
            }
            let nr = b.rng.random_range(0..2);
            b.rugs(nr, (1.5, x1 - 0.7), (-hw + 0.6, hw - 0.6));
            let n = b.rng.random_range(0..3);
            b.scatter(
                Class::Box,
                n,
                (0.1, 0.25),
                (0.2, 0.5),
                (x1 + 0.6, far),
                (-hw + 0.3, hw - 0.3),
                0.0,
            );
        }
        SceneKind::NarrowGap => {
            let x = b.rng.random_range(2.5..4.0f32);
            let gap = b.rng.random_range(0.6..1.0f32);
            let yc = b.rng.random_range(-0.5..0.5f32);
            let depth = b.rng.random_range(0.3..0.8f32);
            let h = b.rng.random_range(1.8..ceiling);
            let m = b.material(&[Pattern::Plain, Pattern::Stripes]);
            b.solid(
                Class::Furniture,
                Vec3::new(x, yc + gap * 0.5, 0.0),
                Vec3::new(x + depth, hw, h),
                m,
            );
            b.solid(
                Class::Furniture,
                Vec3::new(x, -hw, 0.0),
                Vec3::new(x + depth, yc - gap * 0.5, h),
                m,
            );
            let n = b.rng.random_range(0..3);
            b.scatter(
                Class::Box,
                n,
                (0.1, 0.25),
                (0.2, 0.5),
                (x + depth + 0.6, far),
                (-hw + 0.3, hw - 0.3),
                0.0,
            );
            let nr = b.rng.random_range(0..2);
            b.rugs(nr, (1.5, x - 0.6), (-hw + 0.6, hw - 0.6));
        }
        SceneKind::Overhang => {
            let x = b.rng.random_range(2.0..3.5f32);
            let bottom = b.rng.random_range(0.45..1.2f32);
            let thickness = b.rng.random_range(0.1..0.4f32);
            let (d, w) = (
                b.rng.random_range(0.6..1.5f32),
                b.rng.random_range(1.2..width.min(3.0)),
            );
            let yc = b.rng.random_range(-(hw - w * 0.5)..=(hw - w * 0.5));
            let m = b.material(&[Pattern::Plain, Pattern::Planks]);
            b.solid(
                Class::Overhang,
                Vec3::new(x, yc - w * 0.5, bottom),
                Vec3::new(x + d, yc + w * 0.5, bottom + thickness),
                m,
            );
            let n = b.rng.random_range(0..3);
            b.scatter(
                Class::Box,
                n,
                (0.1, 0.25),
                (0.2, 0.5),
                (x + d + 0.5, far),
                (-hw + 0.3, hw - 0.3),
                0.0,
            );
            let nr = b.rng.random_range(0..2);
            b.rugs(nr, (1.5, far - 0.5), (-hw + 0.6, hw - 0.6));
        }
        SceneKind::HazardFloor => {
            // A hazard across the way from x0 to x0 + d: from one wall to a floor gap at the
            // other (a ground body of 0.5 m passes with margin), or, in some scenes, an island
            // with a gap at each side. Level with the floor (4 mm), so depth does not see it.
            let x0 = b.rng.random_range(2.0..3.2f32);
            let d = b.rng.random_range(0.8..1.8f32);
            let gap = b.rng.random_range(1.0..1.4f32);
            let (y0, y1) = if b.rng.random_bool(0.4) {
                let other = b.rng.random_range(1.0..1.4f32);
                (-hw + gap, hw - other)
            } else if b.rng.random_bool(0.5) {
                (-hw, hw - gap)
            } else {
                (-hw + gap, hw)
            };
            let m = b.hazard_material();
            b.solid(
                Class::Hazard,
                Vec3::new(x0, y0, 0.0),
                Vec3::new(x0 + d, y1, HAZARD_TOP_M),
                m,
            );
            // Some scenes: a smaller patch beyond, where it leaves a floor route open.
            let n = b.rng.random_range(0..2);
            b.scatter(
                Class::Hazard,
                n,
                (0.3, 0.6),
                (HAZARD_TOP_M, HAZARD_TOP_M + 1e-4),
                (x0 + d + 0.9, far - 0.9),
                (-hw + 0.6, hw - 0.6),
                0.0,
            );
            let n = b.rng.random_range(0..3);
            b.scatter(
                Class::Box,
                n,
                (0.1, 0.25),
                (0.2, 0.5),
                (x0 + d + 0.5, far),
                (-hw + 0.3, hw - 0.3),
                0.0,
            );
        }
    }
    let r = &mut b.rng;
    let azimuth = r.random_range(0.0..std::f32::consts::TAU);
    let elevation = r.random_range(0.5..1.3f32);
    let light = Light::from_angles(
        azimuth,
        elevation,
        r.random_range(0.3..0.6),
        r.random_range(0.4..0.8),
    );
    Scene {
        kind,
        seed,
        room,
        solids: b.solids,
        portals: b.portals,
        materials: b.materials,
        light,
    }
}

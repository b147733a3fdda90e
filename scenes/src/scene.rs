//! What a scene is: a room, solid oriented boxes, portals (openings that the teacher treats
//! by embodiment), materials and a light. Serialisable, so that any scene can be replayed.
//!
//! World frame: x forward from where the robot starts, y left, z up, floor at z = 0.

use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Bodies whose height band starts below this (metres) stand on the floor: floor hazards
/// ([`Class::Hazard`]) keep them out; a drone's band starts far above it.
pub const FLOOR_CONTACT_Z: f32 = 0.1;

/// Whether a body spanning heights `band` stands on the floor ([`FLOOR_CONTACT_Z`]).
pub fn on_floor(band: (f32, f32)) -> bool {
    band.0 < FLOOR_CONTACT_Z
}

/// Semantic classes, as the renderer labels pixels and the teacher tables name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Class {
    /// No surface (the ray left the room; does not happen in closed rooms).
    None = 0,
    Floor = 1,
    Rug = 2,
    Wall = 3,
    Ceiling = 4,
    /// Low clutter a drone can fly over.
    Box = 5,
    /// Tall furniture (shelves, cabinets).
    Furniture = 6,
    /// A gate's frame and panels.
    Gate = 7,
    /// A slab some height above the floor (tables, beams, ducts).
    Overhang = 8,
    /// Flat ground a robot on the floor must not enter and a drone may fly over (water, mud,
    /// a painted keep-out zone): level with the floor in depth, told apart only by its look.
    Hazard = 9,
}

impl Class {
    pub const ALL: [Class; 10] = [
        Class::None,
        Class::Floor,
        Class::Rug,
        Class::Wall,
        Class::Ceiling,
        Class::Box,
        Class::Furniture,
        Class::Gate,
        Class::Overhang,
        Class::Hazard,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Class::None => "none",
            Class::Floor => "floor",
            Class::Rug => "rug",
            Class::Wall => "wall",
            Class::Ceiling => "ceiling",
            Class::Box => "box",
            Class::Furniture => "furniture",
            Class::Gate => "gate",
            Class::Overhang => "overhang",
            Class::Hazard => "hazard",
        }
    }

    pub fn from_id(id: u8) -> Class {
        Class::ALL.get(id as usize).copied().unwrap_or(Class::None)
    }
}

/// Openings that change what lies behind them, per embodiment: a gate's elevated window (a
/// drone flies through, a quadruped cannot climb into it) and a low passage (a quadruped
/// walks through, a drone at flight height cannot).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PortalClass {
    GateOpening,
    Passage,
}

impl PortalClass {
    pub const ALL: [PortalClass; 2] = [PortalClass::GateOpening, PortalClass::Passage];

    pub fn bit(self) -> u8 {
        match self {
            PortalClass::GateOpening => 1,
            PortalClass::Passage => 2,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            PortalClass::GateOpening => "gate_opening",
            PortalClass::Passage => "passage",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pattern {
    Plain,
    Checker,
    Stripes,
    Planks,
    /// Water: wavy bright bands.
    Ripples,
    /// Mud: dark and light blotches.
    Blotches,
    /// Painted keep-out zones: high-contrast diagonal stripes.
    HazardStripes,
    /// Square tiles with dark grout lines (the unseen look only, `appearance`).
    Tiles,
    /// Dots on a plain ground (the unseen look only).
    Dots,
    /// Wavy veins (the unseen look only).
    Marble,
    /// Low-contrast diagonal boards (the unseen look only).
    Diagonal,
}

/// Surface appearance: albedo (linear RGB in [0, 1]) modulated by a pattern of period
/// `scale` metres and value noise of relative amplitude `noise`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub albedo: [f32; 3],
    pub pattern: Pattern,
    pub scale: f32,
    pub noise: f32,
    /// Keys the material's noise so that two materials never share a texture.
    pub seed: u32,
}

/// An oriented box: centre, half extents, rotation about z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Obb {
    pub center: Vec3,
    pub half: Vec3,
    pub yaw: f32,
}

impl Obb {
    pub fn new(center: Vec3, half: Vec3, yaw: f32) -> Self {
        Obb { center, half, yaw }
    }

    /// From world-frame bounds (no rotation).
    pub fn from_bounds(min: Vec3, max: Vec3) -> Self {
        Obb {
            center: (min + max) * 0.5,
            half: (max - min) * 0.5,
            yaw: 0.0,
        }
    }

    /// A point in the box's frame.
    pub fn to_local(&self, p: Vec3) -> Vec3 {
        let (s, c) = self.yaw.sin_cos();
        let d = p - self.center;
        Vec3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z)
    }

    pub fn to_local_dir(&self, d: Vec3) -> Vec3 {
        let (s, c) = self.yaw.sin_cos();
        Vec3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z)
    }

    pub fn to_world_dir(&self, d: Vec3) -> Vec3 {
        let (s, c) = self.yaw.sin_cos();
        Vec3::new(c * d.x - s * d.y, s * d.x + c * d.y, d.z)
    }

    pub fn z_range(&self) -> (f32, f32) {
        (self.center.z - self.half.z, self.center.z + self.half.z)
    }

    /// Whether the footprint, grown by `margin`, covers the floor point `xy`.
    pub fn footprint_covers(&self, xy: Vec2, margin: f32) -> bool {
        let l = self.to_local(Vec3::new(xy.x, xy.y, self.center.z));
        l.x.abs() <= self.half.x + margin && l.y.abs() <= self.half.y + margin
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Solid {
    pub class: Class,
    pub shape: Obb,
    pub material: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Portal {
    pub class: PortalClass,
    pub shape: Obb,
}

/// The room: an axis-aligned interior from `min` (z = 0, the floor) to `max` (the ceiling).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Room {
    pub min: Vec3,
    pub max: Vec3,
    pub floor_material: usize,
    pub wall_material: usize,
    pub ceiling_material: usize,
}

/// Directional light (toward the light) plus ambient.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Light {
    pub direction: Vec3,
    pub ambient: f32,
    pub diffuse: f32,
}

impl Light {
    /// A light from the direction's azimuth and elevation (radians, world frame).
    pub fn from_angles(azimuth: f32, elevation: f32, ambient: f32, diffuse: f32) -> Light {
        Light {
            direction: Vec3::new(
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            ),
            ambient,
            diffuse,
        }
    }
}

/// Scene layouts, each with its own generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    /// A room with furniture, boxes and rugs.
    Room,
    /// A long corridor with clutter along its sides.
    Corridor,
    /// A barrier across the room with an elevated gate opening and a low side passage.
    Gate,
    /// Two gate barriers in sequence.
    TwoGates,
    /// A gate with an extra obstacle in front of it.
    GateObstacle,
    /// Two obstacles with a narrow gap between them.
    NarrowGap,
    /// A low slab a ground robot passes under and a drone must avoid.
    Overhang,
    /// Floor hazards (water, mud, keep-out paint: flat, seen only by their look) across the
    /// way, with a detour on the floor beside them; a drone flies over.
    HazardFloor,
}

impl SceneKind {
    pub const ALL: [SceneKind; 8] = [
        SceneKind::Room,
        SceneKind::Corridor,
        SceneKind::Gate,
        SceneKind::TwoGates,
        SceneKind::GateObstacle,
        SceneKind::NarrowGap,
        SceneKind::Overhang,
        SceneKind::HazardFloor,
    ];

    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Room => "room",
            SceneKind::Corridor => "corridor",
            SceneKind::Gate => "gate",
            SceneKind::TwoGates => "two_gates",
            SceneKind::GateObstacle => "gate_obstacle",
            SceneKind::NarrowGap => "narrow_gap",
            SceneKind::Overhang => "overhang",
            SceneKind::HazardFloor => "hazard_floor",
        }
    }

    pub fn parse(name: &str) -> Option<SceneKind> {
        SceneKind::ALL.into_iter().find(|k| k.name() == name)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub kind: SceneKind,
    pub seed: u64,
    pub room: Room,
    pub solids: Vec<Solid>,
    pub portals: Vec<Portal>,
    pub materials: Vec<Material>,
    pub light: Light,
}

impl Scene {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("scenes serialise")
    }

    pub fn from_json(text: &str) -> Result<Scene, crate::Error> {
        let scene: Scene = serde_json::from_str(text)
            .map_err(|e| crate::Error::Invalid(format!("scene JSON: {e}")))?;
        let n = scene.materials.len();
        let r = &scene.room;
        if [r.floor_material, r.wall_material, r.ceiling_material]
            .iter()
            .chain(scene.solids.iter().map(|s| &s.material))
            .any(|&m| m >= n)
        {
            return Err(crate::Error::Invalid(format!(
                "scene JSON: a material index is out of range ({n} materials)"
            )));
        }
        Ok(scene)
    }

    /// Whether a body of `radius` spanning heights [z0, z1] can move over the floor from
    /// `from` to some point with x >= `to_x`: a 4-connected flood fill over `cell`-sized
    /// squares where [`Scene::body_stands`].
    pub fn passable(
        &self,
        from: Vec2,
        to_x: f32,
        radius: f32,
        z0: f32,
        z1: f32,
        cell: f32,
    ) -> bool {
        let r = &self.room;
        let nx = ((r.max.x - r.min.x) / cell).floor().max(1.0) as usize;
        let ny = ((r.max.y - r.min.y) / cell).floor().max(1.0) as usize;
        let centre = |i: usize, j: usize| {
            Vec2::new(
                r.min.x + (i as f32 + 0.5) * cell,
                r.min.y + (j as f32 + 0.5) * cell,
            )
        };
        let start = (
            (((from.x - r.min.x) / cell).max(0.0) as usize).min(nx - 1),
            (((from.y - r.min.y) / cell).max(0.0) as usize).min(ny - 1),
        );
        let mut seen = vec![false; nx * ny];
        let mut stack = vec![start];
        seen[start.1 * nx + start.0] = true;
        while let Some((i, j)) = stack.pop() {
            if centre(i, j).x >= to_x {
                return true;
            }
            let neighbours = [
                (i.wrapping_sub(1), j),
                (i + 1, j),
                (i, j.wrapping_sub(1)),
                (i, j + 1),
            ];
            for (a, b) in neighbours {
                if a < nx && b < ny && !seen[b * nx + a] {
                    seen[b * nx + a] = true;
                    if self.body_stands(centre(a, b), radius, z0, z1) {
                        stack.push((a, b));
                    }
                }
            }
        }
        false
    }

    /// Whether a body may be over `xy`: it fits ([`Scene::body_fits`]) and, when it stands
    /// on the floor (its band starts below [`FLOOR_CONTACT_Z`]), its footprint keeps out of
    /// every floor hazard.
    pub fn body_stands(&self, xy: Vec2, radius: f32, z0: f32, z1: f32) -> bool {
        self.body_fits(xy, radius, z0, z1) && !(on_floor((z0, z1)) && self.on_hazard(xy, radius))
    }

    /// Whether a disc of `radius` around the floor point `xy` touches a floor hazard
    /// (its footprint grown by the radius, as [`Obb::footprint_covers`]).
    pub fn on_hazard(&self, xy: Vec2, radius: f32) -> bool {
        self.solids
            .iter()
            .any(|s| s.class == Class::Hazard && s.shape.footprint_covers(xy, radius))
    }

    /// Whether a vertical cylinder of `radius` over the floor point `xy`, spanning heights
    /// [z0, z1], is free of the walls and of every solid.
    pub fn body_fits(&self, xy: Vec2, radius: f32, z0: f32, z1: f32) -> bool {
        let r = &self.room;
        if xy.x - radius < r.min.x
            || xy.x + radius > r.max.x
            || xy.y - radius < r.min.y
            || xy.y + radius > r.max.y
            || z1 > r.max.z
        {
            return false;
        }
        !self.solids.iter().any(|s| {
            let (lo, hi) = s.shape.z_range();
            lo < z1 && hi > z0 && s.shape.footprint_covers(xy, radius)
        })
    }
}

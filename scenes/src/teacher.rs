//! The teacher: a stand-in for the VLM teacher (AnyTraverse). Category-level tables per
//! embodiment (data: `scenes/teacher_tables.json`) applied to the semantic render, combined
//! with the embodiment's geometry (is the seen point within reach of the body band, does the
//! body fit over it?) and the portals each ray crossed, area-resampled to the map.
//! External teacher maps (a PNG per frame) load into the same form.

use std::collections::BTreeMap;
use std::path::Path;

use glam::Vec2;
use serde::Deserialize;

use crate::embodiment::Embodiment;
use crate::render::Render;
use crate::scene::{Class, PortalClass, Scene};
use crate::Error;

/// The built-in tables.
pub const BUILTIN_TABLES: &str = include_str!("../teacher_tables.json");

/// How a portal changes the value of the pixels seen through it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PortalMode {
    /// Multiply what is seen behind the opening (a walkable opening: look through it).
    Through,
    /// Replace it (the opening itself is free space, or an obstacle).
    Fill,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct PortalRule {
    pub mode: PortalMode,
    pub value: f32,
}

/// One embodiment's table: a value in [0, 1] per class and a rule per portal.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TeacherTable {
    pub classes: BTreeMap<String, f32>,
    pub portals: BTreeMap<String, PortalRule>,
}

impl TeacherTable {
    pub fn class_value(&self, c: Class) -> f32 {
        self.classes[c.name()]
    }

    pub fn portal_rule(&self, p: PortalClass) -> PortalRule {
        self.portals[p.name()]
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TeacherTables {
    tables: BTreeMap<String, TeacherTable>,
}

impl TeacherTables {
    pub fn builtin() -> Self {
        Self::from_json(BUILTIN_TABLES).expect("the built-in tables are valid")
    }

    /// Parses and checks a tables file: every class and portal named, values in [0, 1].
    pub fn from_json(text: &str) -> Result<Self, Error> {
        let raw: BTreeMap<String, serde_json::Value> = serde_json::from_str(text)
            .map_err(|e| Error::Invalid(format!("teacher tables: {e}")))?;
        let mut tables = BTreeMap::new();
        for (name, v) in raw {
            if name.starts_with('_') {
                continue;
            }
            let t: TeacherTable = serde_json::from_value(v)
                .map_err(|e| Error::Invalid(format!("teacher table `{name}`: {e}")))?;
            for c in Class::ALL {
                check(&name, "class", c.name(), t.classes.get(c.name()))?;
            }
            for p in PortalClass::ALL {
                check(
                    &name,
                    "portal",
                    p.name(),
                    t.portals.get(p.name()).map(|r| &r.value),
                )?;
            }
            tables.insert(name, t);
        }
        Ok(TeacherTables { tables })
    }

    pub fn get(&self, embodiment: &str) -> Result<&TeacherTable, Error> {
        self.tables.get(embodiment).ok_or_else(|| {
            Error::Invalid(format!(
                "no teacher table for embodiment `{embodiment}` (tables: {})",
                self.tables.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })
    }
}

fn check(table: &str, kind: &str, name: &str, v: Option<&f32>) -> Result<(), Error> {
    match v {
        Some(v) if (0.0..=1.0).contains(v) => Ok(()),
        Some(v) => Err(Error::Invalid(format!(
            "teacher table `{table}`: {kind} `{name}` is {v}, must be in [0, 1]"
        ))),
        None => Err(Error::Invalid(format!(
            "teacher table `{table}`: {kind} `{name}` is missing"
        ))),
    }
}

/// Per-pixel teacher traversability of a render for an embodiment whose camera is at
/// height `camera_z`.
pub fn teacher_pixels(
    r: &Render,
    scene: &Scene,
    e: &Embodiment,
    camera_z: f32,
    table: &TeacherTable,
) -> Vec<f32> {
    let (z0, z1) = e.body_band(camera_z);
    (0..r.width * r.height)
        .map(|i| {
            let mut v = table.class_value(Class::from_id(r.class[i]));
            let p = r.points[i];
            if v > 0.0 && (p.z > z1 || !scene.body_fits(Vec2::new(p.x, p.y), e.radius, z0, z1)) {
                v = 0.0;
            }
            for p in PortalClass::ALL {
                if r.portals[i] & p.bit() != 0 {
                    let rule = table.portal_rule(p);
                    v = match rule.mode {
                        PortalMode::Through => v * rule.value,
                        PortalMode::Fill => rule.value,
                    };
                }
            }
            v
        })
        .collect()
}

/// Area-average resampling of a `width` x `height` image to `size` x `size` (each output
/// cell is the mean of the input area it covers, fractional pixels weighted).
pub fn area_resample(values: &[f32], width: usize, height: usize, size: usize) -> Vec<f32> {
    let weights = |n: usize| -> Vec<Vec<(usize, f32)>> {
        let s = n as f32 / size as f32;
        (0..size)
            .map(|i| {
                let (a, b) = (i as f32 * s, (i + 1) as f32 * s);
                (a.floor() as usize..(b.ceil() as usize).min(n))
                    .map(|p| (p, ((p + 1) as f32).min(b) - (p as f32).max(a)))
                    .filter(|(_, w)| *w > 0.0)
                    .collect()
            })
            .collect()
    };
    let (wx, wy) = (weights(width), weights(height));
    let mut out = vec![0.0; size * size];
    for (j, ry) in wy.iter().enumerate() {
        for (i, rx) in wx.iter().enumerate() {
            let (mut sum, mut total) = (0.0f32, 0.0f32);
            for &(y, a) in ry {
                for &(x, b) in rx {
                    sum += values[y * width + x] * a * b;
                    total += a * b;
                }
            }
            out[j * size + i] = sum / total;
        }
    }
    out
}

/// The teacher map on the `size` x `size` grid.
pub fn teacher_map(
    r: &Render,
    scene: &Scene,
    e: &Embodiment,
    camera_z: f32,
    table: &TeacherTable,
    size: usize,
) -> Vec<f32> {
    area_resample(
        &teacher_pixels(r, scene, e, camera_z, table),
        r.width,
        r.height,
        size,
    )
}

/// An external teacher map: a grayscale (or RGB, luminance taken) PNG, 0 = not traversable,
/// 255 = traversable, any size, area-resampled to `size` x `size`.
pub fn load_teacher_png(path: &Path, size: usize) -> Result<Vec<f32>, Error> {
    let img = image::open(path)
        .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?
        .to_luma32f();
    let (w, h) = img.dimensions();
    if w == 0 || h == 0 {
        return Err(Error::Invalid(format!("{}: empty image", path.display())));
    }
    Ok(area_resample(img.as_raw(), w as usize, h as usize, size))
}

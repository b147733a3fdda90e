//! A body's clearance in a scene: the collision rule the judge, the oracle and scenario
//! generation share, and the floor hazards that keep a body on the floor out.

pub use embodied_diffusion_scenes::scene::on_floor;
use embodied_diffusion_scenes::scene::{Class, Obb};
use embodied_diffusion_scenes::Scene;
use glam::{Vec2, Vec3};

/// Signed distance from a floor point to a box's footprint (negative inside).
pub fn footprint_distance(o: &Obb, xy: Vec2) -> f32 {
    let l = o.to_local(Vec3::new(xy.x, xy.y, o.center.z));
    let q = Vec2::new(l.x.abs() - o.half.x, l.y.abs() - o.half.y);
    q.max(Vec2::ZERO).length() + q.x.max(q.y).min(0.0)
}

/// Clearance of a body centred over `xy` spanning heights `band`: the horizontal distance
/// to the nearest wall or solid that reaches into the band (rugs and anything above or
/// below the body do not count), negative inside one. A collision is a clearance below the
/// body radius; the same rule decides where bodies fit when scenes are generated
/// (`Scene::body_fits`).
pub fn clearance(scene: &Scene, xy: Vec2, band: (f32, f32)) -> f32 {
    let r = &scene.room;
    let mut d = (xy.x - r.min.x)
        .min(r.max.x - xy.x)
        .min(xy.y - r.min.y)
        .min(r.max.y - xy.y);
    for s in &scene.solids {
        let (lo, hi) = s.shape.z_range();
        if !matches!(s.class, Class::Rug | Class::Hazard) && lo < band.1 && hi > band.0 {
            d = d.min(footprint_distance(&s.shape, xy));
        }
    }
    d
}

/// Horizontal distance from `xy` to the nearest floor hazard's footprint (negative inside);
/// infinite without hazards.
pub fn hazard_distance(scene: &Scene, xy: Vec2) -> f32 {
    scene
        .solids
        .iter()
        .filter(|s| s.class == Class::Hazard)
        .map(|s| footprint_distance(&s.shape, xy))
        .fold(f32::INFINITY, f32::min)
}

/// The distance a body over `xy` keeps from what it must not touch: [`clearance`], and for a
/// body on the floor the floor hazards too. The oracle plans on it and scenarios check
/// their routes with it; the judge tells a hazard entry from a collision.
pub fn keep_out_clearance(scene: &Scene, xy: Vec2, band: (f32, f32)) -> f32 {
    let c = clearance(scene, xy, band);
    if on_floor(band) {
        c.min(hazard_distance(scene, xy))
    } else {
        c
    }
}

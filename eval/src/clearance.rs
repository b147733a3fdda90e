//! A body's clearance in a scene: the collision rule the judge, the oracle and scenario
//! generation share.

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
        if s.class != Class::Rug && lo < band.1 && hi > band.0 {
            d = d.min(footprint_distance(&s.shape, xy));
        }
    }
    d
}

//! Ordered waypoints from a trajectory heatmap: softmax-weighted centroids binned along the
//! start -> goal axis. This is the one definition of "the path a heatmap draws"; the
//! trainer's path loss L_g uses the same formula (differentiable in the heat).
//!
//! For a heatmap h (values in [0, 1], the engine's output), cell weights are
//! w_i = exp((h_i - max h) / temperature). Each cell centre c_i is placed along the axis at
//! s_i = (c_i - start) . (goal - start) / |goal - start|^2. The bins are slabs of width
//! 1/count centred on s = 1/count, 2/count, ..., 1: cell i falls in bin
//! floor(s_i * count - 1/2) when that lies in 0..count, and is ignored otherwise (within half
//! a bin of the start, where the robot already is, or more than half a bin past the goal).
//! Waypoint b is the w-weighted mean of the cell centres of bin b, ordered from start to
//! goal, so a trace that reaches the goal puts the last waypoint there (with bins ending at
//! the goal instead, the last centroid sat half a bin short of it by construction).

use glam::Vec2;

use crate::error::{Error, Result};

/// How a heatmap becomes ordered waypoints.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(default, deny_unknown_fields)
)]
pub struct WaypointOptions {
    /// Number of waypoints (bins along start -> goal).
    pub count: usize,
    /// Softmax temperature on heat values in [0, 1].
    pub temperature: f32,
    /// A heatmap whose maximum is below this draws nothing.
    pub min_peak: f32,
    /// A heatmap whose maximum exceeds its mean by less than this is flat.
    pub min_contrast: f32,
}

impl Default for WaypointOptions {
    fn default() -> Self {
        WaypointOptions {
            count: 8,
            temperature: 0.05,
            min_peak: 0.2,
            min_contrast: 0.1,
        }
    }
}

impl WaypointOptions {
    /// Checks the bins, temperature and thresholds.
    pub fn validate(&self) -> Result<()> {
        let bad = |detail: String| {
            Err(Error::InvalidValue {
                what: "waypoint options".into(),
                detail,
            })
        };
        if self.count == 0 {
            return bad("count is 0 (need at least 1 waypoint)".into());
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad(format!(
                "temperature {} must be finite and positive",
                self.temperature
            ));
        }
        if !(self.min_peak.is_finite() && self.min_contrast.is_finite()) {
            return bad(format!(
                "min_peak {} and min_contrast {} must be finite",
                self.min_peak, self.min_contrast
            ));
        }
        Ok(())
    }
}

/// Why a heatmap gives no path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NoPath {
    /// Nothing drawn: the maximum heat is below `min_peak`.
    Empty {
        /// The maximum heat.
        peak: f32,
    },
    /// The heat is (nearly) uniform: maximum minus mean below `min_contrast`.
    Flat {
        /// Maximum minus mean heat.
        contrast: f32,
    },
    /// The trace is broken: no heat above `min_peak` in this bin along start -> goal.
    Gap {
        /// The bin (0 nearest the start).
        bin: usize,
    },
    /// Start and goal coincide, so there is no axis to order along.
    Degenerate,
}

impl std::fmt::Display for NoPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NoPath::Empty { peak } => write!(f, "empty heatmap (peak {peak:.3})"),
            NoPath::Flat { contrast } => write!(f, "flat heatmap (max - mean {contrast:.3})"),
            NoPath::Gap { bin } => write!(f, "broken trace (nothing drawn in segment {bin})"),
            NoPath::Degenerate => write!(f, "start and goal coincide"),
        }
    }
}

/// The waypoints a heatmap draws, or why it draws none.
#[derive(Debug, Clone, PartialEq)]
pub enum Waypoints {
    /// Waypoints on the map, from the start toward the goal.
    Path(Vec<Vec2>),
    /// No path, and why.
    NoPath(NoPath),
}

impl Waypoints {
    /// The waypoints, if the heatmap draws a path.
    pub fn path(&self) -> Option<&[Vec2]> {
        match self {
            Waypoints::Path(p) => Some(p),
            Waypoints::NoPath(_) => None,
        }
    }
}

/// Waypoints (map cell coordinates) of one `map_size` x `map_size` heatmap. Bad input (wrong
/// length, non-finite heat, start or goal) is an error; a heatmap that draws no path is
/// `Ok(Waypoints::NoPath(..))`.
pub fn heatmap_waypoints(
    heat: &[f32],
    map_size: usize,
    start: Vec2,
    goal: Vec2,
    o: &WaypointOptions,
) -> Result<Waypoints> {
    o.validate()?;
    if map_size == 0 || heat.len() != map_size * map_size {
        return Err(Error::Shape {
            what: "heatmap".into(),
            expected: format!("{map_size}x{map_size} = {} values", map_size * map_size),
            got: format!("{} values", heat.len()),
        });
    }
    if let Some(i) = heat.iter().position(|v| !v.is_finite()) {
        return Err(Error::InvalidValue {
            what: "heatmap".into(),
            detail: format!("value {} at cell {i} is not finite", heat[i]),
        });
    }
    if !(start.is_finite() && goal.is_finite()) {
        return Err(Error::InvalidValue {
            what: "start/goal".into(),
            detail: format!("start {start}, goal {goal} must be finite"),
        });
    }
    let peak = heat.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let mean = heat.iter().map(|&v| v as f64).sum::<f64>() as f32 / heat.len() as f32;
    if peak < o.min_peak {
        return Ok(Waypoints::NoPath(NoPath::Empty { peak }));
    }
    if peak - mean < o.min_contrast {
        return Ok(Waypoints::NoPath(NoPath::Flat {
            contrast: peak - mean,
        }));
    }
    let axis = goal - start;
    let length2 = axis.length_squared();
    if length2 < 1e-6 {
        return Ok(Waypoints::NoPath(NoPath::Degenerate));
    }
    let mut mass = vec![0.0f64; o.count];
    let mut moment = vec![[0.0f64; 2]; o.count];
    let mut bin_peak = vec![f32::NEG_INFINITY; o.count];
    // Each bin is a strip 1/count of the axis wide. On a short axis (the goal a few cells
    // ahead) a strip can fall between two rows of cell centres and hold none, and a whole
    // trace would read as broken: there the heat is sampled s x s times per cell
    // (bilinearly), s chosen so that a strip spans at least two samples. On axes of
    // 2 * count cells and more, s = 1: the cell centres, as training defines waypoints.
    let s = ((2.0 * o.count as f32 / length2.sqrt()).ceil() as usize).clamp(1, 8);
    let at = |x: usize, y: usize| heat[y.min(map_size - 1) * map_size + x.min(map_size - 1)];
    for y in 0..map_size {
        for x in 0..map_size {
            for j in 0..s {
                for i in 0..s {
                    let (fx, fy) = (
                        (i as f32 + 0.5) / s as f32 - 0.5,
                        (j as f32 + 0.5) / s as f32 - 0.5,
                    );
                    let c = Vec2::new(x as f32 + fx, y as f32 + fy);
                    let u = (c - start).dot(axis) / length2 * o.count as f32 - 0.5;
                    if !(0.0..o.count as f32).contains(&u) {
                        continue;
                    }
                    let h = if s == 1 {
                        heat[y * map_size + x]
                    } else {
                        // Bilinear between the cell centres around c (clamped at the edges).
                        let (px, py) = (c.x.max(0.0), c.y.max(0.0));
                        let (x0, y0) = (px.floor() as usize, py.floor() as usize);
                        let (tx, ty) = (px - x0 as f32, py - y0 as f32);
                        let top = at(x0, y0) * (1.0 - tx) + at(x0 + 1, y0) * tx;
                        let bottom = at(x0, y0 + 1) * (1.0 - tx) + at(x0 + 1, y0 + 1) * tx;
                        top * (1.0 - ty) + bottom * ty
                    };
                    let b = (u as usize).min(o.count - 1);
                    let w = (((h - peak) / o.temperature) as f64).exp();
                    mass[b] += w;
                    moment[b][0] += w * c.x as f64;
                    moment[b][1] += w * c.y as f64;
                    bin_peak[b] = bin_peak[b].max(h);
                }
            }
        }
    }
    let mut points = Vec::with_capacity(o.count);
    for b in 0..o.count {
        if bin_peak[b] < o.min_peak || mass[b] <= 0.0 {
            return Ok(Waypoints::NoPath(NoPath::Gap { bin: b }));
        }
        points.push(Vec2::new(
            (moment[b][0] / mass[b]) as f32,
            (moment[b][1] / mass[b]) as f32,
        ));
    }
    Ok(Waypoints::Path(points))
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: usize = 64;

    fn line(x0: f32, y0: f32, x1: f32, y1: f32) -> Vec<f32> {
        let mut heat = vec![0.0; M * M];
        for i in 0..=400 {
            let t = i as f32 / 400.0;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            heat[y.round() as usize * M + x.round() as usize] = 1.0;
        }
        heat
    }

    #[test]
    fn a_straight_trace_gives_ordered_waypoints_on_it() {
        let (start, goal) = (Vec2::new(31.5, 63.0), Vec2::new(50.0, 10.0));
        let heat = line(31.5, 63.0, 50.0, 10.0);
        let o = WaypointOptions::default();
        let Waypoints::Path(p) = heatmap_waypoints(&heat, M, start, goal, &o).unwrap() else {
            panic!("no path")
        };
        assert_eq!(p.len(), o.count);
        let axis = (goal - start).normalize();
        for (i, w) in p.iter().enumerate() {
            // On the line (within the rounding of the raster) and in its bin.
            let off = (*w - start).perp_dot(axis).abs();
            assert!(off < 0.8, "waypoint {i} {w} is {off} cells off the trace");
            let s = (*w - start).dot(goal - start) / (goal - start).length_squared();
            let n = o.count as f32;
            assert!(
                s >= (i as f32 + 0.5) / n - 0.02 && s <= (i as f32 + 1.5) / n + 0.02,
                "waypoint {i} at s = {s}"
            );
        }
        // The trace ends at the goal, so does the path: the last bin is centred on it and
        // holds the trace's last 1/16 (centroid 1/32 of the axis, 1.75 cells, short).
        let end = p.last().unwrap().distance(goal);
        assert!(end < 2.0, "the last waypoint is {end} cells from the goal");
    }

    #[test]
    fn a_hotter_branch_pulls_the_centroid() {
        // Two parallel traces, one hotter: the waypoints follow the hotter one.
        let (start, goal) = (Vec2::new(31.5, 63.0), Vec2::new(31.5, 5.0));
        let mut heat = line(20.0, 63.0, 20.0, 5.0);
        for (h, c) in heat.iter_mut().zip(line(40.0, 63.0, 40.0, 5.0)) {
            *h = h.max(0.6 * c);
        }
        let Waypoints::Path(p) =
            heatmap_waypoints(&heat, M, start, goal, &WaypointOptions::default()).unwrap()
        else {
            panic!()
        };
        assert!(p.iter().all(|w| (w.x - 20.0).abs() < 0.1), "{p:?}");
    }

    #[test]
    fn broken_flat_empty_and_degenerate_maps_give_no_path() {
        let (start, goal) = (Vec2::new(31.5, 63.0), Vec2::new(31.5, 0.0));
        let o = WaypointOptions::default();
        let mut broken = line(31.5, 63.0, 31.5, 0.0);
        for y in 20..40 {
            broken[y * M + 32] = 0.0;
        }
        assert!(matches!(
            heatmap_waypoints(&broken, M, start, goal, &o).unwrap(),
            Waypoints::NoPath(NoPath::Gap { bin: 3 | 4 })
        ));
        assert!(matches!(
            heatmap_waypoints(&vec![0.05; M * M], M, start, goal, &o).unwrap(),
            Waypoints::NoPath(NoPath::Empty { .. })
        ));
        assert!(matches!(
            heatmap_waypoints(&vec![0.9; M * M], M, start, goal, &o).unwrap(),
            Waypoints::NoPath(NoPath::Flat { .. })
        ));
        let heat = line(31.5, 63.0, 31.5, 0.0);
        assert_eq!(
            heatmap_waypoints(&heat, M, start, start, &o).unwrap(),
            Waypoints::NoPath(NoPath::Degenerate)
        );
        assert!(heatmap_waypoints(&heat, M, start, Vec2::new(f32::NAN, 0.0), &o).is_err());
        assert!(
            heatmap_waypoints(&heat, M, start, goal, &WaypointOptions { count: 0, ..o }).is_err()
        );
        assert!(heatmap_waypoints(
            &heat,
            M,
            start,
            goal,
            &WaypointOptions {
                temperature: 0.0,
                ..o
            }
        )
        .is_err());
        assert!(heatmap_waypoints(&heat[1..], M, start, goal, &o).is_err());
    }

    #[test]
    fn a_goal_a_few_rows_ahead_still_gives_a_path() {
        // A straight trace to a goal 3 to 7 rows ahead: the 8 strips are narrower than a
        // cell, and without sub-cell sampling some held no cell centre (NoPath Gap).
        for rows in [3.0f32, 5.0, 6.0, 7.0] {
            let (start, goal) = (Vec2::new(31.5, 63.0), Vec2::new(31.5, 63.0 - rows));
            let mut heat = vec![0.0; M * M];
            for y in (63 - rows as usize)..M {
                for x in 30..34 {
                    heat[y * M + x] = 1.0;
                }
            }
            let r = heatmap_waypoints(&heat, M, start, goal, &WaypointOptions::default()).unwrap();
            let Waypoints::Path(p) = r else {
                panic!("goal {rows} rows ahead: {r:?}")
            };
            assert!(
                p.windows(2).all(|w| w[1].y < w[0].y) && p.iter().all(|w| (w.x - 31.5).abs() < 0.6),
                "goal {rows} rows ahead: {p:?}"
            );
        }
    }
}

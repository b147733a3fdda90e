//! Polylines the navigator cuts and judges: lengths, prefixes, where a path turns back, and
//! whether it leads away from the goal.

use glam::Vec3;

/// The first `length` metres of a polyline (all of it when shorter).
pub fn truncate_polyline(points: &[Vec3], length: f32) -> Vec<Vec3> {
    let mut out: Vec<Vec3> = points.first().copied().into_iter().collect();
    let mut s = 0.0f32;
    for w in points.windows(2) {
        let l = w[0].distance(w[1]);
        if s + l >= length {
            if l > 1e-6 && length > s {
                out.push(w[0].lerp(w[1], (length - s) / l));
            }
            return out;
        }
        s += l;
        out.push(w[1]);
    }
    out
}

/// Length of a polyline.
pub fn path_length(points: &[Vec3]) -> f32 {
    points.windows(2).map(|w| w[0].distance(w[1])).sum()
}

/// Cuts a path at its point farthest (horizontally) from its start: the rest leads back
/// toward where the robot stands (`NavigatorOptions::cut_turning_back`; a
/// candidate bent onto a barrier's face can run out along it and back, and following it
/// returns the robot to where it planned).
pub fn cut_turning_back(path: &mut Vec<Vec3>) {
    let Some(start) = path.first().map(|p| p.truncate()) else {
        return;
    };
    let farthest = path
        .iter()
        .enumerate()
        .map(|(i, p)| (i, p.truncate().distance(start)))
        .fold((0, 0.0f32), |best, d| if d.1 > best.1 { d } else { best })
        .0;
    path.truncate(farthest + 1);
}

/// Whether a path (world, starting at the robot) leads away from `goal`: its end is farther
/// from the goal (horizontally) than its start by more than `fraction` of its length.
pub fn leads_away(path: &[Vec3], goal: Vec3, fraction: f32) -> bool {
    let (Some(first), Some(last)) = (path.first(), path.last()) else {
        return false;
    };
    let goal = goal.truncate();
    let length: f32 = path
        .windows(2)
        .map(|w| w[0].truncate().distance(w[1].truncate()))
        .sum();
    last.truncate().distance(goal) - first.truncate().distance(goal) > fraction * length
}

/// Among `(path, safe length)` pairs (world paths starting at the robot), the safe prefix
/// that ends nearest `goal` (horizontally), with its length; a prefix of no length counts
/// for nothing. `None` when no path has one.
pub fn nearest_safe_prefix(
    paths: impl IntoIterator<Item = (Vec<Vec3>, f32)>,
    goal: Vec3,
) -> Option<(Vec<Vec3>, f32)> {
    let end_distance = |p: &[Vec3]| p[p.len() - 1].truncate().distance(goal.truncate());
    paths
        .into_iter()
        .filter_map(|(path, safe)| {
            let prefix = truncate_polyline(&path, safe);
            (prefix.len() > 1 && safe > 0.0).then_some((prefix, safe))
        })
        .min_by(|a, b| end_distance(&a.0).total_cmp(&end_distance(&b.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncation_keeps_the_first_metres_of_a_path() {
        let p = [
            Vec3::ZERO,
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(1.0, 2.0, 0.0),
        ];
        let t = truncate_polyline(&p, 1.5);
        assert_eq!(t, vec![p[0], p[1], Vec3::new(1.0, 0.5, 0.0)]);
        assert_eq!(truncate_polyline(&p, 10.0), p.to_vec());
        assert_eq!(truncate_polyline(&p, 0.0), vec![p[0]]);
        assert!((path_length(&truncate_polyline(&p, 2.2)) - 2.2).abs() < 1e-5);
    }

    /// Out along a barrier's face and back: cut where it is farthest from the start, so its
    /// length is what it gains; a path that only moves away is left whole.
    #[test]
    fn a_path_turning_back_is_cut_where_it_is_farthest() {
        let out_and_back: Vec<Vec3> = [0.0, 0.06, 0.12, 0.09, 0.03]
            .iter()
            .map(|&y| Vec3::new(2.0, y, 1.2))
            .collect();
        let mut cut = out_and_back.clone();
        cut_turning_back(&mut cut);
        assert_eq!(cut, out_and_back[..3]);
        assert!(path_length(&out_and_back) >= 0.15 && path_length(&cut) < 0.15);
        let ahead: Vec<Vec3> = (0..5)
            .map(|i| Vec3::new(i as f32 * 0.1, 0.0, 0.3))
            .collect();
        let mut whole = ahead.clone();
        cut_turning_back(&mut whole);
        assert_eq!(whole, ahead);
        let mut empty = Vec::new();
        cut_turning_back(&mut empty);
        assert!(empty.is_empty());
    }

    #[test]
    fn a_path_that_turns_its_back_on_the_goal_leads_away() {
        let goal = Vec3::new(5.0, 0.0, 0.0);
        let o = Vec3::ZERO;
        let toward = [o, Vec3::new(1.0, 0.0, 0.0)];
        let sideways = [o, Vec3::new(0.0, 1.0, 0.0)];
        let back = [o, Vec3::new(-0.7, 0.7, 0.0)];
        assert!(!leads_away(&toward, goal, 0.3));
        assert!(
            !leads_away(&sideways, goal, 0.3),
            "a detour beside an obstacle"
        );
        assert!(leads_away(&back, goal, 0.3));
        assert!(!leads_away(&[o], goal, 0.3));
    }

    /// Two unsafe candidates toward a goal 4 m ahead: the one whose safe prefix ends nearer
    /// the goal wins, though its whole path ends farther away; a prefix of no length never.
    #[test]
    fn the_partial_step_is_the_safe_prefix_that_ends_nearest_the_goal() {
        let goal = Vec3::new(4.0, 0.0, 0.0);
        let o = Vec3::ZERO;
        let short = vec![o, Vec3::new(3.5, 0.0, 0.0)];
        let long = vec![o, Vec3::new(1.0, 1.0, 0.0), Vec3::new(2.0, 0.0, 0.0)];
        let (prefix, length) =
            nearest_safe_prefix([(short.clone(), 0.5), (long.clone(), 2.0)], goal).unwrap();
        assert_eq!(length, 2.0);
        assert_eq!(prefix.len(), 3, "{prefix:?}");
        assert!(prefix[2].distance(Vec3::new(1.0, 1.0, 0.0).lerp(long[2], 0.414)) < 0.01);
        let (prefix, _) = nearest_safe_prefix([(short.clone(), 3.0), (long, 2.0)], goal).unwrap();
        assert_eq!(prefix, vec![o, Vec3::new(3.0, 0.0, 0.0)]);
        assert_eq!(nearest_safe_prefix([(short, 0.0)], goal), None);
    }
}

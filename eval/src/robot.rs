//! The simulated robots: a unicycle (ugv) and a holonomic body at constant flight height
//! (uav) that integrate the navigator's velocity commands
//! ([`embodied_diffusion::navigator::control`]: the controller the ROS 2 node runs too).

use embodied_diffusion::geometry::Mobility;
use embodied_diffusion::navigator::control::wrap_angle;
use embodied_diffusion::Velocity;
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Where the robot is: its camera position (x, y, camera height) and heading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotPose {
    pub position: Vec3,
    pub yaw: f32,
}

impl RobotPose {
    /// The method's camera state [x, y, z, roll, pitch, yaw] for a level body with the
    /// camera pitched down by `pitch`.
    pub fn camera_state(&self, pitch: f32) -> [f32; 6] {
        [
            self.position.x,
            self.position.y,
            self.position.z,
            0.0,
            pitch,
            self.yaw,
        ]
    }

    /// One integration step of `dt` seconds under the command `v` (base frame). Ground: turn,
    /// then drive along the new heading (a unicycle has no sideways motion); aerial: move
    /// by the velocity at the current heading, then yaw.
    pub fn integrate(&mut self, v: Velocity, dt: f32, mobility: Mobility) {
        match mobility {
            Mobility::Ground => {
                self.yaw = wrap_angle(self.yaw + v.angular * dt);
                self.position.x += v.linear.x * self.yaw.cos() * dt;
                self.position.y += v.linear.x * self.yaw.sin() * dt;
            }
            Mobility::Aerial => {
                let world = Vec2::from_angle(self.yaw).rotate(v.linear);
                let d = world * dt;
                self.position.x += d.x;
                self.position.y += d.y;
                self.yaw = wrap_angle(self.yaw + v.angular * dt);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embodied_diffusion::navigator::control::{drive_toward, turn_toward, MotionLimits};

    #[test]
    fn the_unicycle_reaches_a_target_behind_it_within_its_limits_and_never_slides() {
        let l = MotionLimits::for_mobility(Mobility::Ground);
        let mut p = RobotPose {
            position: Vec3::new(0.0, 0.0, 0.3),
            yaw: 0.0,
        };
        let target = Vec2::new(-2.0, 0.5);
        let dt = 0.05;
        for _ in 0..400 {
            let before = p;
            let v = drive_toward(
                p.position.truncate(),
                p.yaw,
                target,
                dt,
                Mobility::Ground,
                &l,
            );
            p.integrate(v, dt, Mobility::Ground);
            assert!(
                p.position.truncate().distance(before.position.truncate()) <= l.speed * dt + 1e-5
            );
            assert!(wrap_angle(p.yaw - before.yaw).abs() <= l.turn_rate * dt + 1e-5);
            let d = p.position.truncate() - before.position.truncate();
            if d.length() > 1e-6 {
                assert!(d.normalize().dot(Vec2::new(p.yaw.cos(), p.yaw.sin())) > 0.999);
            }
        }
        assert!(
            p.position.truncate().distance(target) < 0.05,
            "ended at {:?}",
            p.position
        );
        assert_eq!(p.position.z, 0.3);
    }

    #[test]
    fn the_holonomic_body_moves_sideways_at_its_speed_limit_and_turns_in_place() {
        let l = MotionLimits::for_mobility(Mobility::Aerial);
        let mut p = RobotPose {
            position: Vec3::new(0.0, 0.0, 1.2),
            yaw: 0.0,
        };
        // Facing +y, a command along the base frame's -y: the world's +x.
        p.yaw = std::f32::consts::FRAC_PI_2;
        let v = Velocity {
            linear: Vec2::new(0.0, -l.speed),
            angular: -l.turn_rate,
        };
        p.integrate(v, 0.1, Mobility::Aerial);
        assert!((p.position.x - l.speed * 0.1).abs() < 1e-5 && p.position.y.abs() < 1e-6);
        assert!((p.yaw - (std::f32::consts::FRAC_PI_2 - l.turn_rate * 0.1)).abs() < 1e-5);
        p.yaw = 0.2;
        assert_eq!(p.position.z, 1.2);
        let before = p.position;
        p.integrate(
            turn_toward(before.truncate(), p.yaw, 1.0, 0.1, &l),
            0.1,
            Mobility::Aerial,
        );
        assert_eq!(p.position, before);
        assert!((p.yaw - (0.2 + 0.2)).abs() < 1e-5, "{}", p.yaw);
    }
}

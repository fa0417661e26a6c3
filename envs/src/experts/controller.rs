//! Low-level non-holonomic motion primitives shared by the experts.

use crate::world::Pose2;
use std::f32::consts::{PI, TAU};

/// Angle wrapped to (-pi, pi].
pub fn wrap(a: f32) -> f32 {
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

/// The robot angle whose heading points along `(dx, dy)` (angle 0 faces +y).
pub fn bearing(dx: f32, dy: f32) -> f32 {
    (-dx).atan2(dy)
}

/// Turn command (action component 1) that closes a heading error within about one step.
pub fn turn_towards(err_rad: f32) -> f32 {
    // Yaw rate = 40 * a1 rad/s, one step = 1/8 s.
    (err_rad / 5.0).clamp(-1.0, 1.0)
}

/// (drive, turn) commands that bring the robot to `target`, forward or in reverse, whichever needs
/// less turning (`allow_reverse`). `max_speed` is in action units (0.8 saturates).
pub fn drive_to(robot: Pose2, target: [f32; 2], max_speed: f32, allow_reverse: bool) -> ([f32; 2], f32) {
    let (dx, dy) = (target[0] - robot.xy[0], target[1] - robot.xy[1]);
    let dist = (dx * dx + dy * dy).sqrt();
    let fwd_err = wrap(bearing(dx, dy) - robot.angle_rad);
    let back_err = wrap(fwd_err + PI);
    let (err, sign) =
        if allow_reverse && back_err.abs() + 0.3 < fwd_err.abs() { (back_err, -1.0) } else { (fwd_err, 1.0) };
    // Arrive without overshoot: speed that covers the distance in about two steps, slowed while
    // the heading is off.
    let align = err.cos().max(0.0).powi(2);
    let speed = (4.0 * dist).min(max_speed) * align;
    ([sign * speed, turn_towards(err)], dist)
}

/// Whether the segment `a -> b` passes farther than `r` from every point in `pts`.
pub fn segment_clear(a: [f32; 2], b: [f32; 2], pts: impl Iterator<Item = [f32; 2]>, r: f32) -> bool {
    let (ux, uy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = (ux * ux + uy * uy).max(1e-12);
    pts.into_iter().all(|p| {
        let t = (((p[0] - a[0]) * ux + (p[1] - a[1]) * uy) / len2).clamp(0.0, 1.0);
        let (dx, dy) = (a[0] + t * ux - p[0], a[1] + t * uy - p[1]);
        dx * dx + dy * dy > r * r
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bearing_and_wrap_follow_the_robot_convention() {
        assert!((bearing(0.0, 1.0)).abs() < 1e-6);
        assert!((bearing(-1.0, 0.0) - PI / 2.0).abs() < 1e-6, "facing -x is +90 degrees");
        assert!((wrap(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-6);
        assert!((wrap(-PI) - PI).abs() < 1e-6);
    }

    #[test]
    fn segment_clearance_by_hand() {
        let pts = [[0.5, 0.1]];
        assert!(!segment_clear([0.0, 0.0], [1.0, 0.0], pts.into_iter(), 0.2));
        assert!(segment_clear([0.0, 0.0], [1.0, 0.0], pts.into_iter(), 0.05));
        // Beyond the segment's end only the end point counts.
        assert!(segment_clear([0.0, 0.0], [0.2, 0.0], pts.into_iter(), 0.3));
    }

    #[test]
    fn drive_to_reverses_when_the_target_is_behind() {
        let robot = Pose2 { xy: [0.0, 0.0], angle_rad: 0.0 };
        let (a, _) = drive_to(robot, [0.0, -0.5], 0.8, true);
        assert!(a[0] < 0.0 && a[1].abs() < 1e-3);
        let (a, _) = drive_to(robot, [0.0, -0.5], 0.8, false);
        assert!(a[0].abs() < 1e-3, "must turn first");
    }
}

//! The state vector (layout documented on [`crate::EnvSpec`]).

use crate::world::World;

/// X-MAGICAL's distance normaliser (the arena diagonal, 2 * sqrt(2)).
pub const DIST_NORM: f32 = 2.828;

/// Writes the state vector into `out` (length `EnvSpec::state_dim`).
pub fn write_state(world: &World, has_fingers: bool, is_target: Option<&[bool]>, out: &mut [f32]) {
    let n = world.num_debris();
    let robot = world.robot_pose();
    out[0] = robot.xy[0];
    out[1] = robot.xy[1];
    for i in 0..n {
        let d = world.debris_pose(i);
        out[2 + 2 * i] = d.xy[0];
        out[3 + 2 * i] = d.xy[1];
        let (dx, dy) = (robot.xy[0] - d.xy[0], robot.xy[1] - d.xy[1]);
        out[4 + 2 * n + i] = (dx * dx + dy * dy).sqrt() / DIST_NORM;
        out[4 + 3 * n + i] = (d.xy[1] - 1.0).abs() / DIST_NORM;
    }
    let (s, c) = robot.angle_rad.sin_cos();
    out[2 + 2 * n] = c;
    out[3 + 2 * n] = s;
    let mut k = 4 + 4 * n;
    if has_fingers {
        // X-MAGICAL: angle between the fingers in degrees / 45, clipped to [0, 1].
        out[k] = (2.0 * world.finger_opening_rad().to_degrees() / 45.0).clamp(0.0, 1.0);
        k += 1;
    }
    if let Some(t) = is_target {
        for (o, &t) in out[k..k + n].iter_mut().zip(t) {
            *o = if t { 1.0 } else { 0.0 };
        }
    }
}

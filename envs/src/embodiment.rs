//! The four embodiments: geometry, mass and control gains, from X-MAGICAL's source.
//!
//! Control semantics (actions are clipped to [-1, 1] first):
//! - drive: target speed `clip(a0, -0.8, 0.8)` along the body's +y, reached by a velocity servo
//!   whose force is capped at 5 (so speed changes by at most `5 * dt / mass` per sub-step);
//! - turn: target yaw rate `clamp(40 * a1, -2.5, 2.5)` rad/s, servo torque capped at 1;
//! - grip (gripper only): target finger opening `clip(pi/8 - a2, 0, pi/8)`; fingers move at most
//!   1 rad/s and stall on contact with a debris. `a2 <= 0` is fully open, `a2 >= 0.393` closed.

use crate::config::Embodiment;
use std::f32::consts::FRAC_PI_8;

/// Maximum drive speed (world units per second).
pub const MAX_SPEED: f32 = 0.8;
/// Drive servo force cap.
pub const DRIVE_FORCE: f32 = 5.0;
/// Turn servo torque cap.
pub const TURN_TORQUE: f32 = 1.0;
/// Turn command gain (rad/s per unit action).
pub const TURN_GAIN: f32 = 40.0;
/// Maximum yaw rate (rad/s).
pub const MAX_YAW_RATE: f32 = 2.5;
/// Finger opening when fully open (rad); closed is 0.
pub const FINGER_OPEN_RAD: f32 = FRAC_PI_8;
/// Maximum finger rate (rad/s).
pub const FINGER_MAX_RATE: f32 = 1.0;
/// Finger servo gain (1/s): the opening converges geometrically near its target.
pub const FINGER_GAIN: f32 = 11.9;

/// Geometry and dynamics of one embodiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmbodimentSpec {
    /// Which embodiment.
    pub embodiment: Embodiment,
    /// Action components.
    pub action_dim: usize,
    /// Default episode length.
    pub default_episode_steps: u32,
    /// Whether it has grasping fingers.
    pub has_fingers: bool,
    /// Body half extents (x across the heading, y along it) for sticks; for the gripper the disc
    /// radius in both.
    pub half_extents: [f32; 2],
    /// Mass driven by the servo (body plus fingers).
    pub mass: f32,
    /// Moment of inertia about the centre (body plus fingers).
    pub inertia: f32,
    /// Eye centres in the body frame.
    pub eye_xy: [f32; 2],
}

impl EmbodimentSpec {
    /// The spec of an embodiment.
    pub fn of(embodiment: Embodiment) -> Self {
        let stick = |len: f32, steps: u32| {
            let (w, h) = (len, 0.1f32);
            let mass = 1.0;
            Self {
                embodiment,
                action_dim: 2,
                default_episode_steps: steps,
                has_fingers: false,
                half_extents: [w / 2.0, h / 2.0],
                mass,
                inertia: mass * (w * w + h * h) / 12.0,
                eye_xy: [0.06, 0.0],
            }
        };
        match embodiment {
            Embodiment::Gripper => Self {
                embodiment,
                action_dim: 3,
                default_episode_steps: 100,
                has_fingers: true,
                half_extents: [ROBOT_RADIUS, ROBOT_RADIUS],
                // Disc 1.0 + two 0.125 fingers.
                mass: 1.25,
                // Disc 0.02 plus the fingers about the centre; fitted to X-MAGICAL's spin-up.
                inertia: 0.032,
                eye_xy: [0.08, 0.06],
            },
            Embodiment::ShortStick => stick(0.3, 100),
            Embodiment::MediumStick => stick(0.6, 100),
            Embodiment::LongStick => stick(1.6, 50),
        }
    }
}

/// Gripper disc radius.
pub const ROBOT_RADIUS: f32 = 0.2;
/// Finger thickness.
pub const FINGER_THICKNESS: f32 = 0.05;
/// Finger upper-arm length.
pub const FINGER_UPPER_LEN: f32 = 0.22;
/// Finger forearm length.
pub const FINGER_LOWER_LEN: f32 = 0.14;
/// Forearm inward tilt (rad).
pub const FINGER_LOWER_TILT: f32 = FRAC_PI_8;
/// Finger pivot in the body frame (x for the right finger; the left one mirrors it).
pub const FINGER_PIVOT_XY: [f32; 2] = [0.09, 0.02];
/// Eye radius and pupil radius.
pub const EYE_RADIUS: f32 = 0.04;
/// Pupil radius.
pub const PUPIL_RADIUS: f32 = 0.024;

/// A box as (centre_xy, half_extents, angle_rad).
pub type FingerBox = ([f32; 2], [f32; 2], f32);

/// One finger's two boxes in its own frame (origin at the pivot, +y along the upper arm), for a
/// finger on `side` (+1 right, -1 left): the upper arm, then the forearm leaning inward.
pub fn finger_local_boxes(side: f32) -> [FingerBox; 2] {
    let tilt = side * FINGER_LOWER_TILT;
    let ts = tilt.sin();
    let tc = tilt.cos();
    let lower_c = [-ts * FINGER_LOWER_LEN / 2.0, FINGER_UPPER_LEN + tc * FINGER_LOWER_LEN / 2.0];
    [
        ([0.0, FINGER_UPPER_LEN / 2.0], [FINGER_THICKNESS / 2.0, FINGER_UPPER_LEN / 2.0], 0.0),
        (lower_c, [FINGER_THICKNESS / 2.0, FINGER_LOWER_LEN / 2.0], tilt),
    ]
}

/// The finger frame in the body frame: pivot position and rotation (outward by the opening,
/// `0` closed .. `pi/8` open).
pub fn finger_frame(side: f32, opening_rad: f32) -> ([f32; 2], f32) {
    ([FINGER_PIVOT_XY[0] * side, FINGER_PIVOT_XY[1]], -side * opening_rad)
}

/// One finger's two boxes in the body frame.
pub fn finger_boxes(side: f32, opening_rad: f32) -> [FingerBox; 2] {
    let (pivot, rot) = finger_frame(side, opening_rad);
    let (s, c) = rot.sin_cos();
    finger_local_boxes(side)
        .map(|(p, half, a)| ([pivot[0] + c * p[0] - s * p[1], pivot[1] + s * p[0] + c * p[1]], half, a + rot))
}

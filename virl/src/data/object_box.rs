//! [`ObjectBox`]: one detected object in a frame.

use serde::{Deserialize, Serialize};

/// What kind of object a box holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectClass {
    /// The embodiment (left out of the reconstruction target).
    Agent,
    /// A manipulable object.
    Debris,
    /// The goal zone.
    Goal,
}

/// A detection: the same fields an environment or a detector reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectBox {
    /// Identity of the object within its episode (not used by the model).
    pub id: u32,
    /// Its class.
    pub class: ObjectClass,
    /// `[x1, y1, x2, y2]` in pixels of the frame, x to the right, y down, `x1 <= x2`, `y1 <= y2`.
    /// Pixel column `c` is inside when `floor(x1) <= c < ceil(x2)` (and likewise for rows).
    pub bbox_xyxy_px: [f32; 4],
}

impl ObjectBox {
    /// Centre `(x, y)` in pixels.
    pub fn centre_xy_px(&self) -> (f32, f32) {
        let [x1, y1, x2, y2] = self.bbox_xyxy_px;
        (0.5 * (x1 + x2), 0.5 * (y1 + y2))
    }
}

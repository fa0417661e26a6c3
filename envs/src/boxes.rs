//! Ground-truth object boxes in a frame's pixel coordinates, for the reward model.

use crate::config::{Colour, DebrisShape};
use crate::layout::EpisodeInit;
use crate::render::world_to_px;
use crate::world::{World, ARENA_HALF, GOAL_XYXY};
use serde::{Deserialize, Serialize};

/// What an object is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectClass {
    /// The robot (body and fingers).
    Agent,
    /// A debris.
    Debris,
    /// The goal zone.
    Goal,
}

impl ObjectClass {
    /// Lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Agent => "agent",
            ObjectClass::Debris => "debris",
            ObjectClass::Goal => "goal",
        }
    }
}

/// One object in one frame. Ids: agent 0, debris `1..=N` in state order, goal `N + 1`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectBox {
    /// Stable id within the episode.
    pub id: u32,
    /// Class.
    pub class: ObjectClass,
    /// Debris shape (None for agent and goal).
    pub shape: Option<DebrisShape>,
    /// Colour (debris and goal; None for the agent).
    pub colour: Option<Colour>,
    /// `[x0, y0, x1, y1]` in pixels of a `size x size` frame, x right, y down, clipped to the frame.
    pub bbox_xyxy_px: [f32; 4],
}

/// World AABB `[x0, y0, x1, y1]` (y up) to a clipped pixel box (y down).
fn to_px(aabb: [f32; 4], size: u32) -> [f32; 4] {
    let s = size as f32;
    let (x0, y0) = world_to_px(aabb[0], aabb[3], size);
    let (x1, y1) = world_to_px(aabb[2], aabb[1], size);
    [x0.clamp(0.0, s), y0.clamp(0.0, s), x1.clamp(0.0, s), y1.clamp(0.0, s)]
}

/// Writes the boxes of every object (agent, debris, goal) into `out`, replacing its contents.
pub fn write_boxes(world: &World, init: &EpisodeInit, size: u32, out: &mut Vec<ObjectBox>) {
    out.clear();
    out.push(ObjectBox {
        id: 0,
        class: ObjectClass::Agent,
        shape: None,
        colour: None,
        bbox_xyxy_px: to_px(world.robot_aabb(), size),
    });
    for (i, d) in init.debris.iter().enumerate() {
        out.push(ObjectBox {
            id: 1 + i as u32,
            class: ObjectClass::Debris,
            shape: Some(d.shape),
            colour: Some(d.colour),
            bbox_xyxy_px: to_px(world.debris_aabb(i), size),
        });
    }
    // The visible goal strip ends at the wall.
    let goal = [-ARENA_HALF, GOAL_XYXY[1], ARENA_HALF, ARENA_HALF];
    out.push(ObjectBox {
        id: 1 + init.debris.len() as u32,
        class: ObjectClass::Goal,
        shape: None,
        colour: Some(init.goal_colour),
        bbox_xyxy_px: to_px(goal, size),
    });
}

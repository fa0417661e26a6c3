//! Scripted experts: state-based demonstrators for every embodiment, used to make the unlabeled
//! demonstration videos VIRL learns from.
//!
//! Each expert reads only the simulator's state (robot pose, debris poses, which debris are
//! targets and which are in the goal) and returns an action. Sticks plough one debris at a time
//! from below (the long stick sweeps the whole row at once), the gripper drives straight at a
//! debris with its claw open, closes on it and carries it into the goal. Demonstrations vary with the expert's seed:
//! pace (a per-episode speed scale), order of the debris, staging offsets and per-step action
//! noise, as real demonstrations do.

mod controller;
mod sweeper;

pub use sweeper::{Expert, ExpertConfig};

//! Featurizers: what each method sees of a frame and its boxes. VIRL's object graph
//! ([`Graphify`], batched as [`GraphBatch`]), the whole frame ([`frame_tensor`]: XIRL, TCN,
//! LIFS), GraphIRL's box graph ([`BoxGraph`]), and the missed-detection ablation shared by the methods that use detections.

mod box_graph;
mod frame_tensor;
mod graph_batch;
mod graphify;
mod missed_detections;

pub use box_graph::BoxGraph;
pub use frame_tensor::frame_tensor;
pub use graph_batch::GraphBatch;
pub use graphify::{FrameGraph, Graphify};
pub use missed_detections::MissedDetections;

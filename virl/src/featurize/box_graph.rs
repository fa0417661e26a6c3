//! [`BoxGraph`]: GraphIRL's view of a frame, one node per object with its box as features.
//!
//! Nodes are the agent first, then the debris in box order (the goal is not a node); a node's
//! features are its box `x1, y1, x2, y2` divided by the frame's side, so they lie in `[0, 1]`
//! whatever the frame size (the reference feeds its detector's boxes; the scale is ours). A missed
//! detection zeroes the node's row but keeps the node, as the reference's loader zero-pads a
//! missing box. With a fixed `node_count` (the reference's 4), a frame with another number of
//! agent and debris objects is [`VirlError::NotApplicable`].
//!
//! ```
//! use virl::{BoxGraph, FrameRef, MissedDetections, ObjectBox, ObjectClass};
//! let boxes = [
//!     ObjectBox { id: 9, class: ObjectClass::Goal, bbox_xyxy_px: [0.0, 0.0, 10.0, 2.0] },
//!     ObjectBox { id: 1, class: ObjectClass::Debris, bbox_xyxy_px: [2.0, 4.0, 4.0, 6.0] },
//!     ObjectBox { id: 0, class: ObjectClass::Agent, bbox_xyxy_px: [5.0, 5.0, 7.0, 9.0] },
//! ];
//! let frame = [FrameRef { rgb_hw3: &[], boxes: &boxes }];
//! let g = BoxGraph::new(&frame, 10, None, &mut MissedDetections::none(), &candle_core::Device::Cpu).unwrap();
//! assert_eq!(g.nodes.to_vec3::<f32>().unwrap(), vec![vec![vec![0.5, 0.5, 0.7, 0.9], vec![0.2, 0.4, 0.4, 0.6]]]);
//! assert!(matches!(
//!     BoxGraph::new(&frame, 10, Some(4), &mut MissedDetections::none(), &candle_core::Device::Cpu),
//!     Err(virl::VirlError::NotApplicable(_))
//! ));
//! ```

use candle_core::{Device, Tensor};

use crate::data::{ObjectBox, ObjectClass};
use crate::error::{Result, VirlError};
use crate::featurize::MissedDetections;
use crate::methods::FrameRef;

/// Box features of a batch of frames, padded to the largest node count.
#[derive(Debug, Clone)]
pub struct BoxGraph {
    /// `(b, n_max, 4)`: normalised `x1, y1, x2, y2` per node, agent first; zero rows for padding
    /// and missed objects.
    pub nodes: Tensor,
    /// `(b, n_max)`: 1 for a node, 0 for padding.
    pub node_mask: Tensor,
}

impl BoxGraph {
    /// The graphs of frames of side `size_px`; `node_count` fixes the number of nodes.
    pub fn new(
        frames: &[FrameRef<'_>],
        size_px: usize,
        node_count: Option<usize>,
        missed: &mut MissedDetections,
        device: &Device,
    ) -> Result<Self> {
        if frames.is_empty() {
            return Err(VirlError::input("a box graph batch needs at least one frame"));
        }
        let nodes_of = |boxes: &[ObjectBox]| -> Vec<ObjectBox> {
            let agent = boxes.iter().filter(|b| b.class == ObjectClass::Agent);
            agent.chain(boxes.iter().filter(|b| b.class == ObjectClass::Debris)).copied().collect()
        };
        let graphs: Vec<Vec<ObjectBox>> = frames.iter().map(|f| nodes_of(f.boxes)).collect();
        if let Some((k, g)) = graphs.iter().enumerate().find(|(_, g)| g.is_empty()) {
            return Err(VirlError::input(format!("frame {k} has no agent or debris box ({} boxes)", g.len())));
        }
        if let Some(n) = node_count {
            if let Some(g) = graphs.iter().find(|g| g.len() != n) {
                return Err(VirlError::NotApplicable(format!(
                    "this GraphIRL encoder has a fixed object count of {n} (agent + {} debris), as the reference; \
                     a frame has {} (agent + {} debris): use the count-agnostic variant (graphirl-any)",
                    n - 1,
                    g.len(),
                    g.len() - 1
                )));
            }
        }
        let n_max = graphs.iter().map(Vec::len).max().unwrap_or(0);
        let side = size_px as f32;
        let mut nodes = vec![0f32; frames.len() * n_max * 4];
        let mut mask = vec![0f32; frames.len() * n_max];
        for (gi, g) in graphs.iter().enumerate() {
            let detected = missed.draw(g.len());
            for (i, b) in g.iter().enumerate() {
                mask[gi * n_max + i] = 1.0;
                if detected[i] {
                    for (c, v) in b.bbox_xyxy_px.iter().enumerate() {
                        nodes[(gi * n_max + i) * 4 + c] = v / side;
                    }
                }
            }
        }
        Ok(Self {
            nodes: Tensor::from_vec(nodes, (frames.len(), n_max, 4), device)?,
            node_mask: Tensor::from_vec(mask, (frames.len(), n_max), device)?,
        })
    }
}

//! [`Graphify`]: from a frame and its object boxes to an object-centric graph.
//!
//! Section 3.2 and appendix A.8 of the paper: each object becomes a node whose image is the
//! full frame with every pixel outside the object's box zeroed (so position is kept implicitly);
//! the graph is complete, each edge carrying the distance between the two box centres; the
//! reconstruction target is the merge of the non-agent objects' images. Appendix A.5's
//! missed-detection ablation zeroes an object's crop with probability `p`.
//!
//! Choices that are ours: distances are measured on centres normalised by the frame size,
//! `d_ij = sqrt(((cx_i - cx_j) / w)^2 + ((cy_i - cy_j) / h)^2)`; a missed object keeps its
//! node (graph size unchanged) with a zero image and zero edge features (no box, no distance);
//! the reconstruction target is always built from the true boxes.
//!
//! ```
//! use virl::{Graphify, ObjectBox, ObjectClass};
//! let frame = vec![255u8; 4 * 4 * 3]; // (h, w, 3)
//! let boxes = [
//!     ObjectBox { id: 0, class: ObjectClass::Agent, bbox_xyxy_px: [0.0, 0.0, 2.0, 2.0] },
//!     ObjectBox { id: 1, class: ObjectClass::Debris, bbox_xyxy_px: [2.0, 2.0, 4.0, 4.0] },
//! ];
//! let g = Graphify::new(0.0, 0).unwrap().frame(&frame, 4, 4, &boxes).unwrap();
//! assert_eq!(g.num_nodes(), 2);
//! assert!((g.edge_attr[1] - 0.5f32.hypot(0.5)).abs() < 1e-6); // d_01
//! ```

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use crate::error::{Result, VirlError};
use crate::object_box::{ObjectBox, ObjectClass};

/// One frame as a graph, in plain `f32` buffers (pixels scaled to `[0, 1]`, channels first).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameGraph {
    /// Frame height in pixels.
    pub height: usize,
    /// Frame width in pixels.
    pub width: usize,
    /// `(n, 3, h, w)`: one masked frame per object.
    pub node_images: Vec<f32>,
    /// `(n, n)`: normalised centre distance for every ordered pair (diagonal 0).
    pub edge_attr: Vec<f32>,
    /// `(3, h, w)`: the union of the non-agent objects' masked frames.
    pub target: Vec<f32>,
    /// `(n,)`: each node's class, in box order.
    pub classes: Vec<ObjectClass>,
    /// `(n,)`: false where a missed detection was injected.
    pub detected: Vec<bool>,
}

impl FrameGraph {
    /// Number of nodes (objects).
    pub fn num_nodes(&self) -> usize {
        self.classes.len()
    }
}

/// Pixel span `[lo, hi)` of a box side, clamped to `[0, size]`.
fn span(lo: f32, hi: f32, size: usize) -> (usize, usize) {
    let clamp = |v: f32| (v.max(0.0) as usize).min(size);
    (clamp(lo.floor()), clamp(hi.ceil()))
}

/// Turns frames and boxes into [`FrameGraph`]s, injecting missed detections from a seeded PCG.
#[derive(Debug, Clone)]
pub struct Graphify {
    missed_detection_p: f64,
    rng: Pcg64,
}

impl Graphify {
    /// `missed_detection_p` in `[0, 1]` is each object's chance to be dropped; `seed` fixes the
    /// draws (one uniform per object, in box order, only when `p > 0`).
    pub fn new(missed_detection_p: f64, seed: u64) -> Result<Self> {
        if !(0.0..=1.0).contains(&missed_detection_p) {
            return Err(VirlError::input(format!(
                "missed_detection_p must be in [0, 1], got {missed_detection_p}"
            )));
        }
        Ok(Self {
            missed_detection_p,
            rng: Pcg64::seed_from_u64(seed),
        })
    }

    /// Builds the graph of one `u8 (h, w, 3)` frame with the given boxes (at least one).
    pub fn frame(
        &mut self,
        frame_hw3: &[u8],
        height: usize,
        width: usize,
        boxes: &[ObjectBox],
    ) -> Result<FrameGraph> {
        if height == 0 || width == 0 || frame_hw3.len() != height * width * 3 {
            return Err(VirlError::input(format!(
                "frame has {} bytes, expected {height} x {width} x 3 (non-empty)",
                frame_hw3.len()
            )));
        }
        if boxes.is_empty() {
            return Err(VirlError::input("a frame needs at least one object box"));
        }
        for b in boxes {
            let [x1, y1, x2, y2] = b.bbox_xyxy_px;
            if !b.bbox_xyxy_px.iter().all(|v| v.is_finite()) || x2 < x1 || y2 < y1 {
                return Err(VirlError::input(format!(
                    "object {} has an invalid box {:?} (need finite x1 <= x2, y1 <= y2)",
                    b.id, b.bbox_xyxy_px
                )));
            }
        }
        let n = boxes.len();
        let detected: Vec<bool> = boxes
            .iter()
            .map(|_| {
                self.missed_detection_p == 0.0
                    || self.rng.random::<f64>() >= self.missed_detection_p
            })
            .collect();

        let plane = height * width;
        let mut node_images = vec![0f32; n * 3 * plane];
        let mut target = vec![0f32; 3 * plane];
        for (k, b) in boxes.iter().enumerate() {
            let [x1, y1, x2, y2] = b.bbox_xyxy_px;
            let (c0, c1) = span(x1, x2, width);
            let (r0, r1) = span(y1, y2, height);
            let keep_in_target = b.class != ObjectClass::Agent;
            for r in r0..r1 {
                for c in c0..c1 {
                    for ch in 0..3 {
                        let v = f32::from(frame_hw3[(r * width + c) * 3 + ch]) / 255.0;
                        let at = ch * plane + r * width + c;
                        if detected[k] {
                            node_images[k * 3 * plane + at] = v;
                        }
                        if keep_in_target {
                            target[at] = v;
                        }
                    }
                }
            }
        }

        let mut edge_attr = vec![0f32; n * n];
        for i in 0..n {
            for j in 0..n {
                if i == j || !detected[i] || !detected[j] {
                    continue;
                }
                let (xi, yi) = boxes[i].centre_xy_px();
                let (xj, yj) = boxes[j].centre_xy_px();
                edge_attr[i * n + j] = ((xi - xj) / width as f32).hypot((yi - yj) / height as f32);
            }
        }
        Ok(FrameGraph {
            height,
            width,
            node_images,
            edge_attr,
            target,
            classes: boxes.iter().map(|b| b.class).collect(),
            detected,
        })
    }
}

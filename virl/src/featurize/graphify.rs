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

use crate::data::{ObjectBox, ObjectClass};
use crate::error::{Result, VirlError};
use crate::featurize::MissedDetections;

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

/// Pixel span `[lo, hi)` of a box side, clamped to `[0, size]`.
fn span(lo: f32, hi: f32, size: usize) -> (usize, usize) {
    let clamp = |v: f32| (v.max(0.0) as usize).min(size);
    (clamp(lo.floor()), clamp(hi.ceil()))
}

/// Turns frames and boxes into [`FrameGraph`]s, injecting missed detections.
#[derive(Debug, Clone)]
pub struct Graphify {
    missed: MissedDetections,
}

impl Graphify {
    /// `missed_detection_p` in `[0, 1]` is each object's chance to be dropped; `seed` fixes the
    /// draws (one uniform per object, in box order, only when `p > 0`).
    pub fn new(missed_detection_p: f64, seed: u64) -> Result<Self> {
        Ok(Self { missed: MissedDetections::new(missed_detection_p, seed)? })
    }

    /// Builds the graph of one `u8 (h, w, 3)` frame with the given boxes (at least one).
    pub fn frame(&mut self, frame_hw3: &[u8], height: usize, width: usize, boxes: &[ObjectBox]) -> Result<FrameGraph> {
        let detected = self.missed.draw(boxes.len());
        FrameGraph::new(frame_hw3, height, width, boxes, &detected)
    }
}

impl FrameGraph {
    /// Number of nodes (objects).
    pub fn num_nodes(&self) -> usize {
        self.classes.len()
    }

    /// The graph of one `u8 (h, w, 3)` frame with the given boxes (at least one); objects whose
    /// `detected` flag is false get a zero image and zero edges.
    pub fn new(frame_hw3: &[u8], height: usize, width: usize, boxes: &[ObjectBox], detected: &[bool]) -> Result<Self> {
        let expected = height.checked_mul(width).and_then(|p| p.checked_mul(3));
        if height == 0 || width == 0 || expected != Some(frame_hw3.len()) {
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
        if detected.len() != n {
            return Err(VirlError::input(format!("{} detection flags for {n} boxes", detected.len())));
        }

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
            detected: detected.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: usize = 6;
    const W: usize = 8;

    /// A frame whose pixel (r, c, ch) holds a distinct non-zero value.
    fn frame() -> Vec<u8> {
        (0..H * W * 3).map(|i| (i % 250 + 1) as u8).collect()
    }

    fn px(f: &[u8], r: usize, c: usize, ch: usize) -> f32 {
        f32::from(f[(r * W + c) * 3 + ch]) / 255.0
    }

    fn ob(id: u32, class: ObjectClass, b: [f32; 4]) -> ObjectBox {
        ObjectBox { id, class, bbox_xyxy_px: b }
    }

    fn scene() -> Vec<ObjectBox> {
        vec![
            ob(0, ObjectClass::Agent, [0.0, 0.0, 2.0, 2.0]),
            ob(1, ObjectClass::Debris, [3.0, 1.0, 5.0, 3.0]),
            ob(2, ObjectClass::Goal, [4.5, 3.2, 8.0, 6.0]), // fractional: covers cols 4..8, rows 3..6
        ]
    }

    #[test]
    fn each_node_image_is_the_frame_masked_to_its_box() {
        let f = frame();
        let g = Graphify::new(0.0, 0).unwrap().frame(&f, H, W, &scene()).unwrap();
        assert_eq!(g.node_images.len(), 3 * 3 * H * W);
        let spans = [((0, 2), (0, 2)), ((1, 3), (3, 5)), ((3, 6), (4, 8))];
        for (k, ((r0, r1), (c0, c1))) in spans.into_iter().enumerate() {
            for ch in 0..3 {
                for r in 0..H {
                    for c in 0..W {
                        let got = g.node_images[((k * 3 + ch) * H + r) * W + c];
                        let inside = (r0..r1).contains(&r) && (c0..c1).contains(&c);
                        let want = if inside { px(&f, r, c, ch) } else { 0.0 };
                        assert_eq!(got, want, "node {k} ch {ch} ({r}, {c})");
                    }
                }
            }
        }
        assert!(g.detected.iter().all(|&d| d));
    }

    #[test]
    fn target_is_the_union_of_non_agent_objects_and_excludes_the_agent() {
        let f = frame();
        // the debris overlaps the agent's box at (1, 1)..: agent pixels outside other boxes vanish
        let boxes = vec![
            ob(0, ObjectClass::Agent, [0.0, 0.0, 3.0, 3.0]),
            ob(1, ObjectClass::Debris, [2.0, 2.0, 4.0, 4.0]),
            ob(2, ObjectClass::Debris, [6.0, 0.0, 8.0, 1.0]),
        ];
        let g = Graphify::new(0.0, 0).unwrap().frame(&f, H, W, &boxes).unwrap();
        for r in 0..H {
            for c in 0..W {
                let in_debris = ((2..4).contains(&r) && (2..4).contains(&c)) || (r == 0 && c >= 6);
                for ch in 0..3 {
                    let want = if in_debris { px(&f, r, c, ch) } else { 0.0 };
                    assert_eq!(g.target[(ch * H + r) * W + c], want, "({r}, {c})");
                }
            }
        }
    }

    #[test]
    fn edges_are_complete_symmetric_normalised_centre_distances() {
        let g = Graphify::new(0.0, 0).unwrap().frame(&frame(), H, W, &scene()).unwrap();
        let centres = [(1.0f32, 1.0f32), (4.0, 2.0), (6.25, 4.6)];
        for i in 0..3 {
            for j in 0..3 {
                let want = if i == j {
                    0.0
                } else {
                    let dx = (centres[i].0 - centres[j].0) / W as f32;
                    let dy = (centres[i].1 - centres[j].1) / H as f32;
                    (dx * dx + dy * dy).sqrt()
                };
                assert!((g.edge_attr[i * 3 + j] - want).abs() < 1e-6, "({i}, {j})");
            }
        }
    }

    #[test]
    fn any_number_of_objects_and_boxes_outside_the_frame_are_handled() {
        let f = frame();
        let mut gf = Graphify::new(0.0, 0).unwrap();
        for n in [1usize, 2, 7] {
            let boxes: Vec<ObjectBox> =
                (0..n).map(|k| ob(k as u32, ObjectClass::Debris, [k as f32, 0.0, k as f32 + 1.0, 1.0])).collect();
            let g = gf.frame(&f, H, W, &boxes).unwrap();
            assert_eq!(g.num_nodes(), n);
            assert_eq!(g.edge_attr.len(), n * n);
        }
        let off =
            [ob(0, ObjectClass::Debris, [-5.0, -5.0, -1.0, -1.0]), ob(1, ObjectClass::Goal, [20.0, 2.0, 30.0, 3.0])];
        let g = gf.frame(&f, H, W, &off).unwrap();
        assert!(g.node_images.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn bad_input_is_a_typed_error_not_a_panic() {
        let f = frame();
        let mut gf = Graphify::new(0.0, 0).unwrap();
        let err = |r: Result<FrameGraph>| matches!(r, Err(VirlError::InvalidInput(_)));
        assert!(err(gf.frame(&f[1..], H, W, &scene())));
        assert!(err(gf.frame(&f, H, W, &[])));
        assert!(err(gf.frame(&f, 0, 0, &scene())));
        assert!(err(gf.frame(&f, H, W, &[ob(0, ObjectClass::Agent, [3.0, 0.0, 1.0, 2.0])])));
        assert!(err(gf.frame(&f, H, W, &[ob(0, ObjectClass::Agent, [f32::NAN, 0.0, 1.0, 2.0])])));
        assert!(matches!(Graphify::new(1.5, 0), Err(VirlError::InvalidInput(_))));
    }

    #[test]
    fn missed_detections_zero_the_crop_and_its_edges_at_rate_p_reproducibly() {
        let f = frame();
        let boxes = scene();
        let run = |seed| {
            let mut gf = Graphify::new(0.3, seed).unwrap();
            (0..400).map(|_| gf.frame(&f, H, W, &boxes).unwrap()).collect::<Vec<_>>()
        };
        let graphs = run(11);
        assert_eq!(graphs, run(11), "same seed, same draws");
        assert_ne!(graphs, run(12));
        let clean = Graphify::new(0.0, 0).unwrap().frame(&f, H, W, &boxes).unwrap();
        let plane = 3 * H * W;
        let mut missed = 0;
        for g in &graphs {
            assert_eq!(g.target, clean.target, "the target keeps the true boxes");
            for k in 0..3 {
                let img = &g.node_images[k * plane..(k + 1) * plane];
                if g.detected[k] {
                    assert_eq!(img, &clean.node_images[k * plane..(k + 1) * plane]);
                } else {
                    missed += 1;
                    assert!(img.iter().all(|&v| v == 0.0));
                    assert!((0..3).all(|j| g.edge_attr[k * 3 + j] == 0.0 && g.edge_attr[j * 3 + k] == 0.0));
                }
            }
        }
        // 1200 draws at p = 0.3: mean 360, sd about 16
        assert!((290..430).contains(&missed), "missed {missed}");
    }
}

#[cfg(test)]
mod determinism {
    use super::*;

    /// Pins the missed-detection stream: the same seed must drop the same objects on every
    /// platform and after dependency updates (PCG64 via rand_pcg, one `f64` per object).
    #[test]
    fn missed_detection_draws_are_pinned_for_seed_2024() {
        let frame = vec![7u8; 4 * 4 * 3];
        let boxes: Vec<ObjectBox> =
            (0..4).map(|id| ObjectBox { id, class: ObjectClass::Debris, bbox_xyxy_px: [0.0, 0.0, 2.0, 2.0] }).collect();
        let mut g = Graphify::new(0.5, 2024).unwrap();
        let pattern: String = (0..4)
            .flat_map(|_| g.frame(&frame, 4, 4, &boxes).unwrap().detected)
            .map(|d| if d { '1' } else { '0' })
            .collect();
        assert_eq!(pattern, PINNED);
    }

    const PINNED: &str = "0110000011100100";
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    const S: usize = 12;

    fn boxes() -> impl Strategy<Value = Vec<ObjectBox>> {
        prop::collection::vec((0usize..3, 0f32..12.0, 0f32..12.0, 0f32..6.0, 0f32..6.0), 1..6).prop_map(|v| {
            v.into_iter()
                .enumerate()
                .map(|(id, (c, x, y, w, h))| ObjectBox {
                    id: id as u32,
                    class: [ObjectClass::Agent, ObjectClass::Debris, ObjectClass::Goal][c],
                    bbox_xyxy_px: [x, y, x + w, y + h],
                })
                .collect()
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn permuting_boxes_permutes_nodes_and_edges_and_keeps_the_target(
            (bx, perm) in boxes().prop_flat_map(|b| {
                let n = b.len();
                (Just(b), Just((0..n).collect::<Vec<_>>()).prop_shuffle())
            })
        ) {
            let frame: Vec<u8> = (0..S * S * 3).map(|i| (i * 7 % 251) as u8).collect();
            let mut g = Graphify::new(0.0, 0).unwrap();
            let a = g.frame(&frame, S, S, &bx).unwrap();
            let permuted: Vec<ObjectBox> = perm.iter().map(|&k| bx[k]).collect();
            let b = g.frame(&frame, S, S, &permuted).unwrap();
            let n = bx.len();
            let plane = 3 * S * S;
            prop_assert_eq!(&a.target, &b.target);
            for (i, &pi) in perm.iter().enumerate() {
                prop_assert_eq!(&b.node_images[i * plane..(i + 1) * plane], &a.node_images[pi * plane..(pi + 1) * plane]);
                for (j, &pj) in perm.iter().enumerate() {
                    prop_assert_eq!(b.edge_attr[i * n + j], a.edge_attr[pi * n + pj]);
                }
            }
            // the target is the pixelwise max of the non-agent node images
            for p in 0..plane {
                let m = (0..n)
                    .filter(|&k| a.classes[k] != ObjectClass::Agent)
                    .map(|k| a.node_images[k * plane + p])
                    .fold(0f32, f32::max);
                prop_assert_eq!(a.target[p], m);
            }
        }
    }
}

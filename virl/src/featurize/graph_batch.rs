//! [`GraphBatch`]: a batch of frame graphs of any sizes, padded to the largest.

use candle_core::{DType, Device, Tensor};

use crate::error::{Result, VirlError};
use crate::featurize::FrameGraph;

/// Graphs stacked for the encoder.
///
/// Node images of all graphs are concatenated (only real nodes go through the ResNet);
/// per-graph quantities are padded to `n_max` nodes with a mask.
#[derive(Debug, Clone)]
pub struct GraphBatch {
    /// `(total_nodes, 3, h, w)`: every real node's masked frame, graph after graph.
    pub node_images: Tensor,
    /// `(b * n_max,)` u32: row of `node_images` for each padded slot, `total_nodes` for padding
    /// (the encoder appends one zero row there).
    pub node_index: Tensor,
    /// `(b, n_max)` f32: 1 for real nodes, 0 for padding.
    pub node_mask: Tensor,
    /// `(b, n_max, n_max, 1)` f32: `[g, i, j]` is the feature of the edge from node `j` into `i`.
    pub edge_attr: Tensor,
    /// `(b, 3, h, w)`: reconstruction targets at full resolution.
    pub targets: Tensor,
    /// Nodes per graph.
    pub num_nodes: Vec<usize>,
}

impl GraphBatch {
    /// Stacks graphs that all share one frame size.
    pub fn new(graphs: &[FrameGraph], device: &Device) -> Result<Self> {
        Self::build(graphs, device, true)
    }

    /// [`GraphBatch::new`] without the pixels: `node_images` and `targets` are empty
    /// `(0, 3, h, w)` tensors (for an encoder that reads the node images from the graphs).
    pub fn without_images(graphs: &[FrameGraph], device: &Device) -> Result<Self> {
        Self::build(graphs, device, false)
    }

    fn build(graphs: &[FrameGraph], device: &Device, with_images: bool) -> Result<Self> {
        let first = graphs.first().ok_or_else(|| VirlError::input("a graph batch needs at least one graph"))?;
        let (h, w) = (first.height, first.width);
        if let Some(g) = graphs.iter().find(|g| (g.height, g.width) != (h, w)) {
            return Err(VirlError::input(format!(
                "all frames of a batch must share one size: {}x{} vs {h}x{w}",
                g.height, g.width
            )));
        }
        let b = graphs.len();
        let num_nodes: Vec<usize> = graphs.iter().map(FrameGraph::num_nodes).collect();
        let n_max = num_nodes.iter().copied().max().unwrap_or(0);
        let total: usize = num_nodes.iter().sum();
        if n_max == 0 {
            return Err(VirlError::input("every graph in a batch is empty"));
        }

        let mut images = Vec::with_capacity(total * 3 * h * w);
        let mut targets = Vec::with_capacity(b * 3 * h * w);
        let mut node_index = vec![total as u32; b * n_max];
        let mut node_mask = vec![0f32; b * n_max];
        let mut edge_attr = vec![0f32; b * n_max * n_max];
        let mut row = 0u32;
        for (gi, g) in graphs.iter().enumerate() {
            let n = g.num_nodes();
            if g.node_images.len() != n * 3 * h * w || g.edge_attr.len() != n * n {
                return Err(VirlError::input(format!("graph {gi} has inconsistent buffers")));
            }
            if with_images {
                images.extend_from_slice(&g.node_images);
                targets.extend_from_slice(&g.target);
            }
            for i in 0..n {
                node_index[gi * n_max + i] = row;
                node_mask[gi * n_max + i] = 1.0;
                row += 1;
                for j in 0..n {
                    edge_attr[(gi * n_max + i) * n_max + j] = g.edge_attr[i * n + j];
                }
            }
        }
        let (rows, frames) = if with_images { (total, b) } else { (0, 0) };
        Ok(Self {
            node_images: Tensor::from_vec(images, (rows, 3, h, w), device)?,
            node_index: Tensor::from_vec(node_index, b * n_max, device)?,
            node_mask: Tensor::from_vec(node_mask, (b, n_max), device)?,
            edge_attr: Tensor::from_vec(edge_attr, (b, n_max, n_max, 1), device)?,
            targets: Tensor::from_vec(targets, (frames, 3, h, w), device)?.to_dtype(DType::F32)?,
            num_nodes,
        })
    }

    /// Number of graphs.
    pub fn len(&self) -> usize {
        self.num_nodes.len()
    }

    /// Whether the batch holds no graph (never true for a constructed batch).
    pub fn is_empty(&self) -> bool {
        self.num_nodes.is_empty()
    }

    /// Largest node count (the padded size).
    pub fn n_max(&self) -> usize {
        self.num_nodes.iter().copied().max().unwrap_or(0)
    }
}

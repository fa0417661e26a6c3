//! [`GraphTransformer`]: stacked [`TransformerConv`]s, global mean pooling, a projection head.
//!
//! `h^{l+1} = TransformerConv_l(h^l)` with ReLU between layers (none after the last), then
//! `z = W_head mean_i h_i + b_head` over the real nodes of each graph. Parameters: `layers.{l}.*`
//! (torch_geometric names) and `head.{weight,bias}`.

use candle_core::{Module, Tensor};
use candle_nn::{Linear, VarBuilder};

use crate::config::GraphTransformerConfig;
use crate::error::{Result, VirlError};
use crate::transformer_conv::{TransformerConv, TransformerConvConfig};

/// The graph encoder of section 3.2.
#[derive(Debug, Clone)]
pub struct GraphTransformer {
    layers: Vec<TransformerConv>,
    head: Linear,
}

impl GraphTransformer {
    /// `in_dim` is the node feature length (the ResNet's feature dim).
    pub fn new(cfg: &GraphTransformerConfig, in_dim: usize, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let mut layers = Vec::with_capacity(cfg.layers);
        let mut d = in_dim;
        let vbl = vb.pp("layers");
        for l in 0..cfg.layers {
            let conv_cfg = TransformerConvConfig {
                in_channels: d,
                out_channels: cfg.head_dim,
                heads: cfg.heads,
                concat: cfg.concat,
                root_weight: cfg.root_weight,
                edge_dim: cfg.edge_dim,
            };
            layers.push(TransformerConv::new(&conv_cfg, vbl.pp(l))?);
            d = conv_cfg.out_dim();
        }
        let head = candle_nn::linear(d, cfg.embedding_dim, vb.pp("head"))?;
        Ok(Self { layers, head })
    }

    /// Node features after all layers: `(b, n, d)` -> `(b, n, layer_out_dim)`.
    pub fn node_features(
        &self,
        x: &Tensor,
        edge_attr: &Tensor,
        node_mask: &Tensor,
    ) -> Result<Tensor> {
        let mut h = x.clone();
        for (l, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h, edge_attr, node_mask)?;
            if l + 1 < self.layers.len() {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// Graph embeddings: `(b, n, d)`, `(b, n, n, e)`, `(b, n)` -> `(b, embedding_dim)`.
    pub fn forward(&self, x: &Tensor, edge_attr: &Tensor, node_mask: &Tensor) -> Result<Tensor> {
        let h = self.node_features(x, edge_attr, node_mask)?;
        Ok(self.head.forward(&masked_mean(&h, node_mask)?)?)
    }
}

/// Mean over the real nodes: `(b, n, d)`, `(b, n)` -> `(b, d)`.
pub(crate) fn masked_mean(h: &Tensor, node_mask: &Tensor) -> Result<Tensor> {
    let counts = node_mask.sum_keepdim(1)?; // (b, 1)
    if counts
        .min(0)?
        .flatten_all()?
        .to_vec1::<f32>()?
        .iter()
        .any(|&c| c <= 0.0)
    {
        return Err(VirlError::input("mean pooling over a graph with no node"));
    }
    let summed = h.broadcast_mul(&node_mask.unsqueeze(2)?)?.sum(1)?; // (b, d)
    Ok(summed.broadcast_div(&counts)?)
}

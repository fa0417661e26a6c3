//! [`TransformerConv`]: torch_geometric's `TransformerConv` (Shi et al. 2021), dense form.
//!
//! For node `i` with neighbours `N(i)`, per head (`beta = False`, no dropout):
//!
//! ```text
//! e_ij     = W_e a_ij                                        (lin_edge, no bias)
//! alpha_ij = softmax_j( (W_q h_i) . (W_k h_j + e_ij) / sqrt(C) )
//! h'_i     = W_skip h_i + sum_j alpha_ij (W_v h_j + e_ij)     (concat or mean over heads)
//! ```
//!
//! which is the paper's section 3.2 update. Parameter names mirror torch_geometric
//! (`lin_query`, `lin_key`, `lin_value`, `lin_edge`, `lin_skip`), so its `state_dict()` loads.
//!
//! The graphs here are complete and small, so the layer works on padded dense tensors:
//! node features `(b, n, d)`, edge features `(b, n, n, e)` and a node mask `(b, n)`; node `i`'s
//! neighbours are the other real nodes `j != i`. Because `W_e` is linear, the edge terms are
//! folded: `q_i . e_ij = (W_e^T q_i) . a_ij` and `sum_j alpha_ij e_ij = W_e sum_j alpha_ij a_ij`.
//! A node without neighbours (a one-node graph) aggregates zero, as in torch_geometric.

use candle_core::{Module, Tensor, D};
use candle_nn::VarBuilder;

use crate::error::{Result, VirlError};
use crate::nn::linear::{self, Linear};

/// Sizes of one [`TransformerConv`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TransformerConvConfig {
    /// Input node feature length.
    pub in_channels: usize,
    /// Channels per head (`C`).
    pub out_channels: usize,
    /// Heads (`H`).
    pub heads: usize,
    /// Concatenate heads (`H * C` outputs) or average them (`C`).
    pub concat: bool,
    /// Add `lin_skip(h_i)`.
    pub root_weight: bool,
    /// Edge feature length.
    pub edge_dim: usize,
}

impl TransformerConvConfig {
    /// Output node feature length.
    pub fn out_dim(&self) -> usize {
        if self.concat {
            self.heads * self.out_channels
        } else {
            self.out_channels
        }
    }
}

/// One graph transformer layer; see the module docs.
#[derive(Debug, Clone)]
pub struct TransformerConv {
    cfg: TransformerConvConfig,
    lin_query: Linear,
    lin_key: Linear,
    lin_value: Linear,
    /// `(h, c, e)`: `lin_edge.weight` `(h * c, e)` split per head.
    w_edge: Tensor,
    lin_skip: Option<Linear>,
}

impl TransformerConv {
    /// Builds the layer with parameters under `vb`.
    pub fn new(cfg: &TransformerConvConfig, vb: VarBuilder) -> Result<Self> {
        let (h, c, e) = (cfg.heads, cfg.out_channels, cfg.edge_dim);
        if h == 0 || c == 0 || e == 0 || cfg.in_channels == 0 {
            return Err(VirlError::config("transformer conv sizes must be positive"));
        }
        let hc = h * c;
        let lin_edge = linear::linear_no_bias(e, hc, vb.pp("lin_edge"))?;
        let lin_skip = if cfg.root_weight {
            Some(linear::linear(cfg.in_channels, cfg.out_dim(), vb.pp("lin_skip"))?)
        } else {
            None
        };
        Ok(Self {
            cfg: *cfg,
            lin_query: linear::linear(cfg.in_channels, hc, vb.pp("lin_query"))?,
            lin_key: linear::linear(cfg.in_channels, hc, vb.pp("lin_key"))?,
            lin_value: linear::linear(cfg.in_channels, hc, vb.pp("lin_value"))?,
            w_edge: lin_edge.weight().reshape((h, c, e))?,
            lin_skip,
        })
    }

    /// The layer's sizes.
    pub fn config(&self) -> &TransformerConvConfig {
        &self.cfg
    }

    /// `x (b, n, d)`, `edge_attr (b, n, n, e)` with `[g, i, j]` the edge `j -> i`,
    /// `node_mask (b, n)` (1 real, 0 padding) -> `(b, n, out_dim)`.
    /// Rows of padding nodes hold unspecified values.
    pub fn forward(&self, x: &Tensor, edge_attr: &Tensor, node_mask: &Tensor) -> Result<Tensor> {
        let (b, n, d) = x.dims3()?;
        let (h, c, e) = (self.cfg.heads, self.cfg.out_channels, self.cfg.edge_dim);
        if d != self.cfg.in_channels || edge_attr.dims() != [b, n, n, e] || node_mask.dims() != [b, n] {
            return Err(VirlError::input(format!(
                "transformer conv: x {:?}, edge_attr {:?}, node_mask {:?} do not fit \
                 in_channels {} and edge_dim {e}",
                x.dims(),
                edge_attr.dims(),
                node_mask.dims(),
                self.cfg.in_channels
            )));
        }
        let heads = |t: Tensor| -> candle_core::Result<Tensor> {
            // (b, n, h * c) -> (b, h, n, c)
            t.reshape((b, n, h, c))?.transpose(1, 2)?.contiguous()
        };
        let q = heads(self.lin_query.forward(x)?)?;
        let k = heads(self.lin_key.forward(x)?)?;
        let v = heads(self.lin_value.forward(x)?)?;

        // (b, h, n, n): q_i . k_j
        let qk = q.matmul(&k.transpose(2, 3)?.contiguous()?)?;
        // (b, h, n, e): W_e^T q_i, then (b, n, h, e) x (b, n, e, n) -> (b, n, h, n) -> (b, h, n, n)
        let qe = q.broadcast_matmul(&self.w_edge.unsqueeze(0)?)?;
        let a_t = edge_attr.transpose(2, 3)?.contiguous()?;
        let q_edge = qe.transpose(1, 2)?.contiguous()?.matmul(&a_t)?.transpose(1, 2)?;
        let logits = ((qk + q_edge)? / (c as f64).sqrt())?;

        // (b, 1, n, n): j is a neighbour of i when both are real and j != i.
        let eye = Tensor::eye(n, x.dtype(), x.device())?;
        let adj = node_mask
            .unsqueeze(2)?
            .broadcast_mul(&node_mask.unsqueeze(1)?)?
            .broadcast_mul(&(1.0 - eye)?)?
            .unsqueeze(1)?;
        // non-neighbours get -1e9: exp underflows to exactly 0 next to any real logit
        let masked = logits.broadcast_mul(&adj)?.broadcast_add(&((&adj - 1.0)? * 1e9)?)?;
        let alpha = candle_nn::ops::softmax(&masked, D::Minus1)?.broadcast_mul(&adj)?;

        // (b, h, n, c): sum_j alpha_ij v_j
        let out_v = alpha.matmul(&v)?;
        // (b, n, h, n) x (b, n, n, e) -> (b, n, h, e) -> (b, h, n, e) x (1, h, e, c) -> (b, h, n, c)
        let agg_a = alpha.transpose(1, 2)?.contiguous()?.matmul(edge_attr)?;
        let w_edge_t = self.w_edge.transpose(1, 2)?.contiguous()?.unsqueeze(0)?;
        let out_e = agg_a.transpose(1, 2)?.contiguous()?.broadcast_matmul(&w_edge_t)?;
        // (b, n, h, c)
        let out = (out_v + out_e)?.transpose(1, 2)?;
        let out = if self.cfg.concat { out.contiguous()?.reshape((b, n, h * c))? } else { out.mean(2)? };
        let out = match &self.lin_skip {
            Some(skip) => (out + skip.forward(x)?)?,
            None => out,
        };
        Ok(out)
    }
}

//! [`GraphTransformer`]: stacked [`TransformerConv`]s, global mean pooling, a projection head.
//!
//! `h^{l+1} = TransformerConv_l(h^l)` with ReLU between layers (none after the last), then
//! `z = W_head mean_i h_i + b_head` over the real nodes of each graph. Parameters: `layers.{l}.*`
//! (torch_geometric names) and `head.{weight,bias}`.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;

use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::nn::linear::{self, Linear};
use crate::nn::{TransformerConv, TransformerConvConfig};

/// A stack of torch_geometric `TransformerConv` layers, mean pooling and a linear projection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphTransformerConfig {
    /// Number of `TransformerConv` layers (ReLU between layers, none after the last).
    pub layers: usize,
    /// Attention heads per layer.
    pub heads: usize,
    /// Channels per head (torch_geometric's `out_channels`).
    pub head_dim: usize,
    /// Concatenate heads (`heads * head_dim` outputs) or average them (`head_dim` outputs).
    pub concat: bool,
    /// Add the skip connection `W_1 h_i` (torch_geometric's `root_weight`).
    pub root_weight: bool,
    /// Length of an edge feature (1: the centre distance).
    pub edge_dim: usize,
    /// Length of the final graph embedding (output of the projection head).
    pub embedding_dim: usize,
}

impl GraphTransformerConfig {
    /// Width of a layer's output node features.
    pub fn layer_out_dim(&self) -> usize {
        if self.concat {
            self.heads * self.head_dim
        } else {
            self.head_dim
        }
    }

    /// Checks the sizes.
    pub fn validate(&self) -> Result<()> {
        if self.layers == 0 || self.heads == 0 || self.head_dim == 0 || self.edge_dim == 0 || self.embedding_dim == 0 {
            return Err(VirlError::config(
                "graph: layers, heads, head_dim, edge_dim and embedding_dim must be positive",
            ));
        }
        Ok(())
    }
}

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
        let head = linear::linear(d, cfg.embedding_dim, vb.pp("head"))?;
        Ok(Self { layers, head })
    }

    /// Node features after all layers: `(b, n, d)` -> `(b, n, layer_out_dim)`.
    pub fn node_features(&self, x: &Tensor, edge_attr: &Tensor, node_mask: &Tensor) -> Result<Tensor> {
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
    if counts.min(0)?.flatten_all()?.to_vec1::<f32>()?.iter().any(|&c| c <= 0.0) {
        return Err(VirlError::input("mean pooling over a graph with no node"));
    }
    let summed = h.broadcast_mul(&node_mask.unsqueeze(2)?)?.sum(1)?; // (b, d)
    Ok(summed.broadcast_div(&counts)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;
    use proptest::prelude::*;

    fn net(concat: bool) -> (VarMap, GraphTransformer) {
        let cfg = GraphTransformerConfig {
            layers: 2,
            heads: 2,
            head_dim: 3,
            concat,
            root_weight: true,
            edge_dim: 1,
            embedding_dim: 4,
        };
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let net = GraphTransformer::new(&cfg, 5, vb).unwrap();
        (varmap, net)
    }

    /// One graph of `n` nodes: features (1, n, 5), distances between centres (1, n, n, 1).
    fn graph(x: &[f32], xy: &[(f32, f32)], order: &[usize]) -> (Tensor, Tensor, Tensor) {
        let n = order.len();
        let feats: Vec<f32> = order.iter().flat_map(|&k| x[k * 5..k * 5 + 5].to_vec()).collect();
        let mut dist = vec![0f32; n * n];
        for (i, &a) in order.iter().enumerate() {
            for (j, &b) in order.iter().enumerate() {
                dist[i * n + j] = (xy[a].0 - xy[b].0).hypot(xy[a].1 - xy[b].1);
            }
        }
        let dev = &Device::Cpu;
        (
            Tensor::from_vec(feats, (1, n, 5), dev).unwrap(),
            Tensor::from_vec(dist, (1, n, n, 1), dev).unwrap(),
            Tensor::ones((1, n), DType::F32, dev).unwrap(),
        )
    }

    fn inputs() -> impl Strategy<Value = (Vec<f32>, Vec<(f32, f32)>, Vec<usize>)> {
        (1usize..7).prop_flat_map(|n| {
            (
                prop::collection::vec(-2f32..2f32, n * 5),
                prop::collection::vec((0f32..1f32, 0f32..1f32), n),
                Just((0..n).collect::<Vec<_>>()).prop_shuffle(),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn permuting_nodes_leaves_the_graph_embedding_unchanged(
            (x, xy, perm) in inputs(), concat in any::<bool>()
        ) {
            let (_vm, net) = net(concat);
            let identity: Vec<usize> = (0..perm.len()).collect();
            let (a, ea, ma) = graph(&x, &xy, &identity);
            let (b, eb, mb) = graph(&x, &xy, &perm);
            let za = net.forward(&a, &ea, &ma).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let zb = net.forward(&b, &eb, &mb).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for (p, q) in za.iter().zip(&zb) {
                prop_assert!((p - q).abs() <= 1e-5 * p.abs().max(1.0), "{za:?} vs {zb:?}");
            }
        }
    }

    #[test]
    fn padding_nodes_do_not_change_a_graph_embedding() {
        // the same 2-node graph alone and padded to 4 nodes next to a 4-node graph
        let (_vm, net) = net(true);
        let dev = &Device::Cpu;
        let x: Vec<f32> = (0..20).map(|i| (i as f32 * 0.37).sin()).collect();
        let xy = [(0.1, 0.2), (0.7, 0.4), (0.3, 0.9), (0.5, 0.5)];
        let (a, ea, ma) = graph(&x, &xy, &[0, 1]);
        let alone = net.forward(&a, &ea, &ma).unwrap();
        let (big, ebig, _) = graph(&x, &xy, &[0, 1, 2, 3]);
        let small_padded = Tensor::cat(&[&a, &Tensor::full(7f32, (1, 2, 5), dev).unwrap()], 1).unwrap();
        let mut e_small = vec![0f32; 16];
        let ea_v = ea.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for i in 0..2 {
            for j in 0..2 {
                e_small[i * 4 + j] = ea_v[i * 2 + j];
            }
        }
        e_small[3] = 5.0; // junk on a padding edge must be ignored
        let e_small = Tensor::from_vec(e_small, (1, 4, 4, 1), dev).unwrap();
        let x2 = Tensor::cat(&[&small_padded, &big], 0).unwrap();
        let e2 = Tensor::cat(&[&e_small, &ebig], 0).unwrap();
        let m2 = Tensor::from_vec(vec![1f32, 1., 0., 0., 1., 1., 1., 1.], (2, 4), dev).unwrap();
        let both = net.forward(&x2, &e2, &m2).unwrap();
        let d = (both.get(0).unwrap() - alone.get(0).unwrap()).unwrap().abs().unwrap();
        assert!(d.max(0).unwrap().to_scalar::<f32>().unwrap() < 1e-6);
    }

    #[test]
    fn empty_graphs_and_wrong_shapes_are_errors() {
        let (_vm, net) = net(false);
        let dev = &Device::Cpu;
        let x = Tensor::zeros((1, 2, 5), DType::F32, dev).unwrap();
        let e = Tensor::zeros((1, 2, 2, 1), DType::F32, dev).unwrap();
        let no_nodes = Tensor::zeros((1, 2), DType::F32, dev).unwrap();
        assert!(matches!(net.forward(&x, &e, &no_nodes), Err(VirlError::InvalidInput(_))));
        let bad_e = Tensor::zeros((1, 2, 3, 1), DType::F32, dev).unwrap();
        let mask = Tensor::ones((1, 2), DType::F32, dev).unwrap();
        assert!(matches!(net.forward(&x, &bad_e, &mask), Err(VirlError::InvalidInput(_))));
    }
}

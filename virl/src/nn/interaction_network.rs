//! [`InteractionNetwork`]: GraphIRL's per-frame encoder of object boxes (Kumar et al., 2023).
//!
//! Each frame is a graph with one node per object, the agent first, then the other objects
//! (debris); a node's features are its box `x1, y1, x2, y2`. With
//! `mlp(x) = L_1(h) + h, h = relu(L_0 x)` (two linears, the residual added on the hidden):
//!
//! ```text
//! s_0 = mlp_agent(x_0),  s_i = mlp_box(x_i)                     (i > 0)
//! r_i = sum_{j != i} mlp_rel([x_i, x_j])                         (i receives from every j)
//! a_i = mlp_affector(s_i + r_i)
//! z   = mean_i a_i                                               (b, embedding_dim)
//! ```
//!
//! Facts read from the reference, `graphirl/models.py` (`BboxInteractionNetwork`) of
//! SateeshKumar21/graph-inverse-rl:
//!
//! - **Residuals** are on the hidden layer: `L_1(relu(L_0 x)) + relu(L_0 x)`, so no projection
//!   of the 4- or 8-d input is needed and the output has no ReLU. The same form holds for the
//!   self, relation and affector MLPs; the affector's input `s_i + r_i` itself is not added back.
//! - **Pairs**: every ordered pair `(i, j)`, `i != j`, concatenated as `[x_i, x_j]` (8 inputs),
//!   and the result summed over `j` for node `i`: the *first* member receives. (The code stacks
//!   the pairs `(0,1), (0,2), (0,3), (1,0), ...` and sums them three at a time per node.)
//! - **The agent** is told apart only by its own self MLP (`self_cores_agent` for node 0,
//!   `self_cores_box` shared by nodes 1-3); the relation and affector MLPs are shared and there
//!   is no type feature.
//! - **No final projection**: the embedding is the mean of the affector outputs over the
//!   nodes, of size `embedding_size`; no normalisation.
//! - **Fixed count**: the code hard-codes 4 nodes, and its loader (`graphirl/file_utils.py`,
//!   `load_bboxes`) puts the agent (label 0) in row 0, the other boxes in file order in rows
//!   1..3, and leaves missing rows zero, which then take part as real nodes. To reproduce that,
//!   pass the zero rows with mask 1.
//!
//! Here the node count is free: rows with `node_mask = 0` are padding and neither send nor
//! receive messages nor enter the mean, so a padded batch gives each graph what it gives alone,
//! and with 4 real nodes this is the reference. Padding rows must be finite (zeros, say).
//!
//! Parameters keep the reference's names, `self_cores_agent.{0,1}`, `self_cores_box.{0,1}`,
//! `rel_cores.{0,1}`, `affector.{0,1}` (each `weight`, `bias`), so a GraphIRL state dict loads
//! unchanged.
//!
//! ```
//! use candle_core::{DType, Device, Tensor};
//! use candle_nn::VarBuilder;
//! use virl::{InteractionNetwork, InteractionNetworkConfig};
//!
//! let cfg = InteractionNetworkConfig { node_dim: 4, embedding_dim: 8 };
//! let net = InteractionNetwork::new(&cfg, VarBuilder::zeros(DType::F32, &Device::Cpu))?;
//! let nodes = Tensor::zeros((2, 5, 4), DType::F32, &Device::Cpu)?; // (b, n, node_dim)
//! let mask = Tensor::new(&[[1f32, 1., 1., 0., 0.], [1., 1., 1., 1., 1.]], &Device::Cpu)?; // (b, n)
//! assert_eq!(net.forward(&nodes, &mask)?.dims(), &[2, 8]);
//! # Ok::<(), virl::VirlError>(())
//! ```

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::error::{Result, VirlError};
use crate::nn::graph_transformer::masked_mean;
use crate::nn::linear::{self, Linear};

/// Sizes of an [`InteractionNetwork`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InteractionNetworkConfig {
    /// Features per node (GraphIRL on X-MAGICAL: the box `x1, y1, x2, y2`, so 4).
    pub node_dim: usize,
    /// Width of every hidden layer and of the frame embedding (GraphIRL's `embedding_size`; the
    /// release does not state its value, its smoke test uses 32).
    pub embedding_dim: usize,
}

impl Default for InteractionNetworkConfig {
    /// Boxes in, 32-d embeddings out.
    fn default() -> Self {
        Self { node_dim: 4, embedding_dim: 32 }
    }
}

impl InteractionNetworkConfig {
    /// Checks that both sizes are positive.
    pub fn validate(&self) -> Result<()> {
        if self.node_dim == 0 || self.embedding_dim == 0 {
            return Err(VirlError::config(format!(
                "interaction network: node_dim ({}) and embedding_dim ({}) must be positive",
                self.node_dim, self.embedding_dim
            )));
        }
        Ok(())
    }
}

/// `L_1(h) + h` with `h = relu(L_0 x)`; keys `0.*`, `1.*` as the reference's `ModuleList`.
#[derive(Debug, Clone)]
struct ResidualMlp {
    l0: Linear,
    l1: Linear,
}

impl ResidualMlp {
    fn new(d_in: usize, d: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self { l0: linear::linear(d_in, d, vb.pp("0"))?, l1: linear::linear(d, d, vb.pp("1"))? })
    }
}

impl Module for ResidualMlp {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.l0.forward(xs)?.relu()?;
        self.l1.forward(&h)? + h
    }
}

/// GraphIRL's interaction network over padded graphs of object boxes.
#[derive(Debug, Clone)]
pub struct InteractionNetwork {
    self_cores_agent: ResidualMlp,
    self_cores_box: ResidualMlp,
    rel_cores: ResidualMlp,
    affector: ResidualMlp,
    node_dim: usize,
}

impl InteractionNetwork {
    /// Builds the network, parameters under `vb` with the reference's names.
    pub fn new(cfg: &InteractionNetworkConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let (d, e) = (cfg.node_dim, cfg.embedding_dim);
        Ok(Self {
            self_cores_agent: ResidualMlp::new(d, e, vb.pp("self_cores_agent"))?,
            self_cores_box: ResidualMlp::new(d, e, vb.pp("self_cores_box"))?,
            rel_cores: ResidualMlp::new(2 * d, e, vb.pp("rel_cores"))?,
            affector: ResidualMlp::new(e, e, vb.pp("affector"))?,
            node_dim: d,
        })
    }

    /// Frame embeddings of padded graphs: `nodes (b, n, node_dim)` (row 0 the agent),
    /// `node_mask (b, n)` (1 = real node, 0 = padding) -> `(b, embedding_dim)`.
    ///
    /// Every graph needs at least one real node.
    pub fn forward(&self, nodes: &Tensor, node_mask: &Tensor) -> Result<Tensor> {
        // (b, n, d), (b, n)
        let (b, n, d) = nodes.dims3()?;
        if d != self.node_dim || n == 0 {
            return Err(VirlError::input(format!(
                "interaction network: nodes {:?}, expected (b, n >= 1, {})",
                nodes.dims(),
                self.node_dim
            )));
        }
        if node_mask.dims() != [b, n] {
            return Err(VirlError::input(format!(
                "interaction network: node_mask {:?} for nodes {:?}",
                node_mask.dims(),
                nodes.dims()
            )));
        }
        let mask = node_mask.to_dtype(nodes.dtype())?;
        // self dynamics: (b, 1, e) for the agent, (b, n - 1, e) for the other objects
        let agent = self.self_cores_agent.forward(&nodes.narrow(1, 0, 1)?)?;
        let selfs = if n > 1 {
            Tensor::cat(&[&agent, &self.self_cores_box.forward(&nodes.narrow(1, 1, n - 1)?)?], 1)?
        } else {
            agent
        };
        // relations: pairs[b, i, j] = [x_i, x_j], node i receives; (b, n, n, 2d) -> (b, n, n, e)
        // (contiguous: candle's cat of broadcast views is strided, which its matmul rejects)
        let receivers = nodes.unsqueeze(2)?.broadcast_as((b, n, n, d))?.contiguous()?;
        let senders = nodes.unsqueeze(1)?.broadcast_as((b, n, n, d))?.contiguous()?;
        let pairs = Tensor::cat(&[&receivers, &senders], 3)?;
        let rel = self.rel_cores.forward(&pairs)?;
        // (b, n, n, 1): both ends real and i != j
        let off_diagonal =
            (Tensor::ones((n, n), nodes.dtype(), nodes.device())? - Tensor::eye(n, nodes.dtype(), nodes.device())?)?;
        let pair_mask =
            mask.unsqueeze(2)?.broadcast_mul(&mask.unsqueeze(1)?)?.broadcast_mul(&off_diagonal)?.unsqueeze(3)?;
        // (b, n, e)
        let rel = rel.broadcast_mul(&pair_mask)?.sum(2)?;
        let affected = self.affector.forward(&(selfs + rel)?)?;
        masked_mean(&affected, &mask)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    fn net(varmap: &VarMap) -> InteractionNetwork {
        let cfg = InteractionNetworkConfig { node_dim: 4, embedding_dim: 6 };
        InteractionNetwork::new(&cfg, VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu)).unwrap()
    }

    #[test]
    fn parameter_names_follow_the_reference() {
        let varmap = VarMap::new();
        net(&varmap);
        let data = varmap.data().lock().unwrap();
        assert_eq!(data.len(), 16);
        assert_eq!(data["rel_cores.0.weight"].dims(), &[6, 8]);
        assert_eq!(data["self_cores_agent.1.weight"].dims(), &[6, 6]);
        assert!(data.contains_key("self_cores_box.0.bias") && data.contains_key("affector.1.bias"));
    }

    #[test]
    fn a_single_node_graph_is_the_affected_agent_alone() {
        let varmap = VarMap::new();
        let net = net(&varmap);
        let x = Tensor::rand(0f32, 1f32, (3, 1, 4), &Device::Cpu).unwrap();
        let mask = Tensor::ones((3, 1), DType::F32, &Device::Cpu).unwrap();
        let got = net.forward(&x, &mask).unwrap();
        let want = net.affector.forward(&net.self_cores_agent.forward(&x).unwrap()).unwrap().squeeze(1).unwrap();
        let err = (got - want).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(err < 1e-6, "{err}");
    }

    #[test]
    fn bad_shapes_and_empty_graphs_are_input_errors() {
        let varmap = VarMap::new();
        let net = net(&varmap);
        let dev = Device::Cpu;
        let x = Tensor::zeros((2, 3, 4), DType::F32, &dev).unwrap();
        let bad_x = Tensor::zeros((2, 3, 5), DType::F32, &dev).unwrap();
        let mask = Tensor::ones((2, 3), DType::F32, &dev).unwrap();
        assert!(matches!(net.forward(&bad_x, &mask), Err(VirlError::InvalidInput(_))));
        assert!(matches!(net.forward(&x, &mask.narrow(1, 0, 2).unwrap()), Err(VirlError::InvalidInput(_))));
        let empty = Tensor::new(&[[1f32, 1., 1.], [0., 0., 0.]], &dev).unwrap();
        assert!(matches!(net.forward(&x, &empty), Err(VirlError::InvalidInput(_))));
        let bad = InteractionNetworkConfig { node_dim: 4, embedding_dim: 0 };
        assert!(matches!(bad.validate(), Err(VirlError::InvalidConfig(_))));
    }

    #[test]
    fn config_round_trips_through_json_and_rejects_unknown_fields() {
        let cfg = InteractionNetworkConfig::default();
        let back: InteractionNetworkConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        let err = serde_json::from_str::<InteractionNetworkConfig>(r#"{"node_dim":4,"embedding_dim":8,"x":1}"#);
        assert!(err.is_err());
    }
}

//! [`VirlEncoder`]: the visual graph encoder phi_vg of section 3.2.
//!
//! graphify output -> one shared [`ResNet`] pass per object node -> [`GraphTransformer`]
//! (TransformerConv layers, mean pooling, projection) -> one embedding per frame.

use candle_core::{DType, Module, Tensor};
use candle_nn::VarBuilder;

use crate::error::{Result, VirlError};
use crate::featurize::GraphBatch;
use crate::methods::VirlConfig;
use crate::nn::GraphTransformer;
use crate::nn::ResNet;
use crate::nn::ResNetInference;

/// The visual graph encoder; parameters under `resnet.*` (torchvision names) and `graph.*`.
#[derive(Debug, Clone)]
pub struct VirlEncoder {
    resnet: ResNet,
    graph: GraphTransformer,
    feature_dim: usize,
    image_size_px: usize,
}

impl VirlEncoder {
    /// Builds the encoder described by `cfg`.
    pub fn new(cfg: &VirlConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let feature_dim = cfg.resnet.feature_dim();
        Ok(Self {
            resnet: ResNet::new(&cfg.resnet, vb.pp("resnet"))?,
            graph: GraphTransformer::new(&cfg.graph, feature_dim, vb.pp("graph"))?,
            feature_dim,
            image_size_px: cfg.image_size_px,
        })
    }

    /// Node features from the shared ResNet, padded: `(b, n_max, feature_dim)`.
    pub fn node_features(&self, batch: &GraphBatch) -> Result<Tensor> {
        let (_, _, h, w) = batch.node_images.dims4()?;
        if (h, w) != (self.image_size_px, self.image_size_px) {
            return Err(VirlError::input(format!(
                "frames are {h}x{w}, the encoder expects {0}x{0}",
                self.image_size_px
            )));
        }
        // (total, f)
        let feats = self.resnet.forward(&batch.node_images)?;
        self.pad_node_features(&feats, batch)
    }

    /// Length of a node's ResNet feature vector.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// The ResNet's inference engine over the parameters' current values (BatchNorm folded,
    /// masked-window convolutions; CPU).
    pub fn resnet_inference(&self) -> Result<ResNetInference> {
        ResNetInference::new(&self.resnet)
    }

    /// Real nodes' features `(total, f)` padded to `(b, n_max, f)` (one zero row for padding slots).
    fn pad_node_features(&self, feats: &Tensor, batch: &GraphBatch) -> Result<Tensor> {
        let zero = Tensor::zeros((1, self.feature_dim), DType::F32, feats.device())?;
        let feats = Tensor::cat(&[feats, &zero], 0)?;
        let (b, n) = (batch.len(), batch.n_max());
        Ok(feats.index_select(&batch.node_index, 0)?.reshape((b, n, self.feature_dim))?)
    }

    /// One embedding per graph: `(b, embedding_dim)`.
    pub fn forward(&self, batch: &GraphBatch) -> Result<Tensor> {
        let x = self.node_features(batch)?;
        self.graph.forward(&x, &batch.edge_attr, &batch.node_mask)
    }

    /// [`VirlEncoder::forward`] from the real nodes' ResNet features `(total, feature_dim)`
    /// (node order of `batch`, whose `node_images` are not read).
    pub fn forward_from_node_features(&self, feats: &Tensor, batch: &GraphBatch) -> Result<Tensor> {
        let x = self.pad_node_features(feats, batch)?;
        self.graph.forward(&x, &batch.edge_attr, &batch.node_mask)
    }
}

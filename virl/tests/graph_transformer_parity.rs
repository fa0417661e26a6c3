//! Graph transformer parity with torch_geometric: fixture from
//! `tests/fixtures/gen_graph_transformer.py`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use virl::{GraphTransformer, GraphTransformerConfig, TransformerConv, TransformerConvConfig};

struct Fixture {
    vb: VarBuilder<'static>,
    cases: HashMap<String, serde_json::Value>,
    sizes: Vec<usize>,
}

fn load() -> Fixture {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/graph_transformer.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    let cases = serde_json::from_str(&meta["cases"]).unwrap();
    let sizes = serde_json::from_str(&meta["sizes"]).unwrap();
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &Device::Cpu).unwrap();
    Fixture { vb, cases, sizes }
}

/// The rows of real nodes of a padded `(b, n_max, d)` tensor, concatenated: `(total, d)`.
fn real_rows(padded: &Tensor, sizes: &[usize]) -> Tensor {
    let rows: Vec<Tensor> =
        sizes.iter().enumerate().map(|(g, &n)| padded.get(g).unwrap().narrow(0, 0, n).unwrap()).collect();
    Tensor::cat(&rows, 0).unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn transformer_conv_matches_torch_geometric_for_concat_mean_and_wide_edges() {
    let fx = load();
    let x = fx.vb.get_unchecked("x_dense").unwrap();
    let mask = fx.vb.get_unchecked("node_mask").unwrap();
    for name in ["concat", "mean", "edge3"] {
        let c = &fx.cases[name];
        let edge_dim = c["edge_dim"].as_u64().unwrap() as usize;
        let cfg = TransformerConvConfig {
            in_channels: 6,
            out_channels: c["head_dim"].as_u64().unwrap() as usize,
            heads: c["heads"].as_u64().unwrap() as usize,
            concat: c["concat"].as_bool().unwrap(),
            root_weight: true,
            edge_dim,
        };
        let conv = TransformerConv::new(&cfg, fx.vb.pp(name)).unwrap();
        let edges = fx.vb.get_unchecked(&format!("edge_dense{edge_dim}")).unwrap();
        let got = real_rows(&conv.forward(&x, &edges, &mask).unwrap(), &fx.sizes);
        let want = fx.vb.get_unchecked(&format!("{name}.out")).unwrap();
        let err = max_abs_diff(&got, &want);
        assert!(err < 1e-5, "{name}: max |diff| {err}");
    }
}

#[test]
fn graph_transformer_stack_with_mean_pool_matches_torch_geometric() {
    let fx = load();
    let c = &fx.cases["stack"];
    let cfg = GraphTransformerConfig {
        layers: c["layers"].as_u64().unwrap() as usize,
        heads: c["heads"].as_u64().unwrap() as usize,
        head_dim: c["head_dim"].as_u64().unwrap() as usize,
        concat: c["concat"].as_bool().unwrap(),
        root_weight: true,
        edge_dim: 1,
        embedding_dim: c["embedding_dim"].as_u64().unwrap() as usize,
    };
    let net = GraphTransformer::new(&cfg, 6, fx.vb.pp("stack")).unwrap();
    let got = net
        .forward(
            &fx.vb.get_unchecked("x_dense").unwrap(),
            &fx.vb.get_unchecked("edge_dense1").unwrap(),
            &fx.vb.get_unchecked("node_mask").unwrap(),
        )
        .unwrap();
    let want = fx.vb.get_unchecked("stack.out").unwrap();
    let err = max_abs_diff(&got, &want);
    assert!(err < 1e-5, "stack: max |diff| {err}");
}

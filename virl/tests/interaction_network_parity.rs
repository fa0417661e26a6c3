//! GraphIRL interaction network parity with a torch twin of the reference: fixture from
//! `tests/fixtures/gen_interaction_network.py`.

mod common;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use virl::{InteractionNetwork, InteractionNetworkConfig};

struct Fixture {
    vb: VarBuilder<'static>,
    embedding_dim: usize,
    sizes: Vec<usize>,
}

fn load() -> Fixture {
    let (vb, meta) = common::safetensors_fixture("interaction_network.safetensors");
    let embedding_dim = serde_json::from_str(&meta["embedding_dim"]).unwrap();
    let sizes = serde_json::from_str(&meta["sizes"]).unwrap();
    Fixture { vb, embedding_dim, sizes }
}

impl Fixture {
    fn get(&self, name: &str) -> Tensor {
        self.vb.get_unchecked(name).unwrap()
    }

    fn cfg(&self) -> InteractionNetworkConfig {
        InteractionNetworkConfig { node_dim: 4, embedding_dim: self.embedding_dim }
    }

    /// The network with the fixture's weights as trainable variables, and their map.
    fn trainable(&self) -> (VarMap, InteractionNetwork) {
        let varmap = VarMap::new();
        let net =
            InteractionNetwork::new(&self.cfg(), VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        for (name, var) in varmap.data().lock().unwrap().iter() {
            var.set(&self.get(name)).unwrap();
        }
        (varmap, net)
    }
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn four_node_frames_match_the_reference_forward() {
    let fx = load();
    let net = InteractionNetwork::new(&fx.cfg(), fx.vb.clone()).unwrap();
    let x = fx.get("four.x");
    let mask = Tensor::ones((x.dim(0).unwrap(), 4), DType::F32, &Device::Cpu).unwrap();
    let err = max_abs_diff(&net.forward(&x, &mask).unwrap(), &fx.get("four.out"));
    assert!(err < 1e-5, "max |diff| {err}");
}

#[test]
fn four_node_gradients_match_for_the_input_and_two_weights() {
    let fx = load();
    let (varmap, net) = fx.trainable();
    let x = Var::from_tensor(&fx.get("four.x")).unwrap();
    let mask = Tensor::ones((x.dim(0).unwrap(), 4), DType::F32, &Device::Cpu).unwrap();
    let out = net.forward(x.as_tensor(), &mask).unwrap();
    let grads = (out * fx.get("four.r")).unwrap().sum_all().unwrap().backward().unwrap();
    let err = max_abs_diff(grads.get(&x).unwrap(), &fx.get("four.grad_x"));
    assert!(err < 1e-5, "d/dx: max |diff| {err}");
    let data = varmap.data().lock().unwrap();
    for (key, want) in [("rel_cores.0.weight", "four.grad_rel_w0"), ("self_cores_agent.0.weight", "four.grad_agent_w0")]
    {
        let err = max_abs_diff(grads.get(&data[key]).unwrap(), &fx.get(want));
        assert!(err < 1e-5, "d/d {key}: max |diff| {err}");
    }
}

#[test]
fn a_padded_batch_of_2_3_and_4_nodes_gives_each_graph_what_it_gives_alone() {
    let fx = load();
    let net = InteractionNetwork::new(&fx.cfg(), fx.vb.clone()).unwrap();
    let x = fx.get("padded.x");
    let mask = fx.get("padded.mask");
    let want = fx.get("padded.out");
    let err = max_abs_diff(&net.forward(&x, &mask).unwrap(), &want);
    assert!(err < 1e-5, "zero padding: max |diff| {err}");
    // the padding rows' values do not matter
    let noise = (Tensor::randn(0f32, 100f32, x.dims(), &Device::Cpu).unwrap()
        * (1.0 - mask.unsqueeze(2).unwrap().broadcast_as(x.dims()).unwrap()).unwrap())
    .unwrap();
    let err = max_abs_diff(&net.forward(&(&x + noise).unwrap(), &mask).unwrap(), &want);
    assert!(err < 1e-5, "noisy padding: max |diff| {err}");
    // and each graph alone, cut to its own node count, agrees with the padded batch
    for (g, &n) in fx.sizes.iter().enumerate() {
        let xg = x.narrow(0, g, 1).unwrap().narrow(1, 0, n).unwrap();
        let mg = Tensor::ones((1, n), DType::F32, &Device::Cpu).unwrap();
        let err = max_abs_diff(&net.forward(&xg, &mg).unwrap(), &want.narrow(0, g, 1).unwrap());
        assert!(err < 1e-5, "graph {g} alone ({n} nodes): max |diff| {err}");
    }
}

#[test]
fn padded_batch_input_gradient_matches_and_is_zero_on_padding() {
    let fx = load();
    let net = InteractionNetwork::new(&fx.cfg(), fx.vb.clone()).unwrap();
    let x = Var::from_tensor(&fx.get("padded.x")).unwrap();
    let out = net.forward(x.as_tensor(), &fx.get("padded.mask")).unwrap();
    let grads = (out * fx.get("padded.r")).unwrap().sum_all().unwrap().backward().unwrap();
    let g = grads.get(&x).unwrap();
    let err = max_abs_diff(g, &fx.get("padded.grad_x"));
    assert!(err < 1e-5, "max |diff| {err}");
    let on_padding = g.broadcast_mul(&(1.0 - fx.get("padded.mask")).unwrap().unsqueeze(2).unwrap()).unwrap();
    assert_eq!(on_padding.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap(), 0.0);
}

//! LIFS U-Net decoder, ResNet stage features and bilinear interpolation parity with a torch twin
//! of XIRL's reference: fixture from `tests/fixtures/gen_unet_decoder.py`.

mod common;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use virl::{interpolate_bilinear, ResNet, ResNetConfig, UNetDecoder, UNetDecoderConfig};

struct Fixture {
    vb: VarBuilder<'static>,
    resnet: ResNetConfig,
    interp_sizes: Vec<(usize, usize)>,
}

fn load() -> Fixture {
    let (vb, meta) = common::safetensors_fixture("unet_decoder.safetensors");
    let resnet = serde_json::from_str(&meta["resnet"]).unwrap();
    let interp_sizes = serde_json::from_str(&meta["interp_sizes"]).unwrap();
    Fixture { vb, resnet, interp_sizes }
}

impl Fixture {
    fn get(&self, name: &str) -> Tensor {
        self.vb.get_unchecked(name).unwrap()
    }

    fn stages(&self, case: &str) -> Vec<Tensor> {
        (0..=self.resnet.widths.len()).map(|i| self.get(&format!("{case}.stage{i}"))).collect()
    }

    /// ResNet and decoder with the fixture's weights as variables (the decoder's running
    /// statistics change in training mode, so every test builds its own).
    fn models(&self) -> (VarMap, ResNet, UNetDecoder) {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let resnet = ResNet::new(&self.resnet, vb.clone()).unwrap();
        let decoder = UNetDecoder::new(&UNetDecoderConfig::for_resnet(&self.resnet), vb).unwrap();
        for (name, var) in varmap.data().lock().unwrap().iter() {
            var.set(&self.get(&format!("model.{name}"))).unwrap();
        }
        (varmap, resnet, decoder)
    }
}

/// Largest |a - b| / max(1, |b|).
fn max_rel_err(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    a.iter().zip(&b).map(|(x, y)| (x - y).abs() / y.abs().max(1.0)).fold(0.0, f32::max)
}

/// max |a - b| / max |b|.
fn max_err_of_scale(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    diff / b.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1.0)
}

fn weighted_sum(out: &Tensor, r: &Tensor) -> Tensor {
    (out * r).unwrap().sum_all().unwrap()
}

#[test]
fn resnet_stage_features_and_head_match_torchvision_layers() {
    let fx = load();
    let (_, resnet, _) = fx.models();
    let stages = resnet.forward_stages(&fx.get("full.x")).unwrap();
    for (i, (got, want)) in stages.iter().zip(fx.stages("full")).enumerate() {
        let err = max_rel_err(got, &want);
        assert!(err < 1e-5, "stage {i}: {err}");
    }
    let err = max_rel_err(&resnet.head(stages.last().unwrap()).unwrap(), &fx.get("full.embs"));
    assert!(err < 1e-5, "head: {err}");
}

#[test]
fn reconstruction_and_image_gradient_match_through_resnet_and_decoder() {
    let fx = load();
    let (varmap, resnet, decoder) = fx.models();
    let x = Var::from_tensor(&fx.get("full.x")).unwrap();
    let out = decoder.forward(&resnet.forward_stages(x.as_tensor()).unwrap(), true).unwrap();
    assert_eq!(out.dims(), &[2, 3, 10, 10]);
    let err = max_rel_err(&out, &fx.get("full.out"));
    assert!(err < 1e-5, "output: {err}");
    let grads = weighted_sum(&out, &fx.get("full.r")).backward().unwrap();
    let err = max_rel_err(grads.get(&x).unwrap(), &fx.get("full.grad_x"));
    assert!(err < 1e-5, "d/d image: {err}");
    // this gradient sums many terms through a BatchNorm over 8 values per channel; its entries
    // reach 250 and torch's own f32 result differs from f64 by 1.8e-4, so compare to its scale
    let data = varmap.data().lock().unwrap();
    let err = max_err_of_scale(grads.get(&data["up1.conv.0.weight"]).unwrap(), &fx.get("full.grad_up1_w0"));
    assert!(err < 1e-5, "d/d up1.conv.0.weight: {err}");
    // training mode updated the running statistics as torch does
    for stat in ["running_mean", "running_var"] {
        let err =
            max_rel_err(data[&format!("up1.conv.1.{stat}")].as_tensor(), &fx.get(&format!("full.up1_bn1_{stat}")));
        assert!(err < 1e-5, "{stat}: {err}");
    }
}

#[test]
fn odd_sizes_pad_and_crop_like_torch_in_train_and_eval_mode() {
    let fx = load();
    let (_, _, decoder) = fx.models();
    let stages: Vec<Var> = fx.stages("odd").iter().map(|t| Var::from_tensor(t).unwrap()).collect();
    let inputs: Vec<Tensor> = stages.iter().map(|v| v.as_tensor().clone()).collect();
    // eval first: the training-mode forward below changes the running statistics
    let err = max_rel_err(&decoder.forward(&inputs, false).unwrap(), &fx.get("odd.out_eval"));
    assert!(err < 1e-5, "eval output: {err}");
    let out = decoder.forward(&inputs, true).unwrap();
    let err = max_rel_err(&out, &fx.get("odd.out"));
    assert!(err < 1e-5, "train output: {err}");
    let grads = weighted_sum(&out, &fx.get("odd.r")).backward().unwrap();
    assert!(grads.get(&stages[0]).is_none(), "the stem is not used");
    for (i, stage) in stages.iter().enumerate().skip(1) {
        let err = max_rel_err(grads.get(stage).unwrap(), &fx.get(&format!("odd.grad_stage{i}")));
        assert!(err < 1e-5, "d/d stage {i}: {err}");
    }
}

#[test]
fn bilinear_interpolation_matches_torch_with_and_without_aligned_corners() {
    let fx = load();
    let x = Var::from_tensor(&fx.get("interp.x")).unwrap();
    for (align, name) in [(true, "corners"), (false, "half")] {
        for &(h, w) in &fx.interp_sizes {
            let key = format!("interp.{name}_{h}x{w}");
            let y = interpolate_bilinear(x.as_tensor(), (h, w), align).unwrap();
            let err = max_rel_err(&y, &fx.get(&format!("{key}.out")));
            assert!(err < 1e-5, "{key}: {err}");
            let grads = weighted_sum(&y, &fx.get(&format!("{key}.r"))).backward().unwrap();
            let err = max_rel_err(grads.get(&x).unwrap(), &fx.get(&format!("{key}.grad")));
            assert!(err < 1e-5, "{key} gradient: {err}");
        }
    }
}

//! ResNet parity with torch: fixtures written by `tests/fixtures/gen_resnet.py`.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use virl::{ResNet, ResNetConfig};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

/// Largest |a - b| / max(1, |b|).
fn max_rel_err(a: &Tensor, b: &Tensor) -> f32 {
    let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(a.len(), b.len());
    a.iter().zip(&b).map(|(x, y)| (x - y).abs() / y.abs().max(1.0)).fold(0.0, f32::max)
}

/// Loads the fixture, runs the Rust ResNet with and without `fc`, compares to torch's outputs.
fn check_parity(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let cfg_json = meta.metadata().as_ref().unwrap()["config"].clone();
    let cfg: ResNetConfig = serde_json::from_str(&cfg_json).unwrap();
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &Device::Cpu).unwrap();
    let x = vb.get_unchecked("input").unwrap();
    let want_features = vb.get_unchecked("features").unwrap();
    let want_logits = vb.get_unchecked("logits").unwrap();

    let with_fc = ResNet::new(&cfg, vb.pp("model")).unwrap();
    let logits = with_fc.forward(&x).unwrap();
    assert_eq!(logits.dims(), want_logits.dims());
    let err = max_rel_err(&logits, &want_logits);
    assert!(err < 1e-4, "logits differ from torch by {err}");

    let cfg_no_fc = ResNetConfig { num_classes: None, ..cfg };
    let no_fc = ResNet::new(&cfg_no_fc, vb.pp("model")).unwrap();
    let features = no_fc.forward(&x).unwrap();
    assert_eq!(features.dims(), want_features.dims());
    let err = max_rel_err(&features, &want_features);
    assert!(err < 1e-4, "features differ from torch by {err}");
}

#[test]
fn narrow_resnet_matches_torchvision_basic_blocks() {
    check_parity(&fixture("resnet_small.safetensors"));
}

#[test]
#[ignore = "needs VIRL_RESNET18_FIXTURE from gen_resnet.py --full"]
fn full_resnet18_matches_torchvision() {
    let path = std::env::var("VIRL_RESNET18_FIXTURE").expect(
        "set VIRL_RESNET18_FIXTURE to the file written by \
         `python virl/tests/fixtures/gen_resnet.py --full OUT`",
    );
    check_parity(Path::new(&path));
}

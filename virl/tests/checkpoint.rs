//! Checkpoint save/load: round trip, atomic write, and one typed error per kind of damage.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module};
use candle_nn::VarBuilder;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use virl::{
    Checkpoint, FrameRef, MethodConfig, MethodName, MissedDetections, Preset, ResNet, ResNetConfig, VirlConfig,
    VirlError,
};

fn tiny() -> MethodConfig {
    MethodConfig::preset(MethodName::Virl, Preset::Tiny)
}

fn saved(dir: &Path) -> (Checkpoint, PathBuf) {
    let ckpt = Checkpoint::init(&tiny(), &Device::Cpu).unwrap();
    let path = dir.join("model.safetensors");
    ckpt.save(&path).unwrap();
    (ckpt, path)
}

/// Rewrites a checkpoint file through `edit`, which may drop, add or replace tensors.
fn rewrite(path: &Path, edit: impl FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>)) {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut items: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> =
        st.tensors().into_iter().map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect();
    edit(&mut items);
    let views: Vec<(String, TensorView)> =
        items.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
    let out = safetensors::serialize(views, meta.metadata().clone()).unwrap();
    std::fs::write(path, out).unwrap();
}

#[test]
fn save_then_load_restores_config_and_every_tensor_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (ckpt, path) = saved(dir.path());
    let back = Checkpoint::load(&path, &Device::Cpu).unwrap();
    assert_eq!(back.config, ckpt.config);
    assert_eq!(Checkpoint::read_config(&path).unwrap(), ckpt.config);
    {
        let a = ckpt.varmap.data().lock().unwrap();
        let b = back.varmap.data().lock().unwrap();
        assert_eq!(a.len(), b.len());
        for (name, var) in a.iter() {
            let x = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let y = b[name].as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert_eq!(x, y, "{name}");
        }
    }
    // the same embeddings from both models
    let scenes = [common::scene(32, 0.0, 2), common::scene(32, 0.5, 2)];
    let frames: Vec<FrameRef> = scenes.iter().map(|(f, b)| FrameRef { rgb_hw3: f, boxes: b }).collect();
    let embed = |c: &Checkpoint| {
        let e = c.model().unwrap().embed(&frames, &mut MissedDetections::none()).unwrap();
        e.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    assert_eq!(embed(&ckpt), embed(&back));
}

#[test]
fn save_replaces_atomically_and_leaves_no_temporary_file() {
    let dir = tempfile::tempdir().unwrap();
    let (_, path) = saved(dir.path());
    let mut other_cfg = tiny();
    other_cfg.objective_mut().reconstruction_weight = 0.5;
    Checkpoint::init(&other_cfg, &Device::Cpu).unwrap().save(&path).unwrap();
    assert_eq!(Checkpoint::read_config(&path).unwrap().objective().reconstruction_weight, 0.5);
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("model.safetensors")]);
    // a save into a missing folder fails with an i/o error and writes nothing
    let ckpt = Checkpoint::init(&tiny(), &Device::Cpu).unwrap();
    let bad = dir.path().join("missing/model.safetensors");
    assert!(matches!(ckpt.save(&bad), Err(VirlError::Io { .. })));
    assert!(!bad.exists());
}

#[test]
fn a_missing_tensor_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (_, path) = saved(dir.path());
    rewrite(&path, |items| items.retain(|(n, ..)| n != "encoder.graph.head.bias"));
    match Checkpoint::load(&path, &Device::Cpu) {
        Err(VirlError::CheckpointMissingTensor { name, .. }) => {
            assert_eq!(name, "encoder.graph.head.bias")
        }
        other => panic!("expected a missing-tensor error, got {other:?}"),
    }
}

#[test]
fn a_wrong_shape_is_named_with_both_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let (_, path) = saved(dir.path());
    rewrite(&path, |items| {
        let t = items.iter_mut().find(|(n, ..)| n == "decoder.fc.bias").unwrap();
        let len = t.2[0];
        t.2 = vec![len / 2, 2];
    });
    match Checkpoint::load(&path, &Device::Cpu) {
        Err(VirlError::CheckpointShapeMismatch { name, expected, found, .. }) => {
            assert_eq!(name, "decoder.fc.bias");
            assert_eq!(expected.len(), 1);
            assert_eq!(found, vec![expected[0] / 2, 2]);
        }
        other => panic!("expected a shape error, got {other:?}"),
    }
}

#[test]
fn a_wrong_dtype_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (_, path) = saved(dir.path());
    rewrite(&path, |items| {
        let t = items.iter_mut().find(|(n, ..)| n == "encoder.resnet.bn1.running_var").unwrap();
        let as_f64: Vec<u8> =
            t.3.chunks(4).flat_map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])).to_le_bytes()).collect();
        t.1 = Dtype::F64;
        t.3 = as_f64;
    });
    match Checkpoint::load(&path, &Device::Cpu) {
        Err(VirlError::CheckpointDtypeMismatch { name, expected, found, .. }) => {
            assert_eq!(name, "encoder.resnet.bn1.running_var");
            assert_eq!((expected.as_str(), found.as_str()), ("f32", "f64"));
        }
        other => panic!("expected a dtype error, got {other:?}"),
    }
}

#[test]
fn a_truncated_file_is_reported_as_corrupt() {
    let dir = tempfile::tempdir().unwrap();
    let (_, path) = saved(dir.path());
    let bytes = std::fs::read(&path).unwrap();
    for keep in [bytes.len() - 1, bytes.len() / 2, 5] {
        std::fs::write(&path, &bytes[..keep]).unwrap();
        let err = Checkpoint::load(&path, &Device::Cpu).unwrap_err();
        assert!(matches!(err, VirlError::CheckpointCorrupt { .. }), "{keep} bytes: {err}");
    }
}

#[test]
fn an_unexpected_tensor_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (_, path) = saved(dir.path());
    rewrite(&path, |items| {
        items.push(("encoder.graph.extra".into(), Dtype::F32, vec![1], vec![0; 4]));
    });
    match Checkpoint::load(&path, &Device::Cpu) {
        Err(VirlError::CheckpointUnexpectedTensor { name, .. }) => {
            assert_eq!(name, "encoder.graph.extra")
        }
        other => panic!("expected an unexpected-tensor error, got {other:?}"),
    }
}

#[test]
fn a_file_without_a_valid_config_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plain.safetensors");
    let data = [0u8; 8];
    let view = TensorView::new(Dtype::F32, vec![2], &data).unwrap();
    std::fs::write(&path, safetensors::serialize([("x", view.clone())], None).unwrap()).unwrap();
    assert!(matches!(Checkpoint::load(&path, &Device::Cpu), Err(VirlError::CheckpointConfig { .. })));
    let meta = HashMap::from([
        ("format".to_string(), Checkpoint::FORMAT.to_string()),
        ("config".to_string(), "{\"image_size_px\": 3}".to_string()),
    ]);
    std::fs::write(&path, safetensors::serialize([("x", view)], Some(meta)).unwrap()).unwrap();
    assert!(matches!(Checkpoint::load(&path, &Device::Cpu), Err(VirlError::CheckpointConfig { .. })));
    let missing = dir.path().join("nope.safetensors");
    assert!(matches!(Checkpoint::load(&missing, &Device::Cpu), Err(VirlError::Io { .. })));
}

#[test]
fn torchvision_resnet_weights_import_into_the_encoder() {
    // the committed narrow-ResNet fixture, in torchvision's state_dict names
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/resnet_small.safetensors");
    let bytes = std::fs::read(&fixture).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut resnet: ResNetConfig = serde_json::from_str(&meta.metadata().as_ref().unwrap()["config"]).unwrap();
    resnet.num_classes = None;
    // strip the fixture's "model." prefix into a plain torchvision-style file
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let views: Vec<(String, TensorView)> =
        st.tensors().into_iter().filter_map(|(n, v)| n.strip_prefix("model.").map(|k| (k.to_string(), v))).collect();
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("resnet.safetensors");
    std::fs::write(&weights, safetensors::serialize(views, None).unwrap()).unwrap();

    let mut cfg = VirlConfig::preset(Preset::Tiny);
    cfg.resnet = resnet.clone();
    let ckpt = Checkpoint::init(&MethodConfig::Virl(cfg), &Device::Cpu).unwrap();
    ckpt.load_pretrained_resnet(&weights).unwrap();
    let vb = VarBuilder::from_varmap(&ckpt.varmap, DType::F32, &Device::Cpu);
    let net = ResNet::new(&resnet, vb.pp("encoder").pp("resnet")).unwrap();
    let fx = VarBuilder::from_buffered_safetensors(bytes, DType::F32, &Device::Cpu).unwrap();
    let got = net.forward(&fx.get_unchecked("input").unwrap()).unwrap();
    let want = fx.get_unchecked("features").unwrap();
    let err = (got - want).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
    assert!(err < 1e-4, "{err}");

    // a ResNet of another size does not fit: a typed shape error
    let ckpt = Checkpoint::init(&tiny(), &Device::Cpu).unwrap();
    assert!(matches!(ckpt.load_pretrained_resnet(&weights), Err(VirlError::CheckpointShapeMismatch { .. })));
}

#[test]
fn seeded_init_is_reproducible_and_seed_dependent() {
    let cfg = tiny();
    let flat = |c: &Checkpoint| -> Vec<(String, Vec<f32>)> {
        let data = c.varmap.data().lock().unwrap();
        let mut v: Vec<_> = data
            .iter()
            .map(|(k, t)| (k.clone(), t.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    };
    let a = flat(&Checkpoint::init_seeded(&cfg, &Device::Cpu, 3).unwrap());
    let b = flat(&Checkpoint::init_seeded(&cfg, &Device::Cpu, 3).unwrap());
    let c = flat(&Checkpoint::init_seeded(&cfg, &Device::Cpu, 4).unwrap());
    assert_eq!(a, b);
    let differs: Vec<&str> = a.iter().zip(&c).filter(|(x, y)| x.1 != y.1).map(|(x, _)| x.0.as_str()).collect();
    assert!(differs.contains(&"encoder.resnet.conv1.weight"));
    assert!(differs.contains(&"decoder.fc.bias"));
    // BatchNorm constants are untouched
    let find = |name: &str| a.iter().find(|(k, _)| k == name).unwrap().1.clone();
    assert!(find("encoder.resnet.bn1.weight").iter().all(|&x| x == 1.0));
    assert!(find("encoder.resnet.bn1.running_var").iter().all(|&x| x == 1.0));
    // Kaiming scale: conv1 has fan_in 3 * 7 * 7 = 147, std sqrt(2 / 147) ~ 0.117
    let w = find("encoder.resnet.conv1.weight");
    let std = (w.iter().map(|x| x * x).sum::<f32>() / w.len() as f32).sqrt();
    assert!((std - (2f32 / 147.0).sqrt()).abs() < 0.03, "std {std}");
}

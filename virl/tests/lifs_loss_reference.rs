//! LIFS loss, its reconstruction target and the bilinear resize against an independent float64
//! transcription of XIRL's `trainers/lifs.py` and torch's `F.interpolate`:
//! `tests/fixtures/gen_tcn_lifs.py` -> `tests/fixtures/tcn_lifs_reference.json`.

mod common;

use candle_core::{Device, Tensor, Var};
use serde_json::Value;
use virl::{interpolate_bilinear, LifsConfig, LifsLoss};

use common::{floats, usizes};

fn fixture() -> Value {
    common::json_fixture("tcn_lifs_reference.json")
}

fn assert_close(name: &str, what: &str, got: &[f32], want: &[f32], rel: f32) {
    assert_eq!(got.len(), want.len(), "{name}: {what} length");
    let scale = want.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
    for (k, (a, w)) in got.iter().zip(want).enumerate() {
        assert!((a - w).abs() <= rel * scale, "{name}: {what}[{k}] {a} vs {w}");
    }
}

/// u8-like values in `[0, 1]`, as the generator's `pattern`: `((k * mul + add) % 256) / 255`.
fn pattern(n: usize, mul: u64, add: u64) -> Vec<f32> {
    (0..n as u64).map(|k| ((k * mul + add) % 256) as f32 / 255.0).collect()
}

#[test]
fn lifs_loss_and_gradient_match_the_xirl_reference() {
    let doc = fixture();
    let cases = doc["lifs"].as_array().unwrap();
    assert_eq!(cases.len(), 3);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let cfg = LifsConfig { temperature: case["temperature"].as_f64().unwrap() };
        let shape = usizes(&case["shape"]);
        let embs = Var::from_vec(floats(&case["embs"]), (shape[0], shape[1], shape[2]), &Device::Cpu).unwrap();
        let loss = LifsLoss::new(&cfg).forward(embs.as_tensor()).unwrap();
        let got = loss.to_scalar::<f32>().unwrap() as f64;
        let want = case["loss"].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "{name}: loss {got} vs reference {want}");
        let g = loss.backward().unwrap().get(&embs).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_close(name, "grad", &g, &floats(&case["grad"]), 1e-4);
    }
}

#[test]
fn bilinear_resize_and_its_gradient_match_torch_interpolate_align_corners() {
    let doc = fixture();
    let cases = doc["resize"].as_array().unwrap();
    assert_eq!(cases.len(), 4);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let s = usizes(&case["shape"]);
        let out_hw = usizes(&case["out_hw"]);
        let x = Var::from_vec(floats(&case["x"]), (s[0], s[1], s[2], s[3]), &Device::Cpu).unwrap();
        let out = interpolate_bilinear(x.as_tensor(), (out_hw[0], out_hw[1]), true).unwrap();
        assert_eq!(out.dims(), [s[0], s[1], out_hw[0], out_hw[1]], "{name}");
        assert_close(name, "out", &out.flatten_all().unwrap().to_vec1::<f32>().unwrap(), &floats(&case["out"]), 1e-5);
        let w = Tensor::from_vec(floats(&case["weights"]), out.dims(), &Device::Cpu).unwrap();
        let grads = (out * w).unwrap().sum_all().unwrap().backward().unwrap();
        let g = grads.get(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_close(name, "grad", &g, &floats(&case["grad"]), 1e-5);
    }
}

#[test]
fn lifs_reconstruction_loss_matches_the_xirl_reference() {
    let doc = fixture();
    let cases = doc["reconstruction"].as_array().unwrap();
    assert_eq!(cases.len(), 2);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let s = usizes(&case["shape"]); // (b, t, 3, h, h)
        let sh = usizes(&case["recon_hw"])[0];
        let (b, t, c, h) = (s[0], s[1], s[2], s[3]);
        let frames = Tensor::from_vec(pattern(b * t * c * h * h, 7919, 13), (b, t, c, h, h), &Device::Cpu).unwrap();
        let recon = Tensor::from_vec(pattern(b * t * c * sh * sh, 104729, 7), (b, t, c, sh, sh), &Device::Cpu).unwrap();
        // the objective's rec term against the model's target: MSE to the frames resized bilinearly
        let flat = interpolate_bilinear(&frames.reshape((b * t, c, h, h)).unwrap(), (sh, sh), true).unwrap();
        let loss = (recon.reshape((b * t, c, sh, sh)).unwrap() - &flat).unwrap().sqr().unwrap().mean_all().unwrap();
        let got = loss.to_scalar::<f32>().unwrap() as f64;
        let want = case["loss"].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "{name}: loss {got} vs reference {want}");
        // the target itself, at the generator's stride
        let target = flat;
        let stride = case["target_stride"].as_u64().unwrap() as usize;
        let sample: Vec<f32> =
            target.flatten_all().unwrap().to_vec1::<f32>().unwrap().into_iter().step_by(stride).collect();
        assert_close(name, "target", &sample, &floats(&case["target_sample"]), 1e-5);
    }
}

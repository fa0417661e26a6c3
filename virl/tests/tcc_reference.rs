//! TCC loss against an independent float64 transcription of XIRL's code:
//! `tests/fixtures/gen_tcc.py` -> `tests/fixtures/tcc_reference.json`.

use std::path::Path;

use candle_core::{Device, Tensor, Var};
use serde_json::Value;
use virl::{TccConfig, TccLoss, TccVariant};

fn floats(v: &Value) -> Vec<f32> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

#[test]
fn tcc_loss_and_gradient_match_the_xirl_reference() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tcc_reference.json");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let cases = doc["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 5);
    for (n, case) in cases.iter().enumerate() {
        let c = &case["config"];
        let cfg = TccConfig {
            temperature: c["temperature"].as_f64().unwrap(),
            variant: match c["loss_type"].as_str().unwrap() {
                "regression_mse" => TccVariant::RegressionMse,
                "regression_mse_var" => TccVariant::RegressionMseVar,
                other => panic!("unknown loss type {other}"),
            },
            variance_lambda: c["variance_lambda"].as_f64().unwrap(),
            normalize_indices: c["normalize_indices"].as_bool().unwrap(),
        };
        let shape: Vec<usize> =
            case["shape"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect();
        let (b, t, d) = (shape[0], shape[1], shape[2]);
        let embs = Var::from_vec(floats(&case["embs"]), (b, t, d), &Device::Cpu).unwrap();
        let steps = Tensor::from_vec(floats(&case["steps"]), (b, t), &Device::Cpu).unwrap();
        let lens = Tensor::from_vec(floats(&case["seq_lens"]), b, &Device::Cpu).unwrap();
        let loss = TccLoss::new(&cfg).forward(embs.as_tensor(), &steps, &lens).unwrap();
        let got = loss.to_scalar::<f32>().unwrap() as f64;
        let want = case["loss"].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "case {n}: loss {got} vs reference {want}");
        let grads = loss.backward().unwrap();
        let g = grads.get(&embs).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let want_g = floats(&case["grad"]);
        let scale = want_g.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        for (k, (a, w)) in g.iter().zip(&want_g).enumerate() {
            assert!((a - w).abs() <= 1e-4 * scale, "case {n}: grad[{k}] {a} vs {w}");
        }
    }
}

//! TCN loss and pair sampler against an independent float64 transcription of XIRL's
//! `trainers/tcn.py`: `tests/fixtures/gen_tcn_lifs.py` -> `tests/fixtures/tcn_lifs_reference.json`.

mod common;

use candle_core::{Device, Var};
use serde_json::Value;
use virl::{sample_tcn_pairs, TcnConfig, TcnLoss, TcnPairs};

use common::{floats, usizes};

fn fixture() -> Value {
    common::json_fixture("tcn_lifs_reference.json")
}

fn config(c: &Value) -> TcnConfig {
    TcnConfig {
        pos_radius: c["pos_radius"].as_u64().unwrap() as usize,
        neg_radius: c["neg_radius"].as_u64().unwrap() as usize,
        num_pairs: c["num_pairs"].as_u64().unwrap() as usize,
        temperature: c["temperature"].as_f64().unwrap(),
        margin: c["margin"].as_f64().unwrap(),
    }
}

/// The reference's `(t, num_pairs)` index array of one video as `[anchor, other]` pairs.
fn pairs_of(rows: &Value) -> Vec<[usize; 2]> {
    rows.as_array().unwrap().iter().enumerate().flat_map(|(i, r)| usizes(r).into_iter().map(move |j| [i, j])).collect()
}

fn reference_pairs(case: &Value, t: usize) -> Vec<TcnPairs> {
    let (pos, neg) = (case["positives"].as_array().unwrap(), case["negatives"].as_array().unwrap());
    pos.iter().zip(neg).map(|(p, n)| TcnPairs { t, positives: pairs_of(p), negatives: pairs_of(n) }).collect()
}

#[test]
fn fed_the_reference_draws_the_sampler_gives_the_reference_pairs() {
    let doc = fixture();
    for case in doc["tcn"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let cfg = config(&case["config"]);
        let shape = usizes(&case["shape"]);
        let (b, t) = (shape[0], shape[1]);
        let draws: Vec<[usize; 2]> =
            case["draws"].as_array().unwrap().iter().map(|d| [0, 1].map(|k| usizes(d)[k])).collect();
        let mut next = draws.iter();
        let mut replay = |n: usize| {
            let [want_n, v] = *next.next().expect("the sampler draws more often than the reference");
            assert_eq!(n, want_n, "{name}: draw over a different range than the reference's");
            v
        };
        let got: Vec<TcnPairs> = (0..b).map(|_| sample_tcn_pairs(&cfg, t, &mut replay).unwrap()).collect();
        assert!(next.next().is_none(), "{name}: the sampler draws less often than the reference");
        assert_eq!(got, reference_pairs(case, t), "{name}");
    }
}

#[test]
fn tcn_loss_and_gradient_match_the_xirl_reference() {
    let doc = fixture();
    let cases = doc["tcn"].as_array().unwrap();
    assert_eq!(cases.len(), 5);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let cfg = config(&case["config"]);
        let shape = usizes(&case["shape"]);
        let (b, t, e) = (shape[0], shape[1], shape[2]);
        let embs = Var::from_vec(floats(&case["embs"]), (b, t, e), &Device::Cpu).unwrap();
        let loss = TcnLoss::new(&cfg).forward(embs.as_tensor(), &reference_pairs(case, t)).unwrap();
        let got = loss.to_scalar::<f32>().unwrap() as f64;
        let want = case["loss"].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "{name}: loss {got} vs reference {want}");
        let g = loss.backward().unwrap().get(&embs).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let want_g = floats(&case["grad"]);
        assert_eq!(g.len(), want_g.len());
        let scale = want_g.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        for (k, (a, w)) in g.iter().zip(&want_g).enumerate() {
            assert!((a - w).abs() <= 1e-4 * scale, "{name}: grad[{k}] {a} vs {w}");
        }
    }
}

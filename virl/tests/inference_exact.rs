//! The reward path's speed-ups are exact: a frozen VIRL model (folded BatchNorm, masked-window
//! ResNet, node-feature cache) embeds frames as the plain training forward does, within 1e-5,
//! and records no autograd state.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use virl::{
    Checkpoint, FrameGraph, FrameRef, GraphBatch, MethodConfig, MissedDetections, Model, ObjectBox, ObjectClass,
    Preset, VirlConfig, VirlModel,
};
use virl_rng::SeededRng;

/// A checkpoint of `preset` with random weights and random BatchNorm statistics and affine
/// parts (a fresh model's BatchNorm is the identity, which would not test the folding).
fn random_checkpoint(preset: Preset, seed: u64) -> (VirlConfig, Checkpoint) {
    let cfg = VirlConfig::preset(preset);
    let ckpt = Checkpoint::init_seeded(&MethodConfig::Virl(cfg.clone()), &Device::Cpu, seed).unwrap();
    let mut rng = SeededRng::seed(seed + 1);
    let data = ckpt.varmap.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().filter(|k| k.contains(".bn") || k.contains("downsample.1")).collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let n = var.elem_count();
        let values: Vec<f32> = if name.ends_with("running_var") {
            (0..n).map(|_| (0.5 + rng.unit_f64()) as f32).collect()
        } else if name.ends_with("weight") {
            (0..n).map(|_| (0.6 + 0.8 * rng.unit_f64()) as f32).collect()
        } else {
            (0..n).map(|_| (0.2 * rng.standard_normal()) as f32).collect()
        };
        var.set(&Tensor::from_vec(values, var.dims(), &Device::Cpu).unwrap()).unwrap();
    }
    drop(data);
    (cfg, ckpt)
}

/// Frames of side `s`: noise background, objects of random colours in random boxes, some at
/// the frame's edges, one tiny, one covering the frame; `moving` objects shift with `t`.
fn frames(s: usize, count: usize, seed: u64) -> Vec<(Vec<u8>, Vec<ObjectBox>)> {
    let mut rng = SeededRng::seed(seed);
    let sf = s as f32;
    let fixed = [
        (ObjectClass::Goal, [0.0, 0.0, sf, 0.2 * sf]), // top strip, touches three edges
        (ObjectClass::Debris, [sf - 3.0, sf - 3.0, sf, sf]), // bottom-right corner
        (ObjectClass::Debris, [0.5 * sf, 0.5 * sf, 0.5 * sf + 1.0, 0.5 * sf + 1.0]), // one pixel
    ];
    let background: Vec<u8> = (0..s * s * 3).map(|_| rng.below(256) as u8).collect();
    (0..count)
        .map(|t| {
            let mut boxes: Vec<ObjectBox> = Vec::new();
            let x = 2.0 + t as f32 * 0.37 * sf / count as f32;
            boxes.push(ObjectBox {
                id: 0,
                class: ObjectClass::Agent,
                bbox_xyxy_px: [x, 0.4 * sf, x + 0.2 * sf, 0.6 * sf],
            });
            for (k, (class, b)) in fixed.iter().enumerate() {
                boxes.push(ObjectBox { id: k as u32 + 1, class: *class, bbox_xyxy_px: *b });
            }
            if t % 3 == 2 {
                // an object over the whole frame, some frames only (graphs of two sizes)
                boxes.push(ObjectBox { id: 9, class: ObjectClass::Debris, bbox_xyxy_px: [0.0, 0.0, sf, sf] });
            }
            let mut frame = background.clone();
            // the pixels under the agent change with t, the other objects' crops stay
            let [x1, y1, x2, y2] = boxes[0].bbox_xyxy_px;
            for r in y1 as usize..y2 as usize {
                for c in x1 as usize..(x2 as usize).min(s) {
                    frame[(r * s + c) * 3] = frame[(r * s + c) * 3].wrapping_add(t as u8 + 1);
                }
            }
            (frame, boxes)
        })
        .collect()
}

fn plain_embeddings(
    model: &VirlModel,
    scenes: &[(Vec<u8>, Vec<ObjectBox>)],
    s: usize,
    missed: &[Vec<bool>],
) -> Vec<f32> {
    let graphs: Vec<FrameGraph> =
        scenes.iter().zip(missed).map(|((f, b), d)| FrameGraph::new(f, s, s, b, d).unwrap()).collect();
    let batch = GraphBatch::new(&graphs, &Device::Cpu).unwrap();
    model.encoder().forward(&batch).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1f32, |m, v| m.max(v.abs()));
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max) / scale
}

fn check(preset: Preset, count: usize) {
    let (cfg, ckpt) = random_checkpoint(preset, 3);
    let s = cfg.image_size_px;
    let plain = VirlModel::new(&cfg, VarBuilder::from_varmap(&ckpt.varmap, DType::F32, &Device::Cpu)).unwrap();
    let scenes = frames(s, count, 5);
    let refs: Vec<FrameRef> = scenes.iter().map(|(f, b)| FrameRef { rgb_hw3: f, boxes: b }).collect();
    let all: Vec<Vec<bool>> = scenes.iter().map(|(_, b)| vec![true; b.len()]).collect();
    let want = plain_embeddings(&plain, &scenes, s, &all);

    // the trainable model's embed: the engine over its current parameters, no autograd state
    let got = plain.embed(&refs, &mut MissedDetections::none()).unwrap();
    assert!(!got.track_op(), "embed must not record a graph");
    let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let d = max_rel_diff(&got, &want);
    assert!(d <= 1e-5, "{preset:?} trainable embed: {d}");

    // the frozen model, twice over overlapping windows of the same frames (cache hits), and
    // in one call of all frames (copies within a call)
    let vb = {
        let data = ckpt.varmap.data().lock().unwrap();
        let tensors = data.iter().map(|(k, v)| (k.clone(), v.as_tensor().detach().copy().unwrap())).collect();
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu)
    };
    let frozen = VirlModel::new_frozen(&cfg, vb).unwrap();
    let e = cfg.graph.embedding_dim;
    let half = count / 2;
    for (lo, hi) in [(0, half + 1), (half - 1, count), (0, count)] {
        let got = frozen.embed(&refs[lo..hi], &mut MissedDetections::none()).unwrap();
        assert!(!got.track_op());
        let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let d = max_rel_diff(&got, &want[lo * e..hi * e]);
        assert!(d <= 1e-5, "{preset:?} frozen embed of frames {lo}..{hi}: {d}");
    }
    let (hits, misses) = frozen.cache_stats().unwrap();
    // per call only the agent (and the whole-frame object's first copy) is new
    assert!(hits > 2 * misses, "the fixed objects and the goal hit: {hits} hits, {misses} misses");

    // missed detections zero a node's image: its features are the background's, cached too
    let mut missed = MissedDetections::new(0.5, 11).unwrap();
    let mut replay = MissedDetections::new(0.5, 11).unwrap();
    let flags: Vec<Vec<bool>> = scenes.iter().map(|(_, b)| replay.draw(b.len())).collect();
    let want = plain_embeddings(&plain, &scenes, s, &flags);
    let got = frozen.embed(&refs, &mut missed).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let d = max_rel_diff(&got, &want);
    assert!(d <= 1e-5, "{preset:?} frozen embed with missed detections: {d}");

    // the checkpoint's frozen model is the same (the reward path builds it)
    let from_ckpt = ckpt.frozen_model().unwrap();
    let got = from_ckpt.embed(&refs, &mut MissedDetections::none()).unwrap();
    let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let d = max_rel_diff(&got, &plain_embeddings(&plain, &scenes, s, &all));
    assert!(d <= 1e-5, "{preset:?} Checkpoint::frozen_model: {d}");
}

#[test]
fn frozen_and_trainable_embeddings_equal_the_plain_forward_tiny() {
    check(Preset::Tiny, 9);
}

#[test]
fn frozen_and_trainable_embeddings_equal_the_plain_forward_small() {
    check(Preset::Small, 7);
}

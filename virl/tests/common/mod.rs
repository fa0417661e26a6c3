//! Synthetic scenes shared by the integration tests.

#![allow(dead_code)]

use virl::{FrameGraph, Graphify, ObjectBox, ObjectClass};

/// A `size x size` frame: grey background, a red agent, a green debris, a blue goal; the agent
/// pushes the debris from left to right as `phase` goes from 0 to 1.
pub fn scene(size: usize, phase: f32, debris: usize) -> (Vec<u8>, Vec<ObjectBox>) {
    let s = size as f32;
    let mut frame = vec![40u8; size * size * 3];
    let mut boxes = Vec::new();
    let mut paint = |b: [f32; 4], rgb: [u8; 3]| {
        for r in (b[1] as usize)..(b[3] as usize).min(size) {
            for c in (b[0] as usize)..(b[2] as usize).min(size) {
                frame[(r * size + c) * 3..(r * size + c) * 3 + 3].copy_from_slice(&rgb);
            }
        }
    };
    let x = 0.1 * s + phase * 0.6 * s;
    let agent = [x, 0.4 * s, x + 0.15 * s, 0.55 * s];
    paint(agent, [220, 30, 30]);
    boxes.push(ObjectBox { id: 0, class: ObjectClass::Agent, bbox_xyxy_px: agent });
    for k in 0..debris {
        let y = 0.2 * s + 0.25 * s * k as f32;
        let d = [x + 0.16 * s, y, x + 0.26 * s, y + 0.1 * s];
        paint(d, [30, 200, 30]);
        boxes.push(ObjectBox { id: 1 + k as u32, class: ObjectClass::Debris, bbox_xyxy_px: d });
    }
    let goal = [0.8 * s, 0.0, s, s];
    paint(goal, [30, 30, 200]);
    boxes.push(ObjectBox { id: 99, class: ObjectClass::Goal, bbox_xyxy_px: goal });
    (frame, boxes)
}

/// Graphs of frames at the given phases.
pub fn graphs(size: usize, phases: &[f32], debris: usize) -> Vec<FrameGraph> {
    let mut g = Graphify::new(0.0, 0).unwrap();
    phases
        .iter()
        .map(|&p| {
            let (f, b) = scene(size, p, debris);
            g.frame(&f, size, size, &b).unwrap()
        })
        .collect()
}

/// A committed JSON fixture of `tests/fixtures/`.
pub fn json_fixture(name: &str) -> serde_json::Value {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name);
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A committed safetensors fixture of `tests/fixtures/`: its tensors and its metadata strings.
pub fn safetensors_fixture(name: &str) -> (candle_nn::VarBuilder<'static>, std::collections::HashMap<String, String>) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name);
    let bytes = std::fs::read(&path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap_or_default();
    let vb =
        candle_nn::VarBuilder::from_buffered_safetensors(bytes, candle_core::DType::F32, &candle_core::Device::Cpu)
            .unwrap();
    (vb, meta)
}

/// A JSON array of numbers as f32.
pub fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

/// A JSON array of non-negative integers.
pub fn usizes(v: &serde_json::Value) -> Vec<usize> {
    v.as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as usize).collect()
}

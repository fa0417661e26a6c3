//! Times pretraining steps (forward, backward, AdamW) of a preset on synthetic pushing videos,
//! and extrapolates to the preset's full schedule.
//!
//! `cargo run --release -p virl --example pretrain_step -- [preset] [steps]` (default: small 3)

use std::time::Instant;

use candle_core::Device;
use candle_nn::{Optimizer, ParamsAdamW};

use virl::{Checkpoint, Graphify, ObjectBox, ObjectClass, PretrainBatch, VirlConfig};

/// A grey frame with an agent pushing two debris towards a goal strip; `phase` in [0, 1].
fn scene(size: usize, phase: f32) -> (Vec<u8>, Vec<ObjectBox>) {
    let s = size as f32;
    let mut frame = vec![40u8; size * size * 3];
    let mut boxes = Vec::new();
    let x = 0.1 * s + phase * 0.6 * s;
    let objects = [
        (ObjectClass::Agent, [x, 0.4 * s, x + 0.15 * s, 0.55 * s], [220, 30, 30]),
        (ObjectClass::Debris, [x + 0.16 * s, 0.3 * s, x + 0.26 * s, 0.4 * s], [30, 200, 30]),
        (ObjectClass::Debris, [x + 0.16 * s, 0.5 * s, x + 0.26 * s, 0.6 * s], [200, 200, 30]),
        (ObjectClass::Goal, [0.8 * s, 0.0, s, s], [30, 30, 200]),
    ];
    for (id, (class, b, rgb)) in objects.into_iter().enumerate() {
        for r in (b[1] as usize)..(b[3] as usize).min(size) {
            for c in (b[0] as usize)..(b[2] as usize).min(size) {
                frame[(r * size + c) * 3..(r * size + c) * 3 + 3].copy_from_slice(&rgb);
            }
        }
        boxes.push(ObjectBox { id: id as u32, class, bbox_xyxy_px: b });
    }
    (frame, boxes)
}

fn main() -> virl::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let preset = args.get(1).map_or("small", String::as_str);
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let cfg = VirlConfig::preset(preset)?;
    let dev = Device::Cpu;
    let (b, t, size) = (cfg.pretrain.batch_videos, cfg.pretrain.frames_per_video, cfg.image_size_px);

    let mut graphify = Graphify::new(cfg.pretrain.missed_detection_p, 0)?;
    let lens: Vec<usize> = (0..b).map(|v| 60 + 10 * v).collect();
    let steps_idx: Vec<Vec<usize>> = lens
        .iter()
        .map(|&len| (0..t).map(|k| k * (len - 1) / t.max(2).saturating_sub(1).max(1)).map(|k| k.min(len - 1)).collect())
        .collect();
    let mut frames = Vec::with_capacity(b);
    for (v, idx) in steps_idx.iter().enumerate() {
        let mut video = Vec::with_capacity(t);
        for &k in idx {
            let (f, bx) = scene(size, k as f32 / (lens[v] - 1) as f32);
            video.push(graphify.frame(&f, size, size, &bx)?);
        }
        frames.push(video);
    }
    let batch = PretrainBatch::new(&frames, &steps_idx, &lens, &dev)?;

    let ckpt = Checkpoint::init_seeded(&cfg, &dev, 0)?;
    let model = ckpt.model()?;
    let params =
        ParamsAdamW { lr: cfg.pretrain.learning_rate, weight_decay: cfg.pretrain.weight_decay, ..Default::default() };
    let mut opt = candle_nn::AdamW::new(ckpt.varmap.all_vars(), params)?;
    println!("preset {preset}: {b} videos x {t} frames x 4 objects at {size} px");
    let mut times = Vec::new();
    for step in 0..steps {
        let start = Instant::now();
        let loss = model.pretrain_loss(&batch)?;
        let fwd = start.elapsed().as_secs_f64();
        let grads = loss.total.backward()?;
        let bwd = start.elapsed().as_secs_f64() - fwd;
        opt.step(&grads)?;
        let secs = start.elapsed().as_secs_f64();
        times.push(secs);
        println!(
            "step {step}: {secs:.2} s (forward {fwd:.2}, backward {bwd:.2})  total {:.5}  tcc {:.5}  rec {:.5}",
            loss.total.to_scalar::<f32>()?,
            loss.tcc.to_scalar::<f32>()?,
            loss.rec.to_scalar::<f32>()?
        );
    }
    times.sort_by(f64::total_cmp);
    if let Some(median) = times.get(times.len() / 2) {
        let total = median * cfg.pretrain.iterations as f64;
        println!("median {median:.2} s/step; {} iterations ~ {:.1} min", cfg.pretrain.iterations, total / 60.0);
    }
    Ok(())
}

//! Images per second of the VIRL model on the CPU: inference on a batch of graphified frames
//! (the reward path's frozen model, `VirlModel::embed_graphs`: `frames_per_s` computes every
//! node, `dedup_frames_per_s` reuses copies within the batch; `--plain` adds the training
//! path's candle forward), and one pretraining step (forward, backward, `virl::Adam`) on the
//! preset's batch.
//! Prints one JSON line; `benchmarks/encoder_speed_torch.py` measures the same model in torch.
//!
//! ```text
//! cargo run --release -p virl --example encoder_speed -- --preset small --frames 64 --iters 5
//! RAYON_NUM_THREADS=1 cargo run --release -p virl --example encoder_speed -- --preset small
//! ```
//!
//! Options: `--preset small|paper|tiny` (small), `--frames N` inference batch (64), `--iters K`
//! timed iterations after one warm-up, median reported (5), `--train-iters K` (default: `--iters`),
//! `--batch-videos B` / `--frames-per-video T` (default: the preset's pretraining batch),
//! `--no-train` / `--no-infer`, `--plain` (also time inference through the training path's candle
//! forward, the pre-engine implementation), `--device cpu|cuda|metal` (cpu; cuda and metal need
//! `--features cuda` / `metal`), `--print-config` (print the preset's `VirlConfig` JSON and exit: the
//! model `benchmarks/encoder_speed_torch.py --config` builds).
//!
//! `infer.embeddings_digest` and `train.params_digest` hash the bits of the inference
//! embeddings and of every variable after the last training step, to compare machines, thread
//! counts and builds: a change of a single bit changes them. The same options give the same
//! digests at any thread count and on x86-64 machines with AVX2 and FMA, whatever their L1
//! caches (virl/README.md, "The same bits on another machine": a Zen 3 and a Zen 5 agreed).
//!
//! Threads: candle's CPU backend parallelises matrix products (gemm) and a few kernels (softmax,
//! its own conv2d) over rayon's global pool with `candle_core::utils::get_num_threads()`
//! threads: `RAYON_NUM_THREADS` when set, else the number of physical cores (the CPU affinity
//! mask on Linux). Elementwise ops and virl's custom ops (im2col, col2im, the stem max-pool) run
//! on one thread. `RAYON_NUM_THREADS=1` therefore makes the whole run single-threaded.

use std::time::Instant;

use candle_core::{DType, Tensor};
use candle_nn::VarBuilder;

use virl::{
    Adam, AdamParams, Checkpoint, FrameGraph, FrameRef, GraphBatch, Graphify, MethodConfig, MethodName,
    MissedDetections, Model, ObjectBox, ObjectClass, Objective, Preset, SampledClips, TrainSchedule, VirlConfig,
    VirlModel,
};

/// A grey frame with an agent pushing three debris towards a goal strip; `phase` in [0, 1].
fn scene(size: usize, phase: f32) -> (Vec<u8>, Vec<ObjectBox>) {
    let s = size as f32;
    let mut frame = vec![40u8; size * size * 3];
    let mut boxes = Vec::new();
    let x = 0.1 * s + phase * 0.55 * s;
    let objects = [
        (ObjectClass::Agent, [x, 0.4 * s, x + 0.15 * s, 0.55 * s], [220, 30, 30]),
        (ObjectClass::Debris, [x + 0.16 * s, 0.25 * s, x + 0.26 * s, 0.35 * s], [30, 200, 30]),
        (ObjectClass::Debris, [x + 0.16 * s, 0.42 * s, x + 0.26 * s, 0.52 * s], [200, 200, 30]),
        (ObjectClass::Debris, [x + 0.16 * s, 0.6 * s, x + 0.26 * s, 0.7 * s], [200, 30, 200]),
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

/// FNV-1a (64 bit) of the values' bits, as 16 hex digits: two runs agree on it exactly when they
/// computed the same bits (a check of "the same numbers on any machine", not a secure hash).
fn bits_digest<'a>(values: impl IntoIterator<Item = &'a f32>) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in values {
        for byte in v.to_bits().to_le_bytes() {
            h = (h ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// The CPU's model name (Linux: `/proc/cpuinfo`) and whether it has AVX-512, which torch's
/// kernels use and candle's gemm, built for AVX2, does not.
fn cpu_model() -> serde_json::Value {
    let name = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|info| {
        info.lines()
            .find_map(|l| l.strip_prefix("model name").map(|v| v.trim_start_matches([' ', '\t', ':']).to_string()))
    });
    #[cfg(target_arch = "x86_64")]
    let avx512 = Some(std::arch::is_x86_feature_detected!("avx512f"));
    #[cfg(not(target_arch = "x86_64"))]
    let avx512: Option<bool> = None;
    serde_json::json!({ "model": name, "avx512f": avx512 })
}

/// Objects per synthetic frame.
const OBJECTS: usize = 5;

struct Args {
    preset: String,
    frames: usize,
    iters: usize,
    train_iters: Option<usize>,
    batch_videos: Option<usize>,
    frames_per_video: Option<usize>,
    infer: bool,
    train: bool,
    plain: bool,
    device: String,
    print_config: bool,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        preset: "small".into(),
        frames: 64,
        iters: 5,
        train_iters: None,
        batch_videos: None,
        frames_per_video: None,
        infer: true,
        train: true,
        plain: false,
        device: "cpu".into(),
        print_config: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = |name: &str| it.next().ok_or_else(|| format!("{name} needs a value"));
        let mut number = |name: &str| -> Result<usize, String> {
            let v = value(name)?;
            v.parse::<usize>().map_err(|_| format!("{name}: not a count: {v}")).and_then(|n| {
                if n == 0 {
                    Err(format!("{name} must be positive"))
                } else {
                    Ok(n)
                }
            })
        };
        match flag.as_str() {
            "--preset" => a.preset = value("--preset")?,
            "--frames" => a.frames = number("--frames")?,
            "--iters" => a.iters = number("--iters")?,
            "--train-iters" => a.train_iters = Some(number("--train-iters")?),
            "--batch-videos" => a.batch_videos = Some(number("--batch-videos")?),
            "--frames-per-video" => a.frames_per_video = Some(number("--frames-per-video")?),
            "--no-infer" => a.infer = false,
            "--no-train" => a.train = false,
            "--plain" => a.plain = true,
            "--device" => a.device = value("--device")?,
            "--print-config" => a.print_config = true,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

/// Median of `samples` (upper median for an even count).
fn median(mut samples: Vec<f64>) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

/// Runs `f` once to warm up, then `iters` times; the median of the timed runs' seconds.
fn time<T>(iters: usize, mut f: impl FnMut() -> virl::Result<T>) -> virl::Result<f64> {
    f()?;
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed().as_secs_f64());
    }
    Ok(median(times))
}

/// Peak resident memory of this process in MiB (Linux `VmHWM`), if known.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn round(v: f64, digits: i32) -> f64 {
    let p = 10f64.powi(digits);
    (v * p).round() / p
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // as the `virl` tool does (benchmarks/encoder_speed_torch.py sets the same for torch)
    let heap_kept = virl::keep_freed_heap_memory();
    let candle_spin_limit = virl::park_idle_candle_workers();
    let args = parse_args()?;
    let preset: Preset = args.preset.parse()?;
    let cfg = VirlConfig::preset(preset);
    let schedule = TrainSchedule::preset(MethodName::Virl, preset);
    if args.print_config {
        println!("{}", serde_json::json!({ "config": cfg, "schedule": schedule }));
        return Ok(());
    }
    let dev = virl::device(&args.device)?;
    let size = cfg.image_size_px;
    let ckpt = Checkpoint::init_seeded(&MethodConfig::Virl(cfg.clone()), &dev, 0)?;
    let model = VirlModel::new(&cfg, VarBuilder::from_varmap(&ckpt.varmap, DType::F32, &dev))?;

    // trainable parameters vs BatchNorm running statistics (torch's buffers)
    let (mut params, mut buffers, mut encoder_params) = (0usize, 0usize, 0usize);
    for (name, var) in ckpt.varmap.data().lock().map_err(|_| "poisoned varmap")?.iter() {
        let n = var.elem_count();
        if name.ends_with(".running_mean") || name.ends_with(".running_var") {
            buffers += n;
        } else {
            params += n;
            if name.starts_with("encoder.") {
                encoder_params += n;
            }
        }
    }

    let mut out = serde_json::json!({
        "impl": "candle",
        "device": args.device,
        "preset": args.preset,
        "image_size_px": size,
        "objects": OBJECTS,
        "threads": candle_core::utils::get_num_threads(),
        "rayon_num_threads_env": std::env::var("RAYON_NUM_THREADS").ok(),
        "cpu": cpu_model(),
        "heap_kept": heap_kept,
        "candle_spin_limit": candle_spin_limit,
        "params": params,
        "encoder_params": encoder_params,
        "buffers": buffers,
        "iters": args.iters,
    });

    let mut graphify = Graphify::new(0.0, 0)?;
    if args.infer {
        let n = args.frames;
        let scenes: Vec<_> = (0..n).map(|k| scene(size, k as f32 / (n.max(2) - 1) as f32)).collect();
        let build = |g: &mut Graphify| -> virl::Result<GraphBatch> {
            let graphs =
                scenes.iter().map(|(f, b)| g.frame(f, size, size, b)).collect::<virl::Result<Vec<FrameGraph>>>()?;
            GraphBatch::new(&graphs, &dev)
        };
        let graphify_s = time(args.iters, || build(&mut graphify))?;
        let graphs: Vec<FrameGraph> =
            scenes.iter().map(|(f, b)| graphify.frame(f, size, size, b)).collect::<virl::Result<_>>()?;
        // the reward path's model: detached parameters, folded BatchNorm, masked-window ResNet;
        // without the node cache every node is computed, as torch does
        let detached = {
            let data = ckpt.varmap.data().lock().map_err(|_| "poisoned varmap")?;
            data.iter().map(|(k, v)| Ok((k.clone(), v.as_tensor().detach().copy()?))).collect::<virl::Result<_>>()?
        };
        let frozen = VirlModel::new_frozen(&cfg, VarBuilder::from_tensors(detached, DType::F32, &dev))?;
        let uncached = frozen.clone().without_node_cache();
        let embed_s = time(args.iters, || -> virl::Result<Tensor> {
            let e = uncached.embed_graphs(&graphs)?;
            e.sum_all()?.to_scalar::<f32>()?; // the values exist
            Ok(e)
        })?;
        // with the cache emptied before each call: only copies within the batch are reused
        // (the goal's node, the same in every frame)
        let dedup_s = time(args.iters, || -> virl::Result<Tensor> {
            frozen.clear_node_cache();
            let e = frozen.embed_graphs(&graphs)?;
            e.sum_all()?.to_scalar::<f32>()?;
            Ok(e)
        })?;
        let embeddings: Vec<f32> = uncached.embed_graphs(&graphs)?.flatten_all()?.to_vec1()?;
        let engine = frozen.encoder().resnet_inference()?;
        let node_images: Vec<&[f32]> =
            graphs.iter().flat_map(|g| g.node_images.chunks_exact(3 * size * size)).collect();
        let resnet_s = time(args.iters, || engine.forward(&node_images, size, size))?;
        out["infer"] = serde_json::json!({
            "frames": n,
            "node_images": n * OBJECTS,
            "embed_s": round(embed_s, 4),
            "frames_per_s": round(n as f64 / embed_s, 1),
            "node_images_per_s": round((n * OBJECTS) as f64 / embed_s, 1),
            "resnet_s": round(resnet_s, 4),
            "dedup_embed_s": round(dedup_s, 4),
            "dedup_frames_per_s": round(n as f64 / dedup_s, 1),
            "graphify_s": round(graphify_s, 4),
            "graphify_frames_per_s": round(n as f64 / graphify_s, 1),
            "embeddings_digest": bits_digest(&embeddings),
        });
        if args.plain {
            // the training path's forward (variables: every op records its inputs)
            let batch = build(&mut graphify)?;
            let plain_s = time(args.iters, || -> virl::Result<Tensor> {
                let e = model.encoder().forward(&batch)?;
                e.sum_all()?.to_scalar::<f32>()?;
                Ok(e)
            })?;
            out["infer"]["plain_embed_s"] = round(plain_s, 4).into();
            out["infer"]["plain_frames_per_s"] = round(n as f64 / plain_s, 1).into();
        }
    }

    if args.train {
        let b = args.batch_videos.unwrap_or(schedule.batch_videos);
        let t = args.frames_per_video.unwrap_or(cfg.objective.sampler.frames_per_video);
        let iters = args.train_iters.unwrap_or(args.iters);
        // video v has 60 + 10 v frames; t frames spread evenly over it
        let lens: Vec<usize> = (0..b).map(|v| 60 + 10 * v).collect();
        let steps: Vec<Vec<usize>> = lens
            .iter()
            .map(|&len| (0..t).map(|k| (k * (len - 1) / t.saturating_sub(1).max(1)).min(len - 1)).collect())
            .collect();
        let scenes: Vec<(Vec<u8>, Vec<ObjectBox>)> = steps
            .iter()
            .enumerate()
            .flat_map(|(v, idx)| idx.iter().map(move |&k| (v, k)))
            .map(|(v, k)| scene(size, k as f32 / (lens[v] - 1) as f32))
            .collect();
        let frames: Vec<FrameRef> = scenes.iter().map(|(f, bx)| FrameRef { rgb_hw3: f, boxes: bx }).collect();
        let clips = SampledClips { steps: steps.clone(), seq_lens: lens.clone() };
        let objective = Objective::new(&cfg.objective)?;
        let start = Instant::now();
        let graphs =
            scenes.iter().map(|(f, bx)| graphify.frame(f, size, size, bx)).collect::<virl::Result<Vec<_>>>()?;
        GraphBatch::new(&graphs, &dev)?;
        let graphify_s = start.elapsed().as_secs_f64();
        let mut opt = Adam::new(&ckpt.varmap, AdamParams::new(schedule.learning_rate, schedule.weight_decay))?;
        let mut rng = virl_rng::SeededRng::seed(0);
        let (mut fwd, mut bwd, mut upd, mut total) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut last_loss = f32::NAN;
        for i in 0..=iters {
            // on a rayon worker, as the trainer's step (`Pretrainer::train_step`)
            let (t0, t1, t2, t3, loss) = virl::on_rayon_worker(|| -> virl::Result<_> {
                let t0 = Instant::now();
                let encoded = model.encode(&frames, &mut MissedDetections::none())?;
                let loss = objective.loss(&encoded, &clips, &mut rng)?;
                let t1 = Instant::now();
                let grads = loss.total.backward()?;
                let t2 = Instant::now();
                opt.step(&grads)?;
                let loss = loss.total.to_scalar::<f32>()?;
                Ok((t0, t1, t2, Instant::now(), loss))
            })?;
            last_loss = loss;
            if i > 0 {
                fwd.push((t1 - t0).as_secs_f64());
                bwd.push((t2 - t1).as_secs_f64());
                upd.push((t3 - t2).as_secs_f64());
                total.push((t3 - t0).as_secs_f64());
            }
        }
        // every variable after the last step, in name order (BatchNorm's statistics included)
        let params_digest = {
            let data = ckpt.varmap.data().lock().map_err(|_| "poisoned varmap")?;
            let mut names: Vec<&String> = data.keys().collect();
            names.sort();
            let mut values = Vec::new();
            for name in names {
                values.extend(data[name].as_tensor().flatten_all()?.to_vec1::<f32>()?);
            }
            bits_digest(&values)
        };
        let step_s = median(total);
        let frames = b * t;
        out["train"] = serde_json::json!({
            "batch_videos": b,
            "frames_per_video": t,
            "frames": frames,
            "node_images": frames * OBJECTS,
            "iters": iters,
            "step_s": round(step_s, 4),
            "frames_per_s": round(frames as f64 / step_s, 2),
            "node_images_per_s": round((frames * OBJECTS) as f64 / step_s, 1),
            "forward_s": round(median(fwd), 4),
            "backward_s": round(median(bwd), 4),
            "optimizer_s": round(median(upd), 4),
            "graphify_s": round(graphify_s, 4),
            "loss": last_loss,
            "params_digest": params_digest,
        });
    }
    out["peak_rss_mib"] = serde_json::json!(peak_rss_mib().map(|m| round(m, 0)));
    println!("{out}");
    Ok(())
}

//! `VirlConfig::agent_node = false`: the graph is the debris and the goal, so a frame embeds as
//! the same weights embed that frame with the agent's box removed by hand, wherever the robot is;
//! with the agent node (the default) the robot moves the embedding. Files without the field read
//! as the paper's graph, and files of the paper's graph are written as before. The method name
//! `virl-no-agent` is that graph.

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use virl::{
    Checkpoint, FrameRef, MethodConfig, MethodName, MissedDetections, Model, ObjectBox, ObjectClass, Preset,
    PretrainSpec, VirlConfig, VirlError, VirlModel,
};
use virl_rng::SeededRng;

const S: usize = 32;

/// A noise frame with a goal strip, two debris and the agent at column `agent_x`, whose
/// pixels are painted into the frame (so moving it changes the frame, not only the box).
fn scene(agent_x: usize) -> (Vec<u8>, Vec<ObjectBox>) {
    let mut rng = SeededRng::seed(4);
    let mut frame: Vec<u8> = (0..S * S * 3).map(|_| rng.below(256) as u8).collect();
    let s = S as f32;
    let agent = [agent_x as f32, 20.0, agent_x as f32 + 6.0, 26.0];
    for r in 20..26 {
        for c in agent_x..agent_x + 6 {
            frame[(r * S + c) * 3..(r * S + c) * 3 + 3].copy_from_slice(&[250, 10, 10]);
        }
    }
    let boxes = vec![
        ObjectBox { id: 0, class: ObjectClass::Agent, bbox_xyxy_px: agent },
        ObjectBox { id: 1, class: ObjectClass::Goal, bbox_xyxy_px: [0.0, 0.0, s, 6.0] },
        ObjectBox { id: 2, class: ObjectClass::Debris, bbox_xyxy_px: [4.0, 10.0, 9.0, 15.0] },
        ObjectBox { id: 3, class: ObjectClass::Debris, bbox_xyxy_px: [20.0, 8.0, 25.0, 13.0] },
    ];
    (frame, boxes)
}

fn model(cfg: &VirlConfig, ckpt: &Checkpoint) -> VirlModel {
    VirlModel::new(cfg, VarBuilder::from_varmap(&ckpt.varmap, DType::F32, &Device::Cpu)).unwrap()
}

fn embed(model: &VirlModel, scenes: &[(Vec<u8>, Vec<ObjectBox>)]) -> Vec<f32> {
    let refs: Vec<FrameRef> = scenes.iter().map(|(f, b)| FrameRef { rgb_hw3: f, boxes: b }).collect();
    model.embed(&refs, &mut MissedDetections::none()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max)
}

#[test]
fn without_the_agent_node_the_robot_does_not_move_the_embedding() {
    let with = VirlConfig::preset(Preset::Tiny);
    let without = VirlConfig { agent_node: false, ..with.clone() };
    let ckpt = Checkpoint::init_seeded(&MethodConfig::Virl(with.clone()), &Device::Cpu, 7).unwrap();
    let (model_with, model_without) = (model(&with, &ckpt), model(&without, &ckpt));

    let scenes = vec![scene(2), scene(12), scene(24)];
    let agent_removed: Vec<(Vec<u8>, Vec<ObjectBox>)> = scenes
        .iter()
        .map(|(f, b)| (f.clone(), b.iter().filter(|o| o.class != ObjectClass::Agent).copied().collect()))
        .collect();

    // the same weights on the hand-made agent-free graphs: the reference
    let want = embed(&model_with, &agent_removed);
    let got = embed(&model_without, &scenes);
    assert!(max_abs_diff(&got, &want) <= 1e-6, "agent-free embed differs from the hand-removed boxes");

    // the robot's position moves the paper's embedding, not the agent-free one
    let e = with.graph.embedding_dim;
    let paper = embed(&model_with, &scenes);
    assert!(max_abs_diff(&paper[..e], &paper[e..2 * e]) > 1e-4, "the agent node must move the embedding");
    assert!(max_abs_diff(&got[..e], &got[e..2 * e]) <= 1e-6 && max_abs_diff(&got[..e], &got[2 * e..]) <= 1e-6);

    // training's forward (encode) builds the same graphs
    let refs: Vec<FrameRef> = scenes.iter().map(|(f, b)| FrameRef { rgb_hw3: f, boxes: b }).collect();
    let encoded = model_without.encode(&refs, &mut MissedDetections::none()).unwrap();
    let encoded = encoded.embeddings.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert!(max_abs_diff(&encoded, &want) <= 1e-5, "encode must leave the agent out too");

    // a frame of the agent alone has no graph left: a clear error, not a panic
    let alone = [(scenes[0].0.clone(), vec![scenes[0].1[0]])];
    let refs: Vec<FrameRef> = alone.iter().map(|(f, b)| FrameRef { rgb_hw3: f, boxes: b }).collect();
    let err = model_without.embed(&refs, &mut MissedDetections::none()).unwrap_err();
    assert!(matches!(err, VirlError::InvalidInput(_)) && err.to_string().contains("agent"), "{err}");
}

#[test]
fn files_without_the_field_are_the_papers_graph() {
    let paper = MethodConfig::preset(MethodName::Virl, Preset::Small);
    let json = serde_json::to_string(&paper).unwrap();
    assert!(!json.contains("agent_node"), "the paper's graph is written as before the field existed");
    assert_eq!(serde_json::from_str::<MethodConfig>(&json).unwrap(), paper);

    let MethodConfig::Virl(cfg) = paper else { unreachable!() };
    let without = MethodConfig::Virl(VirlConfig { agent_node: false, ..cfg });
    let json = serde_json::to_string(&without).unwrap();
    assert!(json.contains(r#""agent_node":false"#), "{json}");
    assert_eq!(serde_json::from_str::<MethodConfig>(&json).unwrap(), without);
}

#[test]
fn the_method_name_is_the_graph() {
    let MethodConfig::Virl(cfg) = MethodConfig::preset(MethodName::VirlNoAgent, Preset::Small) else { unreachable!() };
    assert!(!cfg.agent_node);
    assert_eq!(MethodConfig::Virl(cfg.clone()), MethodConfig::preset(MethodName::VirlNoAgent, Preset::Small));
    assert_eq!(MethodConfig::Virl(VirlConfig { agent_node: true, ..cfg }).name(), MethodName::Virl);
    assert_eq!("virl-no-agent".parse::<MethodName>().unwrap(), MethodName::VirlNoAgent);

    // a pretraining of virl-no-agent resolves to the agent-free graph; a config of the other
    // graph is refused, as any config of another method
    let spec = PretrainSpec::new("data", "out", MethodName::VirlNoAgent, Preset::Tiny);
    let (resolved, _) = spec.resolve().unwrap();
    assert_eq!(resolved.name(), MethodName::VirlNoAgent);
    let wrong = PretrainSpec { config: Some(MethodConfig::preset(MethodName::Virl, Preset::Tiny)), ..spec };
    let err = wrong.resolve().unwrap_err();
    assert!(err.to_string().contains("virl-no-agent"), "{err}");
}

//! `virl._native.RewardModel`: a learned reward of any method (Rust `virl::EnvReward`), shared by
//! the environments it is attached to.

use std::sync::{Arc, Mutex};

use numpy::{PyArray2, PyReadonlyArray4, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyAnyMethods, PyDict, PyList};
use virl::{EnvReward, MethodName, ObjectBox, ObjectClass, RewardModel};

use crate::error::{VirlErr, VirlResult};

/// The shared reward: environments lock it while they compute their batch.
pub(crate) type SharedReward = Arc<Mutex<EnvReward>>;

/// An encoder and its goal, loaded from a folder or by name (`builtin:gripper`, ...).
#[pyclass(name = "RewardModel", module = "virl._native", frozen)]
pub(crate) struct PyRewardModel {
    pub(crate) inner: SharedReward,
    source: String,
}

pub(crate) fn lock(r: &SharedReward) -> VirlResult<std::sync::MutexGuard<'_, EnvReward>> {
    r.lock().map_err(|_| VirlErr::input("internal: the reward model's lock is poisoned".into()))
}

fn class_of(name: &str) -> VirlResult<ObjectClass> {
    match name {
        "agent" => Ok(ObjectClass::Agent),
        "debris" => Ok(ObjectClass::Debris),
        "goal" => Ok(ObjectClass::Goal),
        other => Err(VirlErr::input(format!("unknown object class {other:?} (agent, debris, goal)"))),
    }
}

/// Boxes of one frame from a dict like `Env.object_boxes()` (`class`: names, `bbox_xyxy_px`:
/// `(m, 4)` floats).
fn read_boxes(d: &Bound<'_, PyAny>, k: usize) -> VirlResult<Vec<ObjectBox>> {
    let err = |m: String| VirlErr::input(format!("boxes[{k}]: {m}"));
    let classes: Vec<String> = d
        .get_item("class")
        .and_then(|c| c.extract())
        .map_err(|_| err("needs \"class\": a list of agent/debris/goal".into()))?;
    let xyxy = d.get_item("bbox_xyxy_px").map_err(|_| err("needs \"bbox_xyxy_px\" of shape (m, 4)".into()))?;
    let arr: numpy::PyReadonlyArray2<'_, f32> = xyxy
        .call_method1("astype", ("float32",))
        .and_then(|a| a.extract())
        .map_err(|_| err("bbox_xyxy_px must be an (m, 4) float array".into()))?;
    if arr.shape() != [classes.len(), 4] {
        return Err(err(format!("bbox_xyxy_px has shape {:?}, expected ({}, 4)", arr.shape(), classes.len())));
    }
    let a = arr.as_array();
    classes
        .iter()
        .enumerate()
        .map(|(i, c)| {
            Ok(ObjectBox {
                id: i as u32,
                class: class_of(c)?,
                bbox_xyxy_px: [a[[i, 0]], a[[i, 1]], a[[i, 2]], a[[i, 3]]],
            })
        })
        .collect()
}

#[pymethods]
impl PyRewardModel {
    /// Loads `encoder` (a folder with `encoder.safetensors` and `reward.json`, or
    /// `builtin:NAME`), with missed-detection injection `missed_detection_p` drawn from `seed`;
    /// `method` refuses an encoder of another method; `device` is candle's device for the model
    /// (`"cpu"`, `"cuda"`, `"cuda:1"`, `"metal"`; a GPU needs virl built with that feature).
    #[new]
    #[pyo3(signature = (encoder, missed_detection_p=0.0, seed=0, method=None, device="cpu"))]
    fn new(
        py: Python<'_>,
        encoder: &str,
        missed_detection_p: f64,
        seed: u64,
        method: Option<&str>,
        device: &str,
    ) -> VirlResult<Self> {
        let method: Option<MethodName> = method.map(str::parse).transpose()?;
        let device = virl::device(device)?;
        let mut model = py.detach(|| match method {
            Some(m) => RewardModel::open_method_on(encoder, m, &device),
            None => RewardModel::open_on(encoder, &device),
        })?;
        model.set_missed_detection(missed_detection_p, seed)?;
        Ok(Self { inner: Arc::new(Mutex::new(EnvReward::new(model))), source: encoder.to_string() })
    }

    /// Rewards of frames `uint8 (n, h, w, 3)` with their boxes: a list of `n` dicts as
    /// `Env.object_boxes()` returns (`class`, `bbox_xyxy_px` in the frames' pixels).
    fn rewards<'py>(
        &self,
        py: Python<'py>,
        frames: PyReadonlyArray4<'py, u8>,
        boxes: &Bound<'py, PyList>,
    ) -> VirlResult<Bound<'py, numpy::PyArray1<f32>>> {
        let shape = frames.shape().to_vec();
        if shape[3] != 3 || shape[0] != boxes.len() {
            return Err(VirlErr::input(format!(
                "frames must be uint8 (n, h, w, 3) with one boxes dict per frame; got {shape:?} and {} dicts",
                boxes.len()
            )));
        }
        let b = boxes.iter().enumerate().map(|(k, d)| read_boxes(&d, k)).collect::<VirlResult<Vec<_>>>()?;
        let data = frames.as_slice().map_err(|_| VirlErr::input("frames must be C-contiguous".into()))?;
        let inner = &self.inner;
        let r = py.detach(|| -> VirlResult<Vec<f32>> {
            let mut guard = lock(inner)?;
            Ok(guard.model_mut().rewards(data, shape[1], shape[2], &b)?)
        })?;
        Ok(numpy::PyArray1::from_vec(py, r))
    }

    /// Embeddings `(n, embedding_dim)` of frames and boxes, as for `rewards`.
    fn embed<'py>(
        &self,
        py: Python<'py>,
        frames: PyReadonlyArray4<'py, u8>,
        boxes: &Bound<'py, PyList>,
    ) -> VirlResult<Bound<'py, PyArray2<f32>>> {
        let shape = frames.shape().to_vec();
        if shape[3] != 3 || shape[0] != boxes.len() {
            return Err(VirlErr::input(format!("frames {shape:?} and {} box dicts do not match", boxes.len())));
        }
        let b = boxes.iter().enumerate().map(|(k, d)| read_boxes(&d, k)).collect::<VirlResult<Vec<_>>>()?;
        let data = frames.as_slice().map_err(|_| VirlErr::input("frames must be C-contiguous".into()))?;
        let inner = &self.inner;
        let e = py.detach(|| -> VirlResult<Vec<Vec<f32>>> {
            let mut guard = lock(inner)?;
            Ok(guard.model_mut().embed(data, shape[1], shape[2], &b)?)
        })?;
        PyArray2::from_vec2(py, &e).map_err(|e| VirlErr::input(e.to_string()))
    }

    /// What was loaded (the folder or `builtin:NAME`).
    #[getter]
    fn source(&self) -> String {
        self.source.clone()
    }
    /// Side of the encoder's input frames.
    #[getter]
    fn image_size_px(&self) -> VirlResult<usize> {
        Ok(lock(&self.inner)?.model().image_size_px())
    }
    /// Side at which environments render frames for this reward.
    #[getter]
    fn render_size_px(&self) -> VirlResult<u32> {
        Ok(lock(&self.inner)?.render_size_px())
    }
    /// The encoder's method (`virl`, `xirl`, ...).
    #[getter]
    fn method(&self) -> VirlResult<String> {
        Ok(lock(&self.inner)?.model().method().to_string())
    }
    /// Length of an embedding.
    #[getter]
    fn embedding_dim(&self) -> VirlResult<usize> {
        Ok(lock(&self.inner)?.model().reward.goal.len())
    }
    /// The reward's scale `s` and form, and the goal embedding.
    fn goal<'py>(&self, py: Python<'py>) -> VirlResult<Bound<'py, PyDict>> {
        let g = lock(&self.inner)?;
        let d = PyDict::new(py);
        let r = &g.model().reward;
        d.set_item("goal", numpy::PyArray1::from_vec(py, r.goal.clone()))?;
        d.set_item("scale", r.scale)?;
        let form = match r.form {
            virl::RewardForm::Squared => "squared",
            virl::RewardForm::LogSquared => "log_squared",
        };
        d.set_item("form", form)?;
        Ok(d)
    }
    fn __repr__(&self) -> String {
        format!("RewardModel({:?})", self.source)
    }
}

//! [`Checkpoint`]: a [`MethodConfig`] with its parameters, saved as one safetensors file.
//!
//! The file holds every parameter under its path (`encoder.resnet.conv1.weight`, ...) as f32,
//! and three metadata strings: `format` = [`Checkpoint::FORMAT`], `method` (`virl`, `xirl`, ...)
//! and `config` = the [`MethodConfig`] as JSON (`{"method": ..., "config": ...}`). One file means one atomic write: it is written to a temporary file in the same
//! folder, flushed to disk, then renamed over the destination, so a reader never sees half
//! a checkpoint. Loading checks every tensor by name (missing, unexpected, dtype, shape) and
//! reports the first mismatch as a typed [`VirlError`] naming the tensor.
//!
//! [`Checkpoint::load_pretrained_resnet`] imports torchvision ResNet weights (a
//! `state_dict()` saved with safetensors) into the encoder's ResNet.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::safetensors::Load;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use safetensors::SafeTensors;
use virl_rng::SeededRng;

use crate::atomic_write::write_atomic;
use crate::error::{Result, VirlError};
use crate::methods::{MethodConfig, MethodName, Model};

/// A model's config and parameters. Clones share the parameters.
#[derive(Clone)]
pub struct Checkpoint {
    /// What the model is.
    pub config: MethodConfig,
    /// Its parameters (trainable: hand `varmap.all_vars()` to an optimiser).
    pub varmap: VarMap,
}

impl std::fmt::Debug for Checkpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.varmap.data().lock().map_or(0, |d| d.len());
        f.debug_struct("Checkpoint").field("config", &self.config).field("tensors", &n).finish()
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> VirlError + '_ {
    move |source| VirlError::Io { path: path.to_path_buf(), source }
}

fn corrupt(path: &Path, reason: impl ToString) -> VirlError {
    VirlError::CheckpointCorrupt { path: path.to_path_buf(), reason: reason.to_string() }
}

fn dtype_name(dtype: safetensors::Dtype) -> String {
    format!("{dtype:?}").to_lowercase()
}

impl Checkpoint {
    /// The `format` metadata value.
    pub const FORMAT: &'static str = "virl-checkpoint-v2";

    /// A freshly initialised model of this config.
    pub fn init(config: &MethodConfig, device: &Device) -> Result<Self> {
        let varmap = VarMap::new();
        config.build(VarBuilder::from_varmap(&varmap, DType::F32, device))?;
        Ok(Self { config: config.clone(), varmap })
    }

    /// A freshly initialised model whose random parameters are drawn from a PCG64 seeded with
    /// `seed`, so that the same seed gives the same initial model on every machine (candle's
    /// own CPU initialisation cannot be seeded; [`virl_rng::SeededRng`] keeps the numbers the
    /// same across dependency versions too). Weights of rank >= 2 (convolutions, linear
    /// layers) are Kaiming-normal, `std = sqrt(2 / fan_in)`; their biases uniform in
    /// `+-1 / sqrt(fan_in)` (candle's defaults); BatchNorm tensors keep their constant init.
    pub fn init_seeded(config: &MethodConfig, device: &Device, seed: u64) -> Result<Self> {
        let ckpt = Self::init(config, device)?;
        let mut rng = SeededRng::seed(seed);
        let tensors = ckpt.tensors()?; // sorted: the draw order is fixed
        for (name, t) in &tensors {
            let Some(stem) = name.strip_suffix(".weight").or_else(|| name.strip_suffix(".bias")) else {
                continue;
            };
            let Some(weight) = tensors.get(&format!("{stem}.weight")) else {
                continue;
            };
            if weight.rank() < 2 {
                continue; // BatchNorm affine parameters
            }
            let fan_in: usize = weight.dims()[1..].iter().product();
            let n = t.elem_count();
            let values: Vec<f32> = if name.ends_with(".weight") {
                let std = (2.0 / fan_in as f64).sqrt();
                (0..n).map(|_| (std * rng.standard_normal()) as f32).collect()
            } else {
                let bound = 1.0 / (fan_in as f64).sqrt();
                (0..n).map(|_| (bound * (2.0 * rng.unit_f64() - 1.0)) as f32).collect()
            };
            let fresh = Tensor::from_vec(values, t.dims(), device)?;
            let data = ckpt.varmap.data().lock().map_err(|_| VirlError::input("poisoned varmap"))?;
            if let Some(var) = data.get(name) {
                var.set(&fresh)?;
            }
        }
        Ok(ckpt)
    }

    /// The model over this checkpoint's parameters (shared: training the model trains them).
    pub fn model(&self) -> Result<Box<dyn Model>> {
        let device = self.device()?;
        self.config.build(VarBuilder::from_varmap(&self.varmap, DType::F32, &device))
    }

    /// The model for inference: over a copy of the parameters' current values, detached, so
    /// that no operation records autograd state (a model of [`Checkpoint::model`] takes its
    /// parameters as variables, and every op on them keeps its inputs alive). Build it after
    /// training; later changes to the parameters do not reach it.
    pub fn frozen_model(&self) -> Result<Box<dyn Model>> {
        let device = self.device()?;
        let tensors = self
            .tensors()?
            .into_iter()
            .map(|(k, t)| Ok((k, t.detach().copy()?)))
            .collect::<Result<HashMap<String, Tensor>>>()?;
        self.config.build_frozen(VarBuilder::from_tensors(tensors, DType::F32, &device))
    }

    /// The method of this checkpoint.
    pub fn method(&self) -> MethodName {
        self.config.name()
    }

    /// The device the parameters live on.
    pub fn device(&self) -> Result<Device> {
        let data = self.varmap.data().lock().map_err(|_| VirlError::input("poisoned varmap"))?;
        Ok(data.values().next().map_or(Device::Cpu, |v| v.as_tensor().device().clone()))
    }

    /// The parameters by name, sorted.
    fn tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        let data = self.varmap.data().lock().map_err(|_| VirlError::input("poisoned varmap"))?;
        Ok(data.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect())
    }

    /// Writes the checkpoint atomically (temporary file, fsync, rename).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let config = serde_json::to_string(&self.config)
            .map_err(|e| VirlError::config(format!("config does not serialise: {e}")))?;
        let metadata = HashMap::from([
            ("format".to_string(), Self::FORMAT.to_string()),
            ("method".to_string(), self.config.name().to_string()),
            ("config".to_string(), config),
        ]);
        let tensors = self.tensors()?;
        let bytes = safetensors::serialize(tensors.iter(), Some(metadata))
            .map_err(|e| VirlError::input(format!("cannot serialise parameters: {e}")))?;
        write_atomic(path, &bytes)
    }

    /// Reads only the config of a checkpoint file.
    pub fn read_config(path: impl AsRef<Path>) -> Result<MethodConfig> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        Self::config_of(path, &bytes)
    }

    fn config_of(path: &Path, bytes: &[u8]) -> Result<MethodConfig> {
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| corrupt(path, e))?;
        let cfg_err = |reason: String| VirlError::CheckpointConfig { path: path.to_path_buf(), reason };
        let meta = meta.metadata().as_ref().ok_or_else(|| cfg_err("no metadata".into()))?;
        match meta.get("format") {
            Some(f) if f == Self::FORMAT => {}
            Some(f) if f == "virl-checkpoint-v1" => {
                return Err(cfg_err(format!(
                    "format {f:?} predates methods (VIRL only, schedule inside the config); \
                     retrain it with this version's `virl pretrain`"
                )))
            }
            other => return Err(cfg_err(format!("format is {other:?}, expected {:?}", Self::FORMAT))),
        }
        let json = meta.get("config").ok_or_else(|| cfg_err("no config entry".into()))?;
        let config: MethodConfig = serde_json::from_str(json).map_err(|e| cfg_err(e.to_string()))?;
        config.validate().map_err(|e| cfg_err(e.to_string()))?;
        if let Some(m) = meta.get("method").filter(|m| **m != config.name().as_str()) {
            return Err(cfg_err(format!("method {m:?} does not match its config's {:?}", config.name().as_str())));
        }
        Ok(config)
    }

    /// Loads a checkpoint onto `device`, checking every tensor against the model its config
    /// describes: no tensor may be missing, unexpected, of another dtype or of another shape.
    pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        Self::from_bytes(&bytes, path, device)
    }

    /// [`Checkpoint::load`] from the bytes of a file; `origin` names it in errors.
    pub fn from_bytes(bytes: &[u8], origin: &Path, device: &Device) -> Result<Self> {
        let config = Self::config_of(origin, bytes)?;
        let ckpt = Self::init(&config, device)?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| corrupt(origin, e))?;
        copy_checked(&st, &ckpt.varmap, "", origin, true)?;
        Ok(ckpt)
    }

    /// Copies torchvision ResNet weights (`conv1.weight`, `layer1.0.bn1.running_mean`, ...)
    /// into `encoder.resnet.*` (every method with a ResNet keeps it there). Tensors the model lacks (`fc.*` when it has no classifier,
    /// `num_batches_tracked`) are ignored; missing, mis-shaped or mis-typed ones are errors.
    pub fn load_pretrained_resnet(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(path, e))?;
        copy_checked(&st, &self.varmap, "encoder.resnet.", path, false)
    }
}

/// Sets every variable of `varmap` under `prefix` from `st` (names without the prefix).
/// `strict`: also reject tensors of `st` that match no variable.
pub(crate) fn copy_checked(st: &SafeTensors, varmap: &VarMap, prefix: &str, path: &Path, strict: bool) -> Result<()> {
    let data = varmap.data().lock().map_err(|_| VirlError::input("poisoned varmap"))?;
    let mut names: Vec<&String> = data.keys().filter(|k| k.starts_with(prefix)).collect();
    names.sort();
    if names.is_empty() {
        return Err(VirlError::input(format!("the model has no parameter under {prefix:?}")));
    }
    for name in names {
        let key = &name[prefix.len()..];
        let var = &data[name];
        let view = st
            .tensor(key)
            .map_err(|_| VirlError::CheckpointMissingTensor { path: path.to_path_buf(), name: key.to_string() })?;
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(VirlError::CheckpointDtypeMismatch {
                path: path.to_path_buf(),
                name: key.to_string(),
                expected: "f32".into(),
                found: dtype_name(view.dtype()),
            });
        }
        if view.shape() != var.as_tensor().dims() {
            return Err(VirlError::CheckpointShapeMismatch {
                path: path.to_path_buf(),
                name: key.to_string(),
                expected: var.as_tensor().dims().to_vec(),
                found: view.shape().to_vec(),
            });
        }
        let t = view.load(var.as_tensor().device())?;
        var.set(&t)?;
    }
    if strict {
        let mut extra: Vec<String> = st
            .names()
            .into_iter()
            .filter(|n| !data.contains_key(&format!("{prefix}{n}")))
            .map(str::to_string)
            .collect();
        extra.sort();
        if let Some(name) = extra.into_iter().next() {
            return Err(VirlError::CheckpointUnexpectedTensor { path: path.to_path_buf(), name });
        }
    }
    Ok(())
}

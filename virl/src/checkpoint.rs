//! [`Checkpoint`]: a [`VirlConfig`] with its parameters, saved as one safetensors file.
//!
//! The file holds every parameter under its path (`encoder.resnet.conv1.weight`, ...) as f32,
//! and two metadata strings: `format` = [`Checkpoint::FORMAT`] and `config` = the config as
//! JSON. One file means one atomic write: it is written to a temporary file in the same
//! folder, flushed to disk, then renamed over the destination, so a reader never sees half
//! a checkpoint. Loading checks every tensor by name (missing, unexpected, dtype, shape) and
//! reports the first mismatch as a typed [`VirlError`] naming the tensor.
//!
//! [`Checkpoint::load_pretrained_resnet`] imports torchvision ResNet weights (a
//! `state_dict()` saved with safetensors) into the encoder's ResNet.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use candle_core::safetensors::Load;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use safetensors::SafeTensors;

use crate::config::VirlConfig;
use crate::error::{Result, VirlError};
use crate::model::VirlModel;

/// A model's config and parameters. Clones share the parameters.
#[derive(Clone)]
pub struct Checkpoint {
    /// What the model is.
    pub config: VirlConfig,
    /// Its parameters (trainable: hand `varmap.all_vars()` to an optimiser).
    pub varmap: VarMap,
}

impl std::fmt::Debug for Checkpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.varmap.data().lock().map_or(0, |d| d.len());
        f.debug_struct("Checkpoint").field("config", &self.config).field("tensors", &n).finish()
    }
}

/// One standard normal draw (Box-Muller on two uniforms).
fn standard_normal(rng: &mut Pcg64) -> f64 {
    let u1 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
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
    pub const FORMAT: &'static str = "virl-checkpoint-v1";

    /// A freshly initialised model of this config.
    pub fn init(config: &VirlConfig, device: &Device) -> Result<Self> {
        let varmap = VarMap::new();
        VirlModel::new(config, VarBuilder::from_varmap(&varmap, DType::F32, device))?;
        Ok(Self { config: config.clone(), varmap })
    }

    /// A freshly initialised model whose random parameters are drawn from a PCG64 seeded with
    /// `seed`, so that the same seed gives the same initial model on every machine (candle's
    /// own CPU initialisation cannot be seeded). Weights of rank >= 2 (convolutions, linear
    /// layers) are Kaiming-normal, `std = sqrt(2 / fan_in)`; their biases uniform in
    /// `+-1 / sqrt(fan_in)` (candle's defaults); BatchNorm tensors keep their constant init.
    pub fn init_seeded(config: &VirlConfig, device: &Device, seed: u64) -> Result<Self> {
        let ckpt = Self::init(config, device)?;
        let mut rng = Pcg64::seed_from_u64(seed);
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
                (0..n).map(|_| (std * standard_normal(&mut rng)) as f32).collect()
            } else {
                let bound = 1.0 / (fan_in as f64).sqrt();
                (0..n).map(|_| (bound * (2.0 * rng.random::<f64>() - 1.0)) as f32).collect()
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
    pub fn model(&self) -> Result<VirlModel> {
        let device = self.device()?;
        VirlModel::new(&self.config, VarBuilder::from_varmap(&self.varmap, DType::F32, &device))
    }

    fn device(&self) -> Result<Device> {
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
        let metadata =
            HashMap::from([("format".to_string(), Self::FORMAT.to_string()), ("config".to_string(), config)]);
        let tensors = self.tensors()?;
        let bytes = safetensors::serialize(tensors.iter(), Some(metadata))
            .map_err(|e| VirlError::input(format!("cannot serialise parameters: {e}")))?;
        write_atomic(path, &bytes)
    }

    /// Reads only the config of a checkpoint file.
    pub fn read_config(path: impl AsRef<Path>) -> Result<VirlConfig> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        Self::config_of(path, &bytes)
    }

    fn config_of(path: &Path, bytes: &[u8]) -> Result<VirlConfig> {
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| corrupt(path, e))?;
        let cfg_err = |reason: String| VirlError::CheckpointConfig { path: path.to_path_buf(), reason };
        let meta = meta.metadata().as_ref().ok_or_else(|| cfg_err("no metadata".into()))?;
        match meta.get("format") {
            Some(f) if f == Self::FORMAT => {}
            other => return Err(cfg_err(format!("format is {other:?}, expected {:?}", Self::FORMAT))),
        }
        let json = meta.get("config").ok_or_else(|| cfg_err("no config entry".into()))?;
        let config: VirlConfig = serde_json::from_str(json).map_err(|e| cfg_err(e.to_string()))?;
        config.validate().map_err(|e| cfg_err(e.to_string()))?;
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
    /// into `encoder.resnet.*`. Tensors the model lacks (`fc.*` when it has no classifier,
    /// `num_batches_tracked`) are ignored; missing, mis-shaped or mis-typed ones are errors.
    pub fn load_pretrained_resnet(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(path, e))?;
        copy_checked(&st, &self.varmap, "encoder.resnet.", path, false)
    }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, fsync, rename.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let file_name =
        path.file_name().ok_or_else(|| VirlError::input(format!("{} is not a file path", path.display())))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp: PathBuf = path.with_file_name(tmp_name);
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(path)(e)
    })
}

/// Sets every variable of `varmap` under `prefix` from `st` (names without the prefix).
/// `strict`: also reject tensors of `st` that match no variable.
fn copy_checked(st: &SafeTensors, varmap: &VarMap, prefix: &str, path: &Path, strict: bool) -> Result<()> {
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

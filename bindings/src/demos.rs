//! `virl._native.generate_demos` and `read_video`: the demonstration dataset of `virl demos`
//! (Rust `virl::demo_dataset`) from Python.

use std::path::PathBuf;

use numpy::PyArray4;
use pyo3::prelude::*;
use virl::demo_dataset::{generate, read_video as read, DemoSpec};
use virl_envs::{Embodiment, Variant};

use crate::error::{VirlErr, VirlResult};

/// Writes (or resumes) a dataset; returns the manifest as JSON text. `progress(done, total)` is
/// called from Rust with the GIL held, at most about 10 times a second.
#[pyfunction]
#[pyo3(signature = (out, embodiments, debris, variant, episodes, valid_fraction, size, seed, max_steps=None, progress=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn generate_demos(
    py: Python<'_>,
    out: PathBuf,
    embodiments: Vec<String>,
    debris: Vec<usize>,
    variant: &str,
    episodes: usize,
    valid_fraction: f64,
    size: u32,
    seed: u64,
    max_steps: Option<u32>,
    progress: Option<Py<PyAny>>,
) -> VirlResult<String> {
    let embodiments = embodiments.iter().map(|e| e.parse::<Embodiment>()).collect::<Result<Vec<_>, _>>()?;
    let variant = if variant == "demo" { Variant::Standard } else { variant.parse::<Variant>()? };
    let spec = DemoSpec { embodiments, debris, variant, episodes, valid_fraction, size, seed, max_steps };
    let last = std::sync::Mutex::new(std::time::Instant::now());
    let report = |done: usize, total: usize| {
        let Some(cb) = &progress else { return };
        let mut t = last.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if done < total && t.elapsed().as_secs_f64() < 0.1 {
            return;
        }
        *t = std::time::Instant::now();
        // A failing callback must not abort the dataset: its error is printed, not raised.
        Python::attach(|py| {
            if let Err(e) = cb.call1(py, (done, total)) {
                e.print(py);
            }
        });
    };
    let manifest = py.detach(|| generate(&out, &spec, &report))?;
    serde_json::to_string(&manifest).map_err(|e| VirlErr::input(e.to_string()))
}

/// Reads one video folder: `(frames uint8 (t, h, w, 3), annotations JSON text or None)`.
#[pyfunction]
pub(crate) fn read_video(py: Python<'_>, path: PathBuf) -> VirlResult<(Bound<'_, PyArray4<u8>>, Option<String>)> {
    let video = py.detach(|| read(&path))?;
    let [h, w] = [video.hw[0] as usize, video.hw[1] as usize];
    let arr = numpy::ndarray::Array4::from_shape_vec((video.num_frames, h, w, 3), video.frames)
        .map_err(|e| VirlErr::input(format!("{}: {e}", path.display())))?;
    let ann =
        video.annotations.map(|a| serde_json::to_string(&a)).transpose().map_err(|e| VirlErr::input(e.to_string()))?;
    Ok((PyArray4::from_owned_array(py, arr), ann))
}

//! `virl._native.pretrain`, `fit_reward`, `eval_reward`, `rollout`: the jobs of the `virl`
//! command-line tool, the same Rust functions, from Python. Each takes its spec as JSON text (the
//! serde form of `virl::PretrainSpec`, `virl::FitRewardSpec`, `virl::evaluation::EvalRewardSpec`,
//! `RolloutSpec`), runs with the GIL released and returns the JSON report as text. `pretrain`
//! reports its progress to an optional Python callable.

use std::sync::atomic::{AtomicUsize, Ordering};

use pyo3::prelude::*;
use virl::evaluation::{EvalRewardSpec, RolloutSpec};
use virl::PretrainSpec;

use crate::error::{VirlErr, VirlResult};

fn spec<T: serde::de::DeserializeOwned>(what: &str, json: &str) -> VirlResult<T> {
    serde_json::from_str(json).map_err(|e| VirlErr::input(format!("{what} spec: {e}")))
}

/// Runs (or resumes) a pretraining; returns its summary. `progress(step, total, loss, line)` is
/// called with the GIL held after every step (`line` None) and with each status line the run
/// prints (`step` the last step done, `loss` NaN). A failing callback's error is printed, not
/// raised: the run goes on.
#[pyfunction]
#[pyo3(signature = (spec_json, progress=None))]
pub(crate) fn pretrain(py: Python<'_>, spec_json: &str, progress: Option<Py<PyAny>>) -> VirlResult<String> {
    let s: PretrainSpec = spec("pretrain", spec_json)?;
    let call = |args: (usize, usize, f64, Option<&str>)| {
        let Some(cb) = &progress else { return };
        Python::attach(|py| {
            if let Err(e) = cb.call1(py, args) {
                e.print(py);
            }
        });
    };
    // The last step done and the total, for the status lines.
    let (step_at, total_at) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let summary = py.detach(|| {
        virl::pretrain(
            &s,
            &mut |log, total| {
                step_at.store(log.step, Ordering::Relaxed);
                total_at.store(total, Ordering::Relaxed);
                call((log.step, total, log.loss, None));
            },
            &mut |line| {
                let (step, total) = (step_at.load(Ordering::Relaxed), total_at.load(Ordering::Relaxed));
                call((step, total, f64::NAN, Some(line)))
            },
        )
    })?;
    Ok(summary.to_string())
}

/// Refits a learned reward's goal (another form, other videos) into a new encoder folder;
/// returns the report.
#[pyfunction]
pub(crate) fn fit_reward(py: Python<'_>, spec_json: &str) -> VirlResult<String> {
    let s: virl::FitRewardSpec = spec("fit_reward", spec_json)?;
    Ok(py.detach(|| virl::fit_reward(&s))?.to_string())
}

/// Evaluates a learned reward; returns the report.
#[pyfunction]
pub(crate) fn eval_reward(py: Python<'_>, spec_json: &str) -> VirlResult<String> {
    let s: EvalRewardSpec = spec("eval_reward", spec_json)?;
    Ok(py.detach(|| virl::evaluation::eval_reward(&s))?.to_string())
}

/// Runs simulator episodes scored by a learned reward; returns the report.
#[pyfunction]
pub(crate) fn rollout(py: Python<'_>, spec_json: &str) -> VirlResult<String> {
    let s: RolloutSpec = spec("rollout", spec_json)?;
    Ok(py.detach(|| virl::evaluation::rollout(&s))?.to_string())
}

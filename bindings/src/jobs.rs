//! `virl._native.pretrain`, `eval_reward`, `rollout`: the jobs of the `virl` command-line tool,
//! the same Rust functions, from Python. Each takes its spec as JSON text (the serde form of
//! `virl::PretrainSpec`, `virl::evaluation::EvalRewardSpec`, `RolloutSpec`), runs with the GIL
//! released and returns the JSON report as text.

use pyo3::prelude::*;
use virl::evaluation::{EvalRewardSpec, RolloutSpec};
use virl::PretrainSpec;

use crate::error::{VirlErr, VirlResult};

fn spec<T: serde::de::DeserializeOwned>(what: &str, json: &str) -> VirlResult<T> {
    serde_json::from_str(json).map_err(|e| VirlErr::input(format!("{what} spec: {e}")))
}

/// Runs (or resumes) a pretraining; returns its summary.
#[pyfunction]
pub(crate) fn pretrain(py: Python<'_>, spec_json: &str) -> VirlResult<String> {
    let s: PretrainSpec = spec("pretrain", spec_json)?;
    Ok(py.detach(|| virl::pretrain(&s, &mut |_, _| {}, &mut |_| {}))?.to_string())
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

//! [`device`]: the candle device a job runs on, by name (`cpu`, `cuda`, `cuda:N`, `metal`,
//! `metal:N`), as the specs' `device` fields and the tools' `--device` flags give it.
//!
//! CUDA and Metal need virl built with the cargo feature of that name (`cargo build --release
//! -p virl --features cuda`; it needs the CUDA toolkit, `nvcc` on the path), which turns on
//! candle's. Without it, asking for the device is a [`VirlError::InvalidConfig`] that says so.
//!
//! ```
//! assert!(virl::device("cpu").unwrap().is_cpu());
//! assert!(virl::device("tpu").is_err());
//! ```

use candle_core::Device;

use crate::error::{Result, VirlError};

/// The name of the default device (`"cpu"`): the specs' `device` field when absent.
pub fn default_device_name() -> String {
    "cpu".into()
}

/// The device `name` stands for: `cpu`, `cuda` (GPU 0) or `cuda:N`, `metal` or `metal:N`.
pub fn device(name: &str) -> Result<Device> {
    let lower = name.trim().to_ascii_lowercase();
    let (kind, ordinal) = match lower.split_once(':') {
        Some((k, n)) => {
            let n = n.parse::<usize>().map_err(|_| {
                VirlError::config(format!("device {name:?}: the ordinal after ':' must be a number (cuda:0)"))
            })?;
            (k, n)
        }
        None => (lower.as_str(), 0),
    };
    let not_built = |feature: &str| {
        VirlError::config(format!(
            "device {name:?}: this build of virl has no {feature} support (rebuild with `--features {}`)",
            feature.to_ascii_lowercase()
        ))
    };
    let failed = |e: candle_core::Error| VirlError::config(format!("device {name:?}: {e}"));
    match kind {
        "cpu" if ordinal == 0 => Ok(Device::Cpu),
        "cuda" if candle_core::utils::cuda_is_available() => Device::new_cuda(ordinal).map_err(failed),
        "cuda" => Err(not_built("CUDA")),
        "metal" if candle_core::utils::metal_is_available() => Device::new_metal(ordinal).map_err(failed),
        "metal" => Err(not_built("Metal")),
        _ => Err(VirlError::config(format!("unknown device {name:?} (cpu, cuda, cuda:N, metal, metal:N)"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_missing_backends_say_how_to_get_them() {
        assert!(device("cpu").unwrap().is_cpu());
        assert!(device(" CPU ").unwrap().is_cpu());
        assert!(device("cpu:1").is_err());
        assert!(device("cuda:x").unwrap_err().to_string().contains("ordinal"));
        assert!(device("gpu").unwrap_err().to_string().contains("unknown device"));
        if !candle_core::utils::cuda_is_available() {
            let e = device("cuda").unwrap_err().to_string();
            assert!(e.contains("no CUDA support") && e.contains("--features cuda"), "{e}");
        }
        if !candle_core::utils::metal_is_available() {
            assert!(device("metal:0").unwrap_err().to_string().contains("--features metal"));
        }
    }
}

#[cfg(all(test, feature = "envs"))]
mod spec_tests {
    use crate::evaluation::{EvalRewardSpec, RolloutSpec};
    use crate::PretrainSpec;

    #[test]
    fn specs_without_a_device_still_parse_and_default_to_the_cpu() {
        let eval: EvalRewardSpec = serde_json::from_str(r#"{"encoder": "builtin:gripper"}"#).unwrap();
        assert_eq!(eval.device, "cpu");
        let rollout: RolloutSpec = serde_json::from_str(
            r#"{"embodiment": "gripper", "debris": 3, "variant": "standard", "policy": "still",
                "episodes": 1, "seed": 0}"#,
        )
        .unwrap();
        assert_eq!(rollout.device, "cpu");
        let pretrain: PretrainSpec =
            serde_json::from_str(r#"{"data": "d", "out": "o", "method": "virl", "preset": "tiny"}"#).unwrap();
        assert_eq!(pretrain.device, "cpu");
        let cuda: EvalRewardSpec = serde_json::from_str(r#"{"encoder": "x", "device": "cuda:1"}"#).unwrap();
        assert_eq!(cuda.device, "cuda:1");
    }
}

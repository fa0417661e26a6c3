//! The built-in encoders (feature `builtin-encoders`, on by default): one `small` encoder per
//! held-out embodiment, compiled into the crate, so that a reward is always cross-embodiment.
//!
//! `builtin:gripper` is the encoder that never saw the gripper: pretrained on 1- and 2-debris
//! demonstrations of the short, medium and long sticks, and so on. How each was made (data, command,
//! numbers) is in `virl/encoders/README.md`; the files are `virl/encoders/{name}/`.
//!
//! ```
//! let mut model = virl::RewardModel::open("builtin:gripper")?;
//! assert_eq!(model.image_size_px(), 64);
//! assert!(virl::builtin_encoders::NAMES.contains(&"longstick"));
//! # Ok::<(), virl::VirlError>(())
//! ```

use std::path::Path;

use crate::error::{Result, VirlError};
use crate::reward::RewardModel;

macro_rules! builtin {
    ($($name:literal),+) => {
        /// The names accepted after `builtin:`: the embodiment each encoder never saw.
        pub const NAMES: &[&str] = &[$($name),+];

        fn files(name: &str) -> Option<(&'static [u8], &'static [u8])> {
            match name {
                $($name => Some((
                    include_bytes!(concat!("../../encoders/", $name, "/encoder.safetensors")),
                    include_bytes!(concat!("../../encoders/", $name, "/reward.json")),
                )),)+
                _ => None,
            }
        }
    };
}

builtin!("gripper", "shortstick", "mediumstick", "longstick");

/// Loads a built-in encoder by name (ignoring case, `-` and `_`: `short-stick` works).
pub fn load(name: &str) -> Result<RewardModel> {
    load_on(name, &candle_core::Device::Cpu)
}

/// [`load`] with the parameters on `device`.
pub fn load_on(name: &str, device: &candle_core::Device) -> Result<RewardModel> {
    let key = crate::name_key(name);
    let (encoder, reward) = files(&key).ok_or_else(|| {
        VirlError::Encoder(format!("unknown built-in encoder {name:?} (known: {})", NAMES.join(", ")))
    })?;
    RewardModel::from_bytes_on(encoder, reward, Path::new(&format!("builtin:{key}")), device)
}

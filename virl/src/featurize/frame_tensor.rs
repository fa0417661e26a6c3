//! [`frame_tensor`]: whole frames as the network input of XIRL, TCN and LIFS.
//!
//! `u8 (s, s, 3)` frames -> `f32 (n, 3, s, s)` scaled to `[0, 1]`, without ImageNet mean and
//! standard deviation (XIRL's X-MAGICAL pipeline). Methods that see whole frames use no
//! detections: boxes and missed detections do not change their input.
//!
//! ```
//! use candle_core::Device;
//! let frames = [vec![0u8, 255, 51], vec![255u8, 0, 0]]; // two 1 x 1 frames
//! let refs: Vec<virl::FrameRef> = frames.iter().map(|f| virl::FrameRef { rgb_hw3: f, boxes: &[] }).collect();
//! let x = virl::frame_tensor(&refs, 1, &Device::Cpu).unwrap();
//! assert_eq!(x.dims(), &[2, 3, 1, 1]);
//! assert_eq!(x.flatten_all().unwrap().to_vec1::<f32>().unwrap(), vec![0.0, 1.0, 0.2, 1.0, 0.0, 0.0]);
//! ```

use candle_core::{Device, Tensor};

use crate::error::{Result, VirlError};
use crate::methods::FrameRef;

/// `n` frames of side `size_px` as one `(n, 3, size_px, size_px)` tensor in `[0, 1]`.
pub fn frame_tensor(frames: &[FrameRef<'_>], size_px: usize, device: &Device) -> Result<Tensor> {
    let bytes = size_px * size_px * 3;
    if frames.is_empty() {
        return Err(VirlError::input("a frame batch needs at least one frame"));
    }
    let plane = size_px * size_px;
    let mut data = vec![0f32; frames.len() * bytes];
    for (k, f) in frames.iter().enumerate() {
        if f.rgb_hw3.len() != bytes {
            return Err(VirlError::input(format!(
                "frame {k} has {} bytes, expected {size_px} x {size_px} x 3",
                f.rgb_hw3.len()
            )));
        }
        // (s, s, 3) u8 -> (3, s, s) f32, divided exactly as graphify's node images
        let out = &mut data[k * bytes..(k + 1) * bytes];
        for (p, rgb) in f.rgb_hw3.chunks_exact(3).enumerate() {
            for (ch, &v) in rgb.iter().enumerate() {
                out[ch * plane + p] = f32::from(v) / 255.0;
            }
        }
    }
    Ok(Tensor::from_vec(data, (frames.len(), 3, size_px, size_px), device)?)
}

//! Resizing frames (and their boxes) to the encoder's input size.
//!
//! Area averaging, as `cv2.INTER_AREA` / PIL's `BOX` filter: each output pixel is the mean of
//! the source pixels it covers, weighted by the covered fraction. A box scales with the frame.
//!
//! ```
//! use virl::frame_resize::resize_area;
//! // a 2x2 frame of black and white columns -> one grey pixel
//! let src = [0u8, 0, 0, 255, 255, 255, 0, 0, 0, 255, 255, 255];
//! assert_eq!(resize_area(&src, 2, 2, 1, 1).unwrap(), vec![128, 128, 128]);
//! ```

use crate::data::ObjectBox;
use crate::error::{Result, VirlError};

/// For each output index along an axis: the covered source indices and their weights.
fn axis_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f64)>> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|o| {
            let (lo, hi) = (o as f64 * scale, (o + 1) as f64 * scale);
            let mut w = Vec::new();
            let mut i = lo.floor() as usize;
            while (i as f64) < hi && i < src {
                let cover = (hi.min((i + 1) as f64) - lo.max(i as f64)).max(0.0);
                if cover > 1e-12 {
                    w.push((i, cover / scale));
                }
                i += 1;
            }
            w
        })
        .collect()
}

/// Resizes a `u8 (h, w, 3)` frame to `(out_h, out_w, 3)` by area averaging (rounded to nearest).
/// The same size returns a copy.
pub fn resize_area(frame_hw3: &[u8], h: usize, w: usize, out_h: usize, out_w: usize) -> Result<Vec<u8>> {
    if h == 0 || w == 0 || out_h == 0 || out_w == 0 || frame_hw3.len() != h * w * 3 {
        return Err(VirlError::input(format!(
            "resize: frame has {} bytes for {h} x {w} x 3, target {out_h} x {out_w} (all non-empty)",
            frame_hw3.len()
        )));
    }
    if (h, w) == (out_h, out_w) {
        return Ok(frame_hw3.to_vec());
    }
    let (rows, cols) = (axis_weights(h, out_h), axis_weights(w, out_w));
    let mut out = vec![0u8; out_h * out_w * 3];
    for (orow, rw) in rows.iter().enumerate() {
        for (ocol, cw) in cols.iter().enumerate() {
            let mut acc = [0f64; 3];
            for &(r, wr) in rw {
                for &(c, wc) in cw {
                    let px = &frame_hw3[(r * w + c) * 3..(r * w + c) * 3 + 3];
                    for ch in 0..3 {
                        acc[ch] += wr * wc * f64::from(px[ch]);
                    }
                }
            }
            for ch in 0..3 {
                out[(orow * out_w + ocol) * 3 + ch] = acc[ch].round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    Ok(out)
}

/// Scales boxes from an `h x w` frame to an `out_h x out_w` one.
pub fn resize_boxes(boxes: &[ObjectBox], h: usize, w: usize, out_h: usize, out_w: usize) -> Vec<ObjectBox> {
    let (sx, sy) = (out_w as f32 / w as f32, out_h as f32 / h as f32);
    boxes
        .iter()
        .map(|b| {
            let [x1, y1, x2, y2] = b.bbox_xyxy_px;
            ObjectBox { bbox_xyxy_px: [x1 * sx, y1 * sy, x2 * sx, y2 * sy], ..*b }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_average_by_hand() {
        // 3 columns -> 2: output 0 covers col 0 fully and half of col 1 (weights 2/3, 1/3)
        let src: Vec<u8> = [0u8, 90, 240].iter().flat_map(|&v| [v, v, v]).collect();
        let out = resize_area(&src, 1, 3, 1, 2).unwrap();
        assert_eq!(out, vec![30, 30, 30, 190, 190, 190]); // (0*2+90)/3, (90+240*2)/3
                                                          // upsampling repeats pixels
        let up = resize_area(&[10, 20, 30], 1, 1, 2, 2).unwrap();
        assert_eq!(up, [10, 20, 30].repeat(4));
        assert!(resize_area(&[0; 5], 1, 2, 1, 1).is_err());
    }

    #[test]
    fn a_uniform_frame_stays_uniform_and_boxes_scale() {
        let src = vec![77u8; 112 * 112 * 3];
        assert!(resize_area(&src, 112, 112, 64, 64).unwrap().iter().all(|&v| v == 77));
        let b = ObjectBox { id: 3, class: crate::ObjectClass::Debris, bbox_xyxy_px: [28.0, 56.0, 56.0, 112.0] };
        let r = resize_boxes(&[b], 112, 112, 64, 64)[0];
        assert_eq!(r.bbox_xyxy_px, [16.0, 32.0, 32.0, 64.0]);
        assert_eq!(r.id, 3);
    }
}

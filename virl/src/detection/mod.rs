//! Object boxes from pixels, for videos without annotations.

mod detector;

pub use detector::{
    ColourPair, Connectivity, DetectionFailure, FrameStatus, PixelDetector, PixelDetectorConfig, Rgb, TrackedBoxes,
    TrackingDetector, TrackingStats,
};

//! Data: object boxes, frame resizing, videos in memory, and (feature `envs`) demonstration
//! datasets made by the simulator's experts and loading them.

#[cfg(feature = "envs")]
pub mod demo_dataset;
pub mod frame_resize;
#[cfg(feature = "envs")]
mod load_videos;
mod object_box;
mod train_video;

#[cfg(feature = "envs")]
pub use load_videos::{load_videos, VideoFilter};
pub use object_box::{ObjectBox, ObjectClass};
pub use train_video::{name_key, TrainVideo};

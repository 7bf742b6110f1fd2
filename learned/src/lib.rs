//! Learned contact-anchored policies: the paper's VQ-BeT model, read from the released checkpoint
//! layout and run on candle (pure Rust, CPU).
//!
//! The model (CAP_FACTS "Model"): a timm ResNet encoder (eval-mode batch norm, folded into the
//! convolutions here) whose pooled feature goes through `Linear(F -> 256, no bias)`; the anchor
//! through `Linear(3 -> 256, no bias)`; per step the anchor half then the image half make the
//! GPT's 512-wide input; a window of 3 steps, a short history padded by repeating its first entry.
//! The GPT's newest output chooses a first code, then a second code given the first (argmax:
//! the released temperature 1e-6), and offsets; the action is the VQ-VAE decoder's output for the
//! sum of the two codes plus their offsets: 7 values in CAP's frame (delta translation, axis-angle
//! rotation, absolute gripper), no normalisation.
//!
//! - [`Checkpoint`] reads `.pt` (released layout) and `.safetensors`, [`ModelConfig`] reads the
//!   sizes from the shapes and names any missing, extra or mis-shaped tensor.
//! - [`CapModel`] runs a window; [`CapPolicy`] implements `ContactPolicy` with a frame cache, so a
//!   step encodes one new frame.
//! - The encoder runs on one of two engines ([`EncoderEngine`]): channels-last im2col on `gemm`,
//!   or candle's own convolution.

pub mod bench;
mod checkpoint;
mod config;
pub mod conv;
mod encoder;
mod error;
mod head;
mod model;
mod policy;
mod preprocess;
mod random;
pub mod train;
mod window_file;

pub use checkpoint::{Checkpoint, CheckpointMeta, HEAD_DICT, MODEL_DICT};
pub use config::{
    BlockKind, ENCODER_PREFIX, EncoderConfig, GptConfig, HEAD_PREFIX, HeadConfig, ModelConfig, ReleasedTask,
    StageConfig,
};
pub use encoder::{EncoderEngine, ImageEncoder, build_encoder};
pub use error::{LearnedError, Result};
pub use head::{Head, HeadOutput};
pub use model::{ACTION_DIM, CapModel, Prediction, pad_window};
pub use policy::{CacheStats, CapPolicy};
pub use preprocess::{Crop, IMAGENET_MEAN, IMAGENET_STD, Jitter, PreparedImage, prepare, prepare_region};
pub use random::random_checkpoint;
pub use window_file::{read_rgb_png, read_window_file};

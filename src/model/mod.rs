//! Models: locating the ONNX Runtime library, loading sessions, the model contract and the manifest.

pub mod contract;
pub mod manifest;
pub mod onnx;
pub mod runtime;

pub use contract::{ModelInfo, Role};
pub use manifest::{Manifest, ManifestEntry};
pub use onnx::OnnxModel;

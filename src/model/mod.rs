//! Models: locating the ONNX Runtime library, loading sessions, the model contract (one table per role, with the tensor
//! names in [`names`]) and the manifest.

pub mod check;
pub mod contract;
pub mod manifest;
pub mod names;
pub mod onnx;
pub mod runtime;

pub use contract::{ModelInfo, Role, RoleInfo};
pub use manifest::{Manifest, ManifestEntry};
pub use onnx::OnnxModel;

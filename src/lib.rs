//! AdaMesh Live: a realtime runtime that turns live speech into a 3D talking face.
//!
//! Data flow (see ARCHITECTURE.md): audio source -> [`audio::ring`] -> [`live::worker`] running the
//! [`pipeline::Pipeline`] (resample, speech encoder, expression) -> bounded channel of
//! [`frame::AnimationFrame`]s -> [`scheduler::FrameScheduler`] -> [`sink`]s.

pub mod adapt;
pub mod arkit;
pub mod audio;
pub mod bench;
pub mod clock;
pub mod config;
pub mod container;
pub mod error;
pub mod frame;
pub mod gltf;
pub mod latency;
pub mod live;
pub mod model;
pub mod pipeline;
pub mod pose;
pub mod profile;
pub mod rt;
pub mod safe_io;
pub mod scheduler;
pub mod serve;
pub mod sink;
pub mod timeline;
pub mod track;
pub mod video;
pub mod viewer;

pub use error::{Error, Result};

#[cfg(test)]
#[global_allocator]
static ALLOC_CHECK: assert_no_alloc::AllocDisabler = assert_no_alloc::AllocDisabler;

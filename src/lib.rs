//! dojo: a training server for continuous-control reinforcement learning.
//!
//! The crate is layered in one direction,
//! `server -> job -> algo -> {nn, buffer} -> {checkpoint, dojo_envs}`: nothing below the server
//! knows about gRPC, and the environments know nothing of learning. `checkpoint` is the file
//! format of training state, below both `algo` and `buffer`, which write into it.
//! `job` runs training jobs on their own threads with a SQLite store; `server` is the gRPC API.
//! `render` encodes the environments' frames as GIFs for the server, drawn by dojo-envs'
//! rasteriser (`server -> render -> dojo_envs::render::raster`).
#![warn(missing_docs)]

pub mod algo;
pub mod bench;
pub mod buffer;
pub mod checkpoint;
pub mod job;
pub mod nn;
pub mod onnx;
pub mod render;
pub mod server;

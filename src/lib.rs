//! The `hybridpf` command-line tools and service as a library: the binary
//! (`src/main.rs`) and the Python extension (`python/`) run the same
//! commands, so a Python call gives the CLI's result.

pub mod commands;
pub mod files;
pub mod models;
pub mod render;
pub mod server;

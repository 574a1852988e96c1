//! # hairbrush (the application)
//!
//! Wires the crates together for the command line: loading the head and the database, exporting
//! styles, and the headless demo. `main.rs` only parses arguments and calls in here, so that tests
//! can drive the same code.

#![forbid(unsafe_code)]

pub mod cli;
pub mod collab_cmd;
pub mod context;
pub mod export;
pub mod import;
pub mod models_cmd;
pub mod render;
pub mod render_cmd;
pub mod session_cmd;
pub mod store_log;
pub mod suggest;

//! # hairbrush-tests
//!
//! End-to-end tests, tidy checks and stored-log fixtures of the workspace. The library holds
//! shared test support; the tests live in `tests/tests/`.

pub mod gltf;
pub mod sessions;

pub mod collab;

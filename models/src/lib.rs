//! # hairbrush-models
//!
//! Home of the strip-pair hairstyle classifier of the paper's "Hairstyle prediction" section (candle):
//! training, held-out evaluation, shipped weights and deterministic inference behind core's classifier
//! trait. Nothing is implemented here yet; the prediction issue fills this crate. Until then the
//! product uses core's built-in nearest-strip baseline, and this crate exposes no API.

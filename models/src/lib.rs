//! # hairbrush-models
//!
//! The strip-pair hairstyle classifier of the paper's "Hairstyle prediction" section, in candle:
//! the network ([`net`]), what it sees ([`features`]), generated training and held-out queries
//! ([`data`]), training ([`train`]), held-out evaluation against core's baseline ([`eval`]) and
//! inference behind core's `StyleClassifier` trait ([`classifier`]). One network covers every style
//! of the database (scalp, beard and eyebrow).

// `kernel` alone may use `unsafe` (the vector intrinsics), each block with its reason.
#![deny(unsafe_code)]

pub mod classifier;
pub mod data;
pub mod error;
pub mod eval;
pub mod features;
pub mod kernel;
pub mod net;
pub mod train;
pub mod weights;
pub mod whiten;

pub use classifier::PairNet;
pub use error::{ModelError, Result};
pub use net::{Config, Model};

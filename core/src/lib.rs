//! # hairbrush-core
//!
//! The pure heart of HairBrush: strip geometry, the head, the hairstyle database, strip meshes and
//! export formats. No I/O, no threads, no async: callers read files into bytes and write bytes out.
//!
//! ## Data model
//!
//! - A [`strip::Strip`] is [`strip::N_SAMPLES`] samples evenly spaced by arc length along a medial axis,
//!   each with a frame `(d, r, n)` and a width, plus one cross curvature for its U-shaped section.
//! - The [`head::Head`] is a triangle mesh with its cranium frame, scalp region, signed-distance
//!   [`levelset::LevelSet`] and exact surface queries.
//! - The [`db::Database`] holds hairstyles; each style has a base model and blendshape variations of
//!   the same topology (strip `i` of every model shares its root), outer/inner layer labels, and five
//!   representative clusters for training the classifier.
//! - [`mesh::Mesh`] is what renderers and exporters consume.
//!
//! ```
//! use hairbrush_core::{glam::Vec3, strip::{Strip, StripStyle}, mesh::mesh_strip};
//! let stroke = [Vec3::new(0.0, 8.4, 0.5), Vec3::new(0.0, 8.0, -0.3), Vec3::new(0.0, 7.2, -0.5)];
//! let strip = Strip::from_polyline(&stroke, StripStyle::default(), Vec3::Y).unwrap();
//! let mesh = mesh_strip(&strip, 5).unwrap();
//! assert_eq!(mesh.positions.len(), 30 * 5);
//! ```

// `unsafe` only in `cpu` (calling the copies of loops compiled for AVX2 or AVX-512 once the CPU's
// features are detected, and cache prefetch hints).
#![deny(unsafe_code)]

pub mod brush;
pub mod cpu;
pub mod db;
pub mod distance;
pub mod error;
pub mod export;
pub mod geom;
pub mod head;
pub mod import;
pub mod levelset;
pub mod mesh;
pub mod obj;
pub mod rng;
pub mod session;
pub mod strip;
pub mod suggest;

pub use error::{CoreError, Result};
pub use glam;

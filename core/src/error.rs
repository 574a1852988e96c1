//! Errors of the core crate: one enum whose variants carry what went wrong and the offending values.

use thiserror::Error;

/// Everything that can go wrong in `hairbrush-core`.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    /// A polyline had too few or too many points.
    #[error("polyline has {n_points} points; a strip needs between {min} and {max}")]
    PolylineSize {
        /// Points given.
        n_points: usize,
        /// Smallest accepted count.
        min: usize,
        /// Largest accepted count.
        max: usize,
    },
    /// A coordinate was NaN or infinite.
    #[error("point {index} has a non-finite coordinate ({x}, {y}, {z})")]
    NonFinite {
        /// Index of the offending point.
        index: usize,
        /// Its x coordinate.
        x: f32,
        /// Its y coordinate.
        y: f32,
        /// Its z coordinate.
        z: f32,
    },
    /// A coordinate was finite but absurdly far from the head.
    #[error(
        "point {index} lies {magnitude} units from the origin; coordinates beyond {limit} are rejected"
    )]
    OutOfRange {
        /// Index of the offending point.
        index: usize,
        /// Its distance from the origin.
        magnitude: f32,
        /// The largest accepted distance.
        limit: f32,
    },
    /// The polyline has (almost) no length.
    #[error("polyline is degenerate: total length {length} is below {min_length}")]
    Degenerate {
        /// Measured arc length.
        length: f32,
        /// Smallest accepted arc length.
        min_length: f32,
    },
    /// A parameter was out of its valid range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// The value given, as text.
        value: String,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// OBJ bytes could not be parsed.
    #[error("obj parse error at line {line}: {message}")]
    Obj {
        /// One-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A head mesh was unusable (no faces in the chosen group, no scalp, ...).
    #[error("unusable head mesh: {0}")]
    Head(String),
    /// A style, variation or curl level that does not exist.
    #[error("unknown {what}: {value}")]
    Unknown {
        /// What was looked up ("style", "variation", ...).
        what: &'static str,
        /// The key that was not found.
        value: String,
    },
    /// Hair geometry could not be imported (no usable cards or strands, inconsistent topology).
    #[error("import failed: {0}")]
    Import(String),
    /// Bytes that should hold an op or a document could not be decoded.
    #[error("decode error: {0}")]
    Decode(String),
    /// An op written by a newer (or unknown) schema.
    #[error(
        "unknown op schema version {found}; this build reads versions {oldest} to {supported}",
        oldest = crate::session::OLDEST_SCHEMA_VERSION
    )]
    Schema {
        /// The version found.
        found: u32,
        /// The version this build reads.
        supported: u32,
    },
    /// An op that is malformed or cannot apply (it names an unknown op or strip, its recomputed
    /// geometry differs from what was accepted, ...).
    #[error("op {op}: {message}")]
    InvalidOp {
        /// The op's id (`actor/seq`), or its index in the log.
        op: String,
        /// What is wrong.
        message: String,
    },
    /// Export failed (image encoding, size limits).
    #[error("export failed: {0}")]
    Export(String),
}

/// Result type of the core crate.
pub type Result<T, E = CoreError> = std::result::Result<T, E>;

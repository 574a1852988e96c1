//! Event-sourced sessions: the op schema ([`op`]), accepted geometry kept compactly ([`geometry`]),
//! the pure incremental fold `Scene = fold(ops)` with per-user selective undo/redo ([`fold`]), making
//! ops from user actions ([`make`]) and scripted sessions ([`script`]).
//!
//! The automerge document that orders the ops between replicas lives in `hairbrush-sync`; storage in
//! `hairbrush-storage`. Here everything is pure: ops in, scene out.

pub mod admit;
pub mod fold;
pub mod geometry;
pub mod make;
pub mod op;
pub mod random;
pub mod script;

pub use fold::{FoldContext, Folder, ReplayMode, Scene};
pub use make::{OpMaker, Selection};
pub use op::{
    ActorId, OLDEST_SCHEMA_VERSION, Op, OpBody, OpId, SCHEMA_VERSION, StripId, StrokeRole,
};
pub use script::{Action, Script, Step};

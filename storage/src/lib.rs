//! # hairbrush-storage
//!
//! Home of session storage: the op log, snapshots, users and hashed access tokens, in SQLite (sqlx)
//! with PostgreSQL behind the same interface later. Nothing is implemented here yet; the event-sourced
//! sessions issue fills this crate, and until then it exposes no API.

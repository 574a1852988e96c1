//! Shared set-up of the core integration tests: the default head and database, built once per test
//! binary (the head alone for tests that need no database). Each test binary uses a part of it.
#![allow(dead_code)]

use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::head::Head;
use std::sync::OnceLock;

/// The hm08 head.
pub fn head() -> &'static Head {
    static HEAD: OnceLock<Head> = OnceLock::new();
    HEAD.get_or_init(|| Head::hm08().expect("hm08 loads"))
}

/// The hm08 head and the default database.
pub fn world() -> (&'static Head, &'static Database) {
    static DB: OnceLock<Database> = OnceLock::new();
    let head = head();
    (
        head,
        DB.get_or_init(|| Database::generate(head, DEFAULT_SEED).expect("database generates")),
    )
}

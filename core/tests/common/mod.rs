//! Shared set-up of the core integration tests: the default head and database, built once per test
//! binary.

use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::head::Head;
use std::sync::OnceLock;

/// The hm08 head and the default database.
pub fn world() -> &'static (Head, Database) {
    static WORLD: OnceLock<(Head, Database)> = OnceLock::new();
    WORLD.get_or_init(|| {
        let head = Head::hm08().expect("hm08 loads");
        let db = Database::generate(&head, DEFAULT_SEED).expect("database generates");
        (head, db)
    })
}

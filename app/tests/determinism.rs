//! Database generation gives the same bytes whatever the number of worker threads.

use hairbrush_app::context::ThreadRunner;
use hairbrush_core::db::{DEFAULT_SEED, Database, Sequential};
use hairbrush_core::head::Head;

#[test]
fn thread_count_does_not_change_the_database() {
    let head = Head::hm08().expect("head");
    let sequential = Database::generate_with(&head, DEFAULT_SEED, &Sequential).expect("generates");
    for threads in [1, 3] {
        let threaded = Database::generate_with(&head, DEFAULT_SEED, &ThreadRunner { threads })
            .expect("generates");
        assert_eq!(
            sequential.digest_hex(),
            threaded.digest_hex(),
            "{threads} threads"
        );
    }
}

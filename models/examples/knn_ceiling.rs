//! How well can any classifier do on the held-out set's one-strip queries? A nearest-neighbour
//! estimate: `refs` labelled one-strip queries drawn exactly like the held-out ones — from the
//! training pool (what the network may learn from) and from the held-out variations themselves (an
//! oracle that has seen them) — and the share of held-out queries whose nearest reference (squared
//! distance of the normalised samples) has the right style.
//!
//! `cargo run --release -p hairbrush-models --example knn_ceiling -- [REFS] [QUERIES]`
//! (defaults 200000 and 2000; a million references take a few minutes).

use hairbrush_core::db::{DEFAULT_SEED, Database};
use hairbrush_core::head::Head;
use hairbrush_models::data::{Query, Split, queries, training_pool};
use hairbrush_models::features::{Perturbation, StripInput, normalise};
use hairbrush_models::train::TrainConfig;
use std::error::Error;

fn strips(qs: &[Query], head: &Head) -> Vec<(StripInput, usize)> {
    qs.iter()
        .map(|q| (normalise(&q.axes[0], &head.frame()), q.style))
        .collect()
}

fn nearest_accuracy(refs: &[(StripInput, usize)], tests: &[(StripInput, usize)]) -> f64 {
    let correct = tests
        .iter()
        .filter(|(t, style)| {
            let mut best = (f32::INFINITY, usize::MAX);
            for (r, s) in refs {
                let d: f32 = r.iter().zip(t).map(|(a, b)| (a - b) * (a - b)).sum();
                if d < best.0 || (d == best.0 && *s < best.1) {
                    best = (d, *s);
                }
            }
            best.1 == *style
        })
        .count();
    correct as f64 / tests.len().max(1) as f64
}

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let n_refs: usize = args.next().map_or(Ok(200_000), |a| a.parse())?;
    let n_tests: usize = args.next().map_or(Ok(2_000), |a| a.parse())?;
    let head = Head::hm08()?;
    let db = Database::generate(&head, DEFAULT_SEED)?;
    let p = Perturbation::default();
    let one = |_: usize, _: &mut _| 1;
    let tests = strips(
        &queries(&db, &head, n_tests, one, Split::HeldOut, &p, 7),
        &head,
    );
    let pool = training_pool(&db, &head, TrainConfig::default().extra_variations)?;
    let train_refs = strips(
        &queries(&pool, &head, n_refs, one, Split::All, &p, 5),
        &head,
    );
    let oracle_refs = strips(
        &queries(&db, &head, n_refs, one, Split::HeldOut, &p, 11),
        &head,
    );
    println!(
        "{{\"refs\": {n_refs}, \"queries\": {n_tests}, \"nearest_training_pool\": {:.4}, \"nearest_held_out_oracle\": {:.4}}}",
        nearest_accuracy(&train_refs, &tests),
        nearest_accuracy(&oracle_refs, &tests)
    );
    Ok(())
}

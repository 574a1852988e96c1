//! A fixed suggestion workload for instruction-count profiling (`valgrind --tool=callgrind`), which
//! repeats on any host where wall-clock timings do not: the fitting of one 2,000-strip style (the
//! `bench suggest` style) to 6 guides, then its meshes (`Engine::strip_mesh`, as `bench suggest`
//! makes them), `RUNS` times (default 5), with or without accepted hair (its occupancy grid built
//! once, before the runs, as an editor builds it when that hair changes). Prints the mesh digest so that a change can be checked to keep the output, and
//! with `PROFILE_SUGGEST_TIMES=1` the runs' wall-clock p50 / p99 on stderr.
//!
//! `cargo run --release -p hairbrush-core --example profile_suggest -- [RUNS] [none|half] [STRIPS]`

use hairbrush_core::db::{Curl, DEFAULT_SEED, Database, cluster, scalp};
use hairbrush_core::head::Head;
use hairbrush_core::strip::Strip;
use hairbrush_core::suggest::{Engine, SuggestConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let runs: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let with_accepted = args.get(2).is_some_and(|s| s == "half");
    let n_strips: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(2000);
    let head = Head::hm08()?;
    let spec = scalp::specs()
        .into_iter()
        .find(|s| s.id == "medium-left")
        .ok_or("no medium-left spec")?;
    let mut style = scalp::generate_sized(&head, &spec, 77, Some(n_strips))?;
    style.clusters = cluster::representative_clusters(&style);
    let mut styles = vec![style];
    if with_accepted {
        let other = scalp::specs()
            .into_iter()
            .find(|s| s.id == "short-right")
            .ok_or("no short-right spec")?;
        styles.push(scalp::generate(&head, &other, DEFAULT_SEED)?);
    }
    let db = Database {
        seed: DEFAULT_SEED,
        generator_version: 0,
        styles,
    };
    let accepted: Vec<Strip> = if with_accepted {
        db.styles[1]
            .strips(&head, 0, Curl::Straight)?
            .into_iter()
            .step_by(2)
            .collect()
    } else {
        Vec::new()
    };
    let style = &db.styles[0];
    let outer = style.outer_strips();
    let guides: Vec<Strip> = (0..6)
        .map(|g| {
            let i = outer[g * outer.len() / 6];
            Strip::from_axis(
                style.models[3][i],
                style.strips[i].style,
                style.strips[i].root_normal,
            )
        })
        .collect();
    let engine = Engine::new(&head, &db, SuggestConfig::default());
    // Built when the accepted hair changes, not at each suggestion.
    let accepted = engine.accepted_hair(&accepted);
    let mut last = None;
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t0 = std::time::Instant::now();
        let s = engine.fit_style_over(0, &guides, &accepted)?;
        let mesh = engine.strip_mesh(&s)?;
        times.push(t0.elapsed().as_secs_f64() * 1e6);
        last = Some(mesh);
    }
    // With PROFILE_SUGGEST_TIMES set, the wall-clock spread of the runs after the first (which
    // fills the style's caches), on stderr.
    if std::env::var_os("PROFILE_SUGGEST_TIMES").is_some() && times.len() > 1 {
        let mut t = times[1..].to_vec();
        t.sort_by(f64::total_cmp);
        let pick = |q: f64| t[((t.len() - 1) as f64 * q).round() as usize];
        eprintln!(
            "{{\"n\": {}, \"p50_us\": {:.0}, \"p99_us\": {:.0}, \"min_us\": {:.0}}}",
            t.len(),
            pick(0.5),
            pick(0.99),
            t[0]
        );
    }
    if let Some(mesh) = last {
        println!("{}", mesh.digest_hex());
    }
    Ok(())
}

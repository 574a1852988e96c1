//! The suggestion's vector copies (`hairbrush_core::cpu`) capped one by one for the whole process:
//! the cap is obeyed, and a whole suggestion and its meshes come out the same under each copy the
//! CPU has (a process of its own, since the cap holds for every thread).

use hairbrush_core::cpu::{Tier, best_tier, set_tier_cap, tier};
use hairbrush_core::db::{DEFAULT_SEED, Database, cluster, scalp};
use hairbrush_core::head::Head;
use hairbrush_core::strip::Strip;
use hairbrush_core::suggest::{Engine, SuggestConfig};

#[test]
fn every_copy_gives_the_same_suggestion() {
    for t in Tier::ALL {
        assert_eq!(Tier::from_name(t.name()), Some(t));
    }
    assert_eq!(Tier::from_name("sse9"), None);

    let head = Head::hm08().expect("head");
    let spec = scalp::specs()
        .into_iter()
        .find(|s| s.id == "medium-left")
        .expect("spec");
    let mut style = scalp::generate_sized(&head, &spec, 77, Some(400)).expect("style");
    style.clusters = cluster::representative_clusters(&style);
    let db = Database {
        seed: DEFAULT_SEED,
        generator_version: 0,
        styles: vec![style],
    };
    let style = &db.styles[0];
    let outer = style.outer_strips();
    // Guides halfway between two variations, so that blending, deformation and collision all
    // have work.
    let guides: Vec<Strip> = (0..6)
        .map(|g| {
            let i = outer[g * outer.len() / 6];
            let axis =
                std::array::from_fn(|k| (style.models[3][i][k] + style.models[8][i][k]) * 0.5);
            Strip::from_axis(axis, style.strips[i].style, style.strips[i].root_normal)
        })
        .collect();
    let engine = Engine::new(&head, &db, SuggestConfig::default());
    let none = engine.accepted_hair(&[]);

    let mut digests = Vec::new();
    for cap in Tier::ALL {
        set_tier_cap(cap);
        assert_eq!(tier(), best_tier().min(cap));
        let s = engine.fit_style_over(0, &guides, &none).expect("fits");
        assert_eq!(s.strips.len(), style.n_strips());
        let mesh = engine.strip_mesh(&s).expect("mesh");
        digests.push((tier(), format!("{:?}", s.strips), mesh.digest_hex()));
    }
    set_tier_cap(Tier::Avx512);
    assert_eq!(tier(), best_tier());
    let (first, rest) = digests.split_first().expect("three runs");
    assert_eq!(first.0, Tier::Baseline);
    for (t, strips, digest) in rest {
        assert!(strips == &first.1, "the strips differ under {t:?}");
        assert_eq!(digest, &first.2, "the meshes differ under {t:?}");
    }
    eprintln!(
        "compared {:?}",
        digests.iter().map(|d| d.0).collect::<Vec<_>>()
    );
}

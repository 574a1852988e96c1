//! The random action generator (load tests, randomized tests, `session random`) never panics on
//! states a log can reach: here a pending guide without strips (an attach stroke drawn straight
//! out from the face, away from the head, projects onto one point of the scalp, so the brush builds
//! nothing; the fold keeps it as a guide without strips).

use hairbrush_core::brush::{BrushKind, BrushParams, Stroke};
use hairbrush_core::rng::SplitMix64;
use hairbrush_core::session::random::{Mix, random_action};
use hairbrush_core::session::{Action, OpBody, Selection, StrokeRole};
use hairbrush_tests::sessions::{Replica, at, world};

#[test]
fn accepts_near_a_guide_without_strips_select_everything() {
    let mut replica = Replica::new("random-actions", "ana").expect("replica");
    // Straight out from the face, two to three radii away: its projection onto the scalp is one
    // point.
    let far: Vec<_> = (0..12)
        .map(|k| at(0.0, 0.0, 2.0 + 0.05 * k as f32))
        .collect();
    let body = OpBody::Stroke {
        role: StrokeRole::Guide,
        stroke: Stroke {
            brush: BrushKind::Attach,
            mirror: false,
            points: far,
            params: BrushParams::default(),
        },
    };
    let op = replica.maker.op("ana", 1_000, body);
    replica
        .doc
        .append(std::slice::from_ref(&op))
        .expect("append");
    replica.refold().expect("fold");
    let scene = replica.folder.scene();
    assert_eq!(scene.guides.len(), 1, "the stroke is a pending guide");
    assert!(scene.guides[0].strips.is_empty(), "that built no strips");
    let accepts_only = Mix {
        guide: 0,
        manual: 0,
        accept: 1,
        deform: 0,
        delete: 0,
        undo: 0,
        redo: 0,
    };
    let mut rng = SplitMix64::new(7);
    let mut near = 0;
    for _ in 0..64 {
        match random_action(&replica.folder, world().db, &mut rng, "ana", &accepts_only) {
            Action::Accept { select } => {
                assert_eq!(select, Selection::ALL, "nothing to be near");
                near += 1;
            }
            other => panic!("only accepts were allowed, got {other:?}"),
        }
    }
    assert_eq!(near, 64);
}

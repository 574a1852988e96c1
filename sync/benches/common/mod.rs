//! What the sync benchmarks and profiling examples share.

use hairbrush_core::glam::Vec3;
use hairbrush_core::session::{Op, OpBody, OpMaker};

/// Op `k` of `user`: a free guide stroke of 20 points (about 400 bytes as a change).
pub fn stroke_op(maker: &mut OpMaker, user: &str, k: u32) -> Op {
    let points = (0..20)
        .map(|i| {
            Vec3::new(
                k as f32 * 0.001,
                8.0 - i as f32 * 0.05,
                0.5 + i as f32 * 0.01,
            )
        })
        .collect();
    maker.op(user, u64::from(k), OpBody::free_guide(points))
}

//! The per-strip loops of a suggestion compiled twice more, for AVX2 and for AVX-512, the copy
//! picked at run time.
//!
//! The binary is built for baseline x86-64 (SSE2), so that it starts on any x86-64 CPU. A function
//! defined with [`vector_copies`] is also compiled with AVX2 enabled (wider vectors, SSE4.1's
//! conversions and roundings) and with AVX-512 (F, VL, BW, DQ: 16-lane vectors, masked loads and
//! stores for a loop's tail, 32 vector registers), and the best copy the CPU runs is taken: the
//! fit's per-strip pass (propagation, deformation, merge test), blending, collision, frames and
//! meshes. The arithmetic is the same in every copy — Rust fuses no multiply and add on its own
//! and reorders no floating-point operation (AVX-512 brings FMA instructions with it, and nothing
//! asks for them) — so all copies give the same bits (the test below compares each with the
//! baseline), and a suggestion still does not depend on the machine. What the copies gain is
//! instructions: 2,000-strip suggestions of `examples/profile_suggest.rs` take about a fifth fewer
//! with AVX2; AVX-512 takes 1–3 % off the AVX2 copy's wall-clock time (blending most, its 90-float
//! rows in 16-lane vectors), measured alternately in one process in session 31.
//!
//! The module also holds [`prefetch`], a cache hint for the streams a suggestion reads and writes
//! strip by strip.
//!
//! The only `unsafe` of the crate is here: in [`vector_copies`]'s expansion (calling a function
//! compiled for a feature is sound once the feature has been detected) and in [`prefetch`].

/// The instruction sets [`vector_copies`] compiles a function for, in the order of preference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Tier {
    /// Baseline x86-64 (SSE2), or any other architecture's baseline.
    Baseline,
    /// AVX2.
    Avx2,
    /// AVX-512 F, VL, BW and DQ.
    Avx512,
}

impl Tier {
    /// Every tier, the baseline first.
    pub const ALL: [Tier; 3] = [Tier::Baseline, Tier::Avx2, Tier::Avx512];

    /// A short name: `baseline`, `avx2` or `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Baseline => "baseline",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        }
    }

    /// The tier of a [`Tier::name`].
    pub fn from_name(name: &str) -> Option<Tier> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// Whether [`vector_copies`]'s functions can run the AVX2 copy on this CPU.
pub fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether [`vector_copies`]'s functions can run the AVX-512 copy on this CPU.
pub fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512vl")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512dq")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The best copy this CPU can run.
pub fn best_tier() -> Tier {
    if has_avx512() {
        Tier::Avx512
    } else if has_avx2() {
        Tier::Avx2
    } else {
        Tier::Baseline
    }
}

/// The copy [`tier`] picks for every thread, as a `Tier`'s `u8`: the best this CPU has, found at the
/// first call, or what [`set_tier_cap`] left; [`UNCHOSEN`] before either.
static CHOSEN_TIER: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(UNCHOSEN);
const UNCHOSEN: u8 = u8::MAX;

/// From now on, on every thread, [`vector_copies`]'s functions run at most the `cap` copy (the
/// best one by default): so that a benchmark can set the copies side by side, or a user rule one
/// out (`HAIRBRUSH_VECTOR_COPY`, read by the app). Every copy gives the same bits, so this changes
/// only the speed.
pub fn set_tier_cap(cap: Tier) {
    CHOSEN_TIER.store(
        best_tier().min(cap) as u8,
        std::sync::atomic::Ordering::Relaxed,
    );
}

/// The copy [`vector_copies`]'s functions run: the best this CPU has, at most the cap of
/// [`set_tier_cap`] (and in tests, at most the one that [`with_tier_cap`] sets on the thread). One
/// atomic load once the CPU's features have been read.
#[inline]
pub fn tier() -> Tier {
    use std::sync::atomic::Ordering::Relaxed;
    let chosen = match CHOSEN_TIER.load(Relaxed) {
        UNCHOSEN => {
            // The first call: keep the best copy unless a cap has been set meanwhile.
            let best = best_tier() as u8;
            match CHOSEN_TIER.compare_exchange(UNCHOSEN, best, Relaxed, Relaxed) {
                Ok(_) => best,
                Err(set) => set,
            }
        }
        set => set,
    };
    let chosen = match chosen {
        0 => Tier::Baseline,
        1 => Tier::Avx2,
        _ => Tier::Avx512,
    };
    #[cfg(test)]
    let chosen = chosen.min(TIER_CAP.with(std::cell::Cell::get));
    chosen
}

#[cfg(test)]
thread_local! {
    static TIER_CAP: std::cell::Cell<Tier> = const { std::cell::Cell::new(Tier::Avx512) };
}

/// Runs `f` with [`tier`] at most `cap` on this thread, so that a test can compare each copy with
/// the baseline on a CPU that has a better one.
#[cfg(test)]
pub(crate) fn with_tier_cap<R>(cap: Tier, f: impl FnOnce() -> R) -> R {
    let before = TIER_CAP.with(|c| c.replace(cap));
    let out = f();
    TIER_CAP.with(|c| c.set(before));
    out
}

/// Defines `fn $name(args) [-> R]` that calls `$body(args)` (an `#[inline(always)]` function: it is
/// inlined, so compiled with the feature, in each copy) through the copy compiled for AVX-512 or
/// AVX2 where the CPU has it ([`tier`]). Calling `$body` directly runs the baseline code (the tests
/// compare them).
macro_rules! vector_copies {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? = $body:path;) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            match $crate::cpu::tier() {
                $crate::cpu::Tier::Avx512 => {
                    #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq")]
                    fn avx512($($arg: $ty),*) $(-> $ret)? {
                        $body($($arg),*)
                    }
                    // SAFETY: `avx512` only needs the CPU to support these features, which
                    // `tier` has detected.
                    #[allow(unsafe_code)]
                    return unsafe { avx512($($arg),*) };
                }
                $crate::cpu::Tier::Avx2 => {
                    #[target_feature(enable = "avx2")]
                    fn avx2($($arg: $ty),*) $(-> $ret)? {
                        $body($($arg),*)
                    }
                    // SAFETY: `avx2` only needs the CPU to support AVX2, which `tier` has
                    // detected.
                    #[allow(unsafe_code)]
                    return unsafe { avx2($($arg),*) };
                }
                $crate::cpu::Tier::Baseline => {}
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use vector_copies;

/// Asks the CPU to bring the `bytes` bytes from `start` into its caches (`PREFETCHT0`, one per
/// 64-byte line), for data the suggestion will read or write a little later that the hardware
/// prefetchers do not bring in: the next strips' blend offsets, the next strips a mesh is made
/// of, the output slot a strip is about to be written to, and the level-set cells of the samples
/// the collision walk leaves for the near-surface test (see `Head::resolve_axis_collision`). A
/// hint only: it reads and writes nothing a program can observe and never faults, so any address
/// is sound, a dangling one included. Elsewhere than on x86-64 it does nothing.
///
/// Measured alternately in one process (`examples/profile_suggest.rs`, 2,000 strips, two or
/// three rounds of 200 runs a side, the same digests), session 27:
/// - the blend offsets two strips ahead: p50 −4 to −9 %;
/// - the mesh's strip two ahead: the mesh stage's p50 −10 to −16 %;
/// - the output slot two strips ahead: p50 −5 % without accepted hair;
/// - the three together: p50 −11 to −13 %, with and without accepted hair;
/// - the level-set cells, on top of them: p50 −4 to −9 % without accepted hair, −3 to −4 % with.
///
/// Prefetching the mean shapes or the mesh's output arrays as well made no difference or was
/// slower, as prefetching the collision walk's bound codes was (session 26).
#[inline(always)]
pub(crate) fn prefetch<T>(start: *const T, bytes: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let start = start.cast::<i8>();
        for offset in (0..bytes).step_by(64) {
            // SAFETY: `prefetcht0` is a hint: it accesses no memory architecturally and does not
            // fault, whatever the address; SSE, which the intrinsic is declared with, is part of
            // x86-64.
            #[allow(unsafe_code)]
            unsafe {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                    start.wrapping_add(offset),
                );
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (start, bytes);
}

/// The copies compiled for AVX2 and for AVX-512 against the baseline code (the `_body` functions
/// called directly), on a 600-strip style: the same bits (compared through `Debug`, which prints
/// every float so that it reads back exactly, and the meshes' digests). Where the CPU lacks a
/// copy's features both sides are the baseline code, or the best copy it has, and the test says so.
#[cfg(test)]
mod tests {
    use super::{Tier, has_avx2, has_avx512, tier, with_tier_cap};
    use crate::db::{Curl, DEFAULT_SEED, Database, cluster, scalp};
    use crate::head::{
        Head, resolve_axis_collision_around_dispatch, resolve_axis_collision_dispatch,
    };
    use crate::mesh::{Mesh, index_template, mesh_strips_body, mesh_strips_dispatch};
    use crate::rng::SplitMix64;
    use crate::strip::{
        FRAME_LANES, Frame, N_SAMPLES, Strip, bishop_frames_x8_body, bishop_frames_x8_dispatch,
    };
    use crate::suggest::fit::Coefficients;
    use crate::suggest::index::blend_strip_dispatch;
    use crate::suggest::{Engine, SuggestConfig, fit_style_dispatch};

    #[test]
    fn the_avx2_copies_give_the_baseline_bits() {
        if !has_avx2() {
            eprintln!("this CPU has no AVX2: both sides run the baseline code");
        }
        with_tier_cap(Tier::Avx2, || {
            assert!(tier() <= Tier::Avx2);
            copies_give_the_baseline_bits();
        });
    }

    #[test]
    fn the_avx512_copies_give_the_baseline_bits() {
        if !has_avx512() {
            eprintln!(
                "this CPU has no AVX-512: the other side runs its best copy, {:?}",
                tier()
            );
        }
        assert_eq!(tier() == Tier::Avx512, has_avx512());
        copies_give_the_baseline_bits();
    }

    /// Every function of [`super::vector_copies`], its baseline code against the copy that
    /// [`tier`] picks.
    fn copies_give_the_baseline_bits() {
        let head = Head::hm08().expect("head");
        let find = |id: &str| {
            scalp::specs()
                .into_iter()
                .find(|s| s.id == id)
                .expect("spec")
        };
        let mut style =
            scalp::generate_sized(&head, &find("medium-left"), 77, Some(600)).expect("style");
        style.clusters = cluster::representative_clusters(&style);
        let other = scalp::generate(&head, &find("short-right"), DEFAULT_SEED).expect("style");
        let db = Database {
            seed: DEFAULT_SEED,
            generator_version: 0,
            styles: vec![style, other],
        };
        let engine = Engine::new(&head, &db, SuggestConfig::default());
        let style = &db.styles[0];
        let mut rng = SplitMix64::new(11);
        let outer = style.outer_strips();
        let guides: Vec<Strip> = (0..6)
            .map(|g| {
                let i = outer[g * outer.len() / 6];
                let mut axis = style.models[3][i];
                for p in axis.iter_mut().skip(1) {
                    *p += glam::Vec3::new(
                        rng.range(-0.02, 0.02),
                        rng.range(-0.02, 0.02),
                        rng.range(-0.02, 0.02),
                    );
                }
                Strip::from_axis(axis, style.strips[i].style, style.strips[i].root_normal)
            })
            .collect();
        let accepted: Vec<Strip> = db.styles[1]
            .strips(&head, 0, Curl::Straight)
            .expect("strips")
            .into_iter()
            .step_by(2)
            .collect();

        // The whole fit (its own loops: propagation, deformation, merging, collision, framing).
        let mut kept = Vec::new();
        for hair in [engine.accepted_hair(&[]), engine.accepted_hair(&accepted)] {
            let baseline = engine.fit_style_body(0, &guides, &hair).expect("fits");
            let copy = fit_style_dispatch(&engine, 0, &guides, &hair).expect("fits");
            assert!(!baseline.strips.is_empty());
            assert_eq!(format!("{baseline:?}"), format!("{copy:?}"));
            kept = baseline.strips;
        }

        // Blending with random coefficients, sparse and dense.
        let prepared = &engine.index.styles[0];
        let n_models = style.models.len();
        for j in (0..style.n_strips()).step_by(7) {
            let mut alpha: Vec<f32> = (0..n_models).map(|_| rng.range(0.0, 1.0)).collect();
            if j % 2 == 0 {
                alpha.iter_mut().step_by(3).for_each(|a| *a = 0.0);
            }
            let sum: f32 = alpha.iter().sum();
            alpha.iter_mut().for_each(|a| *a /= sum);
            let c = Coefficients {
                t: rng.range(0.0, 2.0),
                alpha,
                s: rng.range(0.6, 1.5),
            };
            let root = style.strips[j].root;
            let baseline = prepared.blend_strip_body(style, j, root, &c);
            let copy = blend_strip_dispatch(prepared, style, j, root, &c);
            assert_eq!(format!("{baseline:?}"), format!("{copy:?}"), "strip {j}");
        }

        // Collision: the model's strips pulled toward the head's centre by 0–30 % (so that many
        // samples lie inside and take the exact path), then pushed out.
        let centre = head.frame().center;
        let mut moved = 0;
        for (j, info) in style.strips.iter().enumerate().step_by(5) {
            let pull = 0.3 * (j % 7) as f32 / 6.0;
            let axis: crate::strip::Axis =
                std::array::from_fn(|k| style.models[1][j][k].lerp(centre, pull));
            let (mut a, mut b) = (axis, axis);
            let inside_a = head.resolve_axis_collision_body(&mut a, info.clearance);
            let inside_b = resolve_axis_collision_dispatch(&head, &mut b, info.clearance);
            assert_eq!(inside_a, inside_b, "strip {j}");
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "strip {j}");
            moved += usize::from(a != axis);
        }
        assert!(moved > 20, "only {moved} strips needed pushing out");
        // The same around the strips' mean shapes, as a suggestion collides them.
        let reach = engine.clear_reach(0, style, prepared);
        let means = prepared.ordered_means(style);
        let mut moved = 0;
        for (p, &j) in prepared.order.iter().enumerate().step_by(5) {
            let (j, info) = (j as usize, &prepared.ordered_strips[p]);
            let pull = 0.3 * (j % 7) as f32 / 6.0;
            let axis: crate::strip::Axis =
                std::array::from_fn(|k| style.models[1][j][k].lerp(centre, pull));
            let (mut a, mut b) = (axis, axis);
            let inside_a = head.resolve_axis_collision_around_body(
                &mut a,
                info.clearance,
                &means[p],
                &reach[p],
            );
            let inside_b = resolve_axis_collision_around_dispatch(
                &head,
                &mut b,
                info.clearance,
                &means[p],
                &reach[p],
            );
            assert_eq!(inside_a, inside_b, "strip {j}");
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "strip {j}");
            moved += usize::from(a != axis);
        }
        assert!(
            moved > 20,
            "only {moved} strips needed pushing out around the means"
        );

        // Frames eight strips at a time, and meshes.
        for eight in kept.chunks_exact(FRAME_LANES).take(20) {
            let axes = std::array::from_fn(|k| &eight[k].points);
            let hints = std::array::from_fn(|k| eight[k].frames[0].n);
            let mut a = [[Frame::UNIT; N_SAMPLES]; FRAME_LANES];
            let mut b = [[Frame::UNIT; N_SAMPLES]; FRAME_LANES];
            bishop_frames_x8_body(axes, hints, a.each_mut());
            bishop_frames_x8_dispatch(axes, hints, b.each_mut());
            assert_eq!(format!("{a:?}"), format!("{b:?}"));
        }
        let refs: Vec<&Strip> = kept.iter().collect();
        for n_cross in [2, 3, 5] {
            let template = index_template(n_cross).expect("template");
            let mut baseline = Mesh::default();
            mesh_strips_body(&refs, n_cross, Some(&template), &mut baseline);
            let mut copy = Mesh::default();
            mesh_strips_dispatch(&refs, n_cross, Some(&template), &mut copy);
            assert!(!baseline.positions.is_empty());
            assert_eq!(baseline.digest_hex(), copy.digest_hex(), "{n_cross} across");
        }
    }
}

//! Held-out evaluation: queries of 1, 2, 3, 6 and 10 strips from the held-out variations, perturbed
//! like drawn strokes with a seed training never uses; top-1 and top-5 of the network and of core's
//! nearest-strip baseline, overall, by strip count and by kind; and the latency of one prediction for
//! 6 strips (15 pairs).

use crate::classifier::PairNet;
use crate::data::{Query, Split, queries};
use crate::error::Result;
use crate::features::Perturbation;
use hairbrush_core::db::Database;
use hairbrush_core::head::Head;
use hairbrush_core::suggest::{DbIndex, NearestStripBaseline, StyleClassifier, rank_styles};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// Strip counts of the held-out set.
pub const STRIP_COUNTS: [usize; 5] = [1, 2, 3, 6, 10];

/// Seed of the held-out evaluation set that `hairbrush eval` and every published figure use
/// (training draws from other streams and other models).
pub const EVAL_SEED: u64 = 0xe7a1_0001;

/// The held-out set: `per_count` queries for each of [`STRIP_COUNTS`], styles in turn, strokes
/// perturbed by `perturbation` (the default one for every published figure;
/// [`Perturbation::NONE`] to see what the variations alone cost).
pub fn held_out(
    db: &Database,
    head: &Head,
    per_count: usize,
    seed: u64,
    perturbation: &Perturbation,
) -> Vec<Query> {
    let n = per_count * STRIP_COUNTS.len();
    queries(
        db,
        head,
        n,
        |q, _| STRIP_COUNTS[q / per_count.max(1) % STRIP_COUNTS.len()],
        Split::HeldOut,
        perturbation,
        seed,
    )
}

/// Top-1 and top-5 accuracy of one group.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Accuracy {
    /// Queries.
    pub n: usize,
    /// Fraction whose first choice is right.
    pub top1: f64,
    /// Fraction with the right style among the first five.
    pub top5: f64,
}

#[derive(Default)]
struct Tally {
    n: usize,
    top1: usize,
    top5: usize,
}

impl Tally {
    fn add(&mut self, rank: Option<usize>) {
        self.n += 1;
        self.top1 += usize::from(rank == Some(0));
        self.top5 += usize::from(rank.is_some_and(|r| r < 5));
    }

    fn accuracy(&self) -> Accuracy {
        let n = self.n.max(1) as f64;
        Accuracy {
            n: self.n,
            top1: self.top1 as f64 / n,
            top5: self.top5 as f64 / n,
        }
    }
}

/// The evaluation report (`hairbrush eval --json` prints its fields).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Network top-1.
    pub top1: f64,
    /// Network top-5.
    pub top5: f64,
    /// Baseline top-1.
    pub baseline_top1: f64,
    /// Baseline top-5.
    pub baseline_top5: f64,
    /// Queries.
    pub n_queries: usize,
    /// Median latency of one 6-strip prediction (µs).
    pub inference_p50_us: f64,
    /// 99th percentile of it (µs).
    pub inference_p99_us: f64,
    /// The product kernel the timed predictions ran on (`avx512`, `avx2` or `portable`; every
    /// one gives the same bits, [`crate::kernel`]).
    pub inference_kernel: String,
    /// Network accuracy by number of input strips.
    pub by_strips: BTreeMap<usize, Accuracy>,
    /// Baseline accuracy by number of input strips.
    pub baseline_by_strips: BTreeMap<usize, Accuracy>,
    /// Network accuracy by kind (scalp, beard, eyebrow).
    pub by_kind: BTreeMap<String, Accuracy>,
    /// The network's name (with its weights hash).
    pub classifier: String,
    /// The network's most frequent mistakes, most frequent first (ties by style ids).
    pub confusions: Vec<Confusion>,
}

/// One kind of mistake: queries of `style` whose first choice was `predicted`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Confusion {
    /// The style the queries came from.
    pub style: String,
    /// The network's first choice.
    pub predicted: String,
    /// How many queries.
    pub n: usize,
}

/// How many confusions a report lists.
pub const N_CONFUSIONS: usize = 20;

fn rank_of(ranking: &[hairbrush_core::suggest::StyleScore], style: usize) -> Option<usize> {
    ranking.iter().position(|s| s.style == style)
}

/// Evaluates `net` (and, unless `skip_baseline`, the baseline) on `queries`.
pub fn evaluate(
    net: &PairNet,
    db: &Database,
    queries: &[Query],
    skip_baseline: bool,
) -> Result<Report> {
    let index = DbIndex::new(db);
    let mut all = Tally::default();
    let mut base_all = Tally::default();
    let mut by_strips: BTreeMap<usize, Tally> = BTreeMap::new();
    let mut base_by_strips: BTreeMap<usize, Tally> = BTreeMap::new();
    let mut by_kind: BTreeMap<String, Tally> = BTreeMap::new();
    let mut mistakes: BTreeMap<(usize, usize), usize> = BTreeMap::new();
    for q in queries {
        let ranking = rank_styles(net.scores(&q.axes, &index), &index);
        let rank = rank_of(&ranking, q.style);
        if let Some(first) = ranking.first().filter(|s| s.style != q.style) {
            *mistakes.entry((q.style, first.style)).or_default() += 1;
        }
        all.add(rank);
        by_strips.entry(q.axes.len()).or_default().add(rank);
        by_kind
            .entry(db.styles[q.style].kind.name().to_string())
            .or_default()
            .add(rank);
        if !skip_baseline {
            let base = rank_styles(NearestStripBaseline.scores(&q.axes, &index), &index);
            let rank = rank_of(&base, q.style);
            base_all.add(rank);
            base_by_strips.entry(q.axes.len()).or_default().add(rank);
        }
    }
    // Latency of one prediction for 6 strips.
    let six: Vec<&Query> = queries.iter().filter(|q| q.axes.len() == 6).collect();
    let mut times = Vec::new();
    if !six.is_empty() {
        for r in 0..300 {
            let q = six[r % six.len()];
            let t0 = Instant::now();
            let p = net.probabilities(&q.axes)?;
            times.push(t0.elapsed().as_secs_f64() * 1e6);
            std::hint::black_box(p);
        }
    }
    times.sort_by(f64::total_cmp);
    let pick = |f: f64| {
        times
            .get(((times.len().saturating_sub(1)) as f64 * f).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let mut confusions: Vec<((usize, usize), usize)> = mistakes.into_iter().collect();
    confusions.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let confusions = confusions
        .into_iter()
        .take(N_CONFUSIONS)
        .map(|((style, predicted), n)| Confusion {
            style: db.styles[style].id.clone(),
            predicted: db.styles[predicted].id.clone(),
            n,
        })
        .collect();
    let a = all.accuracy();
    let b = base_all.accuracy();
    Ok(Report {
        top1: a.top1,
        top5: a.top5,
        baseline_top1: b.top1,
        baseline_top5: b.top5,
        n_queries: queries.len(),
        inference_p50_us: pick(0.5),
        inference_p99_us: pick(0.99),
        inference_kernel: crate::kernel::Path::best().name().to_string(),
        by_strips: by_strips.iter().map(|(k, t)| (*k, t.accuracy())).collect(),
        baseline_by_strips: base_by_strips
            .iter()
            .map(|(k, t)| (*k, t.accuracy()))
            .collect(),
        by_kind: by_kind
            .iter()
            .map(|(k, t)| (k.clone(), t.accuracy()))
            .collect(),
        classifier: net.name(),
        confusions,
    })
}

//! The `train` and `eval` commands: the strip-pair network trained from scratch on the generated
//! database (with a progress bar), and evaluated on held-out queries against the baseline.

use crate::context::World;
use anyhow::{Context as _, Result, bail};
use hairbrush_core::db::{DEFAULT_SEED, GENERATOR_VERSION};
use hairbrush_models::PairNet;
use hairbrush_models::classifier::sha256_hex;
use hairbrush_models::eval::{evaluate, held_out};
use hairbrush_models::features::Perturbation;
use hairbrush_models::net::Config;
use hairbrush_models::train::{TrainConfig, train};
use hairbrush_models::weights::{CheckSet, WeightsMeta, load, shipped};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Seed of the check set recorded beside weights.
pub const CHECK_SEED: u64 = 0xc4ec_0001;
/// Queries per strip count in the check set.
pub const CHECK_PER_COUNT: usize = 20;
pub use hairbrush_models::eval::EVAL_SEED;

/// Arguments of `train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Seed of initialisation and training data.
    #[arg(long, default_value_t = TrainConfig::default().seed)]
    pub seed: u64,
    /// Epochs (of `--steps-per-epoch` batches, 100 by default, of 64 queries).
    #[arg(long, default_value_t = TrainConfig::default().epochs)]
    pub epochs: usize,
    /// Batches per epoch (a short run for a quick check; the total is recorded in the weights'
    /// JSON as `steps`).
    #[arg(long, default_value_t = TrainConfig::default().steps_per_epoch)]
    pub steps_per_epoch: usize,
    /// Further variations per generated style drawn beside the database's training variations
    /// (never the held-out ones); 0 trains on the database alone.
    #[arg(long, default_value_t = TrainConfig::default().extra_variations)]
    pub extra_variations: usize,
    /// Variance floor of the input whitening during training (radius-normalised coordinates,
    /// squared; folded into the first layer at the end); 0 trains on plain inputs.
    #[arg(long, default_value_t = TrainConfig::default().whiten_floor.unwrap_or(0.0))]
    pub whiten_floor: f64,
    /// Peak learning rate (AdamW; decayed linearly over the second half of training).
    #[arg(long, default_value_t = TrainConfig::default().learning_rate)]
    pub learning_rate: f64,
    /// Label smoothing of the cross-entropy (0: none).
    #[arg(long, default_value_t = TrainConfig::default().label_smoothing)]
    pub label_smoothing: f64,
    /// Relative weights of the strip counts 1, 2, …, 10 of a training batch, ten integers
    /// separated by commas (default 3,3,3,1,1,1,1,1,1,1; all 1 draws the count uniformly).
    #[arg(long, value_delimiter = ',')]
    pub count_weights: Option<Vec<u32>>,
    /// Average the weights of this fraction of the last steps into the network (0: the last
    /// step's weights).
    #[arg(long, default_value_t = TrainConfig::default().average_last)]
    pub average_last: f64,
    /// Correlation width of the drawn strokes' jitter along a stroke, as a fraction of the stroke
    /// (0, the default: independent offsets at every point).
    #[arg(long, default_value_t = Perturbation::default().jitter_width)]
    pub jitter_width: f32,
    /// Width of the two shared layers every pair of strips goes through (the paper's network: 256).
    #[arg(long, default_value_t = Config::paper(Vec::new()).pair_hidden)]
    pub pair_hidden: usize,
    /// Width of the layer after the max over pairs (the paper's network: 128).
    #[arg(long, default_value_t = Config::paper(Vec::new()).head_hidden)]
    pub head_hidden: usize,
    /// Output weights (.safetensors); the metadata goes beside it (.json).
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Weights to evaluate (their .json beside them); the shipped network when left out.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Held-out queries per strip count (1, 2, 3, 6, 10).
    #[arg(long, default_value_t = 250)]
    pub per_count: usize,
    /// Correlation width of the held-out strokes' jitter along a stroke, as a fraction of the
    /// stroke (0, the default and the published set: independent offsets at every point).
    #[arg(long, default_value_t = Perturbation::default().jitter_width)]
    pub jitter_width: f32,
    /// Held-out strips exactly as the held-out variations hold them, not drawn (no jitter, speed,
    /// shortening, shift or rotation): what is left of the errors then comes from the variations
    /// alone.
    #[arg(long, conflicts_with = "jitter_width")]
    pub undrawn: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn meta_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// Loads weights and their metadata from files, or the shipped network.
pub fn load_net(weights: Option<&Path>) -> Result<(PairNet, WeightsMeta)> {
    match weights {
        None => shipped().context("loading the shipped network"),
        Some(path) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            let meta_file = meta_path(path);
            let meta = std::fs::read(&meta_file).with_context(|| {
                format!(
                    "reading {} (the metadata beside the weights)",
                    meta_file.display()
                )
            })?;
            load(&bytes, &meta, hairbrush_core::head::HeadFrame::HM08)
                .with_context(|| format!("loading {}", path.display()))
        }
    }
}

/// The classifier a `--classifier` flag names: `network` (the shipped strip-pair network) or
/// `baseline` (the nearest-strip ranking).
pub fn classifier_named(name: &str) -> Result<Box<dyn hairbrush_core::suggest::StyleClassifier>> {
    match name {
        "network" => Ok(Box::new(load_net(None)?.0)),
        "baseline" => Ok(Box::new(hairbrush_core::suggest::NearestStripBaseline)),
        other => bail!("unknown classifier {other:?} (network or baseline)"),
    }
}

/// Runs `train`.
pub fn run_train(args: &TrainArgs) -> Result<()> {
    if !(1..=1000).contains(&args.epochs) {
        bail!("--epochs must be 1..=1000");
    }
    if !(1..=10_000).contains(&args.steps_per_epoch) {
        bail!("--steps-per-epoch must be 1..=10000");
    }
    if args.extra_variations > 200 {
        bail!("--extra-variations must be 0..=200");
    }
    if !(0.0..=1.0).contains(&args.whiten_floor) {
        bail!("--whiten-floor must be 0..=1 (0: no whitening)");
    }
    if !(args.learning_rate > 0.0 && args.learning_rate <= 1.0) {
        bail!("--learning-rate must be in (0, 1]");
    }
    if !(0.0..0.5).contains(&args.label_smoothing) {
        bail!("--label-smoothing must be 0..0.5");
    }
    let count_weights: [u32; 10] = match &args.count_weights {
        None => TrainConfig::default().count_weights,
        Some(w) => {
            let w: [u32; 10] = w.as_slice().try_into().map_err(|_| {
                anyhow::anyhow!(
                    "--count-weights takes ten weights (counts 1 to 10), got {}",
                    w.len()
                )
            })?;
            if w.iter().all(|&x| x == 0) || w.iter().any(|&x| x > 1000) {
                bail!("--count-weights must be 0..=1000 each, not all 0");
            }
            w
        }
    };
    if !(0.0..=1.0).contains(&args.average_last) {
        bail!("--average-last must be 0..=1");
    }
    check_jitter_width(args.jitter_width)?;
    if args.out.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        bail!("--out must name a .safetensors file");
    }
    for (name, width) in [
        ("--pair-hidden", args.pair_hidden),
        ("--head-hidden", args.head_hidden),
    ] {
        if !(8..=4096).contains(&width) {
            bail!("{name} must be 8..=4096");
        }
    }
    let world = World::load(DEFAULT_SEED)?;
    let config = Config {
        pair_hidden: args.pair_hidden,
        head_hidden: args.head_hidden,
        ..Config::paper(world.db.styles.iter().map(|s| s.id.clone()).collect())
    };
    let settings = TrainConfig {
        seed: args.seed,
        epochs: args.epochs,
        steps_per_epoch: args.steps_per_epoch,
        extra_variations: args.extra_variations,
        whiten_floor: (args.whiten_floor > 0.0).then_some(args.whiten_floor),
        learning_rate: args.learning_rate,
        label_smoothing: args.label_smoothing,
        count_weights,
        average_last: args.average_last,
        perturbation: Perturbation::with_jitter_width(args.jitter_width),
        ..TrainConfig::default()
    };
    let total = (settings.epochs * settings.steps_per_epoch) as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} epoch {prefix} {msg} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let t0 = Instant::now();
    let (mut loss_avg, mut acc_avg) = (0.0f32, 0.0f32);
    let (varmap, model) = train(&world.db, &world.head, &config, &settings, |p| {
        // Smoothed over about 50 batches.
        let a = if p.step == 0 { 1.0 } else { 0.02 };
        loss_avg += (p.loss - loss_avg) * a;
        acc_avg += (p.accuracy - acc_avg) * a;
        bar.set_prefix(format!("{}/{}", p.epoch + 1, settings.epochs));
        bar.set_message(format!("loss {loss_avg:.3} acc {:.1} %", acc_avg * 100.0));
        bar.inc(1);
        // Without a terminal the bar is hidden: one line per epoch instead.
        if bar.is_hidden() && (p.step + 1) % settings.steps_per_epoch == 0 {
            eprintln!(
                "epoch {}/{}: loss {loss_avg:.3}, batch accuracy {:.1} %",
                p.epoch + 1,
                settings.epochs,
                acc_avg * 100.0
            );
        }
    })?;
    bar.finish();
    let train_seconds = t0.elapsed().as_secs_f64();
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    varmap
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let bytes = std::fs::read(&args.out)?;
    let hash = sha256_hex(&bytes);
    let net = PairNet::from_model(model, config.clone(), world.head.frame(), hash.clone())?;
    let check = held_out(
        &world.db,
        &world.head,
        CHECK_PER_COUNT,
        CHECK_SEED,
        &settings.perturbation,
    );
    let report = evaluate(&net, &world.db, &check, true)?;
    let meta = WeightsMeta {
        format: "hairbrush-pairnet".into(),
        version: 1,
        config,
        generator_version: GENERATOR_VERSION,
        database_digest: world.digest().to_string(),
        weights_sha256: hash,
        seed: settings.seed,
        epochs: settings.epochs,
        steps: settings.epochs * settings.steps_per_epoch,
        batch: settings.batch,
        extra_variations: settings.extra_variations,
        whiten_floor: settings.whiten_floor,
        learning_rate: Some(settings.learning_rate),
        label_smoothing: (settings.label_smoothing > 0.0).then_some(settings.label_smoothing),
        count_weights: Some(settings.count_weights.to_vec()),
        average_last: (settings.average_last > 0.0).then_some(settings.average_last),
        jitter_width: settings.perturbation.jitter_width,
        train_seconds,
        check: CheckSet {
            seed: CHECK_SEED,
            per_count: CHECK_PER_COUNT,
            jitter_width: settings.perturbation.jitter_width,
            top1: report.top1,
            top5: report.top5,
        },
    };
    std::fs::write(
        meta_path(&args.out),
        serde_json::to_string_pretty(&meta)? + "\n",
    )?;
    println!(
        "trained in {train_seconds:.0} s; check set top-1 {:.1} %, top-5 {:.1} % -> {}",
        report.top1 * 100.0,
        report.top5 * 100.0,
        args.out.display()
    );
    Ok(())
}

fn check_jitter_width(width: f32) -> Result<()> {
    if !(0.0..=1.0).contains(&width) {
        bail!("--jitter-width must be 0..=1 (a fraction of the stroke)");
    }
    Ok(())
}

/// Runs `eval`.
pub fn run_eval(args: &EvalArgs) -> Result<()> {
    if !(1..=10_000).contains(&args.per_count) {
        bail!("--per-count must be 1..=10000");
    }
    check_jitter_width(args.jitter_width)?;
    // Inference is timed on one thread (candle reads RAYON_NUM_THREADS at every product). `main`
    // sets it to 1 when it is unset; a different value from the caller's environment gets a re-run.
    if std::env::var("RAYON_NUM_THREADS").as_deref() != Ok("1") {
        let status = std::process::Command::new(std::env::current_exe()?)
            .args(std::env::args_os().skip(1))
            .env("RAYON_NUM_THREADS", "1")
            .status()
            .context("running the evaluation single-threaded")?;
        if status.success() {
            return Ok(());
        }
        std::process::exit(status.code().unwrap_or(1));
    }
    let (net, meta) = load_net(args.weights.as_deref())?;
    let world = World::load(DEFAULT_SEED)?;
    if meta.database_digest != world.digest() {
        eprintln!(
            "warning: the network was trained on database {} but this database is {}",
            meta.database_digest,
            world.digest()
        );
    }
    let perturbation = if args.undrawn {
        Perturbation::NONE
    } else {
        Perturbation::with_jitter_width(args.jitter_width)
    };
    let queries = held_out(
        &world.db,
        &world.head,
        args.per_count,
        EVAL_SEED,
        &perturbation,
    );
    let report = evaluate(&net, &world.db, &queries, false)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{} held-out queries: network top-1 {:.1} %, top-5 {:.1} %; baseline top-1 {:.1} %, top-5 {:.1} %; 6-strip inference p50 {:.0} µs, p99 {:.0} µs",
            report.n_queries,
            report.top1 * 100.0,
            report.top5 * 100.0,
            report.baseline_top1 * 100.0,
            report.baseline_top5 * 100.0,
            report.inference_p50_us,
            report.inference_p99_us
        );
    }
    Ok(())
}

//! The loaded world a command works on: the head and the generated database, with timings.

use anyhow::{Context as _, Result};
use hairbrush_core::db::{Database, JobRunner, Style};
use hairbrush_core::head::Head;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// The head and database a command uses.
pub struct World {
    /// The head.
    pub head: Head,
    /// The hairstyle database generated for it.
    pub db: Database,
    /// Milliseconds spent building the head (parse, level set, trees).
    pub head_ms: f64,
    /// Milliseconds spent generating the database.
    pub db_ms: f64,
    digest: std::sync::OnceLock<String>,
}

/// Runs database jobs on all available cores. Jobs are claimed from a shared counter and results are
/// stored by job index, so the output does not depend on scheduling.
#[derive(Debug, Clone, Copy)]
pub struct ThreadRunner {
    /// Worker threads.
    pub threads: usize,
}

impl Default for ThreadRunner {
    fn default() -> Self {
        Self {
            threads: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
        }
    }
}

impl JobRunner for ThreadRunner {
    fn run(
        &self,
        n_jobs: usize,
        job: &(dyn Fn(usize) -> hairbrush_core::Result<Style> + Sync),
    ) -> Vec<hairbrush_core::Result<Style>> {
        let next = AtomicUsize::new(0);
        let mut slots: Vec<Option<hairbrush_core::Result<Style>>> =
            (0..n_jobs).map(|_| None).collect();
        let done: Vec<Vec<(usize, hairbrush_core::Result<Style>)>> = std::thread::scope(|scope| {
            let workers: Vec<_> = (0..self.threads.max(1))
                .map(|_| {
                    scope.spawn(|| {
                        let mut mine = Vec::new();
                        loop {
                            let k = next.fetch_add(1, Ordering::Relaxed);
                            if k >= n_jobs {
                                break;
                            }
                            mine.push((k, job(k)));
                        }
                        mine
                    })
                })
                .collect();
            workers
                .into_iter()
                .map(|w| w.join().unwrap_or_default())
                .collect()
        });
        for (k, result) in done.into_iter().flatten() {
            slots[k] = Some(result);
        }
        slots
            .into_iter()
            .enumerate()
            .map(|(k, r)| {
                r.unwrap_or_else(|| {
                    Err(hairbrush_core::CoreError::InvalidParameter {
                        name: "job",
                        value: k.to_string(),
                        reason: "a database worker thread panicked",
                    })
                })
            })
            .collect()
    }
}

impl World {
    /// The default head (MakeHuman hm08) and the database for `seed`.
    pub fn load(seed: u64) -> Result<Self> {
        Self::load_with_threads(seed, None)
    }

    /// [`World::load`] with a given number of generator threads (all cores when `None`).
    pub fn load_with_threads(seed: u64, threads: Option<usize>) -> Result<Self> {
        let runner = match threads {
            Some(n) => ThreadRunner { threads: n.max(1) },
            None => ThreadRunner::default(),
        };
        let t0 = Instant::now();
        let head = Head::hm08().context("loading the default hm08 head")?;
        let head_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let db = Database::generate_with(&head, seed, &runner)
            .context("generating the hairstyle database")?;
        let db_ms = t1.elapsed().as_secs_f64() * 1e3;
        Ok(Self {
            head,
            db,
            head_ms,
            db_ms,
            digest: std::sync::OnceLock::new(),
        })
    }

    /// The database digest ([`Database::digest_hex`]), computed once: it hashes the whole database.
    pub fn digest(&self) -> &str {
        self.digest.get_or_init(|| self.db.digest_hex())
    }
}

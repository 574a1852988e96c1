//! The loaded world a command works on: the head and the generated database, with timings.

use anyhow::{Context as _, Result};
use hairbrush_core::db::{Database, JobRunner, Style};
use hairbrush_core::head::Head;
use hairbrush_core::levelset::LevelSet;
use hairbrush_core::suggest::{Engine, SuggestConfig};
use sha2::{Digest as _, Sha256};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// The head and database a command uses.
pub struct World {
    /// The head.
    pub head: Head,
    /// The hairstyle database generated for it.
    pub db: Database,
    /// Milliseconds spent building the head (parse, level set or its cached copy, trees).
    pub head_ms: f64,
    /// Milliseconds spent generating the database (or reading it from the cache).
    pub db_ms: f64,
    /// The cache file the database was read from, or `None` when it was generated.
    pub db_cached: Option<PathBuf>,
    /// The suggestion engine's clear reaches of every style ([`Engine::clear_reach_bytes`]), from
    /// the cache or made for it; `None` without a cache. Every engine [`World::engine`] makes
    /// takes them, so that no first suggestion of a style makes its own.
    pub clear_reaches: Option<Vec<u8>>,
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

    /// [`World::load`] with a given number of generator threads (all cores when `None`). The
    /// database comes from the cache ([`DbCache`]) when this build already wrote it for `seed`;
    /// otherwise it is generated, and written there for the next command.
    pub fn load_with_threads(seed: u64, threads: Option<usize>) -> Result<Self> {
        Self::load_from(seed, threads, DbCache::from_env().as_ref())
    }

    /// [`World::load_with_threads`] without the cache: always generates (what `db info` times).
    pub fn generate_with_threads(seed: u64, threads: Option<usize>) -> Result<Self> {
        Self::load_from(seed, threads, None)
    }

    /// [`World::load_with_threads`] with an explicit cache (or none).
    pub fn load_from(seed: u64, threads: Option<usize>, cache: Option<&DbCache>) -> Result<Self> {
        let runner = match threads {
            Some(n) => ThreadRunner { threads: n.max(1) },
            None => ThreadRunner::default(),
        };
        let t0 = Instant::now();
        let head = load_head(cache)?;
        let head_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let digest = std::sync::OnceLock::new();
        let mut db_cached = None;
        let cached = cache.and_then(|c| c.read(seed));
        let db = match cached {
            Some((db, hex, path)) => {
                let _ = digest.set(hex);
                db_cached = Some(path);
                db
            }
            None => {
                let db = Database::generate_with(&head, seed, &runner)
                    .context("generating the hairstyle database")?;
                if let Some(c) = cache {
                    let raw = db.digest();
                    let _ = digest.set(hairbrush_core::mesh::hex(&raw));
                    c.write(seed, &db, &raw);
                }
                db
            }
        };
        let db_ms = t1.elapsed().as_secs_f64() * 1e3;
        let mut world = Self {
            head,
            db,
            head_ms,
            db_ms,
            db_cached,
            clear_reaches: None,
            digest,
        };
        if let Some(c) = cache {
            world.clear_reaches = Some(c.clear_reaches(&world));
        }
        Ok(world)
    }

    /// The database digest ([`Database::digest_hex`]), computed once: it hashes the whole database.
    pub fn digest(&self) -> &str {
        self.digest.get_or_init(|| self.db.digest_hex())
    }

    /// A suggestion engine over this world's head and database, with the clear reaches of
    /// [`World::clear_reaches`] taken (bytes it refuses are said on stderr: the engine then makes
    /// each style's the first time it fits it).
    pub fn engine(&self, config: SuggestConfig) -> Engine<'_> {
        let engine = Engine::new(&self.head, &self.db, config);
        if let Some(bytes) = &self.clear_reaches
            && let Err(e) = engine.adopt_clear_reaches(bytes)
        {
            eprintln!("note: the cached clear reaches were not used ({e})");
        }
        engine
    }
}

/// Where generated databases (and the default head's level set) are kept between commands:
/// generating a database takes seconds, reading it back a fraction of that. A file belongs to one
/// build of this program (the executable's size and modification time, the package and generator
/// versions: any rebuild writes a new file) and one seed, and carries the database digest and a
/// checksum: a file of another build, a cut or altered one is never used (the database is
/// generated again and the file replaced). The newest [`DbCache::KEEP`] files of each kind stay;
/// older ones are removed when a new one is written.
///
/// `HAIRBRUSH_CACHE_DIR` names the folder (default `$XDG_CACHE_HOME/hairbrush`, else
/// `~/.cache/hairbrush`); `HAIRBRUSH_CACHE=off` turns the cache off.
#[derive(Debug, Clone)]
pub struct DbCache {
    dir: PathBuf,
    build: Vec<u8>,
}

impl DbCache {
    /// Cache files kept in the folder.
    pub const KEEP: usize = 4;

    /// The cache the environment asks for, or `None` when it is off or has no folder.
    pub fn from_env() -> Option<Self> {
        if std::env::var_os("HAIRBRUSH_CACHE").is_some_and(|v| v == "off" || v == "0") {
            return None;
        }
        let dir = match std::env::var_os("HAIRBRUSH_CACHE_DIR") {
            Some(d) if !d.is_empty() => PathBuf::from(d),
            _ => match std::env::var_os("XDG_CACHE_HOME") {
                Some(d) if !d.is_empty() => PathBuf::from(d).join("hairbrush"),
                _ => PathBuf::from(std::env::var_os("HOME")?).join(".cache/hairbrush"),
            },
        };
        Self::in_dir(dir)
    }

    /// The cache of this build in `dir`, or `None` when this build cannot be identified.
    pub fn in_dir(dir: PathBuf) -> Option<Self> {
        let exe = std::env::current_exe().ok()?;
        let meta = std::fs::metadata(exe).ok()?;
        let modified = meta
            .modified()
            .ok()?
            .duration_since(std::time::UNIX_EPOCH)
            .ok()?;
        let mut build = Vec::new();
        build.extend_from_slice(env!("CARGO_PKG_VERSION").as_bytes());
        build.extend_from_slice(&hairbrush_core::db::GENERATOR_VERSION.to_le_bytes());
        build.extend_from_slice(&meta.len().to_le_bytes());
        build.extend_from_slice(&modified.as_nanos().to_le_bytes());
        Some(Self { dir, build })
    }

    /// SHA-256 of what a file of kind `label` depends on: the layout version, this build, `extra`.
    fn hash_key(&self, label: &[u8], extra: &[u8]) -> [u8; 32] {
        let mut h = Sha256::new();
        h.update(label);
        h.update(hairbrush_core::db::cache::FORMAT_VERSION.to_le_bytes());
        h.update(&self.build);
        h.update(extra);
        h.finalize().into()
    }

    fn key(&self, seed: u64) -> [u8; 32] {
        self.hash_key(b"hairbrush database cache", &seed.to_le_bytes())
    }

    /// The file of `seed` for this build.
    pub fn path(&self, seed: u64) -> PathBuf {
        let key = hairbrush_core::mesh::hex(&self.key(seed));
        self.dir.join(format!("db-{seed}-{}.bin", &key[..16]))
    }

    /// The cached database of `seed`, its digest (hex) and file; `None` when there is none or it
    /// is refused (said on stderr: the caller generates it again).
    pub fn read(&self, seed: u64) -> Option<(Database, String, PathBuf)> {
        let path = self.path(seed);
        let bytes = std::fs::read(&path).ok()?;
        match hairbrush_core::db::cache::decode(&bytes, &self.key(seed)) {
            Ok((db, digest)) if db.seed == seed => {
                Some((db, hairbrush_core::mesh::hex(&digest), path))
            }
            Ok(_) => None,
            Err(e) => {
                eprintln!(
                    "note: {} not used ({e}); generating the database",
                    path.display()
                );
                None
            }
        }
    }

    /// Writes the database of `seed` (atomically: a reader sees the old file or the new one), then
    /// removes all but the newest [`DbCache::KEEP`] database files. Failures only leave the cache
    /// as it was.
    pub fn write(&self, seed: u64, db: &Database, digest: &[u8; 32]) {
        let bytes = hairbrush_core::db::cache::encode(db, &self.key(seed), digest);
        self.store(&self.path(seed), &bytes, "db-");
    }

    fn head_key(&self) -> [u8; 32] {
        self.hash_key(b"hairbrush hm08 level set cache", &[])
    }

    /// The file of the default head's level set for this build.
    pub fn head_path(&self) -> PathBuf {
        let key = hairbrush_core::mesh::hex(&self.head_key());
        self.dir.join(format!("head-hm08-{}.bin", &key[..16]))
    }

    /// The default head's cached level set; `None` when there is none or it is refused (said on
    /// stderr). [`Head::hm08_reusing`] still checks that it fits the head.
    pub fn read_level_set(&self) -> Option<LevelSet> {
        self.read_sealed(
            &self.head_path(),
            &self.head_key(),
            LevelSet::from_bytes,
            "building the level set",
        )
    }

    /// Writes the default head's level set (as [`DbCache::write`] does a database).
    pub fn write_level_set(&self, level_set: &LevelSet) {
        self.write_sealed(
            &self.head_path(),
            &self.head_key(),
            &level_set.to_bytes(),
            "head-",
        );
    }

    /// What `decode` makes of the payload that [`DbCache::write_sealed`] wrote to `path` under
    /// `key`; `None` when there is no file, or when it or `decode` refuses it (said on stderr,
    /// with what the caller does instead: `instead`).
    fn read_sealed<T>(
        &self,
        path: &Path,
        key: &[u8; 32],
        decode: impl FnOnce(&[u8]) -> hairbrush_core::error::Result<T>,
        instead: &str,
    ) -> Option<T> {
        let bytes = std::fs::read(path).ok()?;
        match hairbrush_core::db::cache::open(&bytes, key).and_then(|(_, payload)| decode(payload))
        {
            Ok(t) => Some(t),
            Err(e) => {
                eprintln!("note: {} not used ({e}); {instead}", path.display());
                None
            }
        }
    }

    /// `payload` sealed under `key` (with a checksum) into `path`, pruning the older files whose
    /// names start with `prefix`.
    fn write_sealed(&self, path: &Path, key: &[u8; 32], payload: &[u8], prefix: &str) {
        let bytes = hairbrush_core::db::cache::seal(key, &[0; 32], payload);
        self.store(path, &bytes, prefix);
    }

    fn grid_key(&self) -> [u8; 32] {
        self.hash_key(b"hairbrush hm08 distance grid cache", &[])
    }

    /// The file of the default head's coarse distance grid for this build (see
    /// [`Head::distance_grid_bytes`]).
    pub fn grid_path(&self) -> PathBuf {
        let key = hairbrush_core::mesh::hex(&self.grid_key());
        self.dir.join(format!("grid-hm08-{}.bin", &key[..16]))
    }

    /// Gives `head` the cached coarse distance grid; `false` when there is none or it is refused
    /// (said on stderr: the caller makes it and writes it).
    pub fn read_distance_grid(&self, head: &Head) -> bool {
        self.read_sealed(
            &self.grid_path(),
            &self.grid_key(),
            |payload| head.adopt_distance_grid(payload),
            "making the distance grid",
        )
        .is_some()
    }

    /// Writes the default head's coarse distance grid, making it first if need be (about 0.1 s).
    pub fn write_distance_grid(&self, head: &Head) {
        self.write_sealed(
            &self.grid_path(),
            &self.grid_key(),
            &head.distance_grid_bytes(),
            "grid-",
        );
    }

    fn reach_key(&self, digest: &str) -> [u8; 32] {
        self.hash_key(b"hairbrush clear reaches cache", digest.as_bytes())
    }

    /// The file of the clear reaches of the database of `digest` on the default head, for this
    /// build (see [`Engine::clear_reach_bytes`]).
    pub fn reach_path(&self, digest: &str) -> PathBuf {
        let key = hairbrush_core::mesh::hex(&self.reach_key(digest));
        self.dir.join(format!("reach-{}.bin", &key[..16]))
    }

    /// The clear reaches of `world`'s database: from the cache (checked there only for its seal:
    /// [`Engine::adopt_clear_reaches`] checks the rest), or made by an engine over the world
    /// (about 0.9 s for the generated database) and written for the next command.
    pub fn clear_reaches(&self, world: &World) -> Vec<u8> {
        let digest = world.digest();
        let (path, key) = (self.reach_path(digest), self.reach_key(digest));
        if let Some(bytes) = self.read_sealed(
            &path,
            &key,
            |payload| Ok(payload.to_vec()),
            "making the clear reaches",
        ) {
            return bytes;
        }
        let bytes =
            Engine::new(&world.head, &world.db, SuggestConfig::default()).clear_reach_bytes();
        self.write_sealed(&path, &key, &bytes, "reach-");
        bytes
    }

    fn store(&self, path: &Path, bytes: &[u8], prefix: &str) {
        let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
        let ok = std::fs::create_dir_all(&self.dir).is_ok()
            && std::fs::write(&tmp, bytes).is_ok()
            && std::fs::rename(&tmp, path).is_ok();
        if !ok {
            let _ = std::fs::remove_file(&tmp);
            return;
        }
        prune(&self.dir, prefix, Self::KEEP);
    }
}

/// The default head (MakeHuman hm08), its level set from `cache` when this build wrote it there
/// (building it is most of a head's cost), else built and written there; its coarse distance grid
/// (see [`Head::distance_grid_bytes`]) the same way.
pub fn load_head(cache: Option<&DbCache>) -> Result<Head> {
    let cached = cache.and_then(DbCache::read_level_set);
    let had = cached.is_some();
    let (head, reused) = Head::hm08_reusing(cached).context("loading the default hm08 head")?;
    if let Some(c) = cache
        && !reused
    {
        if had {
            eprintln!("note: the cached level set does not fit the head; rebuilt");
        }
        c.write_level_set(head.level_set());
    }
    // The coarse distance grid the suggestion engine's collision bounds read (made on first use
    // otherwise, in the first suggestion): from the cache, or made once for this build and kept.
    if let Some(c) = cache
        && (!reused || !c.read_distance_grid(&head))
    {
        c.write_distance_grid(&head);
    }
    Ok(head)
}

/// Keeps the newest `keep` cache files of `dir` whose names start with `prefix` (and temporary
/// files younger than ten minutes: a writer may be busy with them).
fn prune(dir: &Path, prefix: &str, keep: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut files: Vec<(std::time::SystemTime, PathBuf)> = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.starts_with(prefix) {
            continue;
        }
        let Some(modified) = e.metadata().ok().and_then(|m| m.modified().ok()) else {
            continue;
        };
        if name.ends_with(".bin") {
            files.push((modified, e.path()));
        } else if name.contains(".tmp-")
            && modified
                .elapsed()
                .is_ok_and(|age| age > std::time::Duration::from_secs(600))
        {
            let _ = std::fs::remove_file(e.path());
        }
    }
    // Newest first; ties by name, so that every process removes the same files.
    files.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    for (_, path) in files.into_iter().skip(keep) {
        let _ = std::fs::remove_file(path);
    }
}

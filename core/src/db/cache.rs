//! The database as cache bytes: generating it takes seconds, reading it back tens of milliseconds.
//! Pure: the application decides where the bytes live and which build they belong to. [`seal`] and
//! [`open`] frame any payload the same way (the application caches the head's level set with them).
//!
//! Layout (little-endian): magic `HBDBCACH`, format version (u32), the caller's key (32 bytes: the
//! build and seed the bytes were written by), the database digest (32 bytes, so that a reader need
//! not hash the whole database again), payload length (u64), payload, checksum of the payload
//! (u64). The payload holds every field of every style, lengths first. [`decode`] refuses a wrong
//! magic, version or key, a truncated or altered payload (checksum), counts the bytes cannot hold
//! and values a generated database never has, with a clear error and without panicking.

use super::{Database, Layer, StripInfo, Style, StyleKind};
use crate::error::{CoreError, Result};
use crate::strip::{Axis, N_SAMPLES, StripStyle};
use glam::Vec3;

/// The first bytes of a cache file.
pub const MAGIC: &[u8; 8] = b"HBDBCACH";
/// The layout version [`encode`] writes and [`decode`] reads.
pub const FORMAT_VERSION: u32 = 1;
const HEADER: usize = 8 + 4 + 32 + 32 + 8;

/// The database's bytes under `key`, with its `digest` ([`Database::digest_hex`]'s raw bytes).
pub fn encode(db: &Database, key: &[u8; 32], digest: &[u8; 32]) -> Vec<u8> {
    let mut w = Writer::default();
    w.u64(db.seed);
    w.u32(db.generator_version);
    w.len(db.styles.len());
    for style in &db.styles {
        w.str(&style.id);
        w.str(&style.name);
        w.bytes.push(style.kind as u8);
        w.len(style.tags.len());
        for tag in &style.tags {
            w.str(tag);
        }
        w.str(&style.source);
        w.len(style.strips.len());
        for info in &style.strips {
            info.write_bytes(&mut w.bytes);
        }
        w.len(style.models.len());
        for model in &style.models {
            // Every model has one axis per strip: no length of its own. On little-endian machines
            // the samples' memory is already the layout (a copy, not a loop over floats).
            if cfg!(target_endian = "little") {
                w.bytes
                    .extend_from_slice(bytemuck::cast_slice::<Axis, u8>(model));
            } else {
                for axis in model {
                    for p in axis {
                        w.vec3(*p);
                    }
                }
            }
        }
        w.len(style.clusters.len());
        for cluster in &style.clusters {
            w.len(cluster.len());
            for i in cluster {
                w.u32(*i);
            }
        }
        w.bytes.push(style.curliness_levels);
    }
    seal(key, digest, &w.bytes)
}

/// Little-endian `f32`s, four bytes each (a trailing part of one is left out).
pub(crate) fn f32s_le(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|w| f32::from_le_bytes([w[0], w[1], w[2], w[3]]))
        .collect()
}

/// Any payload in the cache layout (see the module): header with `key` and `digest`, the payload,
/// its checksum. [`open`] reads it back.
pub fn seal(key: &[u8; 32], digest: &[u8; 32], payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + payload.len() + 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(key);
    out.extend_from_slice(digest);
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&checksum(payload).to_le_bytes());
    out
}

/// The digest and payload of bytes [`seal`] wrote under `key`: a wrong magic, version or key, a
/// cut, padded or altered file is an error.
pub fn open<'a>(bytes: &'a [u8], key: &[u8; 32]) -> Result<([u8; 32], &'a [u8])> {
    let bad = |why: &str| CoreError::Decode(format!("cache file: {why}"));
    if bytes.len() < HEADER + 8 || &bytes[..8] != MAGIC {
        return Err(bad("not a cache file"));
    }
    let mut r = Reader {
        bytes: &bytes[8..HEADER],
        at: 0,
    };
    let version = r.u32()?;
    if version != FORMAT_VERSION {
        return Err(bad(&format!(
            "layout version {version}, this build reads {FORMAT_VERSION}"
        )));
    }
    if r.take(32)? != key {
        return Err(bad("written by another build or for another seed"));
    }
    let digest: [u8; 32] = r.array()?;
    let n = usize::try_from(r.u64()?).map_err(|_| bad("payload length"))?;
    if bytes.len() - HEADER != n.saturating_add(8) {
        return Err(bad("truncated or padded"));
    }
    let payload = &bytes[HEADER..HEADER + n];
    let stored = u64::from_le_bytes(
        bytes[HEADER + n..]
            .try_into()
            .map_err(|_| bad("checksum"))?,
    );
    if checksum(payload) != stored {
        return Err(bad("checksum mismatch (the file was altered or cut short)"));
    }
    Ok((digest, payload))
}

/// The database and its digest from bytes [`encode`] wrote under the same `key`.
pub fn decode(bytes: &[u8], key: &[u8; 32]) -> Result<(Database, [u8; 32])> {
    let bad = |why: &str| CoreError::Decode(format!("database cache: {why}"));
    let (digest, payload) = open(bytes, key)?;
    let mut r = Reader {
        bytes: payload,
        at: 0,
    };
    let seed = r.u64()?;
    let generator_version = r.u32()?;
    let n_styles = r.len(1)?;
    let mut styles = Vec::with_capacity(n_styles);
    for _ in 0..n_styles {
        let id = r.str()?;
        let name = r.str()?;
        let kind = match r.u8()? {
            0 => StyleKind::Scalp,
            1 => StyleKind::Beard,
            2 => StyleKind::Eyebrow,
            k => return Err(bad(&format!("style kind {k}"))),
        };
        let n_tags = r.len(8)?;
        let tags = (0..n_tags).map(|_| r.str()).collect::<Result<Vec<_>>>()?;
        let source = r.str()?;
        let n_strips = r.len(12 + 12 + 1 + 20)?;
        let mut strips = Vec::with_capacity(n_strips);
        for _ in 0..n_strips {
            let root = r.vec3()?;
            let root_normal = r.vec3()?;
            let layer = match r.u8()? {
                0 => Layer::Outer,
                1 => Layer::Inner,
                l => return Err(bad(&format!("layer {l}"))),
            };
            let [width_root, width_tip, curvature, curl_phase, clearance] =
                [r.f32()?, r.f32()?, r.f32()?, r.f32()?, r.f32()?];
            strips.push(StripInfo {
                root,
                root_normal,
                layer,
                style: StripStyle {
                    width_root,
                    width_tip,
                    curvature,
                },
                curl_phase,
                clearance,
            });
        }
        let n_models = r.len((n_strips * N_SAMPLES * 12).max(1))?;
        let mut models = Vec::with_capacity(n_models);
        for _ in 0..n_models {
            // One read per model: the axes are its bytes in order, 12 per sample.
            let block = r.take(n_strips * N_SAMPLES * 12)?;
            let mut model: Vec<Axis> = vec![[Vec3::ZERO; N_SAMPLES]; n_strips];
            if cfg!(target_endian = "little") {
                bytemuck::cast_slice_mut::<Axis, u8>(&mut model).copy_from_slice(block);
            } else {
                let mut xs = block
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
                for p in model.iter_mut().flatten() {
                    *p = Vec3::new(
                        xs.next().unwrap_or(0.0),
                        xs.next().unwrap_or(0.0),
                        xs.next().unwrap_or(0.0),
                    );
                }
            }
            models.push(model);
        }
        let n_clusters = r.len(8)?;
        let mut clusters = Vec::with_capacity(n_clusters);
        for _ in 0..n_clusters {
            let k = r.len(4)?;
            let cluster = (0..k).map(|_| r.u32()).collect::<Result<Vec<_>>>()?;
            if cluster.iter().any(|&i| i as usize >= n_strips) {
                return Err(bad(&format!(
                    "style {id}: a cluster names a strip it lacks"
                )));
            }
            clusters.push(cluster);
        }
        let curliness_levels = r.u8()?;
        styles.push(Style {
            id,
            name,
            kind,
            tags,
            source,
            strips,
            models,
            clusters,
            curliness_levels,
        });
    }
    if r.at != payload.len() {
        return Err(bad("bytes after the last style"));
    }
    Ok((
        Database {
            seed,
            generator_version,
            styles,
        },
        digest,
    ))
}

/// A fast 64-bit checksum (not cryptographic): it finds a truncated, cut or altered file.
fn checksum(bytes: &[u8]) -> u64 {
    const K: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut h = 0x243f_6a88_85a3_08d3u64 ^ bytes.len() as u64;
    let mut words = bytes.chunks_exact(8);
    for w in &mut words {
        let mut x = [0u8; 8];
        x.copy_from_slice(w);
        h = (h ^ u64::from_le_bytes(x)).wrapping_mul(K).rotate_left(29);
    }
    for &b in words.remainder() {
        h = (h ^ u64::from(b)).wrapping_mul(K).rotate_left(29);
    }
    h ^ (h >> 32)
}

#[derive(Default)]
struct Writer {
    bytes: Vec<u8>,
}

impl Writer {
    fn u32(&mut self, x: u32) {
        self.bytes.extend_from_slice(&x.to_le_bytes());
    }
    fn u64(&mut self, x: u64) {
        self.bytes.extend_from_slice(&x.to_le_bytes());
    }
    fn len(&mut self, n: usize) {
        self.u64(n as u64);
    }
    fn f32(&mut self, x: f32) {
        self.u32(x.to_bits());
    }
    fn vec3(&mut self, p: Vec3) {
        for x in p.to_array() {
            self.f32(x);
        }
    }
    fn str(&mut self, s: &str) {
        self.len(s.len());
        self.bytes.extend_from_slice(s.as_bytes());
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| CoreError::Decode("database cache: cut short".into()))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    /// A count of items of at least `min_bytes` each: more than the remaining bytes can hold is an
    /// error, not an allocation.
    fn len(&mut self, min_bytes: usize) -> Result<usize> {
        let n = usize::try_from(self.u64()?).unwrap_or(usize::MAX);
        if n > (self.bytes.len() - self.at) / min_bytes.max(1) {
            return Err(CoreError::Decode(format!(
                "database cache: a count of {n} that the file cannot hold"
            )));
        }
        Ok(n)
    }
    fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_bits(self.u32()?))
    }
    fn vec3(&mut self) -> Result<Vec3> {
        Ok(Vec3::new(self.f32()?, self.f32()?, self.f32()?))
    }
    fn str(&mut self) -> Result<String> {
        let n = self.len(1)?;
        String::from_utf8(self.take(n)?.to_vec())
            .map_err(|_| CoreError::Decode("database cache: a name is not UTF-8".into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::db::DEFAULT_SEED;
    use crate::head::Head;

    fn small_db() -> Database {
        let head = Head::hm08().expect("head");
        let styles = ["scalp-short-left", "beard-goatee", "eyebrow-arched"]
            .iter()
            .map(|id| Database::generate_style(&head, DEFAULT_SEED, id).expect("style"))
            .collect();
        Database {
            seed: DEFAULT_SEED,
            generator_version: super::super::GENERATOR_VERSION,
            styles,
        }
    }

    #[test]
    fn round_trip_keeps_every_field_and_the_digest() {
        let db = small_db();
        let key = [7u8; 32];
        let bytes = encode(&db, &key, &db.digest());
        let (back, digest) = decode(&bytes, &key).expect("decodes");
        assert_eq!(back, db);
        assert_eq!(digest, db.digest());
        assert_eq!(back.digest_hex(), db.digest_hex());
    }

    #[test]
    fn wrong_key_version_cut_altered_or_garbage_bytes_are_refused() {
        let db = small_db();
        let key = [1u8; 32];
        let bytes = encode(&db, &key, &db.digest());
        let err = |b: &[u8], k: &[u8; 32]| decode(b, k).expect_err("refused").to_string();
        assert!(err(&bytes, &[2u8; 32]).contains("another build"));
        let mut v = bytes.clone();
        v[8] = 9;
        assert!(err(&v, &key).contains("layout version 9"));
        for cut in [0, 10, HEADER, bytes.len() / 2, bytes.len() - 1] {
            assert!(decode(&bytes[..cut], &key).is_err(), "cut at {cut}");
        }
        let mut v = bytes.clone();
        let mid = HEADER + (bytes.len() - HEADER) / 2;
        v[mid] ^= 0x10;
        assert!(err(&v, &key).contains("checksum"));
        assert!(err(b"not a cache at all, just some bytes", &key).contains("not a cache file"));
        let mut noise = crate::rng::SplitMix64::new(3);
        let junk: Vec<u8> = (0..4096).map(|_| noise.next_u64() as u8).collect();
        assert!(decode(&junk, &key).is_err());
    }

    #[test]
    fn counts_the_bytes_cannot_hold_are_errors_not_allocations() {
        // A payload that claims 2^40 styles, with a valid checksum.
        let mut w = Writer::default();
        w.u64(1);
        w.u32(2);
        w.len(1 << 40);
        let payload = w.bytes;
        let key = [0u8; 32];
        let mut bytes = Vec::new();
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        bytes.extend_from_slice(&key);
        bytes.extend_from_slice(&[0u8; 32]);
        bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&payload);
        bytes.extend_from_slice(&checksum(&payload).to_le_bytes());
        let e = decode(&bytes, &key).expect_err("refused").to_string();
        assert!(e.contains("cannot hold"), "{e}");
    }
}

//! Triangle meshes, and the reconstruction of U-shaped strip meshes from strip samples.
//!
//! A strip's cross-section at a sample is a parabola in its (r, n) plane: the centre lies on the medial
//! axis and the edges rise by `curvature · width / 2` along `n`, away from the head, so no part of a
//! card rooted on the scalp dips under it. `v` runs from 0 at the root to 1 at the tip, `u` across.

use crate::error::{CoreError, Result};
use crate::strip::{N_SAMPLES, Strip};
use glam::{Vec2, Vec3, Vec3A};
use sha2::{Digest, Sha256};

/// An indexed triangle mesh with per-vertex normals and texture coordinates.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Unit vertex normals.
    pub normals: Vec<Vec3>,
    /// Texture coordinates.
    pub uvs: Vec<Vec2>,
    /// Triangle list, counter-clockwise seen from the normals' side.
    pub indices: Vec<u32>,
}

impl Mesh {
    /// Number of triangles.
    pub fn n_triangles(&self) -> usize {
        self.indices.len() / 3
    }

    /// Appends `other`, re-basing its indices.
    pub fn append(&mut self, other: &Mesh) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.uvs.extend_from_slice(&other.uvs);
        self.indices.extend(other.indices.iter().map(|i| i + base));
    }

    /// Axis-aligned bounds `(min, max)`; `None` when empty.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let first = *self.positions.first()?;
        Some(
            self.positions
                .iter()
                .fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p))),
        )
    }

    /// Canonical little-endian bytes: counts, then positions, normals, uvs and indices as raw bits.
    pub fn canonical_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(16 + self.positions.len() * 32 + self.indices.len() * 4);
        for count in [self.positions.len(), self.indices.len()] {
            out.extend_from_slice(&(count as u64).to_le_bytes());
        }
        for p in self.positions.iter().chain(&self.normals) {
            for c in p.to_array() {
                out.extend_from_slice(&c.to_bits().to_le_bytes());
            }
        }
        for uv in &self.uvs {
            for c in uv.to_array() {
                out.extend_from_slice(&c.to_bits().to_le_bytes());
            }
        }
        for i in &self.indices {
            out.extend_from_slice(&i.to_le_bytes());
        }
        out
    }

    /// SHA-256 of [`Mesh::canonical_bytes`], as lowercase hex.
    pub fn digest_hex(&self) -> String {
        hex(&Sha256::digest(self.canonical_bytes()))
    }

    /// Smooth vertex normals from the triangles (area weighted); isolated vertices get +y.
    pub fn recompute_normals(&mut self) {
        let mut acc = vec![Vec3::ZERO; self.positions.len()];
        for tri in self.indices.chunks_exact(3) {
            let [a, b, c] = [tri[0], tri[1], tri[2]].map(|i| i as usize);
            let face = (self.positions[b] - self.positions[a])
                .cross(self.positions[c] - self.positions[a]);
            for v in [a, b, c] {
                acc[v] += face;
            }
        }
        self.normals = acc
            .into_iter()
            .map(|n| {
                if n.length_squared() > 1e-30 {
                    n.normalize()
                } else {
                    Vec3::Y
                }
            })
            .collect();
    }
}

/// Lowercase hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The U-shaped mesh of one strip with `n_cross ≥ 2` vertices across each of its [`N_SAMPLES`] rows.
pub fn mesh_strip(strip: &Strip, n_cross: usize) -> Result<Mesh> {
    let mut mesh = Mesh::default();
    mesh_strip_into(strip, n_cross, &mut mesh)?;
    Ok(mesh)
}

/// Appends the mesh of one strip to `mesh` (no intermediate allocation).
pub fn mesh_strip_into(strip: &Strip, n_cross: usize, mesh: &mut Mesh) -> Result<()> {
    let template = index_template(n_cross)?;
    mesh_strip_with(strip, &template, mesh);
    Ok(())
}

/// The triangle indices of one strip of `n_cross` vertices across, relative to its first vertex:
/// the same for every strip, so many strips are indexed by adding their base to it.
pub(crate) fn index_template(n_cross: usize) -> Result<IndexTemplate> {
    if !(2..=64).contains(&n_cross) {
        return Err(CoreError::InvalidParameter {
            name: "n_cross",
            value: n_cross.to_string(),
            reason: "a strip cross-section needs 2 to 64 vertices",
        });
    }
    let row = n_cross as u32;
    let mut indices = Vec::with_capacity((N_SAMPLES - 1) * (n_cross - 1) * 6);
    for i in 0..(N_SAMPLES as u32 - 1) {
        for j in 0..row - 1 {
            let a = i * row + j;
            let b = a + 1;
            let c = a + row;
            let d = c + 1;
            // Counter-clockwise seen from +n: r runs with j, d with i, and d × r = n.
            indices.extend_from_slice(&[a, c, b, b, c, d]);
        }
    }
    Ok(IndexTemplate { n_cross, indices })
}

/// See [`index_template`].
pub(crate) struct IndexTemplate {
    n_cross: usize,
    indices: Vec<u32>,
}

/// [`mesh_strip_into`] with the index template made.
#[inline(always)]
fn mesh_strip_with(strip: &Strip, template: &IndexTemplate, mesh: &mut Mesh) {
    let n_cross = template.n_cross;
    let base = mesh.positions.len() as u32;
    // Per cross vertex j, with u ∈ [-1, 1]: the offset is half_width · (u, c·u²) in (r, n), and the
    // normal d × (r·a + n·b) = a·n − b·r of the derivative (a, b) = half_width · (1, 2c·u), normalised,
    // which does not depend on the width: both are precomputed once per strip.
    let c = strip.curvature;
    let mut cross: [CrossVertex; 64] = [(0.0, Vec2::ZERO, Vec2::ZERO); 64];
    for (j, slot) in cross.iter_mut().enumerate().take(n_cross) {
        let s = j as f32 / (n_cross - 1) as f32;
        let u = 2.0 * s - 1.0;
        let derivative = Vec2::new(1.0, 2.0 * c * u);
        *slot = (
            s,
            Vec2::new(u, c * u * u),
            derivative * (1.0 / derivative.length()),
        );
    }
    let cross = &cross[..n_cross];
    // The usual cross-section sizes get rows of a length known when compiling (unrolled).
    match n_cross {
        2 => extend_rows::<2>(strip, cross, mesh),
        3 => extend_rows::<3>(strip, cross, mesh),
        4 => extend_rows::<4>(strip, cross, mesh),
        5 => extend_rows::<5>(strip, cross, mesh),
        _ => extend_rows_any(strip, cross, mesh),
    }
    mesh.indices
        .extend(template.indices.iter().map(|&index| base + index));
}

/// One cross-section vertex: `u` in [0, 1], the profile `(u, c·u²)` with `u` in [-1, 1], and the
/// unit slope of the profile (see [`mesh_strip_with`]).
type CrossVertex = (f32, Vec2, Vec2);

/// One sample's row as the vertices need it: the axis point, the frame's `r` and `n` (in 4-lane
/// registers, `Vec3A`: one vector operation per term instead of three, each lane rounded as the
/// scalar operation would be) and half the width.
#[derive(Clone, Copy)]
struct Row {
    p: Vec3A,
    r: Vec3A,
    n: Vec3A,
    half_width: f32,
}

impl Row {
    #[inline(always)]
    fn of(strip: &Strip, i: usize) -> Self {
        let frame = &strip.frames[i];
        Self {
            p: Vec3A::from(strip.points[i]),
            r: Vec3A::from(frame.r),
            n: Vec3A::from(frame.n),
            half_width: strip.widths[i] * 0.5,
        }
    }

    #[inline(always)]
    fn position(&self, (_, profile, _): &CrossVertex) -> Vec3 {
        let (x, y) = (profile.x * self.half_width, profile.y * self.half_width);
        Vec3::from(self.p + self.r * x + self.n * y)
    }

    /// A zero width collapses the row onto the axis: its normals are the frame's.
    #[inline(always)]
    fn normal(&self, (_, _, slope): &CrossVertex) -> Vec3 {
        if self.half_width * self.half_width <= 1e-20 {
            Vec3::from(self.n)
        } else {
            Vec3::from(self.n * slope.x - self.r * slope.y)
        }
    }
}

/// `v` of sample `i`: 0 at the root, 1 at the tip.
#[inline(always)]
fn row_v(i: usize) -> f32 {
    i as f32 / (N_SAMPLES - 1) as f32
}

/// The vertex rows of one strip of `N` vertices across, appended to the mesh's positions, normals
/// and uvs row by row: each row made in registers and copied to the end of its array, so the
/// vertices are written where they belong and nothing else is. Until session 25 the arrays were
/// first resized, which zero-filled them, then written over; measured alternately in one process
/// at 2,000 strips, the mesh stage is 8–22 % faster for extending each array once per strip from an
/// iterator, and 5–8 % faster again for these rows (fewer instructions: the iterator's loop was
/// compiled outside the AVX2 copy). Whole strips made on the stack first and copied were twice as
/// slow.
#[inline(always)]
fn extend_rows<const N: usize>(strip: &Strip, cross: &[CrossVertex], mesh: &mut Mesh) {
    let Ok(cross) = <&[CrossVertex; N]>::try_from(cross) else {
        return extend_rows_any(strip, cross, mesh);
    };
    mesh.positions.reserve(N_SAMPLES * N);
    mesh.normals.reserve(N_SAMPLES * N);
    mesh.uvs.reserve(N_SAMPLES * N);
    for i in 0..N_SAMPLES {
        let row = Row::of(strip, i);
        let positions: [Vec3; N] = std::array::from_fn(|j| row.position(&cross[j]));
        mesh.positions.extend_from_slice(&positions);
        let normals: [Vec3; N] = std::array::from_fn(|j| row.normal(&cross[j]));
        mesh.normals.extend_from_slice(&normals);
        let v = row_v(i);
        let uvs: [Vec2; N] = std::array::from_fn(|j| Vec2::new(cross[j].0, v));
        mesh.uvs.extend_from_slice(&uvs);
    }
}

/// [`extend_rows`] for any cross-section size, each row extended from an iterator.
#[inline(always)]
fn extend_rows_any(strip: &Strip, cross: &[CrossVertex], mesh: &mut Mesh) {
    for i in 0..N_SAMPLES {
        let row = Row::of(strip, i);
        mesh.positions.extend(cross.iter().map(|c| row.position(c)));
        mesh.normals.extend(cross.iter().map(|c| row.normal(c)));
        let v = row_v(i);
        mesh.uvs.extend(cross.iter().map(|c| Vec2::new(c.0, v)));
    }
}

/// One mesh for many strips, in order.
pub fn mesh_strips<'a>(
    strips: impl IntoIterator<Item = &'a Strip>,
    n_cross: usize,
) -> Result<Mesh> {
    let template = index_template(n_cross)?;
    let strips: Vec<&Strip> = strips.into_iter().collect();
    let n_vertices = strips.len() * N_SAMPLES * n_cross;
    let mut mesh = Mesh {
        positions: Vec::with_capacity(n_vertices),
        normals: Vec::with_capacity(n_vertices),
        uvs: Vec::with_capacity(n_vertices),
        indices: Vec::with_capacity(strips.len() * template.indices.len()),
    };
    mesh_strips_dispatch(&strips, &template, &mut mesh);
    Ok(mesh)
}

/// The meshes of `strips` appended to `mesh`.
#[inline(always)]
pub(crate) fn mesh_strips_body(strips: &[&Strip], template: &IndexTemplate, mesh: &mut Mesh) {
    for (k, strip) in strips.iter().enumerate() {
        // The strip two ahead (see `crate::cpu::prefetch`).
        if let Some(&next) = strips.get(k + 2) {
            crate::cpu::prefetch(next, size_of::<Strip>());
        }
        mesh_strip_with(strip, template, mesh);
    }
}

crate::cpu::avx2_copy! {
    /// [`mesh_strips_body`], compiled for AVX2 where the CPU has it (the same bits: see
    /// [`crate::cpu`]).
    pub(crate) fn mesh_strips_dispatch(strips: &[&Strip], template: &IndexTemplate, mesh: &mut Mesh) = mesh_strips_body;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::strip::StripStyle;

    fn strip() -> Strip {
        let pts: Vec<Vec3> = (0..50)
            .map(|i| Vec3::new(0.0, -(i as f32) * 0.05, libm::sinf(i as f32 * 0.1) * 0.2))
            .collect();
        Strip::from_polyline(&pts, StripStyle::default(), Vec3::Z).expect("valid")
    }

    #[test]
    fn u_shaped_mesh_has_expected_topology_and_uvs() {
        let s = strip();
        for n_cross in [2usize, 3, 5, 8] {
            let m = mesh_strip(&s, n_cross).expect("mesh");
            assert_eq!(m.positions.len(), N_SAMPLES * n_cross);
            assert_eq!(m.n_triangles(), (N_SAMPLES - 1) * (n_cross - 1) * 2);
            assert!(m.indices.iter().all(|&i| (i as usize) < m.positions.len()));
            assert_eq!(m.uvs[0].y, 0.0, "v starts at the root");
            assert_eq!(m.uvs[m.uvs.len() - 1].y, 1.0, "v ends at the tip");
            for n in &m.normals {
                assert!((n.length() - 1.0).abs() < 1e-5);
            }
            // The centre of a cross-section lies on the axis; with an odd count it is a vertex.
            if n_cross % 2 == 1 {
                let mid = m.positions[n_cross / 2];
                assert!(mid.distance(s.points[0]) < 1e-6);
            }
            // Edges rise along n by curvature * half width.
            let edge = m.positions[0];
            let rise = (edge - s.points[0]).dot(s.frames[0].n);
            assert!((rise - s.curvature * s.widths[0] * 0.5).abs() < 1e-5);
            // Triangles face the side of the strip normal.
            for tri in m.indices.chunks_exact(3) {
                let [a, b, c] = [tri[0], tri[1], tri[2]].map(|i| m.positions[i as usize]);
                let face = (b - a).cross(c - a);
                let vn = m.normals[tri[0] as usize];
                assert!(face.dot(vn) > 0.0);
            }
        }
        assert!(mesh_strip(&s, 1).is_err());
    }

    #[test]
    fn digest_changes_with_geometry() {
        let s = strip();
        let a = mesh_strip(&s, 3).expect("mesh");
        let mut b = a.clone();
        assert_eq!(a.digest_hex(), b.digest_hex());
        b.positions[7].x += 1e-6;
        assert_ne!(a.digest_hex(), b.digest_hex());
    }
}

//! Triangle meshes, and the reconstruction of U-shaped strip meshes from strip samples.
//!
//! A strip's cross-section at a sample is a parabola in its (r, n) plane: the centre lies on the medial
//! axis and the edges rise by `curvature · width / 2` along `n`, away from the head, so no part of a
//! card rooted on the scalp dips under it. `v` runs from 0 at the root to 1 at the tip, `u` across.

use crate::error::{CoreError, Result};
use crate::strip::{N_SAMPLES, Strip};
use glam::{Vec2, Vec3, Vec3A};
use sha2::{Digest, Sha256};
use std::sync::Arc;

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
        canonical_bytes(&self.positions, &self.normals, &self.uvs, &self.indices)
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

/// [`Mesh::canonical_bytes`] of a mesh's four arrays.
fn canonical_bytes(positions: &[Vec3], normals: &[Vec3], uvs: &[Vec2], indices: &[u32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(16 + positions.len() * 32 + indices.len() * 4);
    for count in [positions.len(), indices.len()] {
        out.extend_from_slice(&(count as u64).to_le_bytes());
    }
    for p in positions.iter().chain(normals) {
        for c in p.to_array() {
            out.extend_from_slice(&c.to_bits().to_le_bytes());
        }
    }
    for uv in uvs {
        for c in uv.to_array() {
            out.extend_from_slice(&c.to_bits().to_le_bytes());
        }
    }
    for i in indices {
        out.extend_from_slice(&i.to_le_bytes());
    }
    out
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
    // `u` across and `v` along: the same for every strip.
    let uvs = (0..N_SAMPLES)
        .flat_map(|i| {
            let v = row_v(i);
            (0..n_cross).map(move |j| Vec2::new(cross_u(j, n_cross), v))
        })
        .collect();
    Ok(IndexTemplate {
        n_cross,
        indices,
        uvs,
    })
}

/// See [`index_template`]: one strip's triangle indices and texture coordinates, which every strip
/// of `n_cross` vertices across shares (its indices offset by the strip's first vertex).
pub(crate) struct IndexTemplate {
    n_cross: usize,
    indices: Vec<u32>,
    uvs: Vec<Vec2>,
}

impl IndexTemplate {
    /// One strip's texture coordinates and triangles appended, its first vertex `base`.
    #[inline(always)]
    fn append(&self, base: u32, uvs: &mut Vec<Vec2>, indices: &mut Vec<u32>) {
        uvs.extend_from_slice(&self.uvs);
        indices.extend(self.indices.iter().map(|&index| base + index));
    }
}

/// `u` of cross vertex `j` of `n_cross`: 0 at one edge, 1 at the other.
#[inline(always)]
fn cross_u(j: usize, n_cross: usize) -> f32 {
    j as f32 / (n_cross - 1) as f32
}

/// [`mesh_strip_into`] with the index template made.
#[inline(always)]
fn mesh_strip_with(strip: &Strip, template: &IndexTemplate, mesh: &mut Mesh) {
    let base = mesh.positions.len() as u32;
    strip_vertices(
        strip,
        template.n_cross,
        &mut mesh.positions,
        &mut mesh.normals,
    );
    template.append(base, &mut mesh.uvs, &mut mesh.indices);
}

/// The vertex positions and normals of one strip of `n_cross` vertices across, appended.
#[inline(always)]
fn strip_vertices(
    strip: &Strip,
    n_cross: usize,
    positions: &mut Vec<Vec3>,
    normals: &mut Vec<Vec3>,
) {
    // The usual cross-section sizes get rows of a length known when compiling (unrolled).
    match n_cross {
        2 => extend_rows::<2>(strip, positions, normals),
        3 => extend_rows::<3>(strip, positions, normals),
        4 => extend_rows::<4>(strip, positions, normals),
        5 => extend_rows::<5>(strip, positions, normals),
        _ => extend_rows_any(strip, n_cross, positions, normals),
    }
}

/// One cross-section vertex: the profile `(u, c·u²)` with `u` in [-1, 1], and the unit slope of
/// the profile. Per cross vertex j, the offset is half_width · (u, c·u²) in (r, n), and the normal
/// d × (r·a + n·b) = a·n − b·r of the derivative (a, b) = half_width · (1, 2c·u), normalised,
/// which does not depend on the width: both are made once per strip.
type CrossVertex = (Vec2, Vec2);

/// Cross vertex `j` of `n_cross` of a strip of curvature `c`.
#[inline(always)]
fn cross_vertex(c: f32, j: usize, n_cross: usize) -> CrossVertex {
    let u = 2.0 * cross_u(j, n_cross) - 1.0;
    let derivative = Vec2::new(1.0, 2.0 * c * u);
    (
        Vec2::new(u, c * u * u),
        derivative * (1.0 / derivative.length()),
    )
}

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
    fn position(&self, (profile, _): &CrossVertex) -> Vec3 {
        let (x, y) = (profile.x * self.half_width, profile.y * self.half_width);
        Vec3::from(self.p + self.r * x + self.n * y)
    }

    /// A zero width collapses the row onto the axis: its normals are the frame's.
    #[inline(always)]
    fn normal(&self, (_, slope): &CrossVertex) -> Vec3 {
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

/// The vertex rows of one strip of `N` vertices across, appended to the positions and normals row
/// by row: each row made in registers and copied to the end of its array, so the vertices are
/// written where they belong and nothing else is. Until session 25 the arrays were first resized,
/// which zero-filled them, then written over; measured alternately in one process at 2,000
/// strips, the mesh stage is 8–22 % faster for extending each array once per strip from an
/// iterator, and 5–8 % faster again for these rows (fewer instructions: the iterator's loop was
/// compiled outside the AVX2 copy). Whole strips made on the stack first and copied were twice as
/// slow, and so were rows flat-mapped into one `extend` per array (session 28: its loop, too, was
/// compiled outside the AVX2 copy, and copied each row through the stack).
#[inline(always)]
fn extend_rows<const N: usize>(strip: &Strip, positions: &mut Vec<Vec3>, normals: &mut Vec<Vec3>) {
    let cross: [CrossVertex; N] = std::array::from_fn(|j| cross_vertex(strip.curvature, j, N));
    positions.reserve(N_SAMPLES * N);
    normals.reserve(N_SAMPLES * N);
    for i in 0..N_SAMPLES {
        let row = Row::of(strip, i);
        let row_positions: [Vec3; N] = std::array::from_fn(|j| row.position(&cross[j]));
        positions.extend_from_slice(&row_positions);
        let row_normals: [Vec3; N] = std::array::from_fn(|j| row.normal(&cross[j]));
        normals.extend_from_slice(&row_normals);
    }
}

/// [`extend_rows`] for any cross-section size (at most 64), each row extended from an iterator.
#[inline(always)]
fn extend_rows_any(
    strip: &Strip,
    n_cross: usize,
    positions: &mut Vec<Vec3>,
    normals: &mut Vec<Vec3>,
) {
    let mut cross = [(Vec2::ZERO, Vec2::ZERO); 64];
    for (j, slot) in cross.iter_mut().enumerate().take(n_cross) {
        *slot = cross_vertex(strip.curvature, j, n_cross);
    }
    let cross = &cross[..n_cross.min(64)];
    for i in 0..N_SAMPLES {
        let row = Row::of(strip, i);
        positions.extend(cross.iter().map(|c| row.position(c)));
        normals.extend(cross.iter().map(|c| row.normal(c)));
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
    mesh_strips_dispatch(&strips, n_cross, Some(&template), &mut mesh);
    Ok(mesh)
}

/// The meshes of `strips`, `n_cross` vertices across, appended to `mesh`: their vertices, and
/// with a `template` (made for `n_cross`) their texture coordinates and triangles too.
#[inline(always)]
pub(crate) fn mesh_strips_body(
    strips: &[&Strip],
    n_cross: usize,
    template: Option<&IndexTemplate>,
    mesh: &mut Mesh,
) {
    for (k, strip) in strips.iter().enumerate() {
        // The strip two ahead (see `crate::cpu::prefetch`).
        if let Some(&next) = strips.get(k + 2) {
            crate::cpu::prefetch(next, size_of::<Strip>());
        }
        match template {
            Some(template) => mesh_strip_with(strip, template, mesh),
            None => strip_vertices(strip, n_cross, &mut mesh.positions, &mut mesh.normals),
        }
    }
}

crate::cpu::vector_copies! {
    /// [`mesh_strips_body`], compiled for AVX-512 or AVX2 where the CPU has it (the same bits: see
    /// [`crate::cpu`]).
    pub(crate) fn mesh_strips_dispatch(
        strips: &[&Strip],
        n_cross: usize,
        template: Option<&IndexTemplate>,
        mesh: &mut Mesh,
    ) = mesh_strips_body;
}

/// The texture coordinates and triangles of up to `capacity` strips of `n_cross` vertices across,
/// one after another: the part of their meshes that does not depend on the strips (every strip
/// has [`N_SAMPLES`] rows of `n_cross` vertices, so strip `k`'s triangles are the first strip's
/// offset by `k` strips' vertices, and every strip has the same texture coordinates). A
/// [`StripMesh`] shares it instead of writing it again for every strip of every mesh: for a
/// 2,000-strip suggestion (3 vertices across) 4.2 of the mesh's 8.5 MB. The topology of fewer
/// strips is a prefix of it.
#[derive(Debug, Clone, PartialEq)]
pub struct StripTopology {
    n_cross: usize,
    capacity: usize,
    uvs: Vec<Vec2>,
    indices: Vec<u32>,
}

impl StripTopology {
    /// The topology of up to `capacity` strips of `n_cross` (2 to 64) vertices across; an error
    /// when their vertices could not be numbered in 32 bits.
    pub fn new(n_cross: usize, capacity: usize) -> Result<Self> {
        let template = index_template(n_cross)?;
        let per_strip = (N_SAMPLES * n_cross) as u64;
        if capacity as u64 * per_strip > u64::from(u32::MAX) {
            return Err(CoreError::InvalidParameter {
                name: "strips",
                value: capacity.to_string(),
                reason: "a mesh numbers its vertices in 32 bits",
            });
        }
        let mut uvs = Vec::with_capacity(capacity * template.uvs.len());
        let mut indices = Vec::with_capacity(capacity * template.indices.len());
        for k in 0..capacity {
            template.append((k as u64 * per_strip) as u32, &mut uvs, &mut indices);
        }
        Ok(Self {
            n_cross,
            capacity,
            uvs,
            indices,
        })
    }

    /// Vertices across each strip.
    pub fn n_cross(&self) -> usize {
        self.n_cross
    }

    /// How many strips it covers.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
}

/// The U-shaped meshes of many strips (see [`mesh_strips`]) with their [`StripTopology`] shared:
/// the vertex positions and normals are the mesh's own, the texture coordinates and triangles
/// its topology's first strips'. The same mesh as [`mesh_strips`] makes ([`StripMesh::to_mesh`]),
/// with the same digest, for half the bytes written (3 vertices across: 2,160 of 4,272 a strip).
#[derive(Debug, Clone, PartialEq)]
pub struct StripMesh {
    /// Vertex positions, strip after strip.
    positions: Vec<Vec3>,
    /// Unit vertex normals.
    normals: Vec<Vec3>,
    topology: Arc<StripTopology>,
    n_strips: usize,
}

impl StripMesh {
    /// The meshes of `strips`, in order, over `topology`; an error when there are more strips than
    /// it covers.
    pub fn new<'a>(
        strips: impl IntoIterator<Item = &'a Strip>,
        topology: Arc<StripTopology>,
    ) -> Result<Self> {
        let strips: Vec<&Strip> = strips.into_iter().collect();
        if strips.len() > topology.capacity {
            return Err(CoreError::InvalidParameter {
                name: "strips",
                value: strips.len().to_string(),
                reason: "more strips than the mesh topology covers",
            });
        }
        let n_vertices = strips.len() * N_SAMPLES * topology.n_cross;
        let mut mesh = Mesh {
            positions: Vec::with_capacity(n_vertices),
            normals: Vec::with_capacity(n_vertices),
            ..Mesh::default()
        };
        mesh_strips_dispatch(&strips, topology.n_cross, None, &mut mesh);
        Ok(Self {
            positions: mesh.positions,
            normals: mesh.normals,
            n_strips: strips.len(),
            topology,
        })
    }

    /// How many strips.
    pub fn n_strips(&self) -> usize {
        self.n_strips
    }

    /// Vertex positions, strip after strip ([`N_SAMPLES`] rows of `n_cross` each).
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Unit vertex normals.
    pub fn normals(&self) -> &[Vec3] {
        &self.normals
    }

    /// The shared topology.
    pub fn topology(&self) -> &Arc<StripTopology> {
        &self.topology
    }

    /// Texture coordinates of the vertices.
    pub fn uvs(&self) -> &[Vec2] {
        let n = self.n_strips * N_SAMPLES * self.topology.n_cross;
        &self.topology.uvs[..n.min(self.topology.uvs.len())]
    }

    /// Triangle list, counter-clockwise seen from the normals' side.
    pub fn indices(&self) -> &[u32] {
        let n = self.n_strips * (N_SAMPLES - 1) * (self.topology.n_cross - 1) * 6;
        &self.topology.indices[..n.min(self.topology.indices.len())]
    }

    /// The mesh with its topology copied in.
    pub fn to_mesh(&self) -> Mesh {
        Mesh {
            positions: self.positions.clone(),
            normals: self.normals.clone(),
            uvs: self.uvs().to_vec(),
            indices: self.indices().to_vec(),
        }
    }

    /// [`Mesh::canonical_bytes`] of [`StripMesh::to_mesh`].
    pub fn canonical_bytes(&self) -> Vec<u8> {
        canonical_bytes(&self.positions, &self.normals, self.uvs(), self.indices())
    }

    /// [`Mesh::digest_hex`] of [`StripMesh::to_mesh`].
    pub fn digest_hex(&self) -> String {
        hex(&Sha256::digest(self.canonical_bytes()))
    }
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

    /// A strip mesh over a shared topology is the mesh `mesh_strips` makes, bit for bit, for any
    /// count of strips the topology covers (its prefix), and it refuses more.
    #[test]
    fn strip_meshes_share_a_topology_and_equal_full_meshes() {
        let strips: Vec<Strip> = (0..7)
            .map(|k| {
                let pts: Vec<Vec3> = (0..40)
                    .map(|i| {
                        let t = i as f32 * 0.05;
                        Vec3::new(
                            0.1 * k as f32 + 0.02 * t,
                            -t,
                            libm::sinf(t * (1.0 + k as f32)),
                        )
                    })
                    .collect();
                let mut s =
                    Strip::from_polyline(&pts, StripStyle::default(), Vec3::Z).expect("strip");
                s.curvature = 0.1 * k as f32;
                s
            })
            .collect();
        for n_cross in [2usize, 3, 4, 5, 7] {
            let topology = Arc::new(StripTopology::new(n_cross, 6).expect("topology"));
            assert_eq!((topology.n_cross(), topology.capacity()), (n_cross, 6));
            for n in [0usize, 1, 4, 6] {
                let shared = StripMesh::new(&strips[..n], topology.clone()).expect("mesh");
                let full = mesh_strips(&strips[..n], n_cross).expect("mesh");
                assert_eq!(shared.n_strips(), n);
                assert_eq!(shared.to_mesh(), full, "{n} strips, {n_cross} across");
                assert_eq!(shared.digest_hex(), full.digest_hex());
                assert!(Arc::ptr_eq(shared.topology(), &topology));
            }
            let err = StripMesh::new(&strips, topology).expect_err("more strips than covered");
            assert!(err.to_string().contains("topology"), "{err}");
        }
        assert!(StripTopology::new(1, 4).is_err());
        assert!(StripTopology::new(65, 4).is_err());
        let err = StripTopology::new(64, 3_000_000).expect_err("too many vertices for u32");
        assert!(err.to_string().contains("32 bits"), "{err}");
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

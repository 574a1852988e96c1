//! The dense signed-distance level set around the head (the paper's collision resolution): a regular
//! grid storing, at each node, the signed distance to the head surface (negative inside) and the unit
//! direction towards the nearest surface point.
//!
//! Built in passes that are all linear in the grid size: exact distances in a narrow band around every
//! triangle, then nearest triangles propagated to the remaining nodes by one forward and one backward
//! raster sweep over the 26-neighbourhood; every node is signed with the angle-weighted pseudonormal
//! (Bærentzen & Aanæs) of the feature of its nearest triangle that holds its closest point.

use crate::error::{CoreError, Result};
use crate::geom::{Feature, closest_point_triangle};
use glam::Vec3;

/// The triangle soup a level set is built from, with the pseudonormals that sign distances.
pub trait SignedSurface {
    /// Number of triangles.
    fn n_triangles(&self) -> usize;
    /// Corner positions of triangle `t`.
    fn triangle(&self, t: usize) -> [Vec3; 3];
    /// Outward pseudonormal of a feature of triangle `t`.
    fn pseudonormal(&self, t: usize, feature: Feature) -> Vec3;
}

/// A signed-distance grid. Nodes sit at `origin + cell · (i, j, k)`.
#[derive(Debug, Clone)]
pub struct LevelSet {
    origin: Vec3,
    cell: f32,
    dims: [usize; 3],
    distance: Vec<f32>,
    direction: Vec<Vec3>,
    nearest_triangle: Vec<u32>,
    /// The node of largest coordinates.
    upper: Vec3,
    /// `1 / cell`.
    inv_cell: f32,
    /// Per node, two things in one byte, both read by the collision pass over thousands of strips
    /// (a quarter of the bytes of `distance`, so that it stays in the processor's cache, and one
    /// array instead of two: the sample that reads a node's bound reads the thin flag of its cell
    /// a moment later, mostly from the same cache line). Stored in bricks of 4 × 4 × 4 nodes, a
    /// cache line each (see [`brick_index`]). The low seven bits: the node's distance
    /// floored to a multiple of [`BOUND_STEP`] cells, in those units (0 for distances at or below
    /// zero, saturated at [`BOUND_CODE_MAX`]): what [`LevelSet::lower_bound`] reads. The high bit
    /// ([`THIN`]), for the cell whose lowest node this is: whether the nearest triangles of its
    /// corners face in clearly different directions (a thin part such as an ear, or a sharp fold),
    /// where trilinear interpolation of distances is unreliable.
    bound_code: Vec<u8>,
}

/// Where node `(i, j, k)` of a grid of `dims` nodes keeps its [`LevelSet::bound_code`]: in
/// bricks of 4 × 4 × 4 nodes, one 64-byte cache line each, x fastest within a brick and between
/// bricks. A strip's consecutive samples lie one to a few cells apart in every direction, and
/// the collision pass walks nearby strips one after another, so a brick serves many of the
/// bounds it reads, where a line of the plain layout held one row of 64 nodes along x. Session
/// 27, alternated in one process at 2,000 strips (`examples/profile_suggest.rs`, three rounds of
/// 200 runs a side, the same digests): p50 −5 to −6 % without accepted hair, −6 to −7 % with (the
/// walk had spent half its time waiting on these reads); the walk alone over 2,000 axes, −2 to
/// −6 %.
#[inline(always)]
fn brick_index(dims: [usize; 3], i: usize, j: usize, k: usize) -> usize {
    let bricks_x = dims[0].div_ceil(4);
    let bricks_y = dims[1].div_ceil(4);
    let brick = (i >> 2) + bricks_x * ((j >> 2) + bricks_y * (k >> 2));
    (brick << 6) | (i & 3) | ((j & 3) << 2) | ((k & 3) << 4)
}

/// The nodes of a grid of `dims` in the plain layout's order (x fastest, then y, then z), with
/// their place in the bricked one ([`brick_index`]).
fn bricked_nodes(dims: [usize; 3]) -> impl Iterator<Item = usize> {
    (0..dims[2]).flat_map(move |k| {
        (0..dims[1]).flat_map(move |j| (0..dims[0]).map(move |i| brick_index(dims, i, j, k)))
    })
}

/// The thin flag of a [`LevelSet::bound_code`].
const THIN: u8 = 0x80;

/// The largest distance code of a [`LevelSet::bound_code`]: 31.75 cells, beyond which a bound
/// only decides how far the collision pass skips ahead.
const BOUND_CODE_MAX: u8 = 0x7f;

/// Step of [`LevelSet::bound_code`], in cells.
const BOUND_STEP: f32 = 0.25;

/// The distance one code stands for: the codes are made and read with this one product, so a code
/// read back is exactly the value it was checked against.
fn bound_unit(cell: f32) -> f32 {
    BOUND_STEP * cell
}

/// The codes of `distance` and `thin` (see [`LevelSet::bound_code`]). Flooring keeps every
/// distance code a lower bound of its node's distance, so the bounds built on it stay lower
/// bounds; they are looser by at most a quarter cell, which only sends a few more samples near the
/// surface to the exact test. Where the distance is negative the code is 0; the bound is then
/// `max(−|p − node|, off)`, `off` either way, as with the true value.
fn bound_codes(distance: &[f32], thin: &[bool], cell: f32) -> Vec<u8> {
    let unit = bound_unit(cell);
    distance
        .iter()
        .zip(thin)
        .map(|(&d, &thin)| {
            // `as` saturates at 0 and 255 (and takes NaN to 0).
            let code = (d / unit).floor() as u8;
            // Rounding of the division could put a code one step above the distance.
            let code = if f32::from(code) * unit > d {
                code.saturating_sub(1)
            } else {
                code
            };
            code.min(BOUND_CODE_MAX) | if thin { THIN } else { 0 }
        })
        .collect()
}

/// [`bound_codes`] of a grid of `dims` nodes (the plain layout), laid out in bricks (see
/// [`brick_index`]); the nodes of the last bricks beyond the grid are never read and hold 0.
fn bricked_bound_codes(dims: [usize; 3], distance: &[f32], thin: &[bool], cell: f32) -> Vec<u8> {
    let n = dims[0].div_ceil(4) * dims[1].div_ceil(4) * dims[2].div_ceil(4) * 64;
    let mut out = vec![0u8; n];
    for (code, at) in bound_codes(distance, thin, cell)
        .into_iter()
        .zip(bricked_nodes(dims))
    {
        out[at] = code;
    }
    out
}

const UNSET: u32 = u32::MAX;

/// The bounding box of a surface's triangles.
fn bounds(surface: &impl SignedSurface) -> (Vec3, Vec3) {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for t in 0..surface.n_triangles() {
        for p in surface.triangle(t) {
            lo = lo.min(p);
            hi = hi.max(p);
        }
    }
    (lo, hi)
}

/// Width of the band around the surface, in cells, in which [`LevelSet::build`] measures every
/// node's distance exactly: a node off the band lies at least this far from the surface, and its
/// distance is propagated from its neighbours' nearest points, which can overstate it.
const BAND_CELLS: f32 = 2.0;

/// Offsets of a cell's eight corners from its lowest node.
pub(crate) const CORNERS: [(usize, usize, usize); 8] = [
    (0, 0, 0),
    (1, 0, 0),
    (0, 1, 0),
    (1, 1, 0),
    (0, 0, 1),
    (1, 0, 1),
    (0, 1, 1),
    (1, 1, 1),
];

impl LevelSet {
    /// Builds the level set of `surface` on a grid of spacing `cell` covering its bounds plus `margin`
    /// on every side but the bottom (−y): a head mesh is open at the neck, and nothing below it needs
    /// collision.
    pub fn build(surface: &impl SignedSurface, cell: f32, margin: f32) -> Self {
        let n_tris = surface.n_triangles();
        let (lo, hi) = bounds(surface);
        let (origin, dims, upper) = Self::grid_of(lo, hi, cell, margin);
        let n_nodes = dims[0] * dims[1] * dims[2];
        let node = |i: usize, j: usize, k: usize| i + dims[0] * (j + dims[1] * k);
        let position =
            |i: usize, j: usize, k: usize| origin + Vec3::new(i as f32, j as f32, k as f32) * cell;

        // Pass 1: exact distances in a band of two cells around every triangle.
        let band = BAND_CELLS * cell;
        let mut best = vec![f32::INFINITY; n_nodes];
        let mut nearest = vec![Vec3::ZERO; n_nodes];
        let mut sign = vec![1.0f32; n_nodes];
        let mut owner = vec![UNSET; n_nodes];
        for t in 0..n_tris {
            let [a, b, c] = surface.triangle(t);
            let tlo = a.min(b).min(c) - Vec3::splat(band);
            let thi = a.max(b).max(c) + Vec3::splat(band);
            let range = |axis: usize| {
                let from = ((tlo[axis] - origin[axis]) / cell).floor().max(0.0) as usize;
                let to = (((thi[axis] - origin[axis]) / cell).ceil().max(0.0) as usize)
                    .min(dims[axis] - 1);
                from..=to
            };
            for k in range(2) {
                for j in range(1) {
                    for i in range(0) {
                        let p = position(i, j, k);
                        let (q, feature) = closest_point_triangle(p, a, b, c);
                        let d = p.distance(q);
                        let idx = node(i, j, k);
                        if d < band && d < best[idx] {
                            best[idx] = d;
                            nearest[idx] = q;
                            owner[idx] = t as u32;
                            sign[idx] = if (p - q).dot(surface.pseudonormal(t, feature)) < 0.0 {
                                -1.0
                            } else {
                                1.0
                            };
                        }
                    }
                }
            }
        }

        // Pass 3: propagate nearest surface points to the nodes off the band.
        let mut has = owner.iter().map(|&o| o != UNSET).collect::<Vec<bool>>();
        let mut from = owner.clone();
        let offsets: Vec<(isize, isize, isize)> = (-1..=1)
            .flat_map(|dk| (-1..=1).flat_map(move |dj| (-1..=1).map(move |di| (di, dj, dk))))
            .filter(|&(di, dj, dk)| (dk, dj, di) < (0, 0, 0))
            .collect();
        for backward in [false, true] {
            let sgn: isize = if backward { -1 } else { 1 };
            for kk in 0..dims[2] {
                let k = if backward { dims[2] - 1 - kk } else { kk };
                for jj in 0..dims[1] {
                    let j = if backward { dims[1] - 1 - jj } else { jj };
                    for ii in 0..dims[0] {
                        let i = if backward { dims[0] - 1 - ii } else { ii };
                        let idx = node(i, j, k);
                        if owner[idx] != UNSET {
                            continue;
                        }
                        let p = position(i, j, k);
                        for &(di, dj, dk) in &offsets {
                            let (a, b, c) = (
                                i as isize + sgn * di,
                                j as isize + sgn * dj,
                                k as isize + sgn * dk,
                            );
                            if a < 0 || b < 0 || c < 0 {
                                continue;
                            }
                            let (a, b, c) = (a as usize, b as usize, c as usize);
                            if a >= dims[0] || b >= dims[1] || c >= dims[2] {
                                continue;
                            }
                            let nidx = node(a, b, c);
                            if has[nidx] {
                                let d = p.distance(nearest[nidx]);
                                if d < best[idx] {
                                    best[idx] = d;
                                    nearest[idx] = nearest[nidx];
                                    from[idx] = from[nidx];
                                    has[idx] = true;
                                }
                            }
                        }
                    }
                }
            }
        }

        // Pass 3b: sign the nodes off the band with the pseudonormal of their nearest triangle. On a
        // closed surface this is exact for the true nearest point; it also handles a mesh that is open
        // at the neck, which a flood fill from the grid's faces would leak through.
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let idx = node(i, j, k);
                    if owner[idx] != UNSET || from[idx] == UNSET {
                        continue;
                    }
                    let t = from[idx] as usize;
                    let p = position(i, j, k);
                    let [a, b, c] = surface.triangle(t);
                    let (q, feature) = closest_point_triangle(p, a, b, c);
                    best[idx] = best[idx].min(p.distance(q));
                    nearest[idx] = q;
                    sign[idx] = if (p - q).dot(surface.pseudonormal(t, feature)) < 0.0 {
                        -1.0
                    } else {
                        1.0
                    };
                }
            }
        }

        let mut distance = Vec::with_capacity(n_nodes);
        let mut direction = Vec::with_capacity(n_nodes);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let idx = node(i, j, k);
                    let d = if best[idx].is_finite() {
                        best[idx]
                    } else {
                        margin
                    };
                    distance.push(sign[idx] * d);
                    let to_surface = nearest[idx] - position(i, j, k);
                    direction.push(if has[idx] {
                        to_surface.normalize_or_zero()
                    } else {
                        Vec3::ZERO
                    });
                }
            }
        }
        let mut thin = vec![false; n_nodes];
        for k in 0..dims[2] - 1 {
            for j in 0..dims[1] - 1 {
                for i in 0..dims[0] - 1 {
                    let mut normals = [Vec3::ZERO; 8];
                    for (slot, (di, dj, dk)) in CORNERS.into_iter().enumerate() {
                        let t = from[node(i + di, j + dj, k + dk)];
                        if t != UNSET {
                            normals[slot] = surface.pseudonormal(t as usize, Feature::Face);
                        }
                    }
                    // The lowest layers touch the open neck cut, where signs are unreliable too.
                    thin[node(i, j, k)] = j < 4
                        || (0..8).any(|a| (a + 1..8).any(|b| normals[a].dot(normals[b]) < 0.5));
                }
            }
        }
        Self {
            upper,
            inv_cell: 1.0 / cell,
            origin,
            cell,
            dims,
            bound_code: bricked_bound_codes(dims, &distance, &thin, cell),
            distance,
            direction,
            nearest_triangle: from,
        }
    }

    /// The grid [`LevelSet::build`] lays over a surface bounded by `lo`, `hi`: its origin, node
    /// counts and node of largest coordinates.
    fn grid_of(lo: Vec3, hi: Vec3, cell: f32, margin: f32) -> (Vec3, [usize; 3], Vec3) {
        let origin = Vec3::new(lo.x - margin, lo.y, lo.z - margin);
        let top = Vec3::new(hi.x + margin, hi.y + margin, hi.z + margin);
        let dims = [0, 1, 2].map(|a| (((top[a] - origin[a]) / cell).ceil() as usize + 1).max(2));
        let upper = origin
            + Vec3::new(
                (dims[0] - 1) as f32,
                (dims[1] - 1) as f32,
                (dims[2] - 1) as f32,
            ) * cell;
        (origin, dims, upper)
    }

    /// Whether this level set has the grid [`LevelSet::build`] would lay over `surface` with these
    /// parameters and names only its triangles: a level set read back (see
    /// [`LevelSet::from_bytes`]) is used for a head only then.
    pub fn fits(&self, surface: &impl SignedSurface, cell: f32, margin: f32) -> bool {
        let (lo, hi) = bounds(surface);
        let (origin, dims, upper) = Self::grid_of(lo, hi, cell, margin);
        let n = surface.n_triangles();
        let bits = |v: Vec3| v.to_array().map(f32::to_bits);
        bits(origin) == bits(self.origin)
            && dims == self.dims
            && cell.to_bits() == self.cell.to_bits()
            && bits(upper) == bits(self.upper)
            && (1.0 / cell).to_bits() == self.inv_cell.to_bits()
            && self
                .nearest_triangle
                .iter()
                .all(|&t| t == UNSET || (t as usize) < n)
    }

    /// Every field as bytes (little-endian), for a cache: [`LevelSet::from_bytes`] reads them back.
    pub fn to_bytes(&self) -> Vec<u8> {
        let n = self.distance.len();
        let mut out = Vec::with_capacity(64 + n * 21);
        let f = |out: &mut Vec<u8>, x: f32| out.extend_from_slice(&x.to_bits().to_le_bytes());
        for x in self.origin.to_array() {
            f(&mut out, x);
        }
        f(&mut out, self.cell);
        for d in self.dims {
            out.extend_from_slice(&(d as u64).to_le_bytes());
        }
        for x in self.upper.to_array() {
            f(&mut out, x);
        }
        f(&mut out, self.inv_cell);
        if cfg!(target_endian = "little") {
            // The fields' memory is already the layout.
            out.extend_from_slice(bytemuck::cast_slice(&self.distance));
            out.extend_from_slice(bytemuck::cast_slice(&self.direction));
            out.extend_from_slice(bytemuck::cast_slice(&self.nearest_triangle));
        } else {
            for &x in &self.distance {
                f(&mut out, x);
            }
            for v in &self.direction {
                for x in v.to_array() {
                    f(&mut out, x);
                }
            }
            for t in &self.nearest_triangle {
                out.extend_from_slice(&t.to_le_bytes());
            }
        }
        out.extend(bricked_nodes(self.dims).map(|at| u8::from(self.bound_code[at] & THIN != 0)));
        out
    }

    /// A level set from [`LevelSet::to_bytes`]; sizes that do not match the grid, non-finite
    /// values and flags other than 0 and 1 are errors.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let bad = |why: &str| CoreError::Decode(format!("level set: {why}"));
        let word = |k: usize| -> Result<[u8; 4]> {
            bytes
                .get(4 * k..4 * k + 4)
                .and_then(|b| b.try_into().ok())
                .ok_or_else(|| bad("cut short"))
        };
        let f = |k: usize| word(k).map(f32::from_le_bytes);
        let origin = Vec3::new(f(0)?, f(1)?, f(2)?);
        let cell = f(3)?;
        let mut dims = [0usize; 3];
        for (a, d) in dims.iter_mut().enumerate() {
            let lo = u64::from(u32::from_le_bytes(word(4 + 2 * a)?));
            let hi = u64::from(u32::from_le_bytes(word(5 + 2 * a)?));
            *d = usize::try_from(lo | (hi << 32)).map_err(|_| bad("grid size"))?;
        }
        let upper = Vec3::new(f(10)?, f(11)?, f(12)?);
        let inv_cell = f(13)?;
        let n = dims
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
            .filter(|&n| n >= 8 && dims.iter().all(|&d| d >= 2))
            .ok_or_else(|| bad("grid size"))?;
        let head = 4 * 14;
        if n.checked_mul(21).and_then(|b| b.checked_add(head)) != Some(bytes.len()) {
            return Err(bad("its size does not match its grid"));
        }
        if ![cell, inv_cell]
            .iter()
            .chain(&origin.to_array())
            .chain(&upper.to_array())
            .all(|x| x.is_finite())
            || cell <= 0.0
        {
            return Err(bad("a non-finite or non-positive grid"));
        }
        // Little-endian words into `out` (a copy where memory already has that layout).
        fn words<T: bytemuck::Pod>(src: &[u8], out: &mut [T]) {
            let dst: &mut [u8] = bytemuck::cast_slice_mut(out);
            if cfg!(target_endian = "little") {
                dst.copy_from_slice(src);
            } else {
                for (d, s) in dst.chunks_exact_mut(4).zip(src.chunks_exact(4)) {
                    d.copy_from_slice(&[s[3], s[2], s[1], s[0]]);
                }
            }
        }
        let mut distance = vec![0.0f32; n];
        words(&bytes[head..head + 4 * n], &mut distance);
        let mut direction = vec![Vec3::ZERO; n];
        words(&bytes[head + 4 * n..head + 16 * n], &mut direction);
        let mut nearest_triangle = vec![0u32; n];
        words(&bytes[head + 16 * n..head + 20 * n], &mut nearest_triangle);
        let flat: &[f32] = bytemuck::cast_slice(&direction);
        let flags = &bytes[head + 20 * n..];
        if flags.iter().any(|&b| b > 1) {
            return Err(bad("a flag other than 0 or 1"));
        }
        if !distance.iter().chain(flat).all(|x| x.is_finite()) {
            return Err(bad("a non-finite value"));
        }
        let thin: Vec<bool> = flags.iter().map(|&b| b == 1).collect();
        Ok(Self {
            origin,
            cell,
            dims,
            bound_code: bricked_bound_codes(dims, &distance, &thin, cell),
            distance,
            direction,
            nearest_triangle,
            upper,
            inv_cell,
        })
    }

    /// Grid spacing.
    pub fn cell(&self) -> f32 {
        self.cell
    }

    /// Nodes along x, y and z.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Whether `p` lies below the grid's bottom (under the neck cut of a head).
    pub fn is_below(&self, p: Vec3) -> bool {
        p.y < self.origin.y
    }

    /// Position of node (0, 0, 0).
    pub fn origin(&self) -> Vec3 {
        self.origin
    }

    /// Bytes held by the grid.
    pub fn memory_bytes(&self) -> usize {
        // distance, direction and nearest triangle per node; the bricked bound codes and thin
        // flags
        self.distance.len() * (4 + 12 + 4) + self.bound_code.len()
    }

    /// The distinct nearest triangles of the eight nodes around `p` (sorted), or `None` outside the
    /// grid. Near the surface the triangle closest to `p` is almost always among them, which makes an
    /// exact local distance cheap (see `Head::signed_distance_local`).
    pub fn candidate_triangles(&self, p: Vec3) -> Option<[u32; 8]> {
        let local = (p - self.origin) * self.inv_cell;
        if local.min_element() < 0.0 {
            return None;
        }
        let i0 = [local.x as usize, local.y as usize, local.z as usize];
        if (0..3).any(|a| i0[a] + 1 >= self.dims[a]) {
            return None;
        }
        let nx = self.dims[0];
        let nxy = self.dims[0] * self.dims[1];
        let base = i0[0] + nx * i0[1] + nxy * i0[2];
        let mut out = [UNSET; 8];
        for (slot, (di, dj, dk)) in CORNERS.into_iter().enumerate() {
            out[slot] = self.nearest_triangle[base + di + nx * dj + nxy * dk];
        }
        out.sort_unstable();
        Some(out)
    }

    /// Signed distance at node `(i, j, k)` and the unit direction stored there.
    pub fn node(&self, i: usize, j: usize, k: usize) -> Option<(f32, Vec3)> {
        if i >= self.dims[0] || j >= self.dims[1] || k >= self.dims[2] {
            return None;
        }
        let idx = i + self.dims[0] * (j + self.dims[1] * k);
        Some((self.distance[idx], self.direction[idx]))
    }

    /// Trilinear signed distance at `p` and its gradient. Beside or above the grid, the value at the
    /// nearest grid point plus the distance to the grid; below it, the bottom layer extruded down.
    pub fn sample(&self, p: Vec3) -> (f32, Vec3) {
        self.sample_with::<true>(p)
    }

    /// [`LevelSet::sample`]; without `GRADIENT` only the value (the same bits) is computed and the
    /// gradient returned is zero.
    /// The cell a trilinear sample at `clamped` (a point of the grid) reads: `clamped` in cells
    /// from the origin, the cell's lowest node and that node's index in `distance`.
    #[inline(always)]
    fn cell_of(&self, clamped: Vec3) -> (Vec3, [usize; 3], usize) {
        let local = (clamped - self.origin) * self.inv_cell;
        // `local` is non-negative after clamping, so truncation is the floor (and much cheaper than
        // libm's floorf).
        let i0 = [
            (local.x as u32 as usize).min(self.dims[0] - 2),
            (local.y as u32 as usize).min(self.dims[1] - 2),
            (local.z as u32 as usize).min(self.dims[2] - 2),
        ];
        let base = i0[0] + self.dims[0] * (i0[1] + self.dims[1] * i0[2]);
        (local, i0, base)
    }

    #[inline(always)]
    fn sample_with<const GRADIENT: bool>(&self, p: Vec3) -> (f32, Vec3) {
        let clamped = p.clamp(self.origin, self.upper);
        let mut out = p - clamped;
        // Below the grid (under the neck cut) the head continues as its bottom cross-section, extruded
        // downwards: the neck and body go on there, and hair must not pass through them.
        let below = out.y < 0.0;
        if below {
            out.y = 0.0;
        }
        let (local, i0, base) = self.cell_of(clamped);
        let f = Vec3::new(
            local.x - i0[0] as f32,
            local.y - i0[1] as f32,
            local.z - i0[2] as f32,
        );
        let nx = self.dims[0];
        let nxy = self.dims[0] * self.dims[1];
        let c = |di: usize, dj: usize, dk: usize| self.distance[base + di + nx * dj + nxy * dk];
        let (c000, c100, c010, c110) = (c(0, 0, 0), c(1, 0, 0), c(0, 1, 0), c(1, 1, 0));
        let (c001, c101, c011, c111) = (c(0, 0, 1), c(1, 0, 1), c(0, 1, 1), c(1, 1, 1));
        let x00 = c000 + (c100 - c000) * f.x;
        let x10 = c010 + (c110 - c010) * f.x;
        let x01 = c001 + (c101 - c001) * f.x;
        let x11 = c011 + (c111 - c011) * f.x;
        let y0 = x00 + (x10 - x00) * f.y;
        let y1 = x01 + (x11 - x01) * f.y;
        let value = y0 + (y1 - y0) * f.z;
        if !GRADIENT {
            let out_len = out.length();
            return (
                if out_len > 0.0 {
                    value + out_len
                } else {
                    value
                },
                Vec3::ZERO,
            );
        }
        let gx = {
            let a = (c100 - c000) + ((c110 - c010) - (c100 - c000)) * f.y;
            let b = (c101 - c001) + ((c111 - c011) - (c101 - c001)) * f.y;
            a + (b - a) * f.z
        };
        let gy = {
            let a = x10 - x00;
            let b = x11 - x01;
            a + (b - a) * f.z
        };
        let gz = y1 - y0;
        let gradient = Vec3::new(gx, if below { 0.0 } else { gy }, gz) / self.cell;
        let out_len = out.length();
        if out_len > 0.0 {
            (value + out_len, out / out_len)
        } else {
            (value, gradient)
        }
    }

    /// A cheap lower bound of the signed distance at `p`: the value of the nearest node minus the
    /// distance from `p` to that node (distance fields are 1-Lipschitz). One memory read. Until
    /// session 25 the node's value lost the largest distance possible, half a cell diagonal
    /// (0.87 cell), whatever `p`'s own distance to the node: against a clearance of 0.2–0.4 cell,
    /// that sent a third of the samples the collision walk reads to the slower test near the
    /// surface (12.5 k of a 2,000-strip suggestion's 36 k; 7.3 k of 34.5 k now), and gave the walk
    /// shorter skips.
    /// Inlined always: the collision walk's AVX2 copy calls it for most samples it does not skip
    /// (2–4 % of a 2,000-strip fit + meshes against a call, alternated in one process).
    #[inline(always)]
    pub fn lower_bound(&self, p: Vec3) -> f32 {
        let upper = self.upper;
        if p.y < self.origin.y + 4.0 * self.cell {
            // Near and under the neck cut the nodes are not trusted (see the thin flags of `bound_code`).
            return f32::NEG_INFINITY;
        }
        let clamped = p.clamp(self.origin, upper);
        let out = p - clamped;
        let local = (clamped - self.origin) * self.inv_cell + Vec3::splat(0.5);
        let i = (local.x as u32 as usize).min(self.dims[0] - 1);
        let j = (local.y as u32 as usize).min(self.dims[1] - 1);
        let k = (local.z as u32 as usize).min(self.dims[2] - 1);
        let code = self.bound_code[brick_index(self.dims, i, j, k)] & BOUND_CODE_MAX;
        let d = f32::from(code) * bound_unit(self.cell);
        // The node where `build` measured it.
        let node = self.origin + Vec3::new(i as f32, j as f32, k as f32) * self.cell;
        // Both are lower bounds: the field is 1-Lipschitz and the code is at most the node's
        // distance; the head lies inside the grid.
        (d - p.distance(node)).max(out.length())
    }

    /// A lower bound of the signed distance at `p`, for points bounded once and tested many
    /// times (see `Head::distance_lower_bound`): the largest, over the eight nodes of `p`'s cell,
    /// of the node's distance less `p`'s distance to it, where a node's distance counts as
    /// measured only in the band of exact distances ([`BAND_CELLS`] around the surface). Off the
    /// band it is propagated from the neighbours' nearest points, which can overstate it (by up to
    /// a cell at 0.2 % of the points outside the head, measured against the exact distance in
    /// session 29), so a node there counts as the band's width, which it is at least (a nearer
    /// triangle would have put it on the band). Outside the grid, at least `p`'s distance to it.
    /// `−∞` near and under the neck cut (and for a non-finite `p`), as [`LevelSet::lower_bound`].
    pub fn cell_lower_bound(&self, p: Vec3) -> f32 {
        if !p.is_finite() || p.y < self.origin.y + 4.0 * self.cell {
            return f32::NEG_INFINITY;
        }
        let clamped = p.clamp(self.origin, self.upper);
        let (_, i0, base) = self.cell_of(clamped);
        let nx = self.dims[0];
        let nxy = nx * self.dims[1];
        let band = BAND_CELLS * self.cell;
        let out = (p - clamped).length();
        let mut best = if out > 0.0 { out } else { f32::NEG_INFINITY };
        for (di, dj, dk) in CORNERS {
            let node = self.origin
                + Vec3::new(
                    (i0[0] + di) as f32,
                    (i0[1] + dj) as f32,
                    (i0[2] + dk) as f32,
                ) * self.cell;
            let d = self.distance[base + di + nx * dj + nxy * dk].min(band);
            best = best.max(d - p.distance(node));
        }
        best
    }

    /// Asks the CPU to bring in the cache lines the trilinear sample at `p` reads (the four rows of
    /// two nodes each of its cell in the distance field; see `crate::cpu::prefetch`), for a
    /// sample that will be sampled a little later. Reads nothing itself.
    #[inline(always)]
    pub fn prefetch_sample(&self, p: Vec3) {
        let (_, _, base) = self.cell_of(p.clamp(self.origin, self.upper));
        let nx = self.dims[0];
        let nxy = nx * self.dims[1];
        let first = self.distance.as_ptr().wrapping_add(base);
        for offset in [0, nx, nxy, nx + nxy] {
            crate::cpu::prefetch(first.wrapping_add(offset), 2 * size_of::<f32>());
        }
    }

    /// Whether the cell holding `p` is thin (see the field); points outside the grid are not.
    #[inline]
    pub fn is_thin(&self, p: Vec3) -> bool {
        let local = (p - self.origin) * self.inv_cell;
        if !local.is_finite() || local.x < 0.0 || local.z < 0.0 {
            return false;
        }
        if local.y < 4.0 {
            // At and under the neck cut (see the thin flags of `bound_code`).
            return true;
        }
        let (i, j, k) = (local.x as usize, local.y as usize, local.z as usize);
        if i + 1 >= self.dims[0] || j + 1 >= self.dims[1] || k + 1 >= self.dims[2] {
            return false;
        }
        self.bound_code[brick_index(self.dims, i, j, k)] & THIN != 0
    }

    /// Signed distance at `p` (trilinear), negative inside.
    #[inline]
    pub fn signed_distance(&self, p: Vec3) -> f32 {
        self.sample_with::<false>(p).0
    }

    /// Moves `p` along the level set's gradient until it lies at least `clearance` outside the surface
    /// (a few fixed Newton steps, so the cost and the result are deterministic).
    pub fn push_out(&self, p: Vec3, clearance: f32) -> Vec3 {
        self.push_out_measured(p, clearance).0
    }

    /// [`LevelSet::push_out`], also returning the field's value at the result when the last step
    /// measured it there (`None` when the step budget ran out, so the result moved after its last
    /// measurement).
    pub fn push_out_measured(&self, p: Vec3, clearance: f32) -> (Vec3, Option<f32>) {
        let mut q = p;
        let below = self.is_below(p);
        for _ in 0..if below { 24 } else { 8 } {
            let (d, g) = self.sample(q);
            if d >= clearance {
                return (q, Some(d));
            }
            let length = g.length();
            let n = if below && length < 0.25 {
                // Under the neck cut only horizontal moves help; where the extruded field is flat,
                // move away from the grid's vertical axis, which always leaves the cross-section.
                let centre = (self.origin + self.upper) * 0.5;
                let radial = Vec3::new(q.x - centre.x, 0.0, q.z - centre.z).normalize_or_zero();
                if radial == Vec3::ZERO {
                    Vec3::Z
                } else {
                    radial
                }
            } else if length > 1e-6 {
                g / length
            } else {
                self.fallback_outward(q, d)
            };
            // A Newton step on the distance field; a weak gradient (under the neck cut, where only its
            // horizontal part counts) asks for a longer step, within reason.
            let gain = 1.0 / length.clamp(0.25, 1.0);
            q += n * ((clearance - d) * gain + 1e-4);
        }
        (q, None)
    }

    /// Outward direction from the stored nearest-surface direction of the closest node.
    fn fallback_outward(&self, p: Vec3, d: f32) -> Vec3 {
        let local = ((p.clamp(self.origin, self.upper) - self.origin) / self.cell).round();
        let (i, j, k) = (local.x as usize, local.y as usize, local.z as usize);
        let dir = self.node(i, j, k).map(|(_, dir)| dir).unwrap_or(Vec3::Y);
        let n = if d < 0.0 { dir } else { -dir };
        if n == Vec3::ZERO { Vec3::Y } else { n }
    }
}

#[cfg(test)]
mod tests {
    use crate::head::{HM08_HEAD_OBJ, Head, HeadFrame, HeadOptions};

    /// The distance codes never exceed their node's distance, lose at most a step of it below the
    /// saturation, and are zero at and inside the surface; the thin flags ride along unchanged.
    #[test]
    fn bound_codes_floor_the_distances() {
        let cell = 0.03f32;
        let unit = super::bound_unit(cell);
        let distances: Vec<f32> = (-400..2000)
            .map(|i| i as f32 * 0.0137 * cell)
            .chain([
                0.0,
                -0.0,
                unit,
                3.0 * unit,
                127.0 * unit,
                255.0 * unit,
                1e9,
                f32::MIN,
            ])
            .collect();
        let thin: Vec<bool> = (0..distances.len()).map(|i| i % 3 == 1).collect();
        let codes = super::bound_codes(&distances, &thin, cell);
        for ((&d, &code), &thin) in distances.iter().zip(&codes).zip(&thin) {
            assert_eq!(code & super::THIN != 0, thin, "{d}");
            let code = code & super::BOUND_CODE_MAX;
            let value = f32::from(code) * unit;
            assert!(value <= d.max(0.0), "{d}: code {code} is {value}");
            if d <= 0.0 {
                assert_eq!(code, 0, "{d}");
            } else if d < 127.0 * unit {
                assert!(
                    d - value < unit * 1.0001,
                    "{d}: code {code} loses {}",
                    d - value
                );
            } else {
                assert!(code >= 126, "{d}: code {code}");
            }
        }
    }

    #[test]
    fn bytes_round_trip_and_a_head_reuses_only_a_level_set_that_fits() {
        let head = Head::hm08().expect("head");
        let bytes = head.level_set().to_bytes();
        let back = super::LevelSet::from_bytes(&bytes).expect("reads back");
        assert_eq!(back.to_bytes(), bytes);
        let (reused, was) = Head::hm08_reusing(Some(back)).expect("head");
        assert!(was);
        assert_eq!(reused.level_set().to_bytes(), bytes);
        // Another cell size: the grid differs, so the head builds its own.
        let other = HeadOptions {
            frame: Some(HeadFrame::HM08),
            cell_relative: HeadOptions::default().cell_relative * 1.5,
            ..HeadOptions::default()
        };
        let (coarse, was) = Head::from_obj_reusing(
            HM08_HEAD_OBJ,
            &other,
            super::LevelSet::from_bytes(&bytes).ok(),
        )
        .expect("head");
        assert!(!was);
        assert_ne!(coarse.level_set().dims(), head.level_set().dims());
        // Cut, padded, non-finite or garbage bytes are errors, not panics.
        for cut in [0, 10, 56, bytes.len() / 2, bytes.len() - 1] {
            assert!(
                super::LevelSet::from_bytes(&bytes[..cut]).is_err(),
                "cut {cut}"
            );
        }
        let mut padded = bytes.clone();
        padded.push(0);
        assert!(super::LevelSet::from_bytes(&padded).is_err());
        let mut nan = bytes.clone();
        nan[56..60].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(
            super::LevelSet::from_bytes(&nan)
                .expect_err("NaN distance")
                .to_string()
                .contains("non-finite")
        );
        let mut flag = bytes.clone();
        if let Some(last) = flag.last_mut() {
            *last = 7;
        }
        assert!(super::LevelSet::from_bytes(&flag).is_err());
        let mut huge = bytes;
        huge[16..24].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(super::LevelSet::from_bytes(&huge).is_err());
    }
}

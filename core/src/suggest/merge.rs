//! Merging with accepted hair: an occupancy grid over the space hair can occupy. Every sample of an
//! accepted strip marks its cell and spreads occupancy to the neighbouring cells with a Gaussian
//! kernel; a suggested strip with more than the threshold fraction (60 %, as the paper) of its samples
//! in occupied cells overlaps accepted hair and is removed.

use crate::head::HeadFrame;
use crate::strip::Axis;
use glam::{Vec3, Vec3A};

/// A dense occupancy grid.
#[derive(Debug, Clone)]
pub struct Occupancy {
    origin: Vec3,
    cell: f32,
    dims: [usize; 3],
    /// `dims` as floats (exact: a few hundred cells a side).
    limits: Vec3A,
    values: Vec<f32>,
}

/// The Gaussian kernel (σ = 0.7 cells) by squared neighbour offset 0..=3: exp(−d²/(2σ²)).
const KERNEL: [f32; 4] = [1.0, 0.360_447_8, 0.129_922_6, 0.046_830_0];

/// The neighbours whose kernel weight can reach [`OCCUPIED`]: the cell and its six face neighbours
/// (edge and corner neighbours get 0.13 and 0.05, which never mark a cell occupied, so they are not
/// written at all).
const NEIGHBOURS: [(i64, i64, i64); 7] = [
    (0, 0, 0),
    (-1, 0, 0),
    (1, 0, 0),
    (0, -1, 0),
    (0, 1, 0),
    (0, 0, -1),
    (0, 0, 1),
];

/// Grid dimensions as the floats [`Occupancy::cell_of`] compares with.
fn limits_of(dims: [usize; 3]) -> Vec3A {
    Vec3A::new(dims[0] as f32, dims[1] as f32, dims[2] as f32)
}

/// Occupancy above which a cell counts as occupied.
pub const OCCUPIED: f32 = 0.25;

impl Occupancy {
    /// An empty grid around a head: wide enough for long hair (down to six cranium radii below the
    /// centre), cells of `cell` units.
    pub fn around(frame: &HeadFrame, cell: f32) -> Self {
        let mut grid = Self::lattice(frame, cell);
        grid.values = vec![0.0; grid.dims[0] * grid.dims[1] * grid.dims[2]];
        grid
    }

    /// The grid of [`Occupancy::around`] with `axes` added, allocated only over the cells they can
    /// mark (their bounds plus one cell), on the same lattice: the result is that of the full grid (up
    /// to rounding of points within a hair of a cell border) at a fraction of the memory and time.
    pub fn of_axes<'a>(
        frame: &HeadFrame,
        cell: f32,
        axes: impl IntoIterator<Item = &'a Axis> + Clone,
    ) -> Self {
        let full = Self::lattice(frame, cell);
        let mut lo = [usize::MAX; 3];
        let mut hi = [0usize; 3];
        let mut extend = |c: [usize; 3]| {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        };
        for axis in axes.clone() {
            // Cell indices grow with coordinates, so when an axis's box lies in the grid its
            // corners' cells bound all of its samples' cells: two lookups instead of thirty.
            let (min, max) = axis
                .iter()
                .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| {
                    (a.min(*p), b.max(*p))
                });
            if let (Some(a), Some(b)) = (full.cell_of(min), full.cell_of(max)) {
                extend(a);
                extend(b);
                continue;
            }
            for p in axis {
                if let Some(c) = full.cell_of(*p) {
                    extend(c);
                }
            }
        }
        if lo[0] == usize::MAX {
            return Self {
                origin: full.origin,
                cell,
                dims: [1, 1, 1],
                limits: Vec3A::ONE,
                values: vec![0.0],
            };
        }
        let lo = [0, 1, 2].map(|a| lo[a].saturating_sub(1));
        let hi = [0, 1, 2].map(|a| (hi[a] + 1).min(full.dims[a] - 1));
        let dims = [0, 1, 2].map(|a| hi[a] - lo[a] + 1);
        let mut grid = Self {
            origin: full.origin + Vec3::new(lo[0] as f32, lo[1] as f32, lo[2] as f32) * cell,
            cell,
            dims,
            limits: limits_of(dims),
            values: vec![0.0; dims[0] * dims[1] * dims[2]],
        };
        for axis in axes {
            grid.add(axis);
        }
        grid
    }

    /// The full grid's geometry without its storage.
    fn lattice(frame: &HeadFrame, cell: f32) -> Self {
        let r = frame.radius;
        let origin = frame.center + Vec3::new(-4.0 * r, -6.5 * r, -4.0 * r);
        let extent = Vec3::new(8.0 * r, 9.5 * r, 8.0 * r);
        let dims = [0, 1, 2].map(|a| (extent[a] / cell).ceil() as usize + 1);
        Self {
            origin,
            cell,
            dims,
            limits: limits_of(dims),
            values: Vec::new(),
        }
    }

    fn cell_of(&self, p: Vec3) -> Option<[usize; 3]> {
        // One SIMD division instead of three scalar ones; each lane is the same correctly rounded
        // quotient, so cells are exactly those of `(p - origin) / cell`.
        let local = Vec3A::from(p - self.origin) / self.cell;
        // The cell ⌊local⌋ lies in the grid iff 0 ≤ local < dims on every axis (for x ≥ 0 and an
        // integer d, ⌊x⌋ < d ⟺ x < d; NaN fails both comparisons, ±∞ one): two vector comparisons
        // instead of finiteness, sign and range tests lane by lane.
        if !(local.cmpge(Vec3A::ZERO) & local.cmplt(self.limits)).all() {
            return None;
        }
        let c = local.as_uvec3();
        Some([c.x as usize, c.y as usize, c.z as usize])
    }

    fn index(&self, c: [usize; 3]) -> usize {
        c[0] + self.dims[0] * (c[1] + self.dims[1] * c[2])
    }

    /// Marks the samples of `axis`: 1 in its cells, a Gaussian (σ = 0.7 cells) in the neighbours it
    /// can mark occupied.
    pub fn add(&mut self, axis: &Axis) {
        let [nx, ny, nz] = self.dims;
        let strides = [1, nx, nx * ny];
        for p in axis {
            let Some(c) = self.cell_of(*p) else { continue };
            if (0..3).all(|a| c[a] > 0 && c[a] + 1 < [nx, ny, nz][a]) {
                // Away from the grid's faces every neighbour exists: index arithmetic only.
                let idx = self.index(c);
                self.values[idx] = self.values[idx].max(KERNEL[0]);
                for stride in strides {
                    for n in [idx - stride, idx + stride] {
                        self.values[n] = self.values[n].max(KERNEL[1]);
                    }
                }
                continue;
            }
            for &(dx, dy, dz) in &NEIGHBOURS {
                let n = [c[0] as i64 + dx, c[1] as i64 + dy, c[2] as i64 + dz];
                if n.iter()
                    .zip(&self.dims)
                    .any(|(&v, &d)| v < 0 || v >= d as i64)
                {
                    continue;
                }
                let w = KERNEL[(dx * dx + dy * dy + dz * dz) as usize];
                let idx = self.index([n[0] as usize, n[1] as usize, n[2] as usize]);
                self.values[idx] = self.values[idx].max(w);
            }
        }
    }

    /// Fraction of the samples of `axis` in occupied cells.
    pub fn occupied_fraction(&self, axis: &Axis) -> f32 {
        let occupied = axis
            .iter()
            .filter(|p| {
                self.cell_of(**p)
                    .is_some_and(|c| self.values[self.index(c)] > OCCUPIED)
            })
            .count();
        occupied as f32 / axis.len() as f32
    }

    /// Whether more than `threshold` of the samples of `axis` lie in occupied cells; stops counting
    /// as soon as the answer is known.
    pub fn overlaps(&self, axis: &Axis, threshold: f32) -> bool {
        let n = axis.len();
        let limit = (threshold * n as f32).floor() as usize;
        let mut occupied = 0usize;
        for (k, p) in axis.iter().enumerate() {
            if self
                .cell_of(*p)
                .is_some_and(|c| self.values[self.index(c)] > OCCUPIED)
            {
                occupied += 1;
                if occupied > limit {
                    return true;
                }
            }
            if occupied + (n - k - 1) <= limit {
                return false;
            }
        }
        false
    }

    /// Whether any cell is occupied.
    pub fn is_empty(&self) -> bool {
        self.values.iter().all(|v| *v <= OCCUPIED)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use crate::strip::N_SAMPLES;

    /// The vector range test picks exactly the cells of the scalar tests it replaced: finite, no
    /// coordinate below zero, the truncated cell inside the grid.
    #[test]
    fn cells_are_those_of_the_scalar_range_tests() {
        let grid = Occupancy::around(&HeadFrame::HM08, 0.12 * HeadFrame::HM08.radius);
        let scalar = |p: Vec3| -> Option<[usize; 3]> {
            let local = Vec3::from(Vec3A::from(p - grid.origin) / grid.cell);
            if !local.is_finite() || local.min_element() < 0.0 {
                return None;
            }
            let c = [local.x as usize, local.y as usize, local.z as usize];
            (c[0] < grid.dims[0] && c[1] < grid.dims[1] && c[2] < grid.dims[2]).then_some(c)
        };
        let upper = grid.origin + grid.limits.to_vec3() * grid.cell;
        let mut probes = vec![
            grid.origin,
            grid.origin - Vec3::splat(1e-6),
            grid.origin - Vec3::X * 1e-3,
            upper,
            upper - Vec3::splat(1e-4),
            Vec3::new(f32::NAN, 0.0, 0.0),
            Vec3::new(0.0, f32::INFINITY, 0.0),
            Vec3::new(0.0, 0.0, f32::NEG_INFINITY),
            Vec3::splat(f32::MAX),
        ];
        let mut rng = SplitMix64::new(9);
        for _ in 0..20_000 {
            let t = Vec3::new(
                rng.range(-0.1, 1.1),
                rng.range(-0.1, 1.1),
                rng.range(-0.1, 1.1),
            );
            probes.push(grid.origin + (upper - grid.origin) * t);
        }
        for p in probes {
            assert_eq!(grid.cell_of(p), scalar(p), "{p}");
        }
    }

    #[test]
    fn the_bounded_grid_agrees_with_the_full_grid() {
        let frame = HeadFrame::HM08;
        let mut rng = SplitMix64::new(4);
        let axis = |rng: &mut SplitMix64| -> Axis {
            let start = frame.center
                + Vec3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                );
            let dir = Vec3::new(rng.range(-1.0, 1.0), -1.0, rng.range(-1.0, 1.0)).normalize();
            std::array::from_fn(|k| start + dir * (k as f32 * 0.05))
        };
        let accepted: Vec<Axis> = (0..40).map(|_| axis(&mut rng)).collect();
        let cell = 0.12 * frame.radius;
        let mut full = Occupancy::around(&frame, cell);
        for a in &accepted {
            full.add(a);
        }
        let bounded = Occupancy::of_axes(&frame, cell, accepted.iter());
        assert!(bounded.values.len() < full.values.len() / 4);
        let mut differing = 0;
        for _ in 0..400 {
            let q = axis(&mut rng);
            if (full.occupied_fraction(&q) - bounded.occupied_fraction(&q)).abs()
                > 1.5 / N_SAMPLES as f32
            {
                differing += 1;
            }
        }
        assert!(
            differing <= 4,
            "{differing} of 400 queries differ by more than one sample"
        );
        for a in &accepted {
            assert!(bounded.occupied_fraction(a) > 0.9);
            assert!(bounded.overlaps(a, 0.6));
        }
        for _ in 0..100 {
            let q = axis(&mut rng);
            assert_eq!(
                bounded.overlaps(&q, 0.6),
                bounded.occupied_fraction(&q) > 0.6
            );
        }
        assert!(Occupancy::of_axes(&frame, cell, std::iter::empty()).is_empty());
    }
}

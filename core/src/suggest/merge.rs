//! Merging with accepted hair: an occupancy grid over the space hair can occupy. Every sample of an
//! accepted strip marks its cell and spreads occupancy to the neighbouring cells with a Gaussian
//! kernel; a suggested strip with more than the threshold fraction (60 %, as the paper) of its samples
//! in occupied cells overlaps accepted hair and is removed.

use crate::head::HeadFrame;
use crate::strip::Axis;
use glam::Vec3;

/// A dense occupancy grid.
#[derive(Debug, Clone)]
pub struct Occupancy {
    origin: Vec3,
    cell: f32,
    dims: [usize; 3],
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

/// Occupancy above which a cell counts as occupied.
pub const OCCUPIED: f32 = 0.25;

impl Occupancy {
    /// An empty grid around a head: wide enough for long hair (down to six cranium radii below the
    /// centre), cells of `cell` units.
    pub fn around(frame: &HeadFrame, cell: f32) -> Self {
        let r = frame.radius;
        let origin = frame.center + Vec3::new(-4.0 * r, -6.5 * r, -4.0 * r);
        let extent = Vec3::new(8.0 * r, 9.5 * r, 8.0 * r);
        let dims = [0, 1, 2].map(|a| (extent[a] / cell).ceil() as usize + 1);
        Self {
            origin,
            cell,
            dims,
            values: vec![0.0; dims[0] * dims[1] * dims[2]],
        }
    }

    fn cell_of(&self, p: Vec3) -> Option<[usize; 3]> {
        let local = (p - self.origin) / self.cell;
        if !local.is_finite() || local.min_element() < 0.0 {
            return None;
        }
        let c = [local.x as usize, local.y as usize, local.z as usize];
        (c[0] < self.dims[0] && c[1] < self.dims[1] && c[2] < self.dims[2]).then_some(c)
    }

    fn index(&self, c: [usize; 3]) -> usize {
        c[0] + self.dims[0] * (c[1] + self.dims[1] * c[2])
    }

    /// Marks the samples of `axis`: 1 in its cells, a Gaussian (σ = 0.7 cells) in the neighbours it
    /// can mark occupied.
    pub fn add(&mut self, axis: &Axis) {
        for p in axis {
            let Some(c) = self.cell_of(*p) else { continue };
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

    /// Whether any cell is occupied.
    pub fn is_empty(&self) -> bool {
        self.values.iter().all(|v| *v <= OCCUPIED)
    }
}

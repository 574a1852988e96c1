//! The head: a triangle mesh parsed from OBJ bytes, its frame (centre and radius of the cranium, +y
//! up, +z towards the face), the scalp region where roots may sit, the signed-distance level set, and
//! exact surface queries (`project_to_scalp`, `push_out_of_head`) through R*-trees of its triangles.
//!
//! The default head is MakeHuman's hm08 (CC0), embedded in the crate as bytes: head and neck of the
//! base mesh, in the frame that the MakeHuman hair and eyebrow assets use (units about decimetres).

use crate::error::{CoreError, Result};
use crate::geom::{Feature, closest_point_triangle};
use crate::levelset::{CORNERS, LevelSet, SignedSurface};
use crate::mesh::Mesh;
use crate::obj::ObjMesh;
use crate::rng::SplitMix64;
use crate::strip::{Axis, N_SAMPLES};
use glam::{Vec2, Vec3};
use rstar::{AABB, PointDistance, RTree, RTreeObject};
use std::collections::BTreeMap;
use std::sync::OnceLock;

/// Head and neck of MakeHuman's hm08 base mesh (CC0; see `assets/makehuman/LICENSE-CC0.txt`).
pub const HM08_HEAD_OBJ: &[u8] = include_bytes!("../assets/makehuman/hm08_head.obj");

/// The cranium as a sphere, and the head's orientation convention (+y up, +z towards the face).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HeadFrame {
    /// Centre of the cranium.
    pub center: Vec3,
    /// Radius of the cranium.
    pub radius: f32,
}

impl HeadFrame {
    /// The hm08 cranium, measured on the mesh.
    pub const HM08: HeadFrame = HeadFrame {
        center: Vec3::new(0.0, 7.64, 0.56),
        radius: 0.87,
    };

    /// World to head-local coordinates (centre at the origin, cranium radius 1).
    pub fn to_local(&self, p: Vec3) -> Vec3 {
        (p - self.center) / self.radius
    }

    /// Head-local to world coordinates.
    pub fn to_world(&self, q: Vec3) -> Vec3 {
        self.center + q * self.radius
    }
}

/// Azimuth of a head-local point in degrees: 0 in front (+z), ±90 at the ears, ±180 at the back;
/// positive towards +x (the character's left).
pub fn azimuth_degrees(local: Vec3) -> f32 {
    libm::atan2f(local.x, local.z) * (180.0 / std::f32::consts::PI)
}

/// The hairline: the lowest head-local height at which scalp begins, as a function of |azimuth|
/// (piecewise linear between the listed `(degrees, height)` points).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hairline {
    /// `(|azimuth| in degrees, lowest local y)`, sorted by azimuth from 0 to 180.
    pub points: Vec<(f32, f32)>,
    /// Points farther than this from the sagittal plane (local |x|) below the ear top are ears.
    pub ear_x: f32,
    /// Local height of the top of the ears.
    pub ear_top: f32,
}

impl Default for Hairline {
    fn default() -> Self {
        Self {
            points: vec![
                (0.0, 0.50),
                (30.0, 0.44),
                (55.0, 0.22),
                (75.0, 0.04),
                (100.0, -0.05),
                (120.0, -0.40),
                (145.0, -0.68),
                (180.0, -0.80),
            ],
            ear_x: 0.92,
            ear_top: 0.05,
        }
    }
}

impl Hairline {
    /// Lowest scalp height at an azimuth.
    pub fn height_at(&self, azimuth_deg: f32) -> f32 {
        let a = azimuth_deg.abs().min(180.0);
        for w in self.points.windows(2) {
            let ((a0, h0), (a1, h1)) = (w[0], w[1]);
            if a <= a1 {
                let t = if a1 > a0 { (a - a0) / (a1 - a0) } else { 0.0 };
                return h0 + (h1 - h0) * t;
            }
        }
        self.points.last().map(|p| p.1).unwrap_or(0.0)
    }

    /// Whether a head-local surface point is scalp.
    pub fn contains(&self, local: Vec3) -> bool {
        let is_ear = local.x.abs() > self.ear_x && local.y < self.ear_top;
        !is_ear && local.y >= self.height_at(azimuth_degrees(local))
    }
}

/// How to turn OBJ bytes into a head.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadOptions {
    /// Only faces of this group (all faces when `None`).
    pub group: Option<String>,
    /// Only faces whose every vertex lies at or above this height.
    pub min_y: Option<f32>,
    /// The cranium; estimated from the mesh (a sphere fitted to its upper part) when `None`.
    pub frame: Option<HeadFrame>,
    /// Where the scalp begins.
    pub hairline: Hairline,
    /// Level-set grid spacing, relative to the cranium radius.
    pub cell_relative: f32,
    /// Level-set margin around the mesh, relative to the cranium radius.
    pub margin_relative: f32,
}

impl Default for HeadOptions {
    fn default() -> Self {
        Self {
            group: None,
            min_y: None,
            frame: None,
            hairline: Hairline::default(),
            cell_relative: 0.035,
            margin_relative: 0.4,
        }
    }
}

/// A point on the head surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// Position on the surface.
    pub position: Vec3,
    /// Outward unit normal there.
    pub normal: Vec3,
    /// Triangle it lies on.
    pub triangle: u32,
}

#[derive(Debug, Clone)]
struct TriangleObject {
    index: u32,
    corners: [Vec3; 3],
}

impl RTreeObject for TriangleObject {
    type Envelope = AABB<[f32; 3]>;
    fn envelope(&self) -> Self::Envelope {
        let [a, b, c] = self.corners;
        AABB::from_corners(a.min(b).min(c).to_array(), a.max(b).max(c).to_array())
    }
}

impl PointDistance for TriangleObject {
    fn distance_2(&self, point: &[f32; 3]) -> f32 {
        let p = Vec3::from_array(*point);
        let [a, b, c] = self.corners;
        closest_point_triangle(p, a, b, c).0.distance_squared(p)
    }
}

/// The triangles of a head with their outward pseudonormals.
#[derive(Debug, Clone)]
struct Surface {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    face_normals: Vec<Vec3>,
    edge_normals: Vec<[Vec3; 3]>,
    vertex_normals: Vec<Vec3>,
}

impl SignedSurface for Surface {
    fn n_triangles(&self) -> usize {
        self.triangles.len()
    }
    fn triangle(&self, t: usize) -> [Vec3; 3] {
        self.triangles[t].map(|i| self.positions[i as usize])
    }
    fn pseudonormal(&self, t: usize, feature: Feature) -> Vec3 {
        match feature {
            Feature::Face => self.face_normals[t],
            Feature::Edge(e) => self.edge_normals[t][e as usize],
            Feature::Vertex(v) => self.vertex_normals[self.triangles[t][v as usize] as usize],
        }
    }
}

impl Surface {
    fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Self {
        let face_normals: Vec<Vec3> = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| positions[i as usize]);
                (b - a).cross(c - a).normalize_or_zero()
            })
            .collect();
        // Edge pseudonormals: the sum of the adjacent faces' normals (Bærentzen & Aanæs 2005).
        let mut edge_sum: BTreeMap<(u32, u32), Vec3> = BTreeMap::new();
        for (t, tri) in triangles.iter().enumerate() {
            for e in 0..3 {
                let (a, b) = (tri[e], tri[(e + 1) % 3]);
                *edge_sum.entry((a.min(b), a.max(b))).or_insert(Vec3::ZERO) += face_normals[t];
            }
        }
        let edge_normals = triangles
            .iter()
            .enumerate()
            .map(|(t, tri)| {
                std::array::from_fn(|e| {
                    let (a, b) = (tri[e], tri[(e + 1) % 3]);
                    edge_sum
                        .get(&(a.min(b), a.max(b)))
                        .map(|n| n.normalize_or_zero())
                        .unwrap_or(face_normals[t])
                })
            })
            .collect();
        // Vertex pseudonormals: incident face normals weighted by the incident angle.
        let mut vertex_normals = vec![Vec3::ZERO; positions.len()];
        for (t, tri) in triangles.iter().enumerate() {
            for v in 0..3 {
                let p = positions[tri[v] as usize];
                let e1 = (positions[tri[(v + 1) % 3] as usize] - p).normalize_or_zero();
                let e2 = (positions[tri[(v + 2) % 3] as usize] - p).normalize_or_zero();
                let angle = libm::acosf(e1.dot(e2).clamp(-1.0, 1.0));
                vertex_normals[tri[v] as usize] += face_normals[t] * angle;
            }
        }
        for n in &mut vertex_normals {
            *n = n.normalize_or_zero();
        }
        Self {
            positions,
            triangles,
            face_normals,
            edge_normals,
            vertex_normals,
        }
    }

    fn area(&self, t: usize) -> f32 {
        let [a, b, c] = self.triangle(t);
        0.5 * (b - a).cross(c - a).length()
    }
}

/// A head ready for the pipeline.
#[derive(Debug, Clone)]
pub struct Head {
    surface: Surface,
    frame: HeadFrame,
    hairline: Hairline,
    is_scalp: Vec<bool>,
    scalp_area: f32,
    tree: RTree<TriangleObject>,
    scalp_tree: RTree<TriangleObject>,
    level_set: LevelSet,
    mesh: Mesh,
    /// Exact distances on a coarse grid, made the first time a bound needs them (see
    /// [`Head::distance_lower_bound`]).
    coarse: OnceLock<CoarseDistances>,
}

/// Exact distances to the head at the nodes of a grid [`CoarseDistances::FACTOR`] times coarser
/// than the level set's, over the same box (about 15,000 nodes for hm08, 0.1 s of tree searches):
/// lower bounds far from the surface, where the level set's propagated distances are not bounds
/// (see [`LevelSet::cell_lower_bound`]). Such a bound is tight where a corner of the coarse cell
/// lies behind the point, seen from the surface.
#[derive(Debug, Clone)]
struct CoarseDistances {
    origin: Vec3,
    cell: f32,
    dims: [usize; 3],
    /// Per node (x fastest); `−∞` where the node is inside the head by the exact test or the
    /// level set (an inside node bounds nothing outside).
    distance: Vec<f32>,
}

impl CoarseDistances {
    const FACTOR: usize = 4;

    fn new(head: &Head) -> Self {
        let level_set = &head.level_set;
        let (origin, cell, dims) = Self::grid_of(head);
        let mut distance = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let node = origin + Vec3::new(i as f32, j as f32, k as f32) * cell;
                    let exact = head.signed_distance_exact(node);
                    distance.push(if exact > 0.0 && level_set.signed_distance(node) > 0.0 {
                        exact
                    } else {
                        f32::NEG_INFINITY
                    });
                }
            }
        }
        Self {
            origin,
            cell,
            dims,
            distance,
        }
    }

    /// The grid `new` lays over `head`: origin, spacing, node counts.
    fn grid_of(head: &Head) -> (Vec3, f32, [usize; 3]) {
        let level_set = &head.level_set;
        (
            level_set.origin(),
            level_set.cell() * Self::FACTOR as f32,
            level_set
                .dims()
                .map(|n| n.saturating_sub(1).div_ceil(Self::FACTOR) + 1),
        )
    }

    /// The bytes that open [`CoarseDistances::to_bytes`] (little-endian: origin, spacing, node
    /// counts).
    fn header(origin: Vec3, cell: f32, dims: [usize; 3]) -> Vec<u8> {
        let mut out = Vec::with_capacity(Self::HEADER);
        for x in origin.to_array().into_iter().chain([cell]) {
            out.extend_from_slice(&x.to_le_bytes());
        }
        for n in dims {
            out.extend_from_slice(&(n as u32).to_le_bytes());
        }
        out
    }

    /// Bytes of [`CoarseDistances::header`].
    const HEADER: usize = 28;

    /// The grid as bytes: the header, then the distances (little-endian).
    fn to_bytes(&self) -> Vec<u8> {
        let mut out = Self::header(self.origin, self.cell, self.dims);
        out.reserve(4 * self.distance.len());
        for d in &self.distance {
            out.extend_from_slice(&d.to_le_bytes());
        }
        out
    }

    /// The grid `to_bytes` wrote for `head`: the same origin, spacing and node counts bit for bit,
    /// and every distance positive and finite or `−∞`.
    fn from_bytes(head: &Head, bytes: &[u8]) -> Result<Self> {
        let bad = |why: &str| CoreError::Decode(format!("distance grid: {why}"));
        let (origin, cell, dims) = Self::grid_of(head);
        let n = dims[0] * dims[1] * dims[2];
        if bytes.len() != Self::HEADER + 4 * n {
            return Err(bad("its size does not match this head's grid"));
        }
        let (header, body) = bytes.split_at(Self::HEADER);
        if header != Self::header(origin, cell, dims) {
            return Err(bad("made for another grid"));
        }
        let distance = crate::db::cache::f32s_le(body);
        if let Some(d) = distance
            .iter()
            .find(|d| !(d.is_finite() && **d > 0.0) && **d != f32::NEG_INFINITY)
        {
            return Err(bad(&format!("a node's distance is {d}")));
        }
        Ok(Self {
            origin,
            cell,
            dims,
            distance,
        })
    }

    /// The largest, over the eight nodes of `p`'s cell (the nearest cell for a `p` outside the
    /// grid), of the node's distance less `p`'s distance to it: the distance is 1-Lipschitz.
    fn lower_bound(&self, p: Vec3) -> f32 {
        if !p.is_finite() || self.dims.iter().any(|&n| n < 2) {
            return f32::NEG_INFINITY;
        }
        let local = ((p - self.origin) / self.cell).max(Vec3::ZERO);
        let i0 = [
            (local.x as usize).min(self.dims[0] - 2),
            (local.y as usize).min(self.dims[1] - 2),
            (local.z as usize).min(self.dims[2] - 2),
        ];
        let mut best = f32::NEG_INFINITY;
        for (di, dj, dk) in CORNERS {
            let (i, j, k) = (i0[0] + di, i0[1] + dj, i0[2] + dk);
            let node = self.origin + Vec3::new(i as f32, j as f32, k as f32) * self.cell;
            let d = self.distance[i + self.dims[0] * (j + self.dims[1] * k)];
            best = best.max(d - p.distance(node));
        }
        best
    }
}

impl Head {
    /// The default head: MakeHuman hm08.
    pub fn hm08() -> Result<Self> {
        Self::from_obj(
            HM08_HEAD_OBJ,
            &HeadOptions {
                frame: Some(HeadFrame::HM08),
                ..HeadOptions::default()
            },
        )
    }

    /// [`Head::hm08`] with the level set `level_set` instead of a new one when it fits this head
    /// (see [`Head::from_obj_reusing`]).
    pub fn hm08_reusing(level_set: Option<LevelSet>) -> Result<(Self, bool)> {
        Self::from_obj_reusing(
            HM08_HEAD_OBJ,
            &HeadOptions {
                frame: Some(HeadFrame::HM08),
                ..HeadOptions::default()
            },
            level_set,
        )
    }

    /// A head from OBJ bytes.
    pub fn from_obj(bytes: &[u8], options: &HeadOptions) -> Result<Self> {
        Self::from_obj_reusing(bytes, options, None).map(|(head, _)| head)
    }

    /// [`Head::from_obj`], taking `level_set` (one built earlier for the same head, kept in a cache)
    /// instead of building it when it has exactly the grid this head's would have and names only
    /// its triangles ([`LevelSet::fits`]); whether it did is the second value. Building is most of
    /// a head's cost.
    pub fn from_obj_reusing(
        bytes: &[u8],
        options: &HeadOptions,
        level_set: Option<LevelSet>,
    ) -> Result<(Self, bool)> {
        let obj = ObjMesh::parse(bytes)?;
        let group =
            match &options.group {
                Some(name) => Some(obj.group_index(name).ok_or_else(|| {
                    CoreError::Head(format!("the obj has no group named {name:?}"))
                })?),
                None => None,
            };
        let mut remap = vec![u32::MAX; obj.positions.len()];
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for face in obj
            .faces
            .iter()
            .filter(|f| group.is_none_or(|g| f.group == g))
        {
            let keep = options.min_y.is_none_or(|y| {
                face.corners
                    .iter()
                    .all(|c| obj.positions[c.v as usize].y >= y)
            });
            if !keep {
                continue;
            }
            let ids: Vec<u32> = face
                .corners
                .iter()
                .map(|c| {
                    let slot = &mut remap[c.v as usize];
                    if *slot == u32::MAX {
                        *slot = positions.len() as u32;
                        positions.push(obj.positions[c.v as usize]);
                    }
                    *slot
                })
                .collect();
            for k in 1..ids.len() - 1 {
                let tri = [ids[0], ids[k], ids[k + 1]];
                let [a, b, c] = tri.map(|i| positions[i as usize]);
                if (b - a).cross(c - a).length_squared() > 1e-16 {
                    triangles.push(tri);
                }
            }
        }
        if triangles.len() < 4 {
            return Err(CoreError::Head(format!(
                "only {} usable triangles after filtering; a head needs a closed-ish surface",
                triangles.len()
            )));
        }
        let surface = Surface::new(positions, triangles);
        let frame = match options.frame {
            Some(f) => f,
            None => fit_cranium(&surface.positions)?,
        };
        if !(frame.center.is_finite() && frame.radius.is_finite() && frame.radius > 0.0) {
            return Err(CoreError::Head(format!("invalid head frame {frame:?}")));
        }
        let is_scalp: Vec<bool> = (0..surface.triangles.len())
            .map(|t| {
                // A triangle is scalp when any part of it is: roots are then sampled against the
                // hairline itself, so the hairline is smooth rather than following mesh edges.
                let [a, b, c] = surface.triangle(t);
                let centroid = (a + b + c) / 3.0;
                surface.face_normals[t].dot(centroid - frame.center) > 0.0
                    && [a, b, c, centroid]
                        .iter()
                        .any(|p| options.hairline.contains(frame.to_local(*p)))
            })
            .collect();
        // Area inside the hairline: each scalp triangle weighted by the share of its corners and
        // centroid that lie inside (triangles on the hairline count in part).
        let scalp_area: f32 = (0..surface.triangles.len())
            .filter(|&t| is_scalp[t])
            .map(|t| {
                let [a, b, c] = surface.triangle(t);
                let inside = [a, b, c, (a + b + c) / 3.0]
                    .iter()
                    .filter(|p| options.hairline.contains(frame.to_local(**p)))
                    .count();
                surface.area(t) * inside as f32 / 4.0
            })
            .sum();
        if scalp_area <= 0.0 {
            return Err(CoreError::Head(
                "the hairline leaves no scalp on this mesh".into(),
            ));
        }
        let objects: Vec<TriangleObject> = (0..surface.triangles.len())
            .map(|t| TriangleObject {
                index: t as u32,
                corners: surface.triangle(t),
            })
            .collect();
        let scalp_objects = objects
            .iter()
            .filter(|o| is_scalp[o.index as usize])
            .cloned()
            .collect();
        let (cell, margin) = (
            options.cell_relative * frame.radius,
            options.margin_relative * frame.radius,
        );
        let (level_set, reused) = match level_set {
            Some(l) if l.fits(&surface, cell, margin) => (l, true),
            _ => (LevelSet::build(&surface, cell, margin), false),
        };
        let mut mesh = Mesh {
            positions: surface.positions.clone(),
            normals: Vec::new(),
            uvs: vec![Vec2::ZERO; surface.positions.len()],
            indices: surface.triangles.iter().flatten().copied().collect(),
        };
        mesh.recompute_normals();
        Ok((
            Self {
                surface,
                frame,
                hairline: options.hairline.clone(),
                is_scalp,
                scalp_area,
                tree: RTree::bulk_load(objects),
                scalp_tree: RTree::bulk_load(scalp_objects),
                level_set,
                mesh,
                coarse: OnceLock::new(),
            },
            reused,
        ))
    }

    /// The cranium frame.
    pub fn frame(&self) -> HeadFrame {
        self.frame
    }

    /// The hairline that defines the scalp.
    pub fn hairline(&self) -> &Hairline {
        &self.hairline
    }

    /// The level set.
    pub fn level_set(&self) -> &LevelSet {
        &self.level_set
    }

    /// The head as a renderable mesh (smooth normals, no texture coordinates).
    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    /// Number of triangles, and how many of them are scalp.
    pub fn triangle_counts(&self) -> (usize, usize) {
        (
            self.surface.triangles.len(),
            self.is_scalp.iter().filter(|s| **s).count(),
        )
    }

    /// Area of the scalp.
    pub fn scalp_area(&self) -> f32 {
        self.scalp_area
    }

    /// Whether triangle `t` is scalp.
    pub fn is_scalp_triangle(&self, t: u32) -> bool {
        self.is_scalp.get(t as usize).copied().unwrap_or(false)
    }

    fn surface_point(&self, tree: &RTree<TriangleObject>, p: Vec3) -> Option<(SurfacePoint, f32)> {
        if !p.is_finite() {
            return None;
        }
        let object = tree.nearest_neighbor(p.to_array())?;
        Some(self.signed_point(p, object))
    }

    /// The closest point of triangle `object` to `p`, its outward normal, and the distance to it,
    /// negative where `p` is behind that normal.
    fn signed_point(&self, p: Vec3, object: &TriangleObject) -> (SurfacePoint, f32) {
        let [a, b, c] = object.corners;
        let (q, feature) = closest_point_triangle(p, a, b, c);
        let normal = self.surface.pseudonormal(object.index as usize, feature);
        let normal = if normal == Vec3::ZERO {
            self.surface.face_normals[object.index as usize]
        } else {
            normal
        };
        let distance = p.distance(q);
        let signed = if (p - q).dot(normal) < 0.0 {
            -distance
        } else {
            distance
        };
        (
            SurfacePoint {
                position: q,
                normal,
                triangle: object.index,
            },
            signed,
        )
    }

    /// The squared distance from `p` to the nearest of the level set's candidate triangles around
    /// it ([`LevelSet::candidate_triangles`]): at least the squared distance to the head. `+∞`
    /// where `p` has none (outside the grid, or not finite).
    fn candidate_distance_squared(&self, p: Vec3) -> f32 {
        self.level_set
            .candidate_triangles(p)
            .and_then(|candidates| self.nearest_candidate(&candidates, p))
            .map_or(f32::INFINITY, |(d2, ..)| d2)
    }

    /// The nearest to `p` of the triangles `candidates` (sorted, [`LevelSet::candidate_triangles`]):
    /// its squared distance, index, closest point and the feature that point lies on; the first of
    /// equals. `None` when there is no triangle among them.
    #[inline(always)]
    fn nearest_candidate(
        &self,
        candidates: &[u32; 8],
        p: Vec3,
    ) -> Option<(f32, usize, Vec3, Feature)> {
        let mut best: Option<(f32, usize, Vec3, Feature)> = None;
        let mut last = u32::MAX;
        for &t in candidates {
            if t == last || t == u32::MAX {
                continue;
            }
            last = t;
            let [a, b, c] = self.surface.triangle(t as usize);
            let (q, feature) = closest_point_triangle(p, a, b, c);
            let d = p.distance_squared(q);
            if best.is_none_or(|(bd, ..)| d < bd) {
                best = Some((d, t as usize, q, feature));
            }
        }
        best
    }

    /// [`Head::signed_distance_exact`] searched from the level set's candidate triangles around
    /// `p` ([`LevelSet::candidate_triangles`]): the nearest of them bounds the distance from above,
    /// and only the triangles the tree holds within that bound are measured (a few, near the
    /// surface, where a nearest-neighbour search of the whole tree visits many more). The least
    /// distance over all triangles either way, so the same distance; on a tie the lower triangle
    /// index gives the sign. The tree search where `p` has no candidates (outside the grid).
    pub fn signed_distance_exact_near(&self, p: Vec3) -> f32 {
        let bound = self.candidate_distance_squared(p);
        if !bound.is_finite() {
            return self.signed_distance_exact(p);
        }
        let point = p.to_array();
        let mut best: Option<(f32, &TriangleObject)> = None;
        for object in self.tree.locate_within_distance(point, bound) {
            let d2 = object.distance_2(&point);
            if best.is_none_or(|(bd, bo)| d2 < bd || (d2 == bd && object.index < bo.index)) {
                best = Some((d2, object));
            }
        }
        match best {
            Some((_, object)) => self.signed_point(p, object).1,
            None => self.signed_distance_exact(p),
        }
    }

    /// The closest point of the scalp to `p` (the attach brush and root anchoring); `None` for a
    /// non-finite `p`.
    pub fn project_to_scalp(&self, p: Vec3) -> Option<SurfacePoint> {
        self.surface_point(&self.scalp_tree, p).map(|(s, _)| s)
    }

    /// The closest point of the whole head surface to `p`.
    pub fn project_to_surface(&self, p: Vec3) -> Option<SurfacePoint> {
        self.surface_point(&self.tree, p).map(|(s, _)| s)
    }

    /// Exact signed distance to the head surface (negative inside); `NaN` for a non-finite `p`.
    /// Under the neck cut, where the mesh is open, its sign and size say nothing of the head
    /// continued below the cut (seen in session 29: −0.84 at a point the level set puts 0.81
    /// outside): [`Head::is_inside`] and the level set decide there.
    pub fn signed_distance_exact(&self, p: Vec3) -> f32 {
        self.surface_point(&self.tree, p)
            .map(|(_, d)| d)
            .unwrap_or(f32::NAN)
    }

    /// The coarse grid of exact distances behind [`Head::distance_lower_bound`] as bytes, made
    /// first if it is not yet (about 0.1 s), for a cache: [`Head::adopt_distance_grid`] takes
    /// them back.
    pub fn distance_grid_bytes(&self) -> Vec<u8> {
        self.coarse_distances().to_bytes()
    }

    /// The coarse grid, made the first time.
    fn coarse_distances(&self) -> &CoarseDistances {
        self.coarse.get_or_init(|| CoarseDistances::new(self))
    }

    /// Whether the coarse grid of [`Head::distance_grid_bytes`] is made or adopted yet.
    pub fn has_distance_grid(&self) -> bool {
        self.coarse.get().is_some()
    }

    /// Takes the coarse grid [`Head::distance_grid_bytes`] wrote for this head (a cache's copy),
    /// instead of making it: `Ok(true)` when taken, `Ok(false)` when the head has one already,
    /// and an error for bytes of another grid, cut short or holding a distance no grid has (the
    /// head then makes its own when it needs it).
    pub fn adopt_distance_grid(&self, bytes: &[u8]) -> Result<bool> {
        if self.has_distance_grid() {
            return Ok(false);
        }
        let grid = CoarseDistances::from_bytes(self, bytes)?;
        Ok(self.coarse.set(grid).is_ok())
    }

    /// A lower bound of the signed distance at `p`, for points bounded once and tested many times
    /// (the mean shapes a suggestion collides strips around, see
    /// [`Head::resolve_axis_collision_around`]): the larger of the level set's
    /// [`LevelSet::cell_lower_bound`] (tight near the surface) and the bound from exact distances
    /// on a coarse grid (tight far from it; the grid is made the first time, about 0.1 s), and
    /// within two cells of the surface, where a clearance feels the difference, at least the exact
    /// distance (a tree search). `−∞` near and under the neck cut and for a non-finite `p`, as the
    /// level set's bound: above the cut, the head continued under it (see [`LevelSet`]) is no
    /// nearer than the mesh.
    pub fn distance_lower_bound(&self, p: Vec3) -> f32 {
        self.distance_lower_bound_above(p, f32::NEG_INFINITY)
    }

    /// [`Head::distance_lower_bound`] where it is above `floor`, and at most `floor` where that
    /// is: within two cells of the surface, the exact distance is not searched for where the
    /// nearest of the level set's candidate triangles is already no farther than `floor` (the
    /// distance is no more than that, and so the bound is not above it). What a reach needs, with
    /// the clearance as the floor: the same reaches, for most near-surface samples a fraction of a
    /// search.
    fn distance_lower_bound_above(&self, p: Vec3, floor: f32) -> f32 {
        let fine = self.level_set.cell_lower_bound(p);
        if fine == f32::NEG_INFINITY {
            return fine;
        }
        let coarse = self.coarse_distances().lower_bound(p);
        let bound = fine.max(coarse);
        if bound >= 2.0 * self.level_set.cell() {
            return bound;
        }
        if self.candidate_distance_squared(p).sqrt() <= floor {
            // The exact signed distance is at most the unsigned one, at most this; and `bound`,
            // a bound of it, is no more.
            return bound.min(floor);
        }
        // `max` keeps `bound` if the search finds nothing (NaN).
        bound.max(self.signed_distance_exact_near(p))
    }

    /// The squared reaches [`Head::resolve_axis_collision_around`] takes for the samples of
    /// `reference`: the square of [`Head::distance_lower_bound`] less `clearance` at each, −1 where
    /// that is not positive (nothing is clear around it).
    pub fn clear_reaches_squared(&self, reference: &Axis, clearance: f32) -> [f32; N_SAMPLES] {
        reference.map(|p| {
            let reach = self.distance_lower_bound_above(p, clearance) - clearance;
            if reach > 0.0 { reach * reach } else { -1.0 }
        })
    }

    /// Whether `p` lies inside the head: the level set decides far from the surface and below the
    /// neck cut (where the neck is taken to continue downwards), exact geometry near the surface.
    pub fn is_inside(&self, p: Vec3) -> bool {
        let coarse = self.level_set.signed_distance(p);
        if coarse.abs() > 2.0 * self.level_set.cell() || self.level_set.is_below(p) {
            return coarse < 0.0;
        }
        self.signed_distance_exact(p) < 0.0
    }

    /// Signed distance to the head by exact geometry against the nearest triangles of the level-set
    /// nodes around `p` (eight closest-point tests instead of a tree search); falls back to the exact
    /// tree search outside the grid. Returns the distance, the closest point and its outward normal.
    pub fn signed_distance_local(&self, p: Vec3) -> (f32, Vec3, Vec3) {
        let Some(candidates) = self.level_set.candidate_triangles(p) else {
            return match self.surface_point(&self.tree, p) {
                Some((s, d)) => (d, s.position, s.normal),
                None => (f32::NAN, p, Vec3::Y),
            };
        };
        match self.nearest_candidate(&candidates, p) {
            Some((d2, t, q, feature)) => {
                let n = self.surface.pseudonormal(t, feature);
                let d = d2.sqrt();
                (if (p - q).dot(n) < 0.0 { -d } else { d }, q, n)
            }
            None => (self.level_set.signed_distance(p), p, Vec3::Y),
        }
    }

    /// [`Head::push_out_of_head`] with the cheap local exact distance: used for every sample the
    /// generator and the suggestion pipeline emit, so that thin parts (ears) are respected too.
    pub fn push_out_fast(&self, p: Vec3, clearance: f32) -> Vec3 {
        self.push_out_fast_measured(p, clearance).0
    }

    /// [`Head::push_out_fast`], also returning the exact local signed distance at the result when
    /// its last step measured it there (`None` when the result was decided by the level set alone
    /// or moved after its last measurement).
    fn push_out_fast_measured(&self, p: Vec3, clearance: f32) -> (Vec3, Option<f32>) {
        let (mut q, field) = self.level_set.push_out_measured(p, clearance);
        if self.level_set.is_below(q) {
            return (q, None);
        }
        let field = field.unwrap_or_else(|| self.level_set.signed_distance(q));
        if field > clearance + 2.0 * self.level_set.cell() {
            return (q, None);
        }
        for _ in 0..3 {
            let (d, surface, normal) = self.signed_distance_local(q);
            if d.is_nan() || d >= clearance * 0.999 {
                return (q, Some(d));
            }
            q = surface + normal * clearance;
        }
        (q, None)
    }

    /// Collision resolution for one output sample: `(position, still_inside)`. Most samples are
    /// cleared by one level-set lookup; the rest get the exact local test and, if needed, are moved to
    /// the surface plus `clearance` along its normal.
    pub fn resolve_collision(&self, p: Vec3, clearance: f32) -> (Vec3, bool) {
        if self.level_set.lower_bound(p) >= clearance {
            return (p, false);
        }
        self.resolve_collision_near(p, clearance)
    }

    /// [`Head::resolve_collision`] of a sample whose level-set lower bound is under `clearance`.
    #[inline]
    fn resolve_collision_near(&self, p: Vec3, clearance: f32) -> (Vec3, bool) {
        // Away from thin parts the trilinear field is accurate to a small fraction of the clearance:
        // the level set alone resolves the sample.
        if !self.level_set.is_thin(p) {
            if self.level_set.signed_distance(p) >= clearance {
                return (p, false);
            }
            let q = self.level_set.push_out(p, clearance);
            if !self.level_set.is_thin(q) && self.level_set.signed_distance(q) >= clearance * 0.999
            {
                return (q, false);
            }
        }
        // Thin parts and the neck cut: where even the trilinear field puts `p` two cells beyond the
        // clearance, `push_out_fast` would leave it where it is (it trusts the field that far out),
        // so the exact local test is not needed.
        if !self.level_set.is_below(p)
            && self.level_set.signed_distance(p) > clearance + 2.0 * self.level_set.cell()
        {
            return (p, false);
        }
        let (q, measured) = self.push_out_fast_measured(p, clearance);
        let inside = if self.level_set.is_below(q) {
            self.level_set.signed_distance(q) < 0.0
        } else {
            measured.unwrap_or_else(|| self.signed_distance_local(q).0) < 0.0
        };
        (q, inside)
    }

    /// [`Head::resolve_collision`] for every sample of a strip axis but the root; returns how many
    /// samples are still inside. The distance field is 1-Lipschitz, so a sample within
    /// `L − clearance` of a sample whose distance is at least `L` is clear whatever its own (looser)
    /// bound says: along a strip that leaves the head most samples are cleared by a squared-distance
    /// test, without reading the field at all.
    pub fn resolve_axis_collision(&self, axis: &mut [Vec3], clearance: f32) -> usize {
        resolve_axis_collision_dispatch(self, axis, clearance)
    }

    /// [`Head::resolve_axis_collision`]'s work, baseline code where it is called directly.
    ///
    /// Each sample's bound is read only when the last clear sample does not already cover it.
    /// (Until session 24 the bounds of 32 samples were read at once, so that their reads from
    /// memory overlapped: the same results, but a third of the bounds read for nothing. Since a
    /// suggestion collides nearby strips one after another (`PreparedStyle::order`), most reads
    /// hit the cache, and reading on demand is 3–5 % faster in the whole fit and meshes, measured
    /// alternately in one process.)
    ///
    /// The samples whose bound does not clear them are resolved after the walk, not as the walk
    /// meets them: moving one sample changes neither another sample's bound nor the walk's anchor
    /// (only clear samples become anchors), so the results are the same, and the walk asks for the
    /// level-set cells each of them will read ([`LevelSet::prefetch_sample`]) while it goes on.
    /// Session 27, alternated in one process at 2,000 strips: p50 −4 to −9 % without accepted
    /// hair, −3 to −4 % with; deferring them without the prefetch gains nothing. The walk alone,
    /// over 2,000 axes whose cells stay in cache (the criterion row `collision`), is 1–2 % slower
    /// for it: the prefetches' address arithmetic with nothing to hide.
    #[inline(always)]
    pub(crate) fn resolve_axis_collision_body(&self, axis: &mut [Vec3], clearance: f32) -> usize {
        let mut walk = CollisionWalk::new();
        for i in 1..axis.len() {
            walk.visit(self, axis, i, clearance);
        }
        walk.finish(self, axis, clearance)
    }

    /// [`Head::resolve_axis_collision`] of a strip axis that lies near a reference axis whose
    /// reach is known: sample `i` is clear, whatever its own bound, where it lies within
    /// `√reach_squared[i]` of `reference[i]` (the field is 1-Lipschitz). With `reach_squared[i]`
    /// the square of the reference sample's lower bound less `clearance` (negative where that is
    /// not positive) the samples it clears are clear, as the walk's anchors clear them; the walk
    /// goes on over the rest as [`Head::resolve_axis_collision`] would. The samples near their
    /// reference are found first, all together (one test each, without branches); the walk then
    /// visits only the others, and its anchors come only from those.
    ///
    /// A suggestion passes each strip's mean shape over its style's models, with reaches made once
    /// per style (`suggest::Engine`, from [`Head::clear_reaches_squared`]): a blended and deformed
    /// strip stays near its mean shape, and 34 k of the 58 k samples of a 2,000-strip suggestion
    /// without accepted hair are cleared so, which leaves the walk 17.5 k bounds to read instead of
    /// 34.5 k and 5.1 k near-surface tests instead of 7.3 k (session 29; fit + meshes −12 % at the
    /// median, alternated in one process, the same digests).
    pub fn resolve_axis_collision_around(
        &self,
        axis: &mut Axis,
        clearance: f32,
        reference: &Axis,
        reach_squared: &[f32; N_SAMPLES],
    ) -> usize {
        resolve_axis_collision_around_dispatch(self, axis, clearance, reference, reach_squared)
    }

    /// [`Head::resolve_axis_collision_around`]'s work, baseline code where it is called directly.
    #[inline(always)]
    pub(crate) fn resolve_axis_collision_around_body(
        &self,
        axis: &mut Axis,
        clearance: f32,
        reference: &Axis,
        reach_squared: &[f32; N_SAMPLES],
    ) -> usize {
        const _: () = assert!(N_SAMPLES <= 32, "one bit per sample");
        // Bit i: sample i is not within reach of its reference (a NaN distance is not within).
        let mut todo = 0u32;
        for (i, ((p, r), reach)) in axis.iter().zip(reference).zip(reach_squared).enumerate() {
            let within = (*p - *r).length_squared() <= *reach;
            todo |= u32::from(!within) << i;
        }
        // The root is never moved.
        todo &= !1;
        let mut walk = CollisionWalk::new();
        while todo != 0 {
            let i = todo.trailing_zeros() as usize;
            todo &= todo - 1;
            walk.visit(self, axis, i, clearance);
        }
        walk.finish(self, axis, clearance)
    }

    /// [`Head::resolve_collision_near`] of the samples of `axis` at `indices`; how many are still
    /// inside.
    #[inline(always)]
    fn resolve_samples_near(&self, axis: &mut [Vec3], indices: &[usize], clearance: f32) -> usize {
        let mut inside = 0;
        for &i in indices {
            if let Some(p) = axis.get_mut(i) {
                let (q, still_inside) = self.resolve_collision_near(*p, clearance);
                *p = q;
                inside += usize::from(still_inside);
            }
        }
        inside
    }

    /// `p` if it lies at least `clearance` outside the head; otherwise its projection onto the surface,
    /// lifted `clearance` along the outward normal (the paper's collision resolution, refined with
    /// exact geometry near the surface).
    pub fn push_out_of_head(&self, p: Vec3, clearance: f32) -> Vec3 {
        let coarse = self.level_set.signed_distance(p);
        if coarse > clearance + 2.0 * self.level_set.cell() {
            return p;
        }
        if self.level_set.is_below(p) {
            return self.level_set.push_out(p, clearance);
        }
        let mut q = p;
        for _ in 0..3 {
            let Some((surface, signed)) = self.surface_point(&self.tree, q) else {
                return p;
            };
            if signed >= clearance * 0.999 {
                break;
            }
            q = surface.position + surface.normal * clearance;
        }
        q
    }

    /// Blue-noise samples of the head surface where `region(local_position, normal, triangle)` holds: at least
    /// `spacing` apart, deterministic for a seed. Candidates are drawn area-proportionally on the
    /// triangles, shuffled, and accepted greedily (dart throwing over a fixed candidate set).
    pub fn sample_surface(
        &self,
        region: impl Fn(Vec3, Vec3, u32) -> bool,
        spacing: f32,
        seed: u64,
    ) -> Vec<SurfacePoint> {
        let mut rng = SplitMix64::new(seed);
        let density = 8.0 / (spacing * spacing);
        let mut candidates = Vec::new();
        for t in 0..self.surface.triangles.len() {
            let [a, b, c] = self.surface.triangle(t);
            let expected = self.surface.area(t) * density;
            let mut count = expected.floor() as usize;
            if rng.next_f32() < expected - count as f32 {
                count += 1;
            }
            for _ in 0..count {
                let (mut u, mut v) = (rng.next_f32(), rng.next_f32());
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                let p = a + (b - a) * u + (c - a) * v;
                let normal = self.surface.face_normals[t];
                if region(self.frame.to_local(p), normal, t as u32) {
                    candidates.push(SurfacePoint {
                        position: p,
                        normal,
                        triangle: t as u32,
                    });
                }
            }
        }
        rng.shuffle(&mut candidates);
        let mut grid = PointGrid::new(spacing);
        let mut accepted = Vec::new();
        for cand in candidates {
            if grid.any_within(cand.position, spacing) {
                continue;
            }
            grid.insert(cand.position);
            accepted.push(cand);
        }
        accepted
    }

    /// Blue-noise samples of the scalp.
    pub fn sample_scalp(&self, spacing: f32, seed: u64) -> Vec<SurfacePoint> {
        self.sample_surface(
            |local, _, t| self.is_scalp[t as usize] && self.hairline.contains(local),
            spacing,
            seed,
        )
    }
}

crate::cpu::vector_copies! {
    /// [`Head::resolve_axis_collision_body`], compiled for AVX-512 or AVX2 where the CPU has it (the same
    /// bits: see [`crate::cpu`]).
    pub(crate) fn resolve_axis_collision_dispatch(
        head: &Head,
        axis: &mut [Vec3],
        clearance: f32,
    ) -> usize = Head::resolve_axis_collision_body;
}

crate::cpu::vector_copies! {
    /// [`Head::resolve_axis_collision_around_body`], compiled for AVX-512 or AVX2 where the CPU has it.
    pub(crate) fn resolve_axis_collision_around_dispatch(
        head: &Head,
        axis: &mut Axis,
        clearance: f32,
        reference: &Axis,
        reach_squared: &[f32; N_SAMPLES],
    ) -> usize = Head::resolve_axis_collision_around_body;
}

/// The collision walk's state along one axis (see [`Head::resolve_axis_collision_body`]): the
/// samples it visits, in order, are skipped when the last clear sample's bound covers them, cleared
/// by their own bound (and become the anchor) or kept for the near-surface test, which runs when
/// 32 are kept and at the end.
struct CollisionWalk {
    /// The last sample known clear, and the square of how far from it others are clear too.
    anchor: Vec3,
    clear_radius_squared: f32,
    /// Samples left for the near-surface test, in order.
    near: [usize; 32],
    n_near: usize,
    /// Samples still inside after the near-surface tests run so far.
    inside: usize,
}

impl CollisionWalk {
    #[inline(always)]
    fn new() -> Self {
        Self {
            anchor: Vec3::ZERO,
            clear_radius_squared: -1.0,
            near: [0; 32],
            n_near: 0,
            inside: 0,
        }
    }

    /// Visits sample `i` of `axis`.
    #[inline(always)]
    fn visit(&mut self, head: &Head, axis: &mut [Vec3], i: usize, clearance: f32) {
        let Some(&p) = axis.get(i) else {
            return;
        };
        if (p - self.anchor).length_squared() <= self.clear_radius_squared {
            return;
        }
        let bound = head.level_set.lower_bound(p);
        if bound >= clearance {
            self.anchor = p;
            let slack = bound - clearance;
            self.clear_radius_squared = slack * slack;
            return;
        }
        head.level_set.prefetch_sample(p);
        self.near[self.n_near] = i;
        self.n_near += 1;
        if self.n_near == self.near.len() {
            self.inside += head.resolve_samples_near(axis, &self.near, clearance);
            self.n_near = 0;
        }
    }

    /// Resolves the samples left; how many samples of the axis are still inside.
    #[inline(always)]
    fn finish(self, head: &Head, axis: &mut [Vec3], clearance: f32) -> usize {
        self.inside + head.resolve_samples_near(axis, &self.near[..self.n_near], clearance)
    }
}

/// A uniform hash grid of points for minimum-distance checks (a sorted map: deterministic, no hashing).
struct PointGrid {
    cell: f32,
    cells: BTreeMap<(i32, i32, i32), Vec<Vec3>>,
}

impl PointGrid {
    fn new(cell: f32) -> Self {
        Self {
            cell,
            cells: BTreeMap::new(),
        }
    }

    fn key(&self, p: Vec3) -> (i32, i32, i32) {
        let k = (p / self.cell).floor();
        (k.x as i32, k.y as i32, k.z as i32)
    }

    fn insert(&mut self, p: Vec3) {
        let key = self.key(p);
        self.cells.entry(key).or_default().push(p);
    }

    fn any_within(&self, p: Vec3, radius: f32) -> bool {
        let (x, y, z) = self.key(p);
        let r2 = radius * radius;
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(points) = self.cells.get(&(x + dx, y + dy, z + dz))
                        && points.iter().any(|q| q.distance_squared(p) < r2)
                    {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Fits a sphere (algebraically, least squares) to the vertices in the upper 35 % of the mesh's height:
/// on a head that is the cranium, above the ears and the face.
fn fit_cranium(positions: &[Vec3]) -> Result<HeadFrame> {
    let (lo, hi) = positions
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        });
    let cut = hi - 0.35 * (hi - lo);
    // Normal equations of |p|² = 2 c·p + k, in f64.
    let mut ata = [[0.0f64; 4]; 4];
    let mut atb = [0.0f64; 4];
    let mut n = 0usize;
    for p in positions.iter().filter(|p| p.y >= cut) {
        let row = [2.0 * p.x as f64, 2.0 * p.y as f64, 2.0 * p.z as f64, 1.0];
        let rhs = p.length_squared() as f64;
        for i in 0..4 {
            for j in 0..4 {
                ata[i][j] += row[i] * row[j];
            }
            atb[i] += row[i] * rhs;
        }
        n += 1;
    }
    if n < 4 {
        return Err(CoreError::Head(
            "too few vertices to fit the cranium".into(),
        ));
    }
    let x = solve4(ata, atb).ok_or_else(|| CoreError::Head("cranium fit is singular".into()))?;
    let center = Vec3::new(x[0] as f32, x[1] as f32, x[2] as f32);
    let r2 = x[3] + (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]);
    if r2 <= 0.0 {
        return Err(CoreError::Head("cranium fit gave a negative radius".into()));
    }
    Ok(HeadFrame {
        center,
        radius: r2.sqrt() as f32,
    })
}

/// Gaussian elimination with partial pivoting on a 4×4 system.
fn solve4(mut a: [[f64; 4]; 4], mut b: [f64; 4]) -> Option<[f64; 4]> {
    for col in 0..4 {
        let pivot = (col..4).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..4 {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col];
            for (k, value) in a[row].iter_mut().enumerate().skip(col) {
                *value -= f * pivot_row[k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0f64; 4];
    for row in (0..4).rev() {
        let s: f64 = (row + 1..4).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::OnceLock;

    fn head() -> &'static Head {
        static HEAD: OnceLock<Head> = OnceLock::new();
        HEAD.get_or_init(|| Head::hm08().expect("hm08 loads"))
    }

    /// The bounds a suggestion collides strips around are bounds: at 20,000 random points
    /// outside the head above the neck cut, at most the exact distance; the level set's propagated
    /// distances are not, where they are propagated), and far from the surface the coarse grid's
    /// exact distances keep most of them within a few cells of the distance.
    #[test]
    fn distance_lower_bounds_are_bounds() {
        let h = head();
        let ls = h.level_set();
        let (origin, cell) = (ls.origin(), ls.cell());
        let dims = ls.dims();
        let upper = origin + Vec3::new(dims[0] as f32, dims[1] as f32, dims[2] as f32) * cell;
        let mut rng = SplitMix64::new(5);
        let (mut n, mut far, mut tight_far) = (0, 0, 0);
        while n < 20_000 {
            // Also a little outside the grid.
            let p = Vec3::new(
                rng.range(origin.x - 0.2, upper.x + 0.2),
                rng.range(origin.y + 4.0 * cell, upper.y + 0.2),
                rng.range(origin.z - 0.2, upper.z + 0.2),
            );
            let exact = h.signed_distance_exact(p);
            if exact.is_nan() || exact <= 0.0 || h.is_inside(p) {
                continue;
            }
            n += 1;
            let bound = h.distance_lower_bound(p);
            assert!(bound <= exact + 1e-5, "{p}: bound {bound}, exact {exact}");
            assert!(ls.cell_lower_bound(p) <= exact + 1e-5, "{p}");
            let in_grid = p.cmpge(origin).all() && p.cmple(upper - Vec3::splat(cell)).all();
            if exact > 10.0 * cell && in_grid {
                far += 1;
                // The coarse cell is four cells: its nearest corner is at most 3.5 cells away,
                // which costs the bound at most twice that.
                tight_far += usize::from(bound >= exact - 7.0 * cell);
            }
        }
        assert!(far > 1000, "{far}");
        assert!(
            tight_far * 20 > far * 19,
            "{tight_far} of {far} far bounds within 7 cells"
        );
        assert_eq!(h.distance_lower_bound(Vec3::NAN), f32::NEG_INFINITY);
        assert_eq!(
            h.distance_lower_bound(origin + Vec3::new(0.5, cell, 0.5)),
            f32::NEG_INFINITY,
            "near the neck cut"
        );
    }

    /// The exact distance searched from the level set's candidate triangles is the tree search's,
    /// bit for bit, near the surface (inside and out), far from it and outside the grid; and the
    /// reaches, which skip the search where a candidate is within the clearance, are those of
    /// the bound with the search.
    #[test]
    fn exact_distances_from_candidates_are_the_tree_searchs() {
        let h = head();
        let ls = h.level_set();
        let cell = ls.cell();
        let mut rng = SplitMix64::new(21);
        let (mut near, mut floored) = (0, 0);
        let centre = h.frame().center;
        let radius = h.frame().radius;
        for k in 0..20_000 {
            // Points on the surface pushed along its normal by up to three cells either way, and
            // a fifth anywhere around the head, some outside the grid.
            let p = if k % 5 == 0 {
                centre
                    + Vec3::new(
                        rng.range(-2.0, 2.0),
                        rng.range(-2.0, 2.0),
                        rng.range(-2.0, 2.0),
                    ) * radius
            } else {
                let q = centre
                    + Vec3::new(
                        rng.range(-1.5, 1.5),
                        rng.range(-1.0, 1.5),
                        rng.range(-1.5, 1.5),
                    ) * radius;
                let Some(s) = h.project_to_surface(q) else {
                    continue;
                };
                s.position + s.normal * rng.range(-3.0 * cell, 3.0 * cell)
            };
            let tree = h.signed_distance_exact(p);
            let searched = h.signed_distance_exact_near(p);
            assert_eq!(
                tree.to_bits(),
                searched.to_bits(),
                "{p}: tree {tree}, from candidates {searched}"
            );
            near += usize::from(tree.abs() < 2.0 * cell);
            let clearance = rng.range(0.0, 2.0 * cell);
            let reach = h.distance_lower_bound_above(p, clearance);
            let full = h.distance_lower_bound(p);
            floored += usize::from(reach != full);
            let squared = |b: f32| {
                if b - clearance > 0.0 {
                    (b - clearance) * (b - clearance)
                } else {
                    -1.0
                }
            };
            assert_eq!(
                squared(reach).to_bits(),
                squared(full).to_bits(),
                "{p}, clearance {clearance}"
            );
        }
        assert!(near > 5_000, "{near} points near the surface");
        assert!(floored > 1_000, "{floored} searches skipped");
    }

    /// The coarse distance grid goes through bytes and back the same, a fresh head takes it
    /// instead of making its own, and bytes cut short, of another grid or with a NaN are refused.
    #[test]
    fn distance_grids_round_trip_through_bytes() {
        let h = head();
        let bytes = h.distance_grid_bytes();
        let mut fresh = h.clone();
        fresh.coarse = OnceLock::new();
        assert!(!fresh.has_distance_grid());
        assert!(
            fresh
                .adopt_distance_grid(&bytes[..bytes.len() - 4])
                .is_err()
        );
        let mut other = bytes.clone();
        other[12..16].copy_from_slice(&1.0f32.to_le_bytes());
        assert!(fresh.adopt_distance_grid(&other).is_err());
        let mut nan = bytes.clone();
        let last = nan.len() - 4;
        nan[last..].copy_from_slice(&f32::NAN.to_le_bytes());
        let err = fresh.adopt_distance_grid(&nan).expect_err("a NaN");
        assert!(err.to_string().contains("NaN"), "{err}");
        assert!(!fresh.has_distance_grid());
        assert!(fresh.adopt_distance_grid(&bytes).expect("adopts"));
        assert!(!fresh.adopt_distance_grid(&bytes).expect("has one"));
        assert_eq!(fresh.distance_grid_bytes(), bytes);
        let mut rng = SplitMix64::new(9);
        let centre = h.frame().center;
        for _ in 0..2_000 {
            let p = centre
                + Vec3::new(
                    rng.range(-2.0, 2.0),
                    rng.range(-1.5, 2.0),
                    rng.range(-2.0, 2.0),
                );
            assert_eq!(
                fresh.distance_lower_bound(p).to_bits(),
                h.distance_lower_bound(p).to_bits(),
                "{p}"
            );
        }
    }

    #[test]
    fn hm08_has_a_plausible_scalp_and_frame() {
        let h = head();
        let (n_tris, n_scalp) = h.triangle_counts();
        assert!(n_tris > 5000, "{n_tris}");
        assert!(
            n_scalp > 300 && n_scalp < n_tris / 2,
            "{n_scalp} of {n_tris}"
        );
        // About half a sphere of radius 0.87 (2π r² ≈ 4.8), a little less for the forehead and ears.
        assert!((2.5..5.5).contains(&h.scalp_area()), "{}", h.scalp_area());
        let fitted = fit_cranium(&h.surface.positions).expect("fit");
        assert!(
            fitted.center.distance(HeadFrame::HM08.center) < 0.15,
            "{fitted:?}"
        );
        assert!(
            (fitted.radius - HeadFrame::HM08.radius).abs() < 0.15,
            "{fitted:?}"
        );
    }

    #[test]
    fn level_set_signs_and_distances() {
        let h = head();
        let c = h.frame().center;
        assert!(h.level_set().signed_distance(c) < -0.5);
        assert!(h.is_inside(c));
        let above = c + Vec3::Y * 1.5;
        assert!(!h.is_inside(above));
        // Compare the grid with exact distances near the surface, in every direction.
        let mut rng = SplitMix64::new(3);
        let mut worst = 0.0f32;
        for _ in 0..300 {
            let dir = Vec3::new(
                rng.range(-1.0, 1.0),
                rng.range(-0.2, 1.0),
                rng.range(-1.0, 1.0),
            )
            .normalize();
            let surface = h.project_to_surface(c + dir * 2.0).expect("finite");
            let p = surface.position + surface.normal * rng.range(-0.08, 0.08);
            let exact = h.signed_distance_exact(p);
            let grid = h.level_set().signed_distance(p);
            worst = worst.max((exact - grid).abs());
        }
        assert!(
            worst < 0.5 * h.level_set().cell() + 0.01,
            "worst grid error {worst}"
        );
    }

    #[test]
    fn push_out_and_project() {
        let h = head();
        let c = h.frame().center;
        let mut rng = SplitMix64::new(9);
        for _ in 0..200 {
            let dir = Vec3::new(
                rng.range(-1.0, 1.0),
                rng.range(0.0, 1.0),
                rng.range(-1.0, 1.0),
            )
            .normalize();
            let inside = c + dir * rng.range(0.1, 0.8);
            let out = h.push_out_of_head(inside, 0.01);
            assert!(h.signed_distance_exact(out) > 0.009, "{inside} -> {out}");
            let grid_out = h.level_set().push_out(inside, 0.03);
            assert!(
                h.signed_distance_exact(grid_out) > 0.0,
                "{inside} -> {grid_out}"
            );
            let s = h.project_to_scalp(c + dir * 3.0).expect("finite");
            assert!(h.is_scalp_triangle(s.triangle));
            assert!((s.normal.length() - 1.0).abs() < 1e-4);
        }
        let far = c + Vec3::new(0.0, 3.0, 0.0);
        assert_eq!(h.push_out_of_head(far, 0.01), far);
        assert!(h.project_to_scalp(Vec3::NAN).is_none());
    }

    #[test]
    fn axis_collision_clears_every_sample_and_leaves_clear_ones_alone() {
        let h = head();
        let mut rng = SplitMix64::new(21);
        let clearance = 0.01;
        let (mut n_inside_before, mut n_clear) = (0usize, 0usize);
        for _ in 0..100 {
            // Random walks from inside the cranium out past the head, through it and beside it.
            let mut axis = random_walk(&mut rng, 30, 0.12);
            let before = axis.clone();
            let inside = h.resolve_axis_collision(&mut axis, clearance);
            assert_eq!(inside, 0);
            for (k, (a, b)) in axis.iter().zip(&before).enumerate().skip(1) {
                // Under the neck cut the head goes on as the extruded level set.
                let distance = |q: Vec3| {
                    if h.level_set().is_below(q) {
                        h.level_set().signed_distance(q)
                    } else {
                        h.signed_distance_exact(q)
                    }
                };
                let after = distance(*a);
                assert!(after > 0.0, "sample {k} {b} -> {a} still inside ({after})");
                n_inside_before += usize::from(distance(*b) < 0.0);
                if distance(*b) > clearance + 0.05 {
                    n_clear += 1;
                    assert_eq!(a, b, "sample {k} was clear and moved");
                }
            }
            assert_eq!(axis[0], before[0], "the root is never moved");
        }
        // The walks exercise both paths.
        assert!(
            n_inside_before > 200 && n_clear > 500,
            "{n_inside_before} {n_clear}"
        );
    }

    /// `len` samples `step_length` head radii apart in a straight line, from a random point in the
    /// head's box: from inside the cranium out past the head, through it, or beside it.
    fn random_walk(rng: &mut SplitMix64, len: usize, step_length: f32) -> Vec<Vec3> {
        let (c, r) = (head().frame().center, head().frame().radius);
        let start = c + Vec3::new(
            rng.range(-0.6, 0.6),
            rng.range(-0.4, 0.6),
            rng.range(-0.6, 0.6),
        ) * r;
        let step = Vec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 0.3),
            rng.range(-1.0, 1.0),
        )
        .normalize()
            * r
            * step_length;
        (0..len).map(|i| start + step * i as f32).collect()
    }

    /// The walk resolves the samples its bounds do not clear after it has gone past them; this is
    /// the walk that resolves each as it meets it (session 26's), which must give the same bits.
    fn walk_resolving_in_turn(h: &Head, axis: &mut [Vec3], clearance: f32) -> usize {
        let mut inside = 0usize;
        let mut anchor = Vec3::ZERO;
        let mut clear_radius_squared = -1.0f32;
        for p in axis.iter_mut().skip(1) {
            if (*p - anchor).length_squared() <= clear_radius_squared {
                continue;
            }
            let bound = h.level_set.lower_bound(*p);
            if bound >= clearance {
                anchor = *p;
                clear_radius_squared = (bound - clearance) * (bound - clearance);
                continue;
            }
            let (q, still_inside) = h.resolve_collision_near(*p, clearance);
            *p = q;
            inside += usize::from(still_inside);
        }
        inside
    }

    #[test]
    fn deferred_near_surface_tests_give_what_resolving_each_sample_in_turn_gives() {
        let h = head();
        let mut rng = SplitMix64::new(27);
        let mut n_moved = 0usize;
        // Walks of 30 samples as a strip has, and of 150 in small steps (more than the 32 samples
        // the walk holds back at a time), from inside the head, across it and beside it.
        for (walks, len, step_length) in [(200, 30, 0.12), (40, 150, 0.02)] {
            for _ in 0..walks {
                let before = random_walk(&mut rng, len, step_length);
                let mut expected = before.clone();
                let inside_expected = walk_resolving_in_turn(h, &mut expected, 0.01);
                for copy in [false, true] {
                    let mut got = before.clone();
                    let inside = if copy {
                        h.resolve_axis_collision(&mut got, 0.01)
                    } else {
                        h.resolve_axis_collision_body(&mut got, 0.01)
                    };
                    assert_eq!(inside, inside_expected);
                    assert_eq!(format!("{got:?}"), format!("{expected:?}"));
                }
                n_moved += expected.iter().zip(&before).filter(|(a, b)| a != b).count();
            }
        }
        assert!(n_moved > 1000, "the walks move samples: {n_moved}");
    }

    #[test]
    fn surface_sampling_is_blue_noise_and_deterministic() {
        let h = head();
        let a = h.sample_scalp(0.12, 5);
        let b = h.sample_scalp(0.12, 5);
        assert_eq!(a, b);
        assert!(a.len() > 150, "{}", a.len());
        for (i, p) in a.iter().enumerate() {
            for q in &a[i + 1..] {
                assert!(p.position.distance(q.position) >= 0.12);
            }
            assert!(h.is_scalp_triangle(p.triangle));
        }
    }

    #[test]
    fn bad_heads_are_rejected() {
        assert!(
            Head::from_obj(
                b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
                &HeadOptions::default()
            )
            .is_err()
        );
        let opts = HeadOptions {
            group: Some("nope".into()),
            ..HeadOptions::default()
        };
        let err = Head::from_obj(HM08_HEAD_OBJ, &opts).expect_err("missing group");
        assert!(err.to_string().contains("nope"));
    }

    #[test]
    fn the_level_set_lower_bound_bounds_the_exact_distance_near_the_surface() {
        // Near the surface the nearest node lies in the band of exact node distances, so the
        // bound must not exceed the exact signed distance (1-Lipschitz).
        let h = head();
        let cell = h.level_set().cell();
        let mut rng = SplitMix64::new(11);
        let mut checked = 0;
        let mut slack = 0.0f32;
        for s in h.sample_surface(|_, _, _| true, 0.05, 3) {
            let p = s.position + s.normal * rng.range(-cell, 3.0 * cell);
            // The bound is floored at zero inside the grid: only its positive values claim anything
            // (they clear samples against a positive clearance).
            let bound = h.level_set().lower_bound(p);
            let exact = h.signed_distance_exact(p);
            if bound > 0.0 {
                assert!(
                    bound <= exact + 1e-5,
                    "{p:?}: bound {bound} > exact {exact}"
                );
                checked += 1;
                slack += exact - bound;
            }
            // And it is not useless: within the half diagonal and the node's error.
            if exact > 2.0 * cell && bound != f32::NEG_INFINITY {
                assert!(bound > 0.0, "{p:?}: bound {bound}, exact {exact}");
            }
        }
        assert!(checked > 500, "{checked}");
        // And tight: the distance to the nearest node (0.48 cell on average, at most 0.87) and the
        // code's floor (under a quarter cell) are all it loses; 0.56 cell on hm08. (Subtracting
        // the half diagonal whatever the offset, as until session 25, loses about 0.95.)
        let mean_slack = slack / checked as f32 / cell;
        assert!(mean_slack < 0.7, "mean slack {mean_slack} cells");
    }
}

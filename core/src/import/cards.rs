//! Hair cards to strips. A card mesh is quads; hair runs along one of each quad's two edge
//! directions. The quads of a connected piece are labelled consistently by walking the mesh (an
//! edge is a *rung* — across the hair — on both of its faces, or a *rail* on both), and the texture
//! decides which labelling is the hair's: hair runs along the texture's v axis, so the labelling
//! whose rails change v the most wins the piece's vote (without texture coordinates, the one whose
//! rails are longer). Chains of quads joined through their rungs are *columns*; each column is one
//! strip: its medial axis runs through the rung midpoints, its width is the rung length, its frames
//! follow the card's surface normal. A separate card of one quad column gives one strip; a connected
//! shell is split into its columns. The root is the end nearer the head (the upper end when both
//! are about as near), and the layer comes from depth ([`super::classify_layers`]).
//!
//! Cross curvature comes from how the card bends across a column: the tilt of the neighbouring
//! faces' normals (across the rails) back toward the column, read as the parabola of the strip's U
//! section continued to them. Cards bending toward the head (shells wrapping around it) stay flat.

use super::{Imported, classify_layers, outward, resample_with, strip_with_normals};
use crate::error::{CoreError, Result};
use crate::head::Head;
use crate::obj::ObjMesh;
use glam::{Vec2, Vec3};

/// Import settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CardOptions {
    /// Radius of the neighbourhood searched for covering strips (layers), relative to the cranium.
    pub layer_radius_relative: f32,
    /// Two ends whose distances to the head differ by less than this (relative to the cranium)
    /// are "equally near": the upper one is the root.
    pub root_tie_relative: f32,
    /// Columns shorter than this (relative to the cranium) are specks, not hair: skipped.
    pub min_length_relative: f32,
}

impl Default for CardOptions {
    fn default() -> Self {
        Self {
            layer_radius_relative: 0.1,
            root_tie_relative: 0.05,
            min_length_relative: 0.03,
        }
    }
}

/// What the card walk found, beside the strips.
#[derive(Debug, Clone, PartialEq)]
pub struct CardImport {
    /// The strips and their layers.
    pub imported: Imported,
    /// Connected pieces of quads.
    pub n_pieces: usize,
    /// Edges whose two faces disagreed on its role (irregular grid spots); the first labelling won.
    pub conflicts: usize,
    /// The quads (position indices) and the column each became, for metrics and debugging.
    pub quads: Vec<[u32; 4]>,
}

struct Topology {
    quads: Vec<[u32; 4]>,
    uvs: Vec<Option<[Vec2; 4]>>,
    /// Sorted (edge key, face, local edge).
    edges: Vec<((u32, u32), u32, u8)>,
}

impl Topology {
    fn key(q: &[u32; 4], k: usize) -> (u32, u32) {
        let (a, b) = (q[k], q[(k + 1) % 4]);
        (a.min(b), a.max(b))
    }

    /// The other face across local edge `k` of face `f`, when exactly one other face shares it.
    fn neighbour(&self, f: usize, k: usize) -> Option<(usize, usize)> {
        let key = Self::key(&self.quads[f], k);
        let start = self.edges.partition_point(|e| e.0 < key);
        let same: Vec<&((u32, u32), u32, u8)> = self.edges[start..]
            .iter()
            .take_while(|e| e.0 == key)
            .collect();
        if same.len() != 2 {
            return None;
        }
        same.iter()
            .find(|e| e.1 as usize != f)
            .map(|e| (e.1 as usize, e.2 as usize))
    }
}

/// Evidence that, with rungs on the local edges of parity `parity`, hair runs along the rails:
/// how much more v changes along the rails than along the rungs (or, without texture coordinates,
/// how much longer the rails are).
fn evidence(topology: &Topology, positions: &[Vec3], f: usize, parity: usize) -> f32 {
    let q = &topology.quads[f];
    (0..4)
        .map(|k| {
            let change = match &topology.uvs[f] {
                Some(uv) => (uv[(k + 1) % 4].y - uv[k].y).abs(),
                None => positions[q[k] as usize].distance(positions[q[(k + 1) % 4] as usize]),
            };
            if k % 2 == parity { -change } else { change }
        })
        .sum()
}

/// Recovers strips from the quads of `mesh` (other faces are skipped and counted).
pub fn cards_to_strips(mesh: &ObjMesh, head: &Head, options: &CardOptions) -> Result<CardImport> {
    let positions = &mesh.positions;
    if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
        let p = positions[i];
        return Err(CoreError::NonFinite {
            index: i,
            x: p.x,
            y: p.y,
            z: p.z,
        });
    }
    let mut skipped = 0usize;
    let mut quads = Vec::new();
    let mut uvs = Vec::new();
    for face in &mesh.faces {
        if face.corners.len() != 4 {
            skipped += 1;
            continue;
        }
        let q: [u32; 4] = std::array::from_fn(|k| face.corners[k].v);
        let distinct = (0..4).all(|a| (a + 1..4).all(|b| q[a] != q[b]));
        if !distinct || q.iter().any(|&v| v as usize >= positions.len()) {
            skipped += 1;
            continue;
        }
        let uv: Option<[Vec2; 4]> = face
            .corners
            .iter()
            .map(|c| c.vt.and_then(|t| mesh.texcoords.get(t as usize).copied()))
            .collect::<Option<Vec<Vec2>>>()
            .and_then(|v| <[Vec2; 4]>::try_from(v).ok());
        quads.push(q);
        uvs.push(uv);
    }
    if quads.is_empty() {
        return Err(CoreError::Import(format!(
            "the mesh has no quad faces ({} faces, none with four distinct corners): hair cards are quads",
            mesh.faces.len()
        )));
    }
    let mut edges: Vec<((u32, u32), u32, u8)> = quads
        .iter()
        .enumerate()
        .flat_map(|(f, q)| (0..4).map(move |k| (Topology::key(q, k), f as u32, k as u8)))
        .collect();
    edges.sort_unstable();
    let topology = Topology { quads, uvs, edges };
    let n = topology.quads.len();
    // Each face's normal (from its diagonals) and centre, computed once.
    let (face_normal, face_centre): (Vec<Vec3>, Vec<Vec3>) = topology
        .quads
        .iter()
        .map(|q| {
            let p: [Vec3; 4] = std::array::from_fn(|k| positions[q[k] as usize]);
            (
                (p[2] - p[0]).cross(p[3] - p[1]).normalize_or_zero(),
                (p[0] + p[1] + p[2] + p[3]) * 0.25,
            )
        })
        .unzip();

    // Consistent labelling per connected piece, then the texture's vote.
    let mut parity: Vec<Option<usize>> = vec![None; n];
    let mut conflicts = 0usize;
    let mut n_pieces = 0usize;
    for seed in 0..n {
        if parity[seed].is_some() {
            continue;
        }
        n_pieces += 1;
        let first =
            if evidence(&topology, positions, seed, 0) >= evidence(&topology, positions, seed, 1) {
                0
            } else {
                1
            };
        parity[seed] = Some(first);
        let mut members = vec![seed];
        let mut stack = vec![seed];
        while let Some(f) = stack.pop() {
            let pf = parity[f].unwrap_or(0);
            for k in 0..4 {
                let Some((g, kg)) = topology.neighbour(f, k) else {
                    continue;
                };
                let rung = k % 2 == pf;
                let pg = if rung { kg % 2 } else { 1 - kg % 2 };
                match parity[g] {
                    None => {
                        parity[g] = Some(pg);
                        members.push(g);
                        stack.push(g);
                    }
                    Some(existing) if existing != pg => conflicts += 1,
                    Some(_) => {}
                }
            }
        }
        let vote: f32 = members
            .iter()
            .map(|&f| evidence(&topology, positions, f, parity[f].unwrap_or(0)))
            .sum();
        if vote < 0.0 {
            for &f in &members {
                parity[f] = parity[f].map(|p| 1 - p);
            }
        }
    }
    let parity: Vec<usize> = parity.into_iter().map(|p| p.unwrap_or(0)).collect();
    // Every shared edge was seen from both sides.
    let conflicts = conflicts / 2;

    // Columns: chains of quads through their rungs.
    let through_rung = |f: usize, k: usize, visited: &[bool]| -> Option<(usize, usize)> {
        let (g, kg) = topology.neighbour(f, k)?;
        (!visited[g] && kg % 2 == parity[g]).then_some((g, kg))
    };
    let frame = head.frame();
    let tie = options.root_tie_relative * frame.radius;
    let mut visited = vec![false; n];
    let mut probe = vec![usize::MAX; n];
    let mut strips = Vec::new();
    for seed in 0..n {
        if visited[seed] {
            continue;
        }
        // Find one end: walk out through the rung of parity `parity[seed]`.
        let (mut f, mut exit) = (seed, parity[seed]);
        probe[seed] = seed;
        while let Some((g, kg)) = through_rung(f, exit, &visited) {
            if probe[g] == seed {
                break; // a closed ring of quads: cut it here
            }
            probe[g] = seed;
            f = g;
            exit = (kg + 2) % 4;
        }
        // Walk back from that end, entering through its free rung.
        let mut chain = vec![(f, exit)];
        visited[f] = true;
        let mut entry = exit;
        while let Some((g, kg)) = through_rung(f, (entry + 2) % 4, &visited) {
            visited[g] = true;
            chain.push((g, kg));
            f = g;
            entry = kg;
        }
        // Rows of vertex pairs, sides kept consistent through the chain.
        let (f0, e0) = chain[0];
        let q0 = topology.quads[f0];
        let mut row = (q0[e0], q0[(e0 + 1) % 4]);
        let mut rows = vec![row];
        let mut face_normals = Vec::with_capacity(chain.len());
        let (mut bend_sum, mut bend_count) = (0.0f32, 0usize);
        for &(g, e) in &chain {
            let q = topology.quads[g];
            let exit_row = if q[e] == row.0 {
                (q[(e + 3) % 4], q[(e + 2) % 4])
            } else {
                (q[(e + 2) % 4], q[(e + 3) % 4])
            };
            rows.push(exit_row);
            row = exit_row;
            let normal = face_normal[g];
            face_normals.push(normal);
            // Cross curvature from the bend to the faces beside this one (across its rails): a
            // parabola `c·hw·u²` continued to the neighbour's centre, one card width away, has slope
            // 4c there, so the neighbour's normal tilts back toward this face by atan(4c).
            for k in [(e + 1) % 4, (e + 3) % 4] {
                if let Some((h, _)) = topology.neighbour(g, k) {
                    let mut other = face_normal[h];
                    if other.dot(normal) < 0.0 {
                        other = -other;
                    }
                    // The direction to the neighbour within this face's plane.
                    let offset = face_centre[h] - face_centre[g];
                    let across = (offset - normal * offset.dot(normal)).normalize_or_zero();
                    let tilt = (-other.dot(across)).clamp(-0.99, 0.99);
                    let angle = libm::asinf(tilt);
                    bend_sum += libm::tanf(angle) * 0.25;
                    bend_count += 1;
                }
            }
        }
        let mut points: Vec<Vec3> = rows
            .iter()
            .map(|(a, b)| (positions[*a as usize] + positions[*b as usize]) * 0.5)
            .collect();
        let mut widths: Vec<f32> = rows
            .iter()
            .map(|(a, b)| positions[*a as usize].distance(positions[*b as usize]))
            .collect();
        let mut normals: Vec<Vec3> = (0..rows.len())
            .map(|i| {
                let before = face_normals.get(i.wrapping_sub(1)).copied();
                let after = face_normals.get(i).copied();
                (before.unwrap_or(Vec3::ZERO) + after.unwrap_or(Vec3::ZERO)).normalize_or_zero()
            })
            .collect();
        // Normals away from the head.
        let facing: f32 = points
            .iter()
            .zip(&normals)
            .map(|(p, nrm)| nrm.dot(outward(head, *p)))
            .sum();
        if facing < 0.0 {
            for nrm in &mut normals {
                *nrm = -*nrm;
            }
        }
        // Measured along the faces' own normals; the strip's normal points away from the head. A bend
        // toward the head (a card wrapping around it) is not a U shape: it stays flat.
        let bend = if bend_count > 0 {
            bend_sum / bend_count as f32
        } else {
            0.0
        };
        let curvature = (if facing < 0.0 { -bend } else { bend }).clamp(0.0, 1.0);
        // The root: the end nearer the head, or the upper one when they are about as near.
        let level_set = head.level_set();
        let (first, last) = (points[0], points[points.len() - 1]);
        let (d_first, d_last) = (
            level_set.signed_distance(first),
            level_set.signed_distance(last),
        );
        let reverse = if (d_first - d_last).abs() > tie {
            d_last < d_first
        } else {
            frame.to_local(last).y > frame.to_local(first).y
        };
        if reverse {
            points.reverse();
            widths.reverse();
            normals.reverse();
        }
        let length: f32 = points.windows(2).map(|w| w[0].distance(w[1])).sum();
        if length < options.min_length_relative * frame.radius {
            skipped += chain.len();
            continue;
        }
        let Some((p, w, nrm)) = resample_with(&points, &widths, &normals) else {
            skipped += chain.len();
            continue;
        };
        strips.push(strip_with_normals(p, w, &nrm, curvature));
    }
    if strips.is_empty() {
        return Err(CoreError::Import(
            "every card column was degenerate (no length)".into(),
        ));
    }
    let layers = classify_layers(&strips, head, options.layer_radius_relative * frame.radius);
    Ok(CardImport {
        imported: Imported {
            strips,
            layers,
            skipped,
        },
        n_pieces,
        conflicts,
        quads: topology.quads,
    })
}

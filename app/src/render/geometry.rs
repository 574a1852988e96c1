//! GPU vertex data: the head, hair cards (with the strip tangent that the hair shading needs) and
//! guide tubes.

use bytemuck::{Pod, Zeroable};
use hairbrush_core::glam::Vec3;
use hairbrush_core::mesh::{Mesh, mesh_strip};
use hairbrush_core::strip::{N_SAMPLES, Strip};

/// One vertex as the shaders read it.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct GpuVertex {
    /// Position.
    pub position: [f32; 3],
    /// Normal.
    pub normal: [f32; 3],
    /// Texture coordinates.
    pub uv: [f32; 2],
    /// Direction of the hair (root to tip), for anisotropic highlights.
    pub tangent: [f32; 3],
}

impl GpuVertex {
    const ATTRIBUTES: [wgpu::VertexAttribute; 4] =
        wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x2, 3 => Float32x3];

    /// The vertex buffer layout.
    pub fn layout() -> wgpu::VertexBufferLayout<'static> {
        wgpu::VertexBufferLayout {
            array_stride: size_of::<GpuVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &Self::ATTRIBUTES,
        }
    }
}

/// The head mesh.
pub fn head_vertices(mesh: &Mesh) -> (Vec<GpuVertex>, Vec<u32>) {
    let vertices = mesh
        .positions
        .iter()
        .zip(&mesh.normals)
        .map(|(p, n)| GpuVertex {
            position: p.to_array(),
            normal: n.to_array(),
            uv: [0.0; 2],
            tangent: [0.0, 1.0, 0.0],
        })
        .collect();
    (vertices, mesh.indices.clone())
}

/// Hair cards for strips, `n_cross` vertices across each.
pub fn strip_vertices(strips: &[Strip], n_cross: usize) -> (Vec<GpuVertex>, Vec<u32>) {
    let mut vertices = Vec::with_capacity(strips.len() * N_SAMPLES * n_cross);
    let mut indices = Vec::with_capacity(strips.len() * (N_SAMPLES - 1) * (n_cross - 1) * 6);
    for strip in strips {
        let Ok(mesh) = mesh_strip(strip, n_cross) else {
            continue;
        };
        let base = vertices.len() as u32;
        for (k, ((p, n), uv)) in mesh
            .positions
            .iter()
            .zip(&mesh.normals)
            .zip(&mesh.uvs)
            .enumerate()
        {
            let row = k / n_cross;
            vertices.push(GpuVertex {
                position: p.to_array(),
                normal: n.to_array(),
                uv: uv.to_array(),
                tangent: strip.frames[row].d.to_array(),
            });
        }
        indices.extend(mesh.indices.iter().map(|i| i + base));
    }
    (vertices, indices)
}

/// Tubes of `radius` around guide strips (eight sides).
pub fn tube_vertices(strips: &[Strip], radius: f32) -> (Vec<GpuVertex>, Vec<u32>) {
    const SIDES: usize = 8;
    let mut vertices = Vec::new();
    let mut indices = Vec::new();
    for strip in strips {
        let base = vertices.len() as u32;
        for (i, (p, f)) in strip.points.iter().zip(&strip.frames).enumerate() {
            for s in 0..SIDES {
                let a = s as f32 / SIDES as f32 * std::f32::consts::TAU;
                let dir: Vec3 = f.r * a.cos() + f.n * a.sin();
                vertices.push(GpuVertex {
                    position: (*p + dir * radius).to_array(),
                    normal: dir.to_array(),
                    uv: [s as f32 / SIDES as f32, i as f32 / (N_SAMPLES - 1) as f32],
                    tangent: f.d.to_array(),
                });
            }
        }
        for i in 0..(N_SAMPLES - 1) as u32 {
            for s in 0..SIDES as u32 {
                let a = base + i * SIDES as u32 + s;
                let b = base + i * SIDES as u32 + (s + 1) % SIDES as u32;
                indices.extend_from_slice(&[
                    a,
                    a + SIDES as u32,
                    b,
                    b,
                    a + SIDES as u32,
                    b + SIDES as u32,
                ]);
            }
        }
    }
    (vertices, indices)
}

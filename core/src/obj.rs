//! Wavefront OBJ parsing from bytes (the caller reads the file): positions, texture coordinates,
//! normals, polygon faces with any index form (`v`, `v/vt`, `v//vn`, `v/vt/vn`, negative indices),
//! and groups. Errors name the line.

use crate::error::{CoreError, Result};
use crate::strip::MAX_COORDINATE;
use glam::{Vec2, Vec3};

/// One corner of a face: indices into positions, texture coordinates and normals.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Corner {
    /// Position index.
    pub v: u32,
    /// Texture coordinate index, if given.
    pub vt: Option<u32>,
    /// Normal index, if given.
    pub vn: Option<u32>,
}

/// A polygon face (3 or more corners) and the group it belongs to.
#[derive(Debug, Clone, PartialEq)]
pub struct Face {
    /// Corners in file order.
    pub corners: Vec<Corner>,
    /// Index into [`ObjMesh::groups`].
    pub group: u32,
}

/// A parsed OBJ file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObjMesh {
    /// `v` lines.
    pub positions: Vec<Vec3>,
    /// `vt` lines.
    pub texcoords: Vec<Vec2>,
    /// `vn` lines.
    pub normals: Vec<Vec3>,
    /// `f` lines.
    pub faces: Vec<Face>,
    /// Group names (`g` or `o`); index 0 is the unnamed default group.
    pub groups: Vec<String>,
}

/// Largest OBJ accepted, in bytes (the hm08 base mesh is 1.7 MB; hair assets are smaller).
pub const MAX_OBJ_BYTES: usize = 512 * 1024 * 1024;

impl ObjMesh {
    /// Parses OBJ text. Lines that are not geometry (`mtllib`, `usemtl`, `s`, comments) are skipped.
    pub fn parse(bytes: &[u8]) -> Result<Self> {
        if bytes.len() > MAX_OBJ_BYTES {
            return Err(CoreError::Obj {
                line: 0,
                message: format!(
                    "file of {} bytes exceeds the limit of {MAX_OBJ_BYTES}",
                    bytes.len()
                ),
            });
        }
        let mut mesh = ObjMesh {
            groups: vec![String::new()],
            ..Default::default()
        };
        let mut group = 0u32;
        for (line_idx, raw) in bytes.split(|&b| b == b'\n').enumerate() {
            let line_no = line_idx + 1;
            let err = |message: String| CoreError::Obj {
                line: line_no,
                message,
            };
            let text =
                std::str::from_utf8(raw).map_err(|_| err("line is not valid UTF-8".into()))?;
            let text = text.split('#').next().unwrap_or("").trim();
            if text.is_empty() {
                continue;
            }
            let mut tokens = text.split_ascii_whitespace();
            let Some(keyword) = tokens.next() else {
                continue;
            };
            match keyword {
                "v" => mesh.positions.push(parse_vec3(&mut tokens).map_err(err)?),
                "vn" => mesh.normals.push(parse_vec3(&mut tokens).map_err(err)?),
                "vt" => {
                    let u = parse_float(tokens.next(), "u").map_err(err)?;
                    let v = match tokens.next() {
                        Some(t) => parse_float(Some(t), "v").map_err(err)?,
                        None => 0.0,
                    };
                    mesh.texcoords.push(Vec2::new(u, v));
                }
                "f" => {
                    let corners = tokens
                        .map(|t| parse_corner(t, &mesh))
                        .collect::<std::result::Result<Vec<_>, String>>()
                        .map_err(err)?;
                    if corners.len() < 3 {
                        return Err(err(format!(
                            "face has {} corners; at least 3 are needed",
                            corners.len()
                        )));
                    }
                    mesh.faces.push(Face { corners, group });
                }
                "g" | "o" => {
                    let name = tokens.collect::<Vec<_>>().join(" ");
                    group = match mesh.groups.iter().position(|g| *g == name) {
                        Some(i) => i as u32,
                        None => {
                            mesh.groups.push(name);
                            (mesh.groups.len() - 1) as u32
                        }
                    };
                }
                _ => {}
            }
        }
        if mesh.positions.is_empty() {
            return Err(CoreError::Obj {
                line: 0,
                message: "no vertex positions found".into(),
            });
        }
        Ok(mesh)
    }

    /// Index of a group by name.
    pub fn group_index(&self, name: &str) -> Option<u32> {
        self.groups.iter().position(|g| g == name).map(|i| i as u32)
    }

    /// Fan-triangulated faces as position-index triples, optionally only those of one group.
    pub fn triangles(&self, group: Option<u32>) -> Vec<[u32; 3]> {
        let mut out = Vec::new();
        for face in self
            .faces
            .iter()
            .filter(|f| group.is_none_or(|g| f.group == g))
        {
            let c = &face.corners;
            for k in 1..c.len() - 1 {
                out.push([c[0].v, c[k].v, c[k + 1].v]);
            }
        }
        out
    }
}

fn parse_float(token: Option<&str>, what: &str) -> std::result::Result<f32, String> {
    let token = token.ok_or_else(|| format!("missing {what} coordinate"))?;
    let value: f32 = token
        .parse()
        .map_err(|_| format!("{what} coordinate {token:?} is not a number"))?;
    if !value.is_finite() {
        return Err(format!("{what} coordinate {token:?} is not finite"));
    }
    if value.abs() > MAX_COORDINATE {
        return Err(format!(
            "{what} coordinate {value} exceeds {MAX_COORDINATE}"
        ));
    }
    Ok(value)
}

fn parse_vec3<'a>(tokens: &mut impl Iterator<Item = &'a str>) -> std::result::Result<Vec3, String> {
    Ok(Vec3::new(
        parse_float(tokens.next(), "x")?,
        parse_float(tokens.next(), "y")?,
        parse_float(tokens.next(), "z")?,
    ))
}

fn resolve_index(token: &str, count: usize, what: &str) -> std::result::Result<u32, String> {
    let raw: i64 = token
        .parse()
        .map_err(|_| format!("{what} index {token:?} is not an integer"))?;
    let resolved = if raw > 0 {
        raw - 1
    } else if raw < 0 {
        count as i64 + raw
    } else {
        return Err(format!(
            "{what} index 0 is invalid (OBJ indices start at 1)"
        ));
    };
    if resolved < 0 || resolved >= count as i64 {
        return Err(format!("{what} index {raw} is out of range (have {count})"));
    }
    Ok(resolved as u32)
}

fn parse_corner(token: &str, mesh: &ObjMesh) -> std::result::Result<Corner, String> {
    let mut parts = token.split('/');
    let v = resolve_index(parts.next().unwrap_or(""), mesh.positions.len(), "vertex")?;
    let vt = match parts.next() {
        Some("") | None => None,
        Some(t) => Some(resolve_index(t, mesh.texcoords.len(), "texcoord")?),
    };
    let vn = match parts.next() {
        Some("") | None => None,
        Some(t) => Some(resolve_index(t, mesh.normals.len(), "normal")?),
    };
    Ok(Corner { v, vt, vn })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_all_index_forms_and_groups() {
        let text = b"# c\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n\
g a\nf 1 2 3\nf 1/1 2/2 3/3\ng b\nf 1//1 2//1 3//1 4//1\nf -4/-3/-1 -3/-2/-1 -2/-1/-1\n";
        let m = ObjMesh::parse(text).expect("parses");
        assert_eq!(m.positions.len(), 4);
        assert_eq!(m.faces.len(), 4);
        assert_eq!(m.groups, vec!["", "a", "b"]);
        assert_eq!(m.triangles(m.group_index("b")).len(), 3);
        assert_eq!(
            m.faces[3].corners[0],
            Corner {
                v: 0,
                vt: Some(0),
                vn: Some(0)
            }
        );
    }

    #[test]
    fn bad_bytes_name_the_line() {
        let cases: [(&[u8], usize, &str); 6] = [
            (b"v 0 0 0\nv 1 x 0\n", 2, "not a number"),
            (b"v 0 0 0\nv nan 0 0\n", 2, "not finite"),
            (b"v 0 0 0\nf 1 2 3\n", 2, "out of range"),
            (b"v 0 0 0\nv 0 0 1\nf 1 2\n", 3, "at least 3"),
            (b"v 0 0\n", 1, "missing z"),
            (b"v 0 0 0\n\xff\xfe\n", 2, "UTF-8"),
        ];
        for (bytes, line, needle) in cases {
            let err = ObjMesh::parse(bytes).expect_err("must fail");
            let text = err.to_string();
            assert!(text.contains(&format!("line {line}")), "{text}");
            assert!(text.contains(needle), "{text}");
        }
        assert!(ObjMesh::parse(b"").is_err());
        assert!(ObjMesh::parse(b"f 0 0 0\n").is_err());
    }
}

//! Users' own meshes: OBJ or STL bytes become a [`SourceMesh`] with convex parts.
//!
//! Parsing works on bytes the caller has read, so `sim` does no I/O; every error names the
//! file it came from.

use std::io::Cursor;

use nalgebra::Point3;
use parry3d::transformation::vhacd::{VHACD, VHACDParameters};

use crate::mesh::{ConvexPart, Mesh};
use crate::objects::SourceMesh;

#[derive(Debug, thiserror::Error)]
#[error("mesh file {file}: {reason}")]
pub struct ImportError {
    pub file: String,
    pub reason: String,
}

fn err(file: &str, reason: impl Into<String>) -> ImportError {
    ImportError { file: file.to_string(), reason: reason.into() }
}

/// The file kinds understood, by extension (case-insensitive).
pub fn is_mesh_file(name: &str) -> bool {
    let l = name.to_ascii_lowercase();
    l.ends_with(".obj") || l.ends_with(".stl")
}

/// Parses one mesh file's bytes into an object source mesh with convex parts; `name` is used
/// for the kind and in errors.
pub fn parse(name: &str, bytes: &[u8]) -> Result<SourceMesh, ImportError> {
    let mesh = parse_mesh(name, bytes)?;
    let parts = decompose(&mesh);
    if parts.is_empty() {
        return Err(err(name, "the mesh has no volume (convex decomposition is empty)"));
    }
    Ok(SourceMesh { name: name.to_string(), mesh, parts })
}

/// Parses and validates one mesh file's bytes (no convex decomposition).
pub fn parse_mesh(name: &str, bytes: &[u8]) -> Result<Mesh, ImportError> {
    let lower = name.to_ascii_lowercase();
    let mesh = if lower.ends_with(".obj") {
        parse_obj(name, bytes)?
    } else if lower.ends_with(".stl") {
        parse_stl(name, bytes)?
    } else {
        return Err(err(name, "unknown mesh format (expected .obj or .stl)"));
    };
    validate(name, &mesh)?;
    Ok(mesh)
}

fn parse_obj(name: &str, bytes: &[u8]) -> Result<Mesh, ImportError> {
    let opts = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
    let (models, _) = tobj::load_obj_buf(&mut Cursor::new(bytes), &opts, |_| {
        // Materials do not matter for geometry; a missing .mtl is not an error.
        Ok((Vec::new(), Default::default()))
    })
    .map_err(|e| err(name, format!("not a valid OBJ file: {e}")))?;
    let mut mesh = Mesh::default();
    for m in models {
        let p = &m.mesh.positions;
        if p.len() % 3 != 0 || m.mesh.indices.len() % 3 != 0 {
            return Err(err(name, "malformed vertex or face list"));
        }
        let part = Mesh {
            vertices: p.chunks_exact(3).map(|c| Point3::new(c[0] as f64, c[1] as f64, c[2] as f64)).collect(),
            triangles: m.mesh.indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        };
        mesh.append(&part);
    }
    Ok(mesh)
}

fn parse_stl(name: &str, bytes: &[u8]) -> Result<Mesh, ImportError> {
    let m = stl_io::read_stl(&mut Cursor::new(bytes))
        .map_err(|e| err(name, format!("not a valid STL file: {e}")))?;
    let vertices = m.vertices.iter().map(|v| Point3::new(v[0] as f64, v[1] as f64, v[2] as f64)).collect();
    let mut triangles = Vec::with_capacity(m.faces.len());
    for f in &m.faces {
        let t = f.vertices;
        triangles.push([t[0] as u32, t[1] as u32, t[2] as u32]);
    }
    Ok(Mesh { vertices, triangles })
}

fn validate(name: &str, m: &Mesh) -> Result<(), ImportError> {
    if m.triangles.is_empty() {
        return Err(err(name, "the mesh has no triangles"));
    }
    if let Some(i) = m.vertices.iter().position(|v| !v.coords.iter().all(|c| c.is_finite())) {
        return Err(err(name, format!("vertex {i} is not finite")));
    }
    let n = m.vertices.len() as u32;
    if let Some(t) = m.triangles.iter().position(|t| t.iter().any(|&i| i >= n)) {
        return Err(err(name, format!("triangle {t} refers to a vertex that does not exist")));
    }
    let (lo, hi) = m.bounds();
    if (hi - lo).max() <= 0.0 {
        return Err(err(name, "the mesh is degenerate (zero extent)"));
    }
    Ok(())
}

/// Convex decomposition (parry's V-HACD) at a resolution that keeps imports fast. The mesh is
/// normalised first so that the voxel grid does not depend on the file's units.
fn decompose(m: &Mesh) -> Vec<ConvexPart> {
    let (lo, hi) = m.bounds();
    let centre = nalgebra::center(&lo, &hi);
    let scale = (hi - lo).max();
    let pts: Vec<_> =
        m.vertices.iter().map(|v| crate::geometry::point(&Point3::from((v - centre) / scale))).collect();
    let params = VHACDParameters { resolution: 48, max_convex_hulls: 16, ..Default::default() };
    let d = VHACD::decompose(&params, &pts, &m.triangles, true);
    d.compute_exact_convex_hulls(&pts, &m.triangles)
        .into_iter()
        .filter(|(v, _)| v.len() >= 4)
        .map(|(v, _)| ConvexPart {
            points: v.into_iter().map(|p| centre + crate::geometry::from_vec(p) * scale).collect(),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
        f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n";

    #[test]
    fn obj_cube_imports_with_parts() {
        let s = parse("cube.obj", CUBE_OBJ.as_bytes()).unwrap();
        assert_eq!(s.mesh.triangles.len(), 12);
        assert!((s.mesh.properties().volume - 1.0).abs() < 1e-9);
        assert!(!s.parts.is_empty());
    }

    #[test]
    fn binary_stl_round_trip() {
        let tri = |a: [f32; 3], b: [f32; 3], c: [f32; 3]| stl_io::Triangle {
            normal: stl_io::Normal::new([0.0, 0.0, 0.0]),
            vertices: [stl_io::Vertex::new(a), stl_io::Vertex::new(b), stl_io::Vertex::new(c)],
        };
        let (o, x, y, z) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]);
        let tris = [tri(o, y, x), tri(o, x, z), tri(o, z, y), tri(x, y, z)];
        let mut bytes = Vec::new();
        stl_io::write_stl(&mut bytes, tris.iter()).unwrap();
        let s = parse("tet.STL", &bytes).unwrap();
        assert_eq!(s.mesh.triangles.len(), 4);
        assert!((s.mesh.properties().volume - 1.0 / 6.0).abs() < 1e-6);
    }

    #[test]
    fn broken_files_name_the_file() {
        let e = parse("broken.obj", b"v 0 0 0\nf 1 2 3\n").unwrap_err();
        assert!(e.to_string().contains("broken.obj"), "{e}");
        let e = parse("junk.stl", b"solid x\nfacet nonsense").unwrap_err();
        assert!(e.to_string().contains("junk.stl"), "{e}");
        let e = parse("empty.obj", b"# nothing\n").unwrap_err();
        assert!(e.to_string().contains("no triangles"), "{e}");
        let e = parse("mesh.ply", b"ply").unwrap_err();
        assert!(e.to_string().contains("mesh.ply"), "{e}");
    }
}

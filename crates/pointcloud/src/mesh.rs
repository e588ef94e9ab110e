//! Triangle meshes: OFF, PLY (with a face element) and OBJ readers.
//! Polygons are fan-triangulated; degenerate faces (repeated indices) are kept
//! out, since they have no surface to sample or measure.

use std::path::Path;

use thiserror::Error;

use crate::ply::{PlyError, ReadLimits, read_ply};

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriangleMesh {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

#[derive(Debug, Error)]
pub enum MeshError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("unknown mesh format for '{0}' (expected .off, .ply or .obj)")]
    UnknownFormat(String),
    #[error("line {line}: {message}")]
    Parse { line: usize, message: String },
    #[error(transparent)]
    Ply(#[from] PlyError),
    #[error("face {face} refers to vertex {index}, but there are {count} vertices")]
    BadIndex {
        face: usize,
        index: i64,
        count: usize,
    },
    #[error("the mesh has no triangles")]
    NoTriangles,
    #[error("vertex {0} has a non-finite coordinate")]
    NonFinite(usize),
}

impl TriangleMesh {
    /// Loads a mesh by file extension (`.off`, `.ply`, `.obj`, case-insensitive).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, MeshError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| MeshError::Io {
            path: shown.clone(),
            source,
        })?;
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        match ext.as_str() {
            "off" => Self::parse_off(&String::from_utf8_lossy(&bytes)),
            "obj" => Self::parse_obj(&String::from_utf8_lossy(&bytes)),
            "ply" => Self::from_ply(&bytes),
            _ => Err(MeshError::UnknownFormat(shown)),
        }
    }

    /// Surface area of each triangle.
    pub fn triangle_areas(&self) -> Vec<f64> {
        self.triangles
            .iter()
            .map(|t| triangle_area(&self.corners(t)))
            .collect()
    }

    pub fn corners(&self, t: &[u32; 3]) -> [[f64; 3]; 3] {
        [
            self.vertices[t[0] as usize],
            self.vertices[t[1] as usize],
            self.vertices[t[2] as usize],
        ]
    }

    /// OFF, with the variants seen in the wild: comment lines (also before the
    /// keyword), `COFF`/`NOFF`/`CNOFF`/`4OFF` headers with extra per-vertex
    /// values, counts on the keyword line, polygons of any size with optional
    /// face colours.
    pub fn parse_off(text: &str) -> Result<Self, MeshError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or("").trim()))
            .filter(|(_, l)| !l.is_empty());
        let (first_no, first) = lines.next().ok_or(MeshError::Parse {
            line: 1,
            message: "empty file".into(),
        })?;
        let mut first_tokens = first.split_ascii_whitespace().peekable();
        let mut homogeneous = false;
        if let Some(kw) = first_tokens.peek().copied().filter(|t| t.ends_with("OFF")) {
            homogeneous = kw.trim_start_matches(['S', 'T', 'C', 'N']).starts_with('4');
            first_tokens.next();
        }
        let rest: Vec<&str> = first_tokens.collect();
        let (counts_no, counts): (usize, Vec<&str>) = if rest.is_empty() {
            let (n, l) = lines.next().ok_or(MeshError::Parse {
                line: first_no,
                message: "missing counts".into(),
            })?;
            (n, l.split_ascii_whitespace().collect())
        } else {
            (first_no, rest)
        };
        let parse_count = |s: Option<&&str>| -> Result<usize, MeshError> {
            s.and_then(|s| s.parse().ok()).ok_or(MeshError::Parse {
                line: counts_no,
                message: "expected '<vertices> <faces> [<edges>]'".into(),
            })
        };
        let nv = parse_count(counts.first())?;
        let nf = parse_count(counts.get(1))?;
        // Every vertex and face needs a line: refuse counts the text cannot hold.
        if nv.saturating_add(nf) > text.len() {
            return Err(MeshError::Parse {
                line: counts_no,
                message: format!("counts {nv} + {nf} exceed the file size"),
            });
        }
        let mut vertices = Vec::with_capacity(nv);
        for _ in 0..nv {
            let (no, l) = lines.next().ok_or(MeshError::Parse {
                line: counts_no,
                message: "fewer vertices than declared".into(),
            })?;
            let vals = numbers(l, no)?;
            if vals.len() < 3 + usize::from(homogeneous) {
                return Err(MeshError::Parse {
                    line: no,
                    message: "a vertex needs three coordinates".into(),
                });
            }
            let w = if homogeneous { vals[3] } else { 1.0 };
            vertices.push([vals[0] / w, vals[1] / w, vals[2] / w]);
        }
        let mut polygons = Vec::with_capacity(nf);
        for _ in 0..nf {
            let (no, l) = lines.next().ok_or(MeshError::Parse {
                line: counts_no,
                message: "fewer faces than declared".into(),
            })?;
            let mut toks = l.split_ascii_whitespace();
            let n: usize = toks
                .next()
                .and_then(|t| t.parse().ok())
                .ok_or(MeshError::Parse {
                    line: no,
                    message: "expected a vertex count".into(),
                })?;
            let idx: Vec<i64> = toks
                .take(n)
                .map(|t| t.parse::<i64>())
                .collect::<Result<_, _>>()
                .map_err(|_| MeshError::Parse {
                    line: no,
                    message: "invalid vertex index".into(),
                })?;
            if idx.len() != n {
                return Err(MeshError::Parse {
                    line: no,
                    message: format!("face declares {n} vertices, has {}", idx.len()),
                });
            }
            polygons.push(idx);
        }
        Self::from_polygons(vertices, polygons)
    }

    /// Wavefront OBJ: `v` and `f` lines (`f 1/2/3 …`, negative indices relative to the end).
    pub fn parse_obj(text: &str) -> Result<Self, MeshError> {
        let mut vertices = Vec::new();
        let mut polygons = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let no = i + 1;
            let line = line.split('#').next().unwrap_or("");
            let mut toks = line.split_ascii_whitespace();
            match toks.next() {
                Some("v") => {
                    let vals = numbers(&toks.collect::<Vec<_>>().join(" "), no)?;
                    if vals.len() < 3 {
                        return Err(MeshError::Parse {
                            line: no,
                            message: "a vertex needs three coordinates".into(),
                        });
                    }
                    vertices.push([vals[0], vals[1], vals[2]]);
                }
                Some("f") => {
                    let mut poly = Vec::new();
                    for t in toks {
                        let first = t.split('/').next().unwrap_or("");
                        let v: i64 = first.parse().map_err(|_| MeshError::Parse {
                            line: no,
                            message: format!("invalid face index '{t}'"),
                        })?;
                        let v = match v {
                            0 => {
                                return Err(MeshError::Parse {
                                    line: no,
                                    message: "OBJ indices start at 1".into(),
                                });
                            }
                            v if v < 0 => vertices.len() as i64 + v,
                            v => v - 1,
                        };
                        poly.push(v);
                    }
                    polygons.push(poly);
                }
                _ => {}
            }
        }
        Self::from_polygons(vertices, polygons)
    }

    /// A PLY file with a `face` element (`vertex_indices` or `vertex_index`).
    pub fn from_ply(bytes: &[u8]) -> Result<Self, MeshError> {
        let cloud = read_ply(
            bytes,
            &ReadLimits {
                max_bytes: usize::MAX,
                max_points: usize::MAX,
                ..Default::default()
            },
        )?;
        let face = cloud
            .elements
            .iter()
            .find(|e| e.name == "face")
            .ok_or(MeshError::NoTriangles)?;
        let rows = face
            .list_rows("vertex_indices")
            .or_else(|| face.list_rows("vertex_index"))
            .ok_or(MeshError::Parse {
                line: 0,
                message: "face element has no vertex_indices list".into(),
            })?;
        let polygons = rows
            .map(|r| r.into_iter().map(|v| v as i64).collect())
            .collect();
        Self::from_polygons(cloud.positions, polygons)
    }

    fn from_polygons(vertices: Vec<[f64; 3]>, polygons: Vec<Vec<i64>>) -> Result<Self, MeshError> {
        if let Some(i) = vertices
            .iter()
            .position(|v| v.iter().any(|c| !c.is_finite()))
        {
            return Err(MeshError::NonFinite(i));
        }
        let count = vertices.len();
        let mut triangles = Vec::new();
        for (face, poly) in polygons.iter().enumerate() {
            for &index in poly {
                if index < 0 || index as usize >= count {
                    return Err(MeshError::BadIndex { face, index, count });
                }
            }
            for k in 1..poly.len().saturating_sub(1) {
                let t = [poly[0] as u32, poly[k] as u32, poly[k + 1] as u32];
                if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                    triangles.push(t);
                }
            }
        }
        if triangles.is_empty() {
            return Err(MeshError::NoTriangles);
        }
        Ok(Self {
            vertices,
            triangles,
        })
    }
}

fn numbers(line: &str, no: usize) -> Result<Vec<f64>, MeshError> {
    line.split_ascii_whitespace()
        .map(|t| t.parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| MeshError::Parse {
            line: no,
            message: format!("invalid number in '{line}'"),
        })
}

pub fn triangle_area(c: &[[f64; 3]; 3]) -> f64 {
    let u = sub(&c[1], &c[0]);
    let v = sub(&c[2], &c[0]);
    let x = cross(&u, &v);
    0.5 * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
}

#[inline]
pub(crate) fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub(crate) fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub(crate) fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_variants() {
        let off = "# a comment first\nOFF\n4 2 0\n\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3 255 0 0\n3 0 0 1\n";
        let m = TriangleMesh::parse_off(off).unwrap();
        assert_eq!(m.vertices.len(), 4);
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        let coff = "COFF 3 1 0\n0 0 0 1 2 3 255\n1 0 0 1 2 3 255\n0 1 0 1 2 3 255\n3 0 1 2\n";
        let m = TriangleMesh::parse_off(coff).unwrap();
        assert!((m.triangle_areas()[0] - 0.5).abs() < 1e-12);
        let homog = "4OFF\n3 1 0\n0 0 0 2\n2 0 0 2\n0 2 0 2\n3 0 1 2\n";
        assert_eq!(
            TriangleMesh::parse_off(homog).unwrap().vertices[1],
            [1.0, 0.0, 0.0]
        );
        assert!(matches!(
            TriangleMesh::parse_off("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"),
            Err(MeshError::BadIndex { index: 7, .. })
        ));
        assert!(matches!(
            TriangleMesh::parse_off("OFF\n999999999 1 0\n0 0 0\n"),
            Err(MeshError::Parse { .. })
        ));
        assert!(TriangleMesh::parse_off("OFF\n3 1 0\n0 0 0\n1 0 0\n").is_err());
    }

    #[test]
    fn obj_with_slashes_and_negative_indices() {
        let obj =
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/3\nf -4//1 -2//1 -1//1\n";
        let m = TriangleMesh::parse_obj(obj).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn ply_faces() {
        let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar uint vertex_index\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        let m = TriangleMesh::from_ply(ply.as_bytes()).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
    }
}

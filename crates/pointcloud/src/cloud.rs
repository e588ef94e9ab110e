//! The point cloud: f64 positions plus every other part of the source file
//! (vertex properties, other elements, comments) kept as it was read.
//!
//! Storage is struct-of-arrays: each property is one column of little-endian
//! values of its declared type, so a million-point cloud with ten properties is
//! ten flat buffers rather than a million maps.

use crate::ply::types::{ScalarType, Spelling, TypeName};

/// Encoding of a PLY body.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

impl Encoding {
    pub fn as_str(self) -> &'static str {
        match self {
            Encoding::Ascii => "ascii",
            Encoding::BinaryLittleEndian => "binary_little_endian",
            Encoding::BinaryBigEndian => "binary_big_endian",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "ascii" => Some(Encoding::Ascii),
            "binary_little_endian" => Some(Encoding::BinaryLittleEndian),
            "binary_big_endian" => Some(Encoding::BinaryBigEndian),
            _ => None,
        }
    }
}

/// Line terminator used by the header (and an ASCII body).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineEnding {
    Lf,
    CrLf,
}

impl LineEnding {
    pub fn as_str(self) -> &'static str {
        match self {
            LineEnding::Lf => "\n",
            LineEnding::CrLf => "\r\n",
        }
    }
}

/// A `comment` or `obj_info` header line, anchored after a number of
/// structural (`element` / `property`) lines so it is written back in place.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaLine {
    pub kind: MetaKind,
    /// Text after the keyword and its separating space, verbatim.
    pub text: String,
    /// How many `element`/`property` lines precede this line in the header.
    pub after_structural_lines: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MetaKind {
    Comment,
    ObjInfo,
}

/// The declared shape of a property.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PropertyKind {
    Scalar(TypeName),
    List { count: TypeName, item: TypeName },
}

/// The values of one property, one entry per element row.
#[derive(Clone, Debug, PartialEq)]
pub enum Column {
    /// One of x/y/z of the vertex element: values live in `PointCloud::positions`.
    Position(usize),
    /// Little-endian values of the property's scalar type, `count × size` bytes.
    Scalar(Vec<u8>),
    /// Per-row lengths and the concatenated little-endian items.
    List { lengths: Vec<u32>, items: Vec<u8> },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Property {
    pub name: String,
    pub kind: PropertyKind,
    pub column: Column,
}

impl Property {
    /// A scalar property's value at `row`, as f64 (`None` for lists and positions).
    pub fn scalar_f64(&self, row: usize) -> Option<f64> {
        match (&self.kind, &self.column) {
            (PropertyKind::Scalar(t), Column::Scalar(bytes)) => {
                let n = t.scalar.size();
                bytes
                    .get(row * n..row * n + n)
                    .map(|b| t.scalar.decode_f64(b))
            }
            _ => None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Element {
    pub name: String,
    pub count: usize,
    pub properties: Vec<Property>,
}

impl Element {
    pub fn property(&self, name: &str) -> Option<&Property> {
        self.properties.iter().find(|p| p.name == name)
    }

    /// Iterates the rows of a list property as f64 values.
    pub fn list_rows<'a>(&'a self, name: &str) -> Option<impl Iterator<Item = Vec<f64>> + 'a> {
        let p = self.property(name)?;
        let (PropertyKind::List { item, .. }, Column::List { lengths, items }) =
            (&p.kind, &p.column)
        else {
            return None;
        };
        let size = item.scalar.size();
        let scalar = item.scalar;
        let mut offset = 0usize;
        Some(lengths.iter().map(move |&len| {
            let len = len as usize;
            let row = items[offset..offset + len * size]
                .chunks_exact(size)
                .map(|b| scalar.decode_f64(b))
                .collect();
            offset += len * size;
            row
        }))
    }
}

/// A point cloud with everything its file carried besides the positions.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud {
    /// Vertex positions in f64, in file order. The source of truth for x/y/z.
    pub positions: Vec<[f64; 3]>,
    pub encoding: Encoding,
    /// The version token of the `format` line (`1.0`).
    pub version: String,
    pub line_ending: LineEnding,
    pub meta: Vec<MetaLine>,
    pub elements: Vec<Element>,
    /// Index of the `vertex` element in `elements`.
    pub vertex_element: usize,
}

impl PointCloud {
    /// A cloud with only float32 x/y/z, written as binary little endian.
    pub fn from_positions(positions: Vec<[f64; 3]>) -> Self {
        Self::from_positions_typed(positions, TypeName::new(ScalarType::F32, Spelling::Classic))
    }

    /// A cloud with only x/y/z of the given type, written as binary little endian.
    pub fn from_positions_typed(positions: Vec<[f64; 3]>, ty: TypeName) -> Self {
        let properties = ["x", "y", "z"]
            .iter()
            .enumerate()
            .map(|(axis, name)| Property {
                name: (*name).to_string(),
                kind: PropertyKind::Scalar(ty),
                column: Column::Position(axis),
            })
            .collect();
        let count = positions.len();
        Self {
            positions,
            encoding: Encoding::BinaryLittleEndian,
            version: "1.0".into(),
            line_ending: LineEnding::Lf,
            meta: Vec::new(),
            elements: vec![Element {
                name: "vertex".into(),
                count,
                properties,
            }],
            vertex_element: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn vertex(&self) -> &Element {
        &self.elements[self.vertex_element]
    }

    /// The vertex element's properties other than x/y/z.
    pub fn attributes(&self) -> impl Iterator<Item = &Property> {
        self.vertex()
            .properties
            .iter()
            .filter(|p| !matches!(p.column, Column::Position(_)))
    }

    /// Appends a scalar vertex attribute. `values` holds `len()` little-endian values.
    pub fn push_attribute(
        &mut self,
        name: &str,
        ty: TypeName,
        values: Vec<u8>,
    ) -> Result<(), String> {
        if values.len() != self.len() * ty.scalar.size() {
            return Err(format!(
                "attribute '{name}' has {} bytes, expected {} ({} points × {} bytes)",
                values.len(),
                self.len() * ty.scalar.size(),
                self.len(),
                ty.scalar.size()
            ));
        }
        if self.vertex().property(name).is_some() {
            return Err(format!("attribute '{name}' appears twice"));
        }
        let vertex_element = self.vertex_element;
        self.elements[vertex_element].properties.push(Property {
            name: name.to_string(),
            kind: PropertyKind::Scalar(ty),
            column: Column::Scalar(values),
        });
        Ok(())
    }

    /// Sets a scalar vertex property at the rows where `rows` is true, adding
    /// it as `ty` (other rows `fill`) if the vertex element has none.
    pub fn set_scalar(
        &mut self,
        name: &str,
        ty: TypeName,
        fill: f64,
        rows: &[bool],
        value: f64,
    ) -> Result<(), String> {
        let n = self.len();
        let ve = self.vertex_element;
        if self.vertex().property(name).is_none() {
            let mut values = Vec::with_capacity(n * ty.scalar.size());
            for _ in 0..n {
                ty.scalar.encode_f64(fill, &mut values);
            }
            self.push_attribute(name, ty, values)?;
        }
        let prop = self.elements[ve]
            .properties
            .iter_mut()
            .find(|p| p.name == name)
            .expect("present");
        let (PropertyKind::Scalar(t), Column::Scalar(bytes)) = (&prop.kind, &mut prop.column)
        else {
            return Err(format!("'{name}' is not a scalar property"));
        };
        let size = t.scalar.size();
        let mut one = Vec::with_capacity(8);
        t.scalar.encode_f64(value, &mut one);
        for (row, _) in rows.iter().enumerate().filter(|(_, f)| **f) {
            bytes[row * size..row * size + size].copy_from_slice(&one);
        }
        Ok(())
    }

    /// Keeps the vertices where `keep` is true, in order. Refused when another
    /// element (faces, edges) could index the vertices.
    pub fn retain_vertices(&mut self, keep: &[bool]) -> Result<(), String> {
        assert_eq!(keep.len(), self.len(), "one flag per vertex");
        if self.elements.len() > 1 {
            return Err(format!(
                "the file has '{}' elements besides the vertices, whose indices removing points would break",
                self.elements
                    .iter()
                    .filter(|e| e.name != "vertex")
                    .map(|e| e.name.as_str())
                    .collect::<Vec<_>>()
                    .join("', '")
            ));
        }
        let ve = self.vertex_element;
        for prop in &mut self.elements[ve].properties {
            match (&prop.kind, &mut prop.column) {
                (PropertyKind::Scalar(t), Column::Scalar(bytes)) => {
                    let size = t.scalar.size();
                    let mut kept = Vec::with_capacity(bytes.len());
                    for (row, _) in keep.iter().enumerate().filter(|(_, k)| **k) {
                        kept.extend_from_slice(&bytes[row * size..row * size + size]);
                    }
                    *bytes = kept;
                }
                (PropertyKind::List { item, .. }, Column::List { lengths, items }) => {
                    let size = item.scalar.size();
                    let (mut l2, mut i2) = (Vec::new(), Vec::new());
                    let mut at = 0;
                    for (row, &len) in lengths.iter().enumerate() {
                        let bytes = len as usize * size;
                        if keep[row] {
                            l2.push(len);
                            i2.extend_from_slice(&items[at..at + bytes]);
                        }
                        at += bytes;
                    }
                    *lengths = l2;
                    *items = i2;
                }
                _ => {}
            }
        }
        let mut row = 0;
        self.positions.retain(|_| {
            row += 1;
            keep[row - 1]
        });
        self.elements[ve].count = self.positions.len();
        Ok(())
    }

    /// The declared type of the x/y/z properties (x's; all three are checked at read).
    pub fn position_type(&self) -> TypeName {
        self.vertex()
            .properties
            .iter()
            .find_map(|p| match (p.column.clone(), p.kind) {
                (Column::Position(_), PropertyKind::Scalar(t)) => Some(t),
                _ => None,
            })
            .unwrap_or(TypeName::new(ScalarType::F32, Spelling::Classic))
    }

    /// The axis-aligned bounding box (min, max); `None` for an empty cloud.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        bounds(&self.positions)
    }
}

/// Axis-aligned bounding box of a set of points.
pub fn bounds(points: &[[f64; 3]]) -> Option<([f64; 3], [f64; 3])> {
    let first = *points.first()?;
    let mut lo = first;
    let mut hi = first;
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    Some((lo, hi))
}

/// The normalisation the field uses everywhere: centre = bounding-box centre,
/// scale = largest distance from that centre (the bounding-sphere radius).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnitSphere {
    pub centre: [f64; 3],
    pub radius: f64,
}

impl UnitSphere {
    /// `None` for an empty set. A radius of zero (all points equal) is kept as
    /// 1 so that normalising is the identity shift rather than a division by zero.
    pub fn of(points: &[[f64; 3]]) -> Option<Self> {
        let (lo, hi) = bounds(points)?;
        let centre = [
            (lo[0] + hi[0]) / 2.0,
            (lo[1] + hi[1]) / 2.0,
            (lo[2] + hi[2]) / 2.0,
        ];
        let r2 = points
            .iter()
            .map(|p| dist2(p, &centre))
            .fold(0.0f64, f64::max);
        let radius = if r2 > 0.0 { r2.sqrt() } else { 1.0 };
        Some(Self { centre, radius })
    }

    pub fn apply(&self, p: &[f64; 3]) -> [f64; 3] {
        [
            (p[0] - self.centre[0]) / self.radius,
            (p[1] - self.centre[1]) / self.radius,
            (p[2] - self.centre[2]) / self.radius,
        ]
    }

    pub fn apply_all(&self, points: &[[f64; 3]]) -> Vec<[f64; 3]> {
        points.iter().map(|p| self.apply(p)).collect()
    }

    pub fn invert(&self, p: &[f64; 3]) -> [f64; 3] {
        [
            p[0] * self.radius + self.centre[0],
            p[1] * self.radius + self.centre[1],
            p[2] * self.radius + self.centre[2],
        ]
    }
}

/// Squared distance from `p` to the axis-aligned box [lo, hi] (0 inside).
pub fn box_dist2(p: &[f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> f64 {
    let mut d = 0.0;
    for a in 0..3 {
        let e = (lo[a] - p[a]).max(0.0).max(p[a] - hi[a]);
        d += e * e;
    }
    d
}

#[inline]
pub fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_sphere_maps_into_the_unit_ball() {
        let pts = vec![[10.0, 0.0, 0.0], [12.0, 2.0, 0.0], [11.0, 1.0, 4.0]];
        let n = UnitSphere::of(&pts).unwrap();
        assert_eq!(n.centre, [11.0, 1.0, 2.0]);
        let mapped = n.apply_all(&pts);
        let max = mapped
            .iter()
            .map(|p| dist2(p, &[0.0; 3]))
            .fold(0.0, f64::max);
        assert!((max - 1.0).abs() < 1e-12);
        let back = n.invert(&mapped[1]);
        assert!(dist2(&back, &pts[1]) < 1e-20);
    }

    #[test]
    fn degenerate_cloud_has_unit_radius() {
        let n = UnitSphere::of(&[[1.0, 1.0, 1.0]; 3]).unwrap();
        assert_eq!(n.radius, 1.0);
        assert!(UnitSphere::of(&[]).is_none());
    }

    #[test]
    fn attributes_are_length_checked() {
        let mut c = PointCloud::from_positions(vec![[0.0; 3]; 4]);
        let t = TypeName::new(ScalarType::U8, Spelling::Classic);
        assert!(c.push_attribute("red", t, vec![1, 2, 3]).is_err());
        c.push_attribute("red", t, vec![1, 2, 3, 4]).unwrap();
        assert!(c.push_attribute("red", t, vec![1, 2, 3, 4]).is_err());
        assert_eq!(c.attributes().count(), 1);
        assert_eq!(c.vertex().property("red").unwrap().scalar_f64(2), Some(3.0));
    }

    #[test]
    fn scalars_are_set_and_vertices_removed() {
        let mut c = PointCloud::from_positions((0..5).map(|i| [i as f64, 0.0, 0.0]).collect());
        let t = TypeName::new(ScalarType::U8, Spelling::Classic);
        let rows = [false, true, false, true, false];
        c.set_scalar("classification", t, 0.0, &rows, 7.0).unwrap();
        let class =
            |c: &PointCloud, i| c.vertex().property("classification").unwrap().scalar_f64(i);
        assert_eq!((class(&c, 0), class(&c, 1)), (Some(0.0), Some(7.0)));
        c.retain_vertices(&[true, false, true, false, true])
            .unwrap();
        assert_eq!(
            c.positions,
            vec![[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
        );
        assert_eq!((c.vertex().count, class(&c, 1)), (3, Some(0.0)));
        c.elements.push(Element {
            name: "face".into(),
            count: 0,
            properties: vec![],
        });
        assert!(c.retain_vertices(&[true; 3]).is_err());
    }
}

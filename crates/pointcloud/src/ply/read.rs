//! PLY reader over a complete byte buffer, with limits enforced before any
//! allocation that a header could inflate.

use super::error::PlyError;
use super::types::TypeName;
use crate::cloud::{
    Column, Element, Encoding, LineEnding, MetaKind, MetaLine, PointCloud, Property, PropertyKind,
};

/// Limits enforced while reading.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReadLimits {
    /// Largest accepted input, header and body together.
    pub max_bytes: usize,
    /// Largest accepted header, `end_header` line included.
    pub max_header_bytes: usize,
    /// Largest accepted vertex count.
    pub max_points: usize,
}

impl Default for ReadLimits {
    fn default() -> Self {
        Self {
            max_bytes: 1 << 30,
            max_header_bytes: 64 << 10,
            max_points: 20_000_000,
        }
    }
}

struct Header {
    encoding: Encoding,
    version: String,
    line_ending: LineEnding,
    meta: Vec<MetaLine>,
    elements: Vec<Element>,
    body_offset: usize,
}

/// Reads a PLY point cloud (or mesh: every element is kept). The vertex
/// element must have finite scalar x, y, z and at least one row.
pub fn read_ply(data: &[u8], limits: &ReadLimits) -> Result<PointCloud, PlyError> {
    if data.len() > limits.max_bytes {
        return Err(PlyError::TooLarge {
            len: data.len(),
            limit: limits.max_bytes,
        });
    }
    let header = parse_header(data, limits)?;
    let vertex_element = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or(PlyError::NoVertexElement)?;
    for (axis, name) in ['x', 'y', 'z'].into_iter().enumerate() {
        let has = header.elements[vertex_element]
            .properties
            .iter()
            .any(|p| p.column == Column::Position(axis));
        if !has {
            return Err(PlyError::MissingPosition(name));
        }
    }
    let vertex_count = header.elements[vertex_element].count;
    if vertex_count as u64 > limits.max_points as u64 {
        return Err(PlyError::TooManyPoints {
            count: vertex_count as u64,
            limit: limits.max_points,
        });
    }
    check_declared_size(&header, data.len())?;
    if vertex_count == 0 {
        return Err(PlyError::EmptyCloud);
    }

    let mut positions = vec![[0.0f64; 3]; vertex_count];
    let mut elements = header.elements;
    let body = Body {
        data,
        pos: header.body_offset,
    };
    match header.encoding {
        Encoding::Ascii => read_ascii(body, &mut elements, vertex_element, &mut positions)?,
        Encoding::BinaryLittleEndian => {
            read_binary(body, false, &mut elements, vertex_element, &mut positions)?
        }
        Encoding::BinaryBigEndian => {
            read_binary(body, true, &mut elements, vertex_element, &mut positions)?
        }
    }
    for (index, p) in positions.iter().enumerate() {
        for (axis, &value) in p.iter().enumerate() {
            if !value.is_finite() {
                return Err(PlyError::NonFinite {
                    index,
                    axis: ['x', 'y', 'z'][axis],
                    value,
                });
            }
        }
    }
    Ok(PointCloud {
        positions,
        encoding: header.encoding,
        version: header.version,
        line_ending: header.line_ending,
        meta: header.meta,
        elements,
        vertex_element,
    })
}

fn parse_header(data: &[u8], limits: &ReadLimits) -> Result<Header, PlyError> {
    let window = &data[..data.len().min(limits.max_header_bytes)];
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut line_ending = LineEnding::Lf;
    let mut encoding: Option<(Encoding, String)> = None;
    let mut meta = Vec::new();
    let mut elements: Vec<Element> = Vec::new();
    let mut structural = 0usize;

    loop {
        let Some(nl) = window[pos..].iter().position(|&b| b == b'\n') else {
            return Err(if data.len() > limits.max_header_bytes {
                PlyError::HeaderTooLarge {
                    limit: limits.max_header_bytes,
                }
            } else {
                PlyError::UnterminatedHeader { offset: data.len() }
            });
        };
        let raw = &window[pos..pos + nl];
        pos += nl + 1;
        line_no += 1;
        // The first line decides the line ending; in a file of LF lines a
        // carriage return before a newline is the line's own (a comment's
        // text keeps it, and gets it back on write).
        let raw = match raw.strip_suffix(b"\r") {
            Some(r) if line_no == 1 || line_ending == LineEnding::CrLf => {
                line_ending = LineEnding::CrLf;
                r
            }
            _ => raw,
        };
        let err = |message: String| PlyError::Header {
            line: line_no,
            message,
        };
        if line_no == 1 {
            if raw != b"ply" {
                return Err(PlyError::NotPly);
            }
            continue;
        }
        let line = std::str::from_utf8(raw).map_err(|_| err("not ASCII text".into()))?;
        let mut tokens = line.split_ascii_whitespace();
        let Some(keyword) = tokens.next() else {
            continue;
        };
        match keyword {
            "format" => {
                if encoding.is_some() {
                    return Err(err("second 'format' line".into()));
                }
                let (Some(enc), Some(version), None) =
                    (tokens.next(), tokens.next(), tokens.next())
                else {
                    return Err(err("expected 'format <encoding> <version>'".into()));
                };
                let enc =
                    Encoding::parse(enc).ok_or_else(|| err(format!("unknown encoding '{enc}'")))?;
                encoding = Some((enc, version.to_string()));
            }
            "comment" | "obj_info" => {
                let text = line.trim_start()[keyword.len()..]
                    .strip_prefix([' ', '\t'])
                    .unwrap_or("");
                meta.push(MetaLine {
                    kind: if keyword == "comment" {
                        MetaKind::Comment
                    } else {
                        MetaKind::ObjInfo
                    },
                    text: text.to_string(),
                    after_structural_lines: structural,
                });
            }
            "element" => {
                let (Some(name), Some(count), None) = (tokens.next(), tokens.next(), tokens.next())
                else {
                    return Err(err("expected 'element <name> <count>'".into()));
                };
                if elements.iter().any(|e| e.name == name) {
                    return Err(err(format!("element '{name}' declared twice")));
                }
                let count: u64 = count
                    .parse()
                    .map_err(|_| err(format!("invalid element count '{count}'")))?;
                let count = usize::try_from(count)
                    .map_err(|_| err(format!("element count {count} is too large")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
                structural += 1;
            }
            "property" => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| err("'property' before any 'element'".into()))?;
                let parts: Vec<&str> = tokens.collect();
                let type_of = |name: &str| {
                    TypeName::parse(name).ok_or_else(|| err(format!("unknown type '{name}'")))
                };
                let (kind, name) = match parts.as_slice() {
                    ["list", count, item, name] => {
                        let count = type_of(count)?;
                        if count.scalar.is_float() {
                            return Err(err(format!(
                                "list count type '{}' is not an integer type",
                                count.as_str()
                            )));
                        }
                        (
                            PropertyKind::List {
                                count,
                                item: type_of(item)?,
                            },
                            *name,
                        )
                    }
                    [ty, name] if *ty != "list" => (PropertyKind::Scalar(type_of(ty)?), *name),
                    _ => {
                        return Err(err(
                            "expected 'property <type> <name>' or 'property list <count type> <item type> <name>'"
                                .into(),
                        ));
                    }
                };
                if element.properties.iter().any(|p| p.name == name) {
                    return Err(err(format!(
                        "property '{name}' declared twice in element '{}'",
                        element.name
                    )));
                }
                let axis = ["x", "y", "z"].iter().position(|a| *a == name);
                let column = match (element.name.as_str(), axis, kind) {
                    ("vertex", Some(axis), PropertyKind::Scalar(_)) => Column::Position(axis),
                    (_, _, PropertyKind::Scalar(_)) => Column::Scalar(Vec::new()),
                    (_, _, PropertyKind::List { .. }) => Column::List {
                        lengths: Vec::new(),
                        items: Vec::new(),
                    },
                };
                element.properties.push(Property {
                    name: name.to_string(),
                    kind,
                    column,
                });
                structural += 1;
            }
            "end_header" => {
                let (encoding, version) =
                    encoding.ok_or_else(|| err("'end_header' before any 'format' line".into()))?;
                return Ok(Header {
                    encoding,
                    version,
                    line_ending,
                    meta,
                    elements,
                    body_offset: pos,
                });
            }
            other => return Err(err(format!("unknown header keyword '{other}'"))),
        }
    }
}

/// Refuses a header whose counts cannot fit in the bytes present, so that no
/// buffer is sized from a count the body does not back.
fn check_declared_size(header: &Header, total: usize) -> Result<(), PlyError> {
    let available = (total - header.body_offset) as u128;
    let mut needed: u128 = 0;
    for e in &header.elements {
        let per_row: u128 = match header.encoding {
            // Each token takes at least one character and one separator.
            Encoding::Ascii => 2 * e.properties.len() as u128,
            _ => e
                .properties
                .iter()
                .map(|p| match p.kind {
                    PropertyKind::Scalar(t) => t.scalar.size() as u128,
                    PropertyKind::List { count, .. } => count.scalar.size() as u128,
                })
                .sum(),
        };
        needed += per_row * e.count as u128;
        // The last ASCII token may end the file without a separator.
        let slack = u128::from(header.encoding == Encoding::Ascii);
        if needed > available + slack {
            return Err(PlyError::DeclaredSizeExceedsBody {
                element: e.name.clone(),
                needed,
                offset: header.body_offset,
                available: total,
            });
        }
    }
    Ok(())
}

struct Body<'a> {
    data: &'a [u8],
    pos: usize,
}

fn reserve_columns(element: &mut Element) {
    for p in &mut element.properties {
        match (&mut p.column, p.kind) {
            (Column::Scalar(v), PropertyKind::Scalar(t)) => {
                v.reserve_exact(element.count * t.scalar.size())
            }
            (Column::List { lengths, .. }, _) => lengths.reserve_exact(element.count),
            _ => {}
        }
    }
}

fn read_binary(
    mut body: Body<'_>,
    big_endian: bool,
    elements: &mut [Element],
    vertex_element: usize,
    positions: &mut [[f64; 3]],
) -> Result<(), PlyError> {
    let data = body.data;
    let mut scratch = [0u8; 8];
    for (ei, element) in elements.iter_mut().enumerate() {
        reserve_columns(element);
        let is_vertex = ei == vertex_element;
        let element_name = element.name.as_str();
        for row in 0..element.count {
            for p in element.properties.iter_mut() {
                let at = Location {
                    element: element_name,
                    row,
                    property: &p.name,
                };
                match (p.kind, &mut p.column) {
                    (PropertyKind::Scalar(t), column) => {
                        let n = t.scalar.size();
                        let src = data
                            .get(body.pos..body.pos + n)
                            .ok_or_else(|| at.truncated(body.pos))?;
                        body.pos += n;
                        let le = to_le(src, big_endian, &mut scratch);
                        match column {
                            Column::Position(axis) if is_vertex => {
                                positions[row][*axis] = t.scalar.decode_f64(le)
                            }
                            Column::Scalar(v) => v.extend_from_slice(le),
                            _ => unreachable!("scalar property with a list column"),
                        }
                    }
                    (PropertyKind::List { count, item }, Column::List { lengths, items }) => {
                        let cn = count.scalar.size();
                        let src = data
                            .get(body.pos..body.pos + cn)
                            .ok_or_else(|| at.truncated(body.pos))?;
                        let len = count
                            .scalar
                            .decode_f64(to_le(src, big_endian, &mut scratch));
                        if len < 0.0 {
                            return Err(at.value(body.pos, format!("negative list length {len}")));
                        }
                        body.pos += cn;
                        let len = len as usize;
                        let n = item.scalar.size();
                        let rest = &data[body.pos..];
                        if rest.len() / n < len {
                            return Err(at.truncated(data.len()));
                        }
                        let bytes = &rest[..len * n];
                        if big_endian {
                            for chunk in bytes.chunks_exact(n) {
                                items.extend(chunk.iter().rev());
                            }
                        } else {
                            items.extend_from_slice(bytes);
                        }
                        lengths.push(len as u32);
                        body.pos += len * n;
                    }
                    _ => unreachable!("list property with a scalar column"),
                }
            }
        }
    }
    Ok(())
}

fn to_le<'s>(src: &'s [u8], big_endian: bool, scratch: &'s mut [u8; 8]) -> &'s [u8] {
    if big_endian {
        let n = src.len();
        for (i, b) in src.iter().enumerate() {
            scratch[n - 1 - i] = *b;
        }
        &scratch[..n]
    } else {
        src
    }
}

impl<'a> Body<'a> {
    /// The next whitespace-separated token and its byte offset.
    fn token(&mut self) -> Option<(&'a [u8], usize)> {
        let data = self.data;
        while self.pos < data.len() && data[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        if self.pos >= data.len() {
            return None;
        }
        let start = self.pos;
        while self.pos < data.len() && !data[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        Some((&data[start..self.pos], start))
    }
}

fn read_ascii(
    mut body: Body<'_>,
    elements: &mut [Element],
    vertex_element: usize,
    positions: &mut [[f64; 3]],
) -> Result<(), PlyError> {
    let mut scratch = Vec::with_capacity(8);
    for (ei, element) in elements.iter_mut().enumerate() {
        reserve_columns(element);
        let is_vertex = ei == vertex_element;
        let element_name = element.name.as_str();
        for row in 0..element.count {
            for p in element.properties.iter_mut() {
                let at = Location {
                    element: element_name,
                    row,
                    property: &p.name,
                };
                match (p.kind, &mut p.column) {
                    (PropertyKind::Scalar(t), Column::Position(axis)) if is_vertex => {
                        scratch.clear();
                        ascii_value(&mut body, t, &mut scratch, &at)?;
                        positions[row][*axis] = t.scalar.decode_f64(&scratch);
                    }
                    (PropertyKind::Scalar(t), Column::Scalar(v)) => {
                        ascii_value(&mut body, t, v, &at)?
                    }
                    (PropertyKind::List { count, item }, Column::List { lengths, items }) => {
                        scratch.clear();
                        ascii_value(&mut body, count, &mut scratch, &at)?;
                        let len = count.scalar.decode_f64(&scratch);
                        if len < 0.0 {
                            return Err(at.value(body.pos, format!("negative list length {len}")));
                        }
                        let len = len as usize;
                        // Each item needs two bytes of text: refuse a length the body cannot hold.
                        if len > (body.data.len() - body.pos) / 2 + 1 {
                            return Err(at.truncated(body.data.len()));
                        }
                        for _ in 0..len {
                            ascii_value(&mut body, item, items, &at)?;
                        }
                        lengths.push(len as u32);
                    }
                    _ => unreachable!("property kind and column disagree"),
                }
            }
        }
    }
    if let Some((_, offset)) = body.token() {
        return Err(PlyError::TrailingData { offset });
    }
    Ok(())
}

/// Where a body value sits, for error messages.
struct Location<'a> {
    element: &'a str,
    row: usize,
    property: &'a str,
}

impl Location<'_> {
    fn truncated(&self, offset: usize) -> PlyError {
        PlyError::Truncated {
            element: self.element.into(),
            row: self.row,
            property: self.property.into(),
            offset,
        }
    }

    fn value(&self, offset: usize, message: String) -> PlyError {
        PlyError::Value {
            element: self.element.into(),
            row: self.row,
            property: self.property.into(),
            offset,
            message,
        }
    }
}

fn ascii_value(
    body: &mut Body<'_>,
    ty: TypeName,
    out: &mut Vec<u8>,
    at: &Location<'_>,
) -> Result<(), PlyError> {
    let (tok, offset) = body.token().ok_or_else(|| at.truncated(body.data.len()))?;
    let tok = std::str::from_utf8(tok).map_err(|_| at.value(offset, "not ASCII text".into()))?;
    ty.scalar
        .parse_ascii(tok, out)
        .map_err(|m| at.value(offset, m))
}

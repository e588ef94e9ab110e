//! PCD reader over a complete byte buffer; the header's sizes are checked
//! against the bytes present before anything is allocated from them.

use super::error::PcdError;
use super::{Body, FieldKind, PcdCloud, PcdData, PcdField, lzf};
use crate::ply::ReadLimits;

/// Largest accepted record (all fields of one point): PCL's widest
/// descriptors (e.g. SHOT, 352 floats) fit many times over.
const MAX_POINT_SIZE: usize = 1 << 16;

struct Header {
    fields: Vec<PcdField>,
    width: usize,
    height: usize,
    points: usize,
    data: PcdData,
    /// Byte offset of the body.
    body: usize,
}

pub fn read_pcd(data: &[u8], limits: &ReadLimits) -> Result<PcdCloud, PcdError> {
    if data.len() > limits.max_bytes {
        return Err(PcdError::TooLarge {
            len: data.len(),
            limit: limits.max_bytes,
        });
    }
    let h = parse_header(data, limits)?;
    let mut xyz = [0usize; 3];
    for (a, name) in ["x", "y", "z"].iter().enumerate() {
        let Some(i) = h.fields.iter().position(|f| f.name == *name) else {
            return Err(PcdError::Header {
                line: 0,
                message: format!("there is no '{name}' field"),
            });
        };
        let f = &h.fields[i];
        if f.kind != FieldKind::Float || f.count != 1 {
            return Err(PcdError::Header {
                line: 0,
                message: format!(
                    "field '{name}' must be one float (TYPE F, COUNT 1), not TYPE {} SIZE {} COUNT {}",
                    kind_letter(f.kind),
                    f.size,
                    f.count
                ),
            });
        }
        xyz[a] = i;
    }
    let point_size: usize = h.fields.iter().map(|f| f.size * f.count).sum();
    let rows = h.points;
    let (body, tail) = match h.data {
        PcdData::Ascii => read_ascii(data, &h)?,
        PcdData::Binary => {
            let needed = rows as u128 * point_size as u128;
            if h.body as u128 + needed > data.len() as u128 {
                return Err(PcdError::DeclaredSizeExceedsBody {
                    needed,
                    offset: h.body,
                    available: data.len(),
                });
            }
            let end = h.body + rows * point_size;
            (
                Body::Records(data[h.body..end].to_vec()),
                data[end..].to_vec(),
            )
        }
        PcdData::BinaryCompressed => read_compressed(data, &h, point_size)?,
    };
    let mut cloud = PcdCloud {
        positions: Vec::new(),
        position_rows: Vec::new(),
        fields: h.fields,
        width: h.width,
        height: h.height,
        data: h.data,
        rows,
        xyz,
        header: data[..h.body].to_vec(),
        body,
        tail,
    };
    cloud.decode_positions()?;
    Ok(cloud)
}

impl PcdCloud {
    fn decode_positions(&mut self) -> Result<(), PcdError> {
        let mut positions = Vec::with_capacity(self.rows);
        let mut rows = Vec::with_capacity(self.rows);
        for row in 0..self.rows {
            let p = self.stored_position(row)?;
            if p.iter().all(|v| v.is_finite()) {
                positions.push(p);
                rows.push(row);
            }
        }
        self.positions = positions;
        self.position_rows = rows;
        Ok(())
    }

    /// The x, y, z stored for `row`, widened to f64.
    pub(super) fn stored_position(&self, row: usize) -> Result<[f64; 3], PcdError> {
        let mut p = [0.0; 3];
        match &self.body {
            Body::Records(records) => {
                let base = row * self.point_size();
                for (a, v) in p.iter_mut().enumerate() {
                    let f = &self.fields[self.xyz[a]];
                    let at = base + f.offset;
                    *v = decode_float(&records[at..at + f.size]);
                }
            }
            Body::Ascii { text, lines } => {
                let (s, e) = lines[row];
                let line = &text[s..e];
                for (a, v) in p.iter_mut().enumerate() {
                    let (ts, te) = self.xyz_token(line, a).ok_or_else(|| PcdError::Row {
                        row,
                        line: 0,
                        message: "too few values".into(),
                    })?;
                    *v = self
                        .parse_xyz_token(&line[ts..te], a)
                        .ok_or_else(|| PcdError::Row {
                            row,
                            line: 0,
                            message: format!(
                                "{} value '{}' is not a number",
                                ["x", "y", "z"][a],
                                String::from_utf8_lossy(&line[ts..te])
                            ),
                        })?;
                }
            }
        }
        Ok(p)
    }

    /// Index of the first token of field `i` in an ascii row.
    fn token_index(&self, i: usize) -> usize {
        self.fields[..i].iter().map(|f| f.count).sum()
    }

    /// Byte span of axis `a`'s token in an ascii line.
    pub(super) fn xyz_token(&self, line: &[u8], a: usize) -> Option<(usize, usize)> {
        token_spans(line).nth(self.token_index(self.xyz[a]))
    }

    /// Parses an x/y/z token at the field's precision.
    pub(super) fn parse_xyz_token(&self, token: &[u8], a: usize) -> Option<f64> {
        let s = std::str::from_utf8(token).ok()?;
        if self.fields[self.xyz[a]].size == 4 {
            s.parse::<f32>().ok().map(f64::from)
        } else {
            s.parse::<f64>().ok()
        }
    }

    pub(super) fn xyz_field(&self, a: usize) -> &PcdField {
        &self.fields[self.xyz[a]]
    }
}

/// Byte spans of the whitespace-separated tokens of a line.
pub(super) fn token_spans(line: &[u8]) -> impl Iterator<Item = (usize, usize)> + '_ {
    let mut i = 0;
    std::iter::from_fn(move || {
        while i < line.len() && line[i].is_ascii_whitespace() {
            i += 1;
        }
        if i >= line.len() {
            return None;
        }
        let s = i;
        while i < line.len() && !line[i].is_ascii_whitespace() {
            i += 1;
        }
        Some((s, i))
    })
}

fn decode_float(b: &[u8]) -> f64 {
    match b.len() {
        4 => f32::from_le_bytes(b.try_into().expect("4 bytes")) as f64,
        _ => f64::from_le_bytes(b.try_into().expect("8 bytes")),
    }
}

fn kind_letter(k: FieldKind) -> char {
    match k {
        FieldKind::Signed => 'I',
        FieldKind::Unsigned => 'U',
        FieldKind::Float => 'F',
    }
}

fn read_ascii(data: &[u8], h: &Header) -> Result<(Body, Vec<u8>), PcdError> {
    let text = &data[h.body..];
    let tokens_per_row: usize = h.fields.iter().map(|f| f.count).sum();
    let mut lines = Vec::with_capacity(h.points.min(text.len() / 2 + 1));
    let mut at = 0;
    let mut line_no = 0;
    while at < text.len() {
        let end = text[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(text.len(), |p| at + p + 1);
        line_no += 1;
        let line = &text[at..end];
        if line.iter().all(|b| b.is_ascii_whitespace()) {
            // Blank lines carry no point; past the last row they are the tail.
            if lines.len() == h.points {
                break;
            }
            at = end;
            continue;
        }
        if lines.len() == h.points {
            return Err(PcdError::RowCount {
                found: lines.len() + 1,
                declared: h.points,
            });
        }
        let n = token_spans(line).count();
        if n != tokens_per_row {
            return Err(PcdError::Row {
                row: lines.len(),
                line: line_no,
                message: format!("{n} values, the fields need {tokens_per_row}"),
            });
        }
        lines.push((at, end));
        at = end;
    }
    if lines.len() != h.points {
        return Err(PcdError::RowCount {
            found: lines.len(),
            declared: h.points,
        });
    }
    let tail = text[at..].to_vec();
    Ok((
        Body::Ascii {
            text: text[..at].to_vec(),
            lines,
        },
        tail,
    ))
}

fn read_compressed(
    data: &[u8],
    h: &Header,
    point_size: usize,
) -> Result<(Body, Vec<u8>), PcdError> {
    let c = |m: String| PcdError::Compressed(m);
    let Some(sizes) = data.get(h.body..h.body + 8) else {
        return Err(c("the 8-byte size prefix is missing".into()));
    };
    let compressed = u32::from_le_bytes(sizes[..4].try_into().expect("4")) as usize;
    let uncompressed = u32::from_le_bytes(sizes[4..].try_into().expect("4")) as usize;
    let start = h.body + 8;
    if start as u128 + compressed as u128 > data.len() as u128 {
        return Err(PcdError::DeclaredSizeExceedsBody {
            needed: compressed as u128 + 8,
            offset: h.body,
            available: data.len(),
        });
    }
    let expected = h.points as u128 * point_size as u128;
    if uncompressed as u128 != expected {
        return Err(c(format!(
            "the body declares {uncompressed} bytes uncompressed, {} points × {point_size} bytes are {expected}",
            h.points
        )));
    }
    if expected > lzf::max_expansion(compressed) {
        return Err(c(format!(
            "{compressed} compressed bytes cannot expand to {expected}"
        )));
    }
    let soa = lzf::decompress(&data[start..start + compressed], uncompressed).map_err(c)?;
    // The body is field-major (all x, then all y, …); hold it as rows.
    let n = h.points;
    let mut records = vec![0u8; soa.len()];
    let mut from = 0;
    for f in &h.fields {
        let w = f.size * f.count;
        for row in 0..n {
            let to = row * point_size + f.offset;
            records[to..to + w].copy_from_slice(&soa[from + row * w..from + row * w + w]);
        }
        from += n * w;
    }
    Ok((Body::Records(records), data[start + compressed..].to_vec()))
}

fn parse_header(data: &[u8], limits: &ReadLimits) -> Result<Header, PcdError> {
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut kinds: Option<Vec<FieldKind>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let mut width = None;
    let mut height = None;
    let mut points = None;
    let mut at = 0;
    let mut line_no = 0;
    let err = |line: usize, message: String| PcdError::Header { line, message };
    loop {
        if at >= data.len() {
            return Err(if names.is_some() {
                err(line_no, "the header ends without a DATA line".into())
            } else {
                PcdError::NotPcd
            });
        }
        let end = data[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(data.len(), |p| at + p + 1);
        if end > limits.max_header_bytes {
            return Err(PcdError::HeaderTooLarge {
                limit: limits.max_header_bytes,
            });
        }
        line_no += 1;
        let raw = &data[at..end];
        at = end;
        let Ok(line) = std::str::from_utf8(raw) else {
            return Err(if names.is_some() {
                err(line_no, "not text".into())
            } else {
                PcdError::NotPcd
            });
        };
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_ascii_whitespace();
        let key = words.next().unwrap_or("");
        let values: Vec<&str> = words.collect();
        let count_of = |v: &str, what: &str| -> Result<usize, PcdError> {
            v.parse::<usize>()
                .map_err(|_| err(line_no, format!("{what} '{v}' is not a count")))
        };
        match key.to_ascii_uppercase().as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => names = Some(values.iter().map(|s| s.to_string()).collect()),
            "SIZE" => {
                sizes = Some(
                    values
                        .iter()
                        .map(|v| match *v {
                            "1" | "2" | "4" | "8" => Ok(v.parse().expect("digit")),
                            _ => Err(err(line_no, format!("SIZE '{v}' is not 1, 2, 4 or 8"))),
                        })
                        .collect::<Result<_, _>>()?,
                )
            }
            "TYPE" => {
                kinds = Some(
                    values
                        .iter()
                        .map(|v| match *v {
                            "I" | "i" => Ok(FieldKind::Signed),
                            "U" | "u" => Ok(FieldKind::Unsigned),
                            "F" | "f" => Ok(FieldKind::Float),
                            _ => Err(err(line_no, format!("TYPE '{v}' is not I, U or F"))),
                        })
                        .collect::<Result<_, _>>()?,
                )
            }
            "COUNT" => {
                counts = Some(
                    values
                        .iter()
                        .map(|v| match count_of(v, "COUNT")? {
                            0 => Err(err(line_no, "COUNT 0".into())),
                            c => Ok(c),
                        })
                        .collect::<Result<_, _>>()?,
                )
            }
            "WIDTH" | "HEIGHT" | "POINTS" => {
                let [v] = values[..] else {
                    return Err(err(line_no, format!("{key} takes one value")));
                };
                let v = count_of(v, key)?;
                match key.to_ascii_uppercase().as_str() {
                    "WIDTH" => width = Some(v),
                    "HEIGHT" => height = Some(v),
                    _ => points = Some(v),
                }
            }
            "DATA" => {
                let data_kind = match values.first().map(|s| s.to_ascii_lowercase()).as_deref() {
                    Some("ascii") => PcdData::Ascii,
                    Some("binary") => PcdData::Binary,
                    Some("binary_compressed") => PcdData::BinaryCompressed,
                    other => {
                        return Err(err(
                            line_no,
                            format!(
                                "DATA '{}' is not ascii, binary or binary_compressed",
                                other.unwrap_or("")
                            ),
                        ));
                    }
                };
                let Some(names) = names else {
                    return Err(err(line_no, "DATA before FIELDS".into()));
                };
                let n = names.len();
                let sizes = sizes.ok_or_else(|| err(line_no, "no SIZE line".into()))?;
                let kinds = kinds.ok_or_else(|| err(line_no, "no TYPE line".into()))?;
                let counts = counts.unwrap_or_else(|| vec![1; n]);
                if sizes.len() != n || kinds.len() != n || counts.len() != n {
                    return Err(err(
                        line_no,
                        format!(
                            "FIELDS has {n} entries, SIZE {}, TYPE {}, COUNT {}",
                            sizes.len(),
                            kinds.len(),
                            counts.len()
                        ),
                    ));
                }
                let mut fields = Vec::with_capacity(n);
                let mut offset = 0usize;
                for i in 0..n {
                    if kinds[i] == FieldKind::Float && sizes[i] < 4 {
                        return Err(err(
                            line_no,
                            format!("field '{}' is a {}-byte float", names[i], sizes[i]),
                        ));
                    }
                    fields.push(PcdField {
                        name: names[i].clone(),
                        size: sizes[i],
                        kind: kinds[i],
                        count: counts[i],
                        offset,
                    });
                    offset = offset.saturating_add(sizes[i].saturating_mul(counts[i]));
                    if offset > MAX_POINT_SIZE {
                        return Err(err(
                            line_no,
                            format!("a point is over {MAX_POINT_SIZE} bytes"),
                        ));
                    }
                }
                let width = width.ok_or_else(|| err(line_no, "no WIDTH line".into()))?;
                let height = height.unwrap_or(1);
                let grid = width as u128 * height as u128;
                let points = points.unwrap_or(grid.min(usize::MAX as u128) as usize);
                if points as u128 != grid {
                    return Err(err(
                        line_no,
                        format!("POINTS {points} is not WIDTH × HEIGHT = {width} × {height}"),
                    ));
                }
                if points > limits.max_points {
                    return Err(PcdError::TooManyPoints {
                        count: points as u64,
                        limit: limits.max_points,
                    });
                }
                if points == 0 {
                    return Err(PcdError::EmptyCloud);
                }
                return Ok(Header {
                    fields,
                    width,
                    height,
                    points,
                    data: data_kind,
                    body: at,
                });
            }
            _ if names.is_none() && sizes.is_none() => return Err(PcdError::NotPcd),
            other => {
                return Err(err(line_no, format!("unknown header keyword '{other}'")));
            }
        }
    }
}

//! PLY writer: the cloud's own encoding, types, property order and header
//! lines unless the caller asks for another encoding.

use std::io::{self, Write};

use crate::cloud::{Column, Element, Encoding, MetaKind, PointCloud, PropertyKind};

/// Writes `cloud` to a byte vector, in `encoding` or the cloud's own.
pub fn write_ply(cloud: &PointCloud, encoding: Option<Encoding>) -> Vec<u8> {
    let mut out = Vec::with_capacity(estimate_size(cloud));
    write_ply_to(cloud, encoding, &mut out).expect("writing to a Vec cannot fail");
    out
}

fn estimate_size(cloud: &PointCloud) -> usize {
    let row: usize = cloud
        .vertex()
        .properties
        .iter()
        .map(|p| match p.kind {
            PropertyKind::Scalar(t) => t.scalar.size(),
            PropertyKind::List { count, .. } => count.scalar.size(),
        })
        .sum();
    1024 + row * cloud.len()
}

/// Writes `cloud` to `out`, in `encoding` or the cloud's own.
pub fn write_ply_to(
    cloud: &PointCloud,
    encoding: Option<Encoding>,
    out: &mut impl Write,
) -> io::Result<()> {
    let encoding = encoding.unwrap_or(cloud.encoding);
    let eol = cloud.line_ending.as_str();
    let mut header = String::with_capacity(512);
    header.push_str("ply");
    header.push_str(eol);
    header.push_str(&format!(
        "format {} {}{eol}",
        encoding.as_str(),
        cloud.version
    ));
    let mut structural = 0usize;
    let mut meta = cloud.meta.iter().peekable();
    let mut flush_meta = |header: &mut String, upto: usize| {
        while let Some(m) = meta.next_if(|m| m.after_structural_lines <= upto) {
            let keyword = match m.kind {
                MetaKind::Comment => "comment",
                MetaKind::ObjInfo => "obj_info",
            };
            header.push_str(keyword);
            if !m.text.is_empty() {
                header.push(' ');
                header.push_str(&m.text);
            }
            header.push_str(eol);
        }
    };
    for e in &cloud.elements {
        flush_meta(&mut header, structural);
        header.push_str(&format!("element {} {}{eol}", e.name, e.count));
        structural += 1;
        for p in &e.properties {
            flush_meta(&mut header, structural);
            match p.kind {
                PropertyKind::Scalar(t) => {
                    header.push_str(&format!("property {} {}{eol}", t.as_str(), p.name))
                }
                PropertyKind::List { count, item } => header.push_str(&format!(
                    "property list {} {} {}{eol}",
                    count.as_str(),
                    item.as_str(),
                    p.name
                )),
            }
            structural += 1;
        }
    }
    flush_meta(&mut header, usize::MAX);
    header.push_str("end_header");
    header.push_str(eol);
    out.write_all(header.as_bytes())?;

    for (ei, e) in cloud.elements.iter().enumerate() {
        let positions = if ei == cloud.vertex_element {
            &cloud.positions[..]
        } else {
            &[]
        };
        match encoding {
            Encoding::Ascii => write_ascii_element(e, positions, eol, out)?,
            Encoding::BinaryLittleEndian => write_binary_element(e, positions, false, out)?,
            Encoding::BinaryBigEndian => write_binary_element(e, positions, true, out)?,
        }
    }
    Ok(())
}

/// Per-property read cursors for list columns (rows are written in order).
fn list_cursors(e: &Element) -> Vec<usize> {
    vec![0; e.properties.len()]
}

fn write_binary_element(
    e: &Element,
    positions: &[[f64; 3]],
    big: bool,
    out: &mut impl Write,
) -> io::Result<()> {
    let mut cursors = list_cursors(e);
    let mut row_buf = Vec::with_capacity(64);
    let mut scratch = Vec::with_capacity(8);
    let push = |buf: &mut Vec<u8>, le: &[u8]| {
        if big {
            buf.extend(le.iter().rev());
        } else {
            buf.extend_from_slice(le);
        }
    };
    for row in 0..e.count {
        row_buf.clear();
        for (pi, p) in e.properties.iter().enumerate() {
            match (&p.kind, &p.column) {
                (PropertyKind::Scalar(t), Column::Position(axis)) => {
                    scratch.clear();
                    t.scalar.encode_f64(positions[row][*axis], &mut scratch);
                    push(&mut row_buf, &scratch);
                }
                (PropertyKind::Scalar(t), Column::Scalar(bytes)) => {
                    let n = t.scalar.size();
                    push(&mut row_buf, &bytes[row * n..row * n + n]);
                }
                (PropertyKind::List { count, item }, Column::List { lengths, items }) => {
                    let len = lengths[row] as usize;
                    scratch.clear();
                    count.scalar.encode_f64(len as f64, &mut scratch);
                    push(&mut row_buf, &scratch);
                    let n = item.scalar.size();
                    let start = cursors[pi];
                    for chunk in items[start..start + len * n].chunks_exact(n) {
                        push(&mut row_buf, chunk);
                    }
                    cursors[pi] = start + len * n;
                }
                _ => unreachable!("property kind and column disagree"),
            }
        }
        out.write_all(&row_buf)?;
    }
    Ok(())
}

fn write_ascii_element(
    e: &Element,
    positions: &[[f64; 3]],
    eol: &str,
    out: &mut impl Write,
) -> io::Result<()> {
    let mut cursors = list_cursors(e);
    let mut line = String::with_capacity(128);
    let mut scratch = Vec::with_capacity(8);
    for row in 0..e.count {
        line.clear();
        for (pi, p) in e.properties.iter().enumerate() {
            if pi > 0 {
                line.push(' ');
            }
            match (&p.kind, &p.column) {
                (PropertyKind::Scalar(t), Column::Position(axis)) => {
                    scratch.clear();
                    t.scalar.encode_f64(positions[row][*axis], &mut scratch);
                    t.scalar.format_ascii(&scratch, &mut line);
                }
                (PropertyKind::Scalar(t), Column::Scalar(bytes)) => {
                    let n = t.scalar.size();
                    t.scalar
                        .format_ascii(&bytes[row * n..row * n + n], &mut line);
                }
                (PropertyKind::List { item, .. }, Column::List { lengths, items }) => {
                    let len = lengths[row] as usize;
                    line.push_str(&len.to_string());
                    let n = item.scalar.size();
                    let start = cursors[pi];
                    for chunk in items[start..start + len * n].chunks_exact(n) {
                        line.push(' ');
                        item.scalar.format_ascii(chunk, &mut line);
                    }
                    cursors[pi] = start + len * n;
                }
                _ => unreachable!("property kind and column disagree"),
            }
        }
        line.push_str(eol);
        out.write_all(line.as_bytes())?;
    }
    Ok(())
}

//! PCD writer: the file as read with the finite points' x/y/z replaced. In an
//! ascii body a value that did not change keeps its original spelling.

use super::{Body, PcdCloud, PcdData, lzf};

pub fn write_pcd(cloud: &PcdCloud) -> Vec<u8> {
    let mut out = cloud.header.clone();
    match &cloud.body {
        Body::Records(records) => {
            let mut records = records.clone();
            let ps = cloud.point_size();
            for (p, &row) in cloud.positions.iter().zip(&cloud.position_rows) {
                for (a, &v) in p.iter().enumerate() {
                    let f = cloud.xyz_field(a);
                    let at = row * ps + f.offset;
                    if f.size == 4 {
                        records[at..at + 4].copy_from_slice(&(v as f32).to_le_bytes());
                    } else {
                        records[at..at + 8].copy_from_slice(&v.to_le_bytes());
                    }
                }
            }
            if cloud.data == PcdData::BinaryCompressed {
                let soa = rows_to_fields(cloud, &records);
                let packed = lzf::compress(&soa);
                out.extend_from_slice(&(packed.len() as u32).to_le_bytes());
                out.extend_from_slice(&(soa.len() as u32).to_le_bytes());
                out.extend_from_slice(&packed);
            } else {
                out.extend_from_slice(&records);
            }
        }
        Body::Ascii { text, lines } => {
            let mut next = cloud.position_rows.iter().zip(&cloud.positions).peekable();
            let mut last = 0;
            for (row, &(s, e)) in lines.iter().enumerate() {
                // Blank lines between rows belong to the body too.
                out.extend_from_slice(&text[last..s]);
                let line = &text[s..e];
                let moved = match next.peek() {
                    Some(&(&r, p)) if r == row => {
                        next.next();
                        Some(p)
                    }
                    _ => None,
                };
                match moved {
                    Some(p) => write_ascii_row(cloud, line, p, &mut out),
                    None => out.extend_from_slice(line),
                }
                last = e;
            }
            out.extend_from_slice(&text[last..]);
        }
    }
    out.extend_from_slice(&cloud.tail);
    out
}

/// One ascii row with x/y/z replaced where the value changed at the field's
/// precision; separators and every other token stay as they were.
fn write_ascii_row(cloud: &PcdCloud, line: &[u8], p: &[f64; 3], out: &mut Vec<u8>) {
    let mut replacements: Vec<(usize, usize, String)> = Vec::new();
    for (a, &v) in p.iter().enumerate() {
        let Some((s, e)) = cloud.xyz_token(line, a) else {
            continue;
        };
        let stored = cloud.parse_xyz_token(&line[s..e], a);
        let single = cloud.xyz_field(a).size == 4;
        let same = match stored {
            Some(old) if single => (old as f32).to_bits() == (v as f32).to_bits(),
            Some(old) => old.to_bits() == v.to_bits(),
            None => false,
        };
        if !same {
            let text = if single {
                format!("{}", v as f32)
            } else {
                format!("{v}")
            };
            replacements.push((s, e, text));
        }
    }
    replacements.sort_by_key(|r| r.0);
    let mut at = 0;
    for (s, e, text) in replacements {
        out.extend_from_slice(&line[at..s]);
        out.extend_from_slice(text.as_bytes());
        at = e;
    }
    out.extend_from_slice(&line[at..]);
}

/// Row-major records to binary_compressed's field-major layout.
fn rows_to_fields(cloud: &PcdCloud, records: &[u8]) -> Vec<u8> {
    let ps = cloud.point_size();
    let n = cloud.rows;
    let mut soa = Vec::with_capacity(records.len());
    for f in &cloud.fields {
        let w = f.size * f.count;
        for row in 0..n {
            let at = row * ps + f.offset;
            soa.extend_from_slice(&records[at..at + w]);
        }
    }
    soa
}

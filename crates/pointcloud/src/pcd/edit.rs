//! Changes beyond moving points: a per-point scalar set or added (outlier
//! classes, displacements), and points removed (unorganized clouds) or
//! blanked to NaN (organized clouds keep their grid, as PCL does).

use super::read::token_spans;
use super::{Body, FieldKind, PcdCloud, PcdField};

impl PcdCloud {
    /// Sets field `name` to `values[row]` where that is `Some`; a field that
    /// does not exist is appended as one `kind`/`size` value per point (0
    /// where `None`). An existing field must hold one value per point.
    pub fn set_scalar(
        &mut self,
        name: &str,
        kind: FieldKind,
        size: usize,
        values: &[Option<f64>],
    ) -> Result<(), String> {
        assert_eq!(values.len(), self.rows, "one value per row");
        let index = match self.fields.iter().position(|f| f.name == name) {
            Some(i) => i,
            None => self.append_field(name, kind, size),
        };
        let field = self.fields[index].clone();
        if field.count != 1 {
            return Err(format!(
                "field '{name}' holds {} values per point",
                field.count
            ));
        }
        let ps = self.point_size();
        let token = self.fields[..index].iter().map(|f| f.count).sum::<usize>();
        match &mut self.body {
            Body::Records(records) => {
                for (row, v) in values.iter().enumerate() {
                    if let Some(v) = v {
                        let at = row * ps + field.offset;
                        records[at..at + field.size].copy_from_slice(&encode(&field, *v));
                    }
                }
            }
            Body::Ascii { text, lines } => {
                let mut out = Vec::with_capacity(text.len());
                let mut spans = Vec::with_capacity(lines.len());
                let mut last = 0;
                for (&(s, e), v) in lines.iter().zip(values) {
                    out.extend_from_slice(&text[last..s]);
                    let start = out.len();
                    let line = &text[s..e];
                    match v {
                        Some(v) => {
                            let (ts, te) = token_spans(line).nth(token).expect("rows were checked");
                            out.extend_from_slice(&line[..ts]);
                            out.extend_from_slice(format_value(&field, *v).as_bytes());
                            out.extend_from_slice(&line[te..]);
                        }
                        None => out.extend_from_slice(line),
                    }
                    spans.push((start, out.len()));
                    last = e;
                }
                out.extend_from_slice(&text[last..]);
                *text = out;
                *lines = spans;
            }
        }
        Ok(())
    }

    /// Appends a field holding 0 for every point; returns its index.
    fn append_field(&mut self, name: &str, kind: FieldKind, size: usize) -> usize {
        let ps = self.point_size();
        let letter = match kind {
            FieldKind::Signed => "I",
            FieldKind::Unsigned => "U",
            FieldKind::Float => "F",
        };
        self.edit_header(&["FIELDS", "COLUMNS"], |v| format!("{v} {name}"));
        self.edit_header(&["SIZE"], |v| format!("{v} {size}"));
        self.edit_header(&["TYPE"], |v| format!("{v} {letter}"));
        self.edit_header(&["COUNT"], |v| format!("{v} 1"));
        let field = PcdField {
            name: name.to_string(),
            size,
            kind,
            count: 1,
            offset: ps,
        };
        let zero = encode(&field, 0.0);
        match &mut self.body {
            Body::Records(records) => {
                let mut out = Vec::with_capacity(self.rows * (ps + size));
                for row in records.chunks_exact(ps) {
                    out.extend_from_slice(row);
                    out.extend_from_slice(&zero);
                }
                *records = out;
            }
            Body::Ascii { text, lines } => {
                let mut out = Vec::with_capacity(text.len() + lines.len() * 2);
                let mut spans = Vec::with_capacity(lines.len());
                let mut last = 0;
                for &(s, e) in lines.iter() {
                    out.extend_from_slice(&text[last..s]);
                    let start = out.len();
                    let line = &text[s..e];
                    let body_end = line
                        .iter()
                        .rposition(|b| !matches!(b, b'\r' | b'\n'))
                        .map_or(0, |p| p + 1);
                    out.extend_from_slice(&line[..body_end]);
                    out.extend_from_slice(b" 0");
                    out.extend_from_slice(&line[body_end..]);
                    spans.push((start, out.len()));
                    last = e;
                }
                out.extend_from_slice(&text[last..]);
                *text = out;
                *lines = spans;
            }
        }
        self.fields.push(field);
        self.fields.len() - 1
    }

    /// Removes the points flagged in `flags` (one per entry of `positions`).
    /// An organized cloud keeps its grid: those points become NaN in place.
    /// Returns how many points went.
    pub fn remove(&mut self, flags: &[bool]) -> usize {
        assert_eq!(flags.len(), self.positions.len(), "one flag per position");
        let gone: Vec<usize> = self
            .position_rows
            .iter()
            .zip(flags)
            .filter(|(_, f)| **f)
            .map(|(r, _)| *r)
            .collect();
        if gone.is_empty() {
            return 0;
        }
        if self.is_organized() {
            for a in 0..3 {
                let name = self.xyz_field(a).name.clone();
                let mut values = vec![None; self.rows];
                for &r in &gone {
                    values[r] = Some(f64::NAN);
                }
                let f = self.xyz_field(a).clone();
                self.set_scalar(&name, f.kind, f.size, &values)
                    .expect("x/y/z are single floats");
            }
        } else {
            let mut drop_row = vec![false; self.rows];
            for &r in &gone {
                drop_row[r] = true;
            }
            let ps = self.point_size();
            match &mut self.body {
                Body::Records(records) => {
                    let mut out = Vec::with_capacity(records.len());
                    for (row, rec) in records.chunks_exact(ps).enumerate() {
                        if !drop_row[row] {
                            out.extend_from_slice(rec);
                        }
                    }
                    *records = out;
                }
                Body::Ascii { text, lines } => {
                    let mut out = Vec::with_capacity(text.len());
                    let mut spans = Vec::new();
                    for (row, &(s, e)) in lines.iter().enumerate() {
                        if !drop_row[row] {
                            let start = out.len();
                            out.extend_from_slice(&text[s..e]);
                            spans.push((start, out.len()));
                        }
                    }
                    *text = out;
                    *lines = spans;
                }
            }
            self.rows -= gone.len();
            self.width = self.rows;
            let n = self.rows;
            self.edit_header(&["WIDTH"], |_| n.to_string());
            self.edit_header(&["POINTS"], |_| n.to_string());
        }
        let mut positions = Vec::with_capacity(self.positions.len() - gone.len());
        let mut rows = Vec::with_capacity(positions.capacity());
        let mut dropped_before = 0;
        for ((p, &r), &f) in self.positions.iter().zip(&self.position_rows).zip(flags) {
            if f {
                dropped_before += 1;
                continue;
            }
            positions.push(*p);
            rows.push(if self.is_organized() {
                r
            } else {
                r - dropped_before
            });
        }
        self.positions = positions;
        self.position_rows = rows;
        gone.len()
    }

    /// Replaces the values of the first header line whose keyword is one of
    /// `keys` (its line ending kept); a missing line is left missing.
    fn edit_header(&mut self, keys: &[&str], f: impl FnOnce(&str) -> String) {
        let text = String::from_utf8_lossy(&self.header).into_owned();
        let mut out = String::with_capacity(text.len() + 16);
        let mut f = Some(f);
        for line in text.split_inclusive('\n') {
            let body = line.trim_end_matches(['\r', '\n']);
            let ending = &line[body.len()..];
            let mut words = body.split_ascii_whitespace();
            let key = words.next().unwrap_or("");
            if f.is_some() && keys.iter().any(|k| k.eq_ignore_ascii_case(key)) {
                let values = body.trim_start()[key.len()..].trim();
                out.push_str(key);
                out.push(' ');
                out.push_str(&(f.take().expect("once"))(values));
                out.push_str(ending);
            } else {
                out.push_str(line);
            }
        }
        self.header = out.into_bytes();
    }
}

fn encode(f: &PcdField, v: f64) -> Vec<u8> {
    match (f.kind, f.size) {
        (FieldKind::Float, 4) => (v as f32).to_le_bytes().to_vec(),
        (FieldKind::Float, _) => v.to_le_bytes().to_vec(),
        (FieldKind::Unsigned, n) => (v.round().max(0.0) as u64).to_le_bytes()[..n].to_vec(),
        (FieldKind::Signed, n) => (v.round() as i64).to_le_bytes()[..n].to_vec(),
    }
}

fn format_value(f: &PcdField, v: f64) -> String {
    match (f.kind, f.size) {
        _ if v.is_nan() => "nan".into(),
        (FieldKind::Float, 4) => format!("{}", v as f32),
        (FieldKind::Float, _) => format!("{v}"),
        (FieldKind::Unsigned, _) => format!("{}", v.round().max(0.0) as u64),
        (FieldKind::Signed, _) => format!("{}", v.round() as i64),
    }
}

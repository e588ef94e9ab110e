//! PCD v0.7 (PCL's format): ascii, binary and binary_compressed, read and
//! written with every field in its type and order.
//!
//! Written here rather than taken from `pcd-rs`: that crate decodes into typed
//! or dynamic records and re-emits a header of its own, so comments, number
//! spellings in ascii bodies and padding fields do not survive, and it does
//! not let NaN points of an organized cloud pass through untouched. Here the
//! header and body are kept as read; only the x/y/z values of finite points
//! are rewritten, so a cloud that was not moved comes back byte for byte.

mod edit;
mod error;
pub mod lzf;
mod read;
mod write;

pub use error::PcdError;
pub use read::read_pcd;
pub use write::write_pcd;

/// TYPE of a field: signed, unsigned or floating point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldKind {
    Signed,
    Unsigned,
    Float,
}

/// One FIELDS entry with its SIZE, TYPE and COUNT.
#[derive(Clone, Debug, PartialEq)]
pub struct PcdField {
    pub name: String,
    pub size: usize,
    pub kind: FieldKind,
    pub count: usize,
    /// Byte offset of the field within a binary record.
    pub offset: usize,
}

/// The DATA encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PcdData {
    Ascii,
    Binary,
    BinaryCompressed,
}

impl PcdData {
    pub fn as_str(self) -> &'static str {
        match self {
            PcdData::Ascii => "ascii",
            PcdData::Binary => "binary",
            PcdData::BinaryCompressed => "binary_compressed",
        }
    }
}

/// A PCD cloud: the finite points' positions in f64 (the source of truth for
/// x/y/z on write) and the file as read.
#[derive(Clone, Debug, PartialEq)]
pub struct PcdCloud {
    /// Positions of the points whose x, y and z are all finite, in file order.
    pub positions: Vec<[f64; 3]>,
    /// The row of each entry of `positions`; rows not listed (NaN or infinite
    /// coordinates, PCL's "no return") pass through untouched.
    pub position_rows: Vec<usize>,
    pub fields: Vec<PcdField>,
    pub width: usize,
    pub height: usize,
    pub data: PcdData,
    /// Number of rows (WIDTH × HEIGHT).
    pub rows: usize,
    /// Indices of the x, y, z fields.
    xyz: [usize; 3],
    /// The header verbatim, through the DATA line's line ending.
    header: Vec<u8>,
    body: Body,
    /// Bytes after the body, kept as they were.
    tail: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq)]
enum Body {
    /// The text after the header and the byte span of each row's line
    /// (line ending included).
    Ascii {
        text: Vec<u8>,
        lines: Vec<(usize, usize)>,
    },
    /// Row-major records of `point_size` bytes (binary_compressed bodies are
    /// held decompressed and transposed back to rows).
    Records(Vec<u8>),
}

impl PcdCloud {
    pub fn len(&self) -> usize {
        self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// True when the cloud keeps a grid (HEIGHT > 1).
    pub fn is_organized(&self) -> bool {
        self.height > 1
    }

    pub fn point_size(&self) -> usize {
        self.fields.iter().map(|f| f.size * f.count).sum()
    }

    /// The raw record of `row` for binary and binary_compressed bodies
    /// (`None` for ascii).
    pub fn record(&self, row: usize) -> Option<&[u8]> {
        let ps = self.point_size();
        match &self.body {
            Body::Records(r) => r.get(row * ps..(row + 1) * ps),
            Body::Ascii { .. } => None,
        }
    }

    /// The text of `row` in an ascii body, line ending included.
    pub fn ascii_row(&self, row: usize) -> Option<&[u8]> {
        match &self.body {
            Body::Ascii { text, lines } => lines.get(row).map(|&(s, e)| &text[s..e]),
            Body::Records(_) => None,
        }
    }

    /// The first value of field `name` at `row`, as f64.
    pub fn scalar(&self, name: &str, row: usize) -> Option<f64> {
        let index = self.fields.iter().position(|f| f.name == name)?;
        let f = &self.fields[index];
        match &self.body {
            Body::Records(r) => {
                let at = row * self.point_size() + f.offset;
                let b = r.get(at..at + f.size)?;
                Some(match (f.kind, f.size) {
                    (FieldKind::Float, 4) => f32::from_le_bytes(b.try_into().ok()?) as f64,
                    (FieldKind::Float, _) => f64::from_le_bytes(b.try_into().ok()?),
                    (FieldKind::Unsigned, n) => {
                        let mut w = [0u8; 8];
                        w[..n].copy_from_slice(b);
                        u64::from_le_bytes(w) as f64
                    }
                    (FieldKind::Signed, n) => {
                        let mut w = [0u8; 8];
                        w[..n].copy_from_slice(b);
                        let shift = 64 - 8 * n as u32;
                        ((i64::from_le_bytes(w) << shift) >> shift) as f64
                    }
                })
            }
            Body::Ascii { text, lines } => {
                let (s, e) = *lines.get(row)?;
                let token: usize = self.fields[..index].iter().map(|f| f.count).sum();
                let (ts, te) = read::token_spans(&text[s..e]).nth(token)?;
                std::str::from_utf8(&text[s + ts..s + te])
                    .ok()?
                    .parse()
                    .ok()
            }
        }
    }

    pub fn field(&self, name: &str) -> Option<&PcdField> {
        self.fields.iter().find(|f| f.name == name)
    }
}

#[cfg(test)]
mod tests;

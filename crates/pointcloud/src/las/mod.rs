//! LAS 1.0–1.4 and LAZ, kept as raw point records.
//!
//! Written here on top of `laz` (the LASzip port the `las` crate itself uses)
//! rather than through `las::Reader`/`Writer`: those decode every record into a
//! `las::Point` (about 5× the record's bytes) and re-encode the header on write,
//! so bytes the crate does not model (reserved bits, user data after the
//! header, padding, unknown EVLRs) cannot be guaranteed to survive. Here the
//! header, the VLRs, every record byte other than X/Y/Z and everything after
//! the point block are carried through as read; only X, Y, Z (and, when a point
//! moved, the header's bounds) are rewritten.

mod convert;
mod error;
mod extra;
mod fields;
mod header;
mod read;
mod stream;
mod write;

pub use error::LasError;
pub use fields::FieldValues;
pub use header::{LasHeader, POINT_FORMAT_SIZES};
pub use read::read_las;
pub use stream::{LasFileReader, LasFileWriter};
pub use write::{QuantisationReport, write_las};

/// A LAS or LAZ file: positions in f64 (the source of truth for X/Y/Z on
/// write) and every other byte of the file as read.
#[derive(Clone, Debug, PartialEq)]
pub struct LasCloud {
    /// Decoded X/Y/Z (integer × scale + offset), in file order.
    pub positions: Vec<[f64; 3]>,
    pub header: LasHeader,
    /// Bytes from the start of the file to the first point record: the public
    /// header block, the VLRs (the laszip VLR included) and any user bytes.
    prefix: Vec<u8>,
    /// Uncompressed point records, `count × record_length` bytes.
    records: Vec<u8>,
    /// Bytes after the point records: waveform packets and EVLRs. For LAZ only
    /// the EVLRs are kept (the chunk table is rewritten by the compressor).
    tail: Vec<u8>,
    /// Where `tail` started in the file read: header offsets into it (EVLRs,
    /// waveform packets) are shifted by as much as the data before it changed.
    tail_start: u64,
    /// The laszip VLR's payload, for LAZ.
    laz_vlr: Option<Vec<u8>>,
}

impl LasCloud {
    /// Points in the file (counted from the records, so also while the
    /// positions are taken out for filtering).
    pub fn len(&self) -> usize {
        self.records.len() / self.header.record_length as usize
    }

    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// True for LAZ (LASzip-compressed point records).
    pub fn is_compressed(&self) -> bool {
        self.laz_vlr.is_some()
    }

    /// The raw record of point `i` (X, Y, Z as stored, then the format's fields
    /// and any extra bytes).
    pub fn record(&self, i: usize) -> &[u8] {
        let n = self.header.record_length as usize;
        &self.records[i * n..(i + 1) * n]
    }

    /// The ASPRS classification of point `i` (formats 0–5: the low five bits;
    /// 6–10: the whole byte).
    pub fn classification(&self, i: usize) -> u8 {
        self.header.classification(self.record(i))
    }

    /// Sets the classification of point `i`, keeping the flag bits that share
    /// the byte in formats 0–5. Codes over 31 need formats 6–10.
    pub fn set_classification(&mut self, i: usize, class: u8) -> Result<(), LasError> {
        let (offset, mask) = self.header.classification_field();
        if class & !mask != 0 {
            return Err(LasError::ClassOutOfRange {
                class,
                format: self.header.point_format,
            });
        }
        let n = self.header.record_length as usize;
        let byte = &mut self.records[i * n + offset];
        *byte = (*byte & !mask) | class;
        Ok(())
    }

    /// Keeps only the points where `keep` is true, in order; the header's
    /// point counts (total and per return) are updated on write.
    pub fn retain(&mut self, keep: &[bool]) {
        assert_eq!(keep.len(), self.len(), "one flag per point");
        let n = self.header.record_length as usize;
        let mut records = Vec::with_capacity(self.records.len());
        let mut positions = Vec::with_capacity(self.positions.len());
        for (i, &k) in keep.iter().enumerate() {
            if k {
                records.extend_from_slice(&self.records[i * n..(i + 1) * n]);
                positions.push(self.positions[i]);
            }
        }
        self.records = records;
        self.positions = positions;
        self.header.point_count = self.positions.len() as u64;
        self.header.counts_changed = true;
    }
}

#[cfg(test)]
mod tests;

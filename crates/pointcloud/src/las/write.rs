//! LAS/LAZ writer: the file as read, with X/Y/Z re-quantised to its scale and
//! offset, the bounds updated where a point moved, and the point counts where
//! points were removed.

use std::io::{Cursor, Seek, SeekFrom};
use std::panic::{AssertUnwindSafe, catch_unwind};

use super::LasCloud;
use super::error::LasError;
use super::header::*;

/// What re-quantising the filtered positions to the file's grid did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct QuantisationReport {
    /// Points whose stored integers changed.
    pub moved: usize,
    /// Points the filter moved by less than half the scale on every axis:
    /// they keep their stored coordinates.
    pub unmovable: usize,
}

pub fn write_las(cloud: &LasCloud) -> Result<(Vec<u8>, QuantisationReport), LasError> {
    let h = &cloud.header;
    let mut records = cloud.records.clone();
    let mut report = QuantisationReport::default();
    requantise(h, &mut records, &cloud.positions, 0, &mut report)?;

    let mut prefix = cloud.prefix.clone();
    if report.moved > 0 || h.counts_changed {
        let mut bounds = RecordBounds::default();
        bounds.add(h, &records);
        bounds.write(&mut prefix, h);
    }
    if h.counts_changed {
        write_counts(&mut prefix, h, &records);
    }

    let out = match &cloud.laz_vlr {
        None => {
            let mut out = prefix;
            out.extend_from_slice(&records);
            let new_start = out.len() as u64;
            shift_tail_offsets(&mut out, new_start, h, cloud.tail_start);
            out.extend_from_slice(&cloud.tail);
            out
        }
        Some(payload) => {
            let mut out = compress(prefix, payload, &records)?;
            if !cloud.tail.is_empty() {
                let start = out.len() as u64;
                out[OFF_EVLR_START..OFF_EVLR_START + 8].copy_from_slice(&start.to_le_bytes());
                out.extend_from_slice(&cloud.tail);
            }
            out
        }
    };
    Ok((out, report))
}

/// Header offsets that point into the tail (LAS 1.4's EVLRs, LAS 1.3+'s
/// internal waveform packets) follow it to where it now starts.
pub(super) fn shift_tail_offsets(out: &mut [u8], new_start: u64, h: &LasHeader, old_start: u64) {
    if new_start == old_start {
        return;
    }
    let mut fields = Vec::new();
    if h.version.1 >= 3 {
        fields.push(OFF_WAVEFORM_START);
    }
    if h.version.1 >= 4 && h.evlr_count > 0 {
        fields.push(OFF_EVLR_START);
    }
    for at in fields {
        let v = u64_at(out, at);
        if v >= old_start && v != 0 {
            let moved = v - old_start + new_start;
            out[at..at + 8].copy_from_slice(&moved.to_le_bytes());
        }
    }
}

fn compress(prefix: Vec<u8>, payload: &[u8], records: &[u8]) -> Result<Vec<u8>, LasError> {
    let laz = |e: &dyn std::fmt::Display| LasError::Laz(e.to_string());
    let vlr = laz::LazVlr::from_buffer(payload).map_err(|e| laz(&e))?;
    let result = catch_unwind(AssertUnwindSafe(|| -> Result<Vec<u8>, LasError> {
        let mut cursor = Cursor::new(prefix);
        cursor.seek(SeekFrom::End(0)).map_err(|e| laz(&e))?;
        let mut compressor = laz::LasZipCompressor::new(&mut cursor, vlr).map_err(|e| laz(&e))?;
        compressor.compress_many(records).map_err(|e| laz(&e))?;
        compressor.done().map_err(|e| laz(&e))?;
        drop(compressor);
        Ok(cursor.into_inner())
    }));
    result.unwrap_or_else(|_| Err(LasError::Laz("compression failed".into())))
}

/// Writes `positions` into the X/Y/Z of `records` (one each), re-quantised
/// to the file's scale and offset, and counts what that did into `report`;
/// `first` is the first point's index in the file (for errors).
pub(super) fn requantise(
    h: &LasHeader,
    records: &mut [u8],
    positions: &[[f64; 3]],
    first: usize,
    report: &mut QuantisationReport,
) -> Result<(), LasError> {
    let len = h.record_length as usize;
    for (i, (p, record)) in positions
        .iter()
        .zip(records.chunks_exact_mut(len))
        .enumerate()
    {
        // An axis the filter left exactly where it was decoded keeps its
        // integer: re-quantising is not exact for every scale and offset.
        let mut changed = false;
        let mut requested = false;
        for a in 0..3 {
            let stored = i32_at(record, 4 * a);
            if stored as f64 * h.scale[a] + h.offset[a] == p[a] {
                continue;
            }
            requested = true;
            let q = ((p[a] - h.offset[a]) / h.scale[a]).round();
            if !(q >= i32::MIN as f64 && q <= i32::MAX as f64) {
                return Err(LasError::CoordinateOutOfRange {
                    index: first + i,
                    axis: ['x', 'y', 'z'][a],
                    value: p[a],
                });
            }
            let q = q as i32;
            if q != stored {
                record[4 * a..4 * a + 4].copy_from_slice(&q.to_le_bytes());
                changed = true;
            }
        }
        if changed {
            report.moved += 1;
        } else if requested {
            report.unmovable += 1;
        }
    }
    Ok(())
}

/// The stored X/Y/Z integers' box over the records seen so far.
#[derive(Clone, Copy, Debug)]
pub(super) struct RecordBounds {
    lo: [i32; 3],
    hi: [i32; 3],
}

impl Default for RecordBounds {
    fn default() -> Self {
        Self {
            lo: [i32::MAX; 3],
            hi: [i32::MIN; 3],
        }
    }
}

impl RecordBounds {
    pub(super) fn add(&mut self, h: &LasHeader, records: &[u8]) {
        for record in records.chunks_exact(h.record_length as usize) {
            for a in 0..3 {
                let v = i32_at(record, 4 * a);
                self.lo[a] = self.lo[a].min(v);
                self.hi[a] = self.hi[a].max(v);
            }
        }
    }

    /// The header's max/min x, y, z (zero for no records).
    pub(super) fn write(&self, prefix: &mut [u8], h: &LasHeader) {
        let (lo, hi) = if self.lo[0] > self.hi[0] {
            ([0; 3], [0; 3])
        } else {
            (self.lo, self.hi)
        };
        for a in 0..3 {
            let max = hi[a] as f64 * h.scale[a] + h.offset[a];
            let min = lo[a] as f64 * h.scale[a] + h.offset[a];
            let at = OFF_BOUNDS + 16 * a;
            prefix[at..at + 8].copy_from_slice(&max.to_le_bytes());
            prefix[at + 8..at + 16].copy_from_slice(&min.to_le_bytes());
        }
    }
}

/// Point counts, total and per return, after points were removed. The legacy
/// (32-bit) fields stay zero where the file left them zero (LAS 1.4 with
/// formats 6–10) and are zeroed where the new count does not fit them.
fn write_counts(prefix: &mut [u8], h: &LasHeader, records: &[u8]) {
    let len = h.record_length as usize;
    let n = (records.len() / len) as u64;
    let mut by_return = [0u64; 15];
    for record in records.chunks_exact(len) {
        let r = h.return_number(record) as usize;
        if (1..=15).contains(&r) {
            by_return[r - 1] += 1;
        }
    }
    let legacy_used = u32_at(prefix, OFF_LEGACY_COUNT) != 0 || h.version.1 < 4;
    let fits = n <= u32::MAX as u64 && h.point_format < 6;
    let legacy = if legacy_used && fits { n as u32 } else { 0 };
    prefix[OFF_LEGACY_COUNT..OFF_LEGACY_COUNT + 4].copy_from_slice(&legacy.to_le_bytes());
    for (r, count) in by_return.iter().take(5).enumerate() {
        let v = if legacy != 0 { *count as u32 } else { 0 };
        let at = OFF_LEGACY_BY_RETURN + 4 * r;
        prefix[at..at + 4].copy_from_slice(&v.to_le_bytes());
    }
    if h.version.1 >= 4 {
        prefix[OFF_COUNT_14..OFF_COUNT_14 + 8].copy_from_slice(&n.to_le_bytes());
        for (r, count) in by_return.iter().enumerate() {
            let at = OFF_BY_RETURN_14 + 8 * r;
            prefix[at..at + 8].copy_from_slice(&count.to_le_bytes());
        }
    }
}

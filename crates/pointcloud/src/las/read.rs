//! LAS/LAZ reader over a complete byte buffer: every size the header declares
//! is checked against the bytes present before anything is allocated from it.

use std::io::{Cursor, Read, Seek, SeekFrom};
use std::panic::{AssertUnwindSafe, catch_unwind};

use super::LasCloud;
use super::error::LasError;
use super::header::*;
use crate::ply::ReadLimits;

/// LASzip's VLR: user id "laszip encoded", record id 22204.
pub(super) const LASZIP_USER_ID: &[u8] = b"laszip encoded";
pub(super) const LASZIP_RECORD_ID: u16 = 22204;

/// Bytes decompressed per call: memory grows with what the data really
/// holds, not with what the header claims.
pub(super) const LAZ_BLOCK_BYTES: usize = 8 << 20;

/// The most LAZ may expand: a thousand times its compressed bytes (LASzip
/// reaches 5–20× on real scans, ~100× on degenerate ones), plus 64 MiB.
pub(super) fn max_decompressed(compressed: usize) -> u128 {
    compressed as u128 * 1000 + (64 << 20)
}

pub fn read_las(data: &[u8], limits: &ReadLimits) -> Result<LasCloud, LasError> {
    if data.len() > limits.max_bytes {
        return Err(LasError::TooLarge {
            len: data.len(),
            limit: limits.max_bytes,
        });
    }
    let header = LasHeader::parse(data)?;
    if header.point_count > limits.max_points as u64 {
        return Err(LasError::TooManyPoints {
            count: header.point_count,
            limit: limits.max_points,
        });
    }
    let start = header.offset_to_point_data as usize;
    let (laz_vlr, (tail_start, tail_end)) = layout(
        &data[..start],
        &header,
        &mut Cursor::new(data),
        data.len() as u64,
    )?;
    let records = match &laz_vlr {
        None => data[start..tail_start as usize].to_vec(),
        Some(payload) => decompress(data, &header, payload)?,
    };
    let tail = data[tail_start as usize..tail_end as usize].to_vec();
    let len = header.record_length as usize;
    let positions = records
        .chunks_exact(len)
        .map(|r| header.position(r))
        .collect();
    Ok(LasCloud {
        positions,
        header,
        prefix: data[..start].to_vec(),
        records,
        tail,
        tail_start,
        laz_vlr,
    })
}

/// Where a LAS file's parts lie, checked against the file (`len` bytes,
/// read through `file`; `prefix` is everything before the point records)
/// before anything is sized from them: the laszip VLR's payload for LAZ, and
/// the span after the records that a rewrite carries on (for LAS all of it,
/// for LAZ the EVLRs).
pub(super) fn layout<R: Read + Seek>(
    prefix: &[u8],
    header: &LasHeader,
    file: &mut R,
    len: u64,
) -> Result<(Option<Vec<u8>>, (u64, u64)), LasError> {
    if header.point_count == 0 {
        return Err(LasError::EmptyCloud);
    }
    let payload = find_laszip_vlr(prefix, header)?.map(<[u8]>::to_vec);
    if is_copc(prefix, header)? {
        return Err(LasError::Unsupported(
            "COPC (cloud-optimized LAZ) is not supported: its octree index would not survive the rewrite; translate it to plain LAZ first".into(),
        ));
    }
    let start = header.offset_to_point_data as u64;
    let tail = match (LasHeader::compressed_bits(prefix), &payload) {
        (false, _) => {
            let end = start as u128 + header.point_count as u128 * header.record_length as u128;
            if end > len as u128 {
                return Err(LasError::DeclaredSizeExceedsBody {
                    count: header.point_count,
                    record_length: header.record_length,
                    offset: start,
                    available: len as usize,
                });
            }
            (end as u64, len)
        }
        (true, None) => {
            return Err(LasError::Laz(
                "the point format is marked compressed but there is no laszip VLR".into(),
            ));
        }
        (true, Some(payload)) => {
            if u16_at(prefix, 6) & 0b10 != 0 {
                return Err(LasError::Unsupported(
                    "LAZ with internal waveform packets is not supported".into(),
                ));
            }
            check_laz(file, len, header, payload)?;
            if header.version.1 >= 4 && header.evlr_count > 0 {
                let s = header.evlr_start;
                if s < start || s > len {
                    return Err(LasError::Header(format!(
                        "EVLRs start at byte {s}, outside the file's point data and end ({start}–{len})"
                    )));
                }
                (s, len)
            } else {
                (len, len)
            }
        }
    };
    Ok((payload, tail))
}

fn find_laszip_vlr<'a>(data: &'a [u8], header: &LasHeader) -> Result<Option<&'a [u8]>, LasError> {
    let (spans, _) = vlr_spans(data, header)?;
    Ok(spans
        .into_iter()
        .find_map(|(s, e, laszip)| laszip.then(|| &data[s + VLR_HEADER_SIZE..e])))
}

/// COPC puts its info VLR (user "copc", record 1) first.
fn is_copc(data: &[u8], header: &LasHeader) -> Result<bool, LasError> {
    let (spans, _) = vlr_spans(data, header)?;
    Ok(spans.iter().any(|&(s, _, _)| {
        let user = data[s + 2..s + 18].split(|&b| b == 0).next().unwrap_or(&[]);
        user == b"copc" && u16_at(data, s + 18) == 1
    }))
}

/// The VLRs between the header and the point data as (start, end, is the
/// laszip VLR), and where the last one ends.
pub(super) fn vlr_spans(
    data: &[u8],
    header: &LasHeader,
) -> Result<(Vec<(usize, usize, bool)>, usize), LasError> {
    let end = header.offset_to_point_data as usize;
    let mut at = header.header_size as usize;
    let mut spans = Vec::new();
    for _ in 0..header.vlr_count {
        if at + VLR_HEADER_SIZE > end {
            return Err(LasError::Vlr {
                offset: at,
                message: format!(
                    "the header declares {} VLRs but they run past the point data at byte {end}",
                    header.vlr_count
                ),
            });
        }
        let user_id = &data[at + 2..at + 18];
        let record_id = u16_at(data, at + 18);
        let length = u16_at(data, at + 20) as usize;
        let body = at + VLR_HEADER_SIZE;
        if body + length > end {
            return Err(LasError::Vlr {
                offset: at,
                message: format!("its {length} bytes run past the point data at byte {end}"),
            });
        }
        let user = user_id.split(|&b| b == 0).next().unwrap_or(&[]);
        let laszip = user == LASZIP_USER_ID && record_id == LASZIP_RECORD_ID;
        spans.push((at, body + length, laszip));
        at = body + length;
    }
    Ok((spans, at))
}

/// The chunk table's declared size, checked before laz-rs sizes a buffer by
/// it: no more chunks than the points need, and the table inside the file
/// (`len` bytes, read through `file`).
fn check_chunk_table<R: Read + Seek>(
    file: &mut R,
    len: u64,
    header: &LasHeader,
    chunk_size: u32,
) -> Result<(), LasError> {
    let start = header.offset_to_point_data as u64;
    let bad = |m: String| Err(LasError::Laz(m));
    if start + 8 > len {
        return bad("the point data is shorter than its chunk-table offset".into());
    }
    let mut table = i64::from_le_bytes(bytes_at(file, start)?);
    if table == -1 {
        // Written by a streaming writer: the offset is in the last 8 bytes.
        table = if len >= 8 {
            i64::from_le_bytes(bytes_at(file, len - 8)?)
        } else {
            -1
        };
    }
    if table < (start + 8) as i64 || table as u128 + 8 > len as u128 {
        return bad(format!(
            "the chunk table is said to start at byte {table}, outside the point data ({}–{len})",
            start + 8,
        ));
    }
    let count = u32::from_le_bytes(bytes_at(file, table as u64 + 4)?) as u64;
    let points = header.point_count;
    let most = if chunk_size == u32::MAX {
        points
    } else {
        points.div_ceil(chunk_size.max(1) as u64)
    };
    if count > most.max(1) || count > len {
        return bad(format!(
            "the chunk table declares {count} chunks for {points} points (at most {most})"
        ));
    }
    Ok(())
}

/// `N` bytes at `offset` of `file`.
fn bytes_at<R: Read + Seek, const N: usize>(
    file: &mut R,
    offset: u64,
) -> Result<[u8; N], LasError> {
    let mut buf = [0u8; N];
    file.seek(SeekFrom::Start(offset))
        .and_then(|_| file.read_exact(&mut buf))
        .map_err(|e| LasError::Laz(format!("reading {N} bytes at {offset}: {e}")))?;
    Ok(buf)
}

/// The chunk table, read once here so that its entries can be checked: the
/// chunks' bytes must fit in the file (laz-rs sums them unchecked to seek).
fn read_chunk_table<R: Read + Seek>(
    file: &mut R,
    len: u64,
    header: &LasHeader,
    vlr: &laz::LazVlr,
) -> Result<laz::laszip::ChunkTable, LasError> {
    let bad = |m: String| LasError::Laz(m);
    let table = catch_unwind(AssertUnwindSafe(|| {
        file.seek(SeekFrom::Start(header.offset_to_point_data as u64))?;
        laz::laszip::ChunkTable::read_from(&mut *file, vlr)
    }))
    .map_err(|_| bad("the chunk table is corrupt".into()))?
    .map_err(|e| bad(format!("chunk table: {e}")))?;
    let total = table
        .as_ref()
        .iter()
        .try_fold(0u64, |sum, c| sum.checked_add(c.byte_count));
    if total.is_none_or(|t| t > len) {
        return Err(bad(format!(
            "the chunk table's {} chunks hold more bytes than the file",
            table.len()
        )));
    }
    Ok(table)
}

/// LAS 1.4 layered chunks (formats 6–10) declare each layer's byte size, and
/// laz-rs allocates that much before reading it: every declared size is
/// checked against its chunk's size in the chunk table first, so a small file
/// cannot make the reader allocate gigabytes.
fn check_layer_sizes<R: Read + Seek>(
    file: &mut R,
    len: u64,
    header: &LasHeader,
    vlr: &laz::LazVlr,
    table: &laz::laszip::ChunkTable,
) -> Result<(), LasError> {
    use laz::LazItemType as T;
    let mut layers = 0usize;
    let mut layered = false;
    for item in vlr.items() {
        layers += match item.item_type() {
            T::Point14 => {
                layered = true;
                9
            }
            T::RGB14 | T::WavePacket14 => 1,
            T::RGBNIR14 => 2,
            T::Byte14(n) => n as usize,
            _ => 0,
        };
    }
    if !layered {
        return Ok(());
    }
    let bad = |m: String| LasError::Laz(m);
    let entries = table.as_ref();
    let needed = if vlr.uses_variable_size_chunks() {
        1
    } else {
        header.point_count.div_ceil(vlr.chunk_size().max(1) as u64)
    };
    let chunks = if (entries.len() as u64) < needed {
        entries.len() + 1
    } else {
        entries.len()
    };
    let mut at = header.offset_to_point_data as u64 + 8;
    for i in 0..chunks {
        let limit = match entries.get(i) {
            Some(chunk) => chunk.byte_count,
            None => len.saturating_sub(at),
        };
        let sizes = at + header.record_length as u64 + 4;
        let end = sizes + 4 * layers as u64;
        if end > len {
            break; // the decompressor reports the short read
        }
        let mut total = 0u64;
        for l in 0..layers {
            total += u32::from_le_bytes(bytes_at(file, sizes + 4 * l as u64)?) as u64;
        }
        if total > limit || total > len {
            return Err(bad(format!(
                "chunk {i} declares {total} bytes of layers in {limit} bytes"
            )));
        }
        at = at.saturating_add(limit);
    }
    Ok(())
}

/// The laszip VLR parsed and the compressed stream's sizes checked against
/// the file (`len` bytes through `file`) before laz-rs allocates from them.
fn check_laz<R: Read + Seek>(
    file: &mut R,
    len: u64,
    header: &LasHeader,
    payload: &[u8],
) -> Result<laz::LazVlr, LasError> {
    let laz = |e: &dyn std::fmt::Display| LasError::Laz(e.to_string());
    let vlr = laz::LazVlr::from_buffer(payload).map_err(|e| laz(&e))?;
    if vlr.items_size() != header.record_length as u64 {
        return Err(LasError::Laz(format!(
            "the laszip VLR describes {}-byte records but the header says {}",
            vlr.items_size(),
            header.record_length
        )));
    }
    let n = header.point_count;
    let record = header.record_length as u64;
    let compressed = len.saturating_sub(header.offset_to_point_data as u64);
    if n as u128 * record as u128 > max_decompressed(compressed as usize) {
        return Err(LasError::Laz(format!(
            "{compressed} compressed bytes cannot hold {n} points of {record} bytes"
        )));
    }
    check_chunk_table(file, len, header, vlr.chunk_size())?;
    let table = read_chunk_table(file, len, header, &vlr)?;
    check_layer_sizes(file, len, header, &vlr, &table)?;
    Ok(vlr)
}

/// Decompresses `out.len()` bytes of records, a panic in laz-rs (which
/// indexes its input on trust in places) turned into an error.
pub(super) fn decompress_into<R: Read + Seek + Send + Sync>(
    decompressor: &mut laz::LasZipDecompressor<'_, R>,
    out: &mut [u8],
    first: u64,
) -> Result<(), LasError> {
    catch_unwind(AssertUnwindSafe(|| decompressor.decompress_many(out)))
        .map_err(|_| LasError::Laz("the compressed point data is corrupt".into()))?
        .map_err(|e| LasError::Laz(format!("point {first}: {e}")))
}

fn decompress(data: &[u8], header: &LasHeader, payload: &[u8]) -> Result<Vec<u8>, LasError> {
    let laz = |e: &dyn std::fmt::Display| LasError::Laz(e.to_string());
    // `layout` has checked the stream's sizes.
    let vlr = laz::LazVlr::from_buffer(payload).map_err(|e| laz(&e))?;
    let n = header.point_count as usize;
    let len = header.record_length as usize;
    let mut cursor = Cursor::new(data);
    cursor.set_position(header.offset_to_point_data as u64);
    let mut decompressor = catch_unwind(AssertUnwindSafe(|| {
        laz::LasZipDecompressor::new(cursor, vlr)
    }))
    .map_err(|_| LasError::Laz("the compressed point data is corrupt".into()))?
    .map_err(|e| laz(&e))?;
    let mut records = Vec::new();
    let mut done = 0;
    let block_points = (LAZ_BLOCK_BYTES / len).max(1);
    while done < n {
        let block = (n - done).min(block_points);
        let from = records.len();
        records.resize(from + block * len, 0);
        decompress_into(&mut decompressor, &mut records[from..], done as u64)?;
        done += block;
    }
    Ok(records)
}

//! LAS/LAZ read and written block by block on disk, for scenes too large to
//! hold in memory: the same checks as [`read_las`](super::read_las) before
//! anything is allocated, and the same bytes out as
//! [`write_las`](super::write_las) for the same positions (a test holds the
//! two to it).

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use super::LasCloud;
use super::error::LasError;
use super::header::*;
use super::read::{decompress_into, layout};
use super::write::{QuantisationReport, RecordBounds, requantise, shift_tail_offsets};

/// The most bytes before the point records (header and VLRs) a streamed file
/// may have; they are held in memory.
const MAX_PREFIX_BYTES: u64 = 64 << 20;
/// The most bytes after the point records (EVLRs) held in memory when LAS is
/// converted to LAZ or back; without a conversion they are copied through.
const MAX_TAIL_BYTES: u64 = 64 << 20;

fn io_error(path: &Path, what: &str, e: std::io::Error) -> LasError {
    LasError::Io(format!("{} ({what}): {e}", path.display()))
}

/// A LAS or LAZ file on disk, read a block of records at a time.
pub struct LasFileReader {
    path: PathBuf,
    /// The header, the VLRs and the laszip VLR, without points or tail.
    shell: LasCloud,
    /// Bytes after the point records that go on into the output: for LAS
    /// everything after them, for LAZ the EVLRs.
    tail: (u64, u64),
    source: Source,
    next: u64,
}

enum Source {
    Plain(BufReader<File>),
    Laz(Box<laz::LasZipDecompressor<'static, BufReader<File>>>),
}

impl LasFileReader {
    pub fn open(path: &Path) -> Result<Self, LasError> {
        let io = |what, e| io_error(path, what, e);
        let mut file = File::open(path).map_err(|e| io("open", e))?;
        let len = file.metadata().map_err(|e| io("metadata", e))?.len();
        let mut head = vec![0u8; len.min(HEADER_SIZE_14 as u64) as usize];
        file.read_exact(&mut head).map_err(|e| io("header", e))?;
        if head.len() < 4 || &head[..4] != SIGNATURE {
            return Err(LasError::NotLas);
        }
        let mut prefix_len = head.len() as u64;
        if head.len() >= OFF_POINT_DATA + 4 {
            let offset = u32_at(&head, OFF_POINT_DATA) as u64;
            if offset > len {
                return Err(LasError::Header(format!(
                    "offset to point data {offset} is outside the file ({len} bytes)"
                )));
            }
            if offset > MAX_PREFIX_BYTES {
                return Err(LasError::Unsupported(format!(
                    "{offset} bytes of header and VLRs, over the {MAX_PREFIX_BYTES} a streamed file may have"
                )));
            }
            prefix_len = prefix_len.max(offset);
        }
        let mut prefix = vec![0u8; prefix_len as usize];
        file.seek(SeekFrom::Start(0))
            .and_then(|_| file.read_exact(&mut prefix))
            .map_err(|e| io("header", e))?;
        let header = LasHeader::parse(&prefix)?;
        prefix.truncate(header.offset_to_point_data as usize);
        let (payload, tail) = layout(&prefix, &header, &mut file, len)?;
        let shell = LasCloud {
            positions: Vec::new(),
            header,
            prefix,
            records: Vec::new(),
            tail: Vec::new(),
            tail_start: tail.0,
            laz_vlr: payload,
        };
        let source = open_source(path, &shell)?;
        Ok(Self {
            path: path.to_path_buf(),
            shell,
            tail,
            source,
            next: 0,
        })
    }

    pub fn header(&self) -> &LasHeader {
        &self.shell.header
    }

    pub fn point_count(&self) -> u64 {
        self.shell.header.point_count
    }

    pub fn is_compressed(&self) -> bool {
        self.shell.is_compressed()
    }

    /// Back to the first record.
    pub fn rewind(&mut self) -> Result<(), LasError> {
        self.source = open_source(&self.path, &self.shell)?;
        self.next = 0;
        Ok(())
    }

    /// Reads the next records, at most `max_points` of them, into `out`
    /// (replacing what it held); returns how many, 0 at the end.
    pub fn read_records(
        &mut self,
        max_points: usize,
        out: &mut Vec<u8>,
    ) -> Result<usize, LasError> {
        let n = (self.point_count() - self.next).min(max_points as u64) as usize;
        let len = self.shell.header.record_length as usize;
        out.clear();
        out.resize(n * len, 0);
        match &mut self.source {
            Source::Plain(file) => file
                .read_exact(out)
                .map_err(|e| io_error(&self.path, "point records", e))?,
            Source::Laz(decompressor) => decompress_into(decompressor, out, self.next)?,
        }
        self.next += n as u64;
        Ok(n)
    }

    /// The bytes after the records that the output carries, read whole (for
    /// a conversion, which rewrites them).
    fn tail_bytes(&self) -> Result<Vec<u8>, LasError> {
        let (start, end) = self.tail;
        if end - start > MAX_TAIL_BYTES {
            return Err(LasError::Unsupported(format!(
                "{} bytes after the point records, over the {MAX_TAIL_BYTES} a streamed conversion may carry; keep the input's format",
                end - start
            )));
        }
        let mut file = File::open(&self.path).map_err(|e| io_error(&self.path, "open", e))?;
        let mut tail = vec![0u8; (end - start) as usize];
        file.seek(SeekFrom::Start(start))
            .and_then(|_| file.read_exact(&mut tail))
            .map_err(|e| io_error(&self.path, "tail", e))?;
        Ok(tail)
    }
}

fn open_source(path: &Path, shell: &LasCloud) -> Result<Source, LasError> {
    let mut file = BufReader::with_capacity(
        1 << 20,
        File::open(path).map_err(|e| io_error(path, "open", e))?,
    );
    file.seek(SeekFrom::Start(shell.header.offset_to_point_data as u64))
        .map_err(|e| io_error(path, "seek", e))?;
    Ok(match &shell.laz_vlr {
        None => Source::Plain(file),
        Some(payload) => {
            let vlr =
                laz::LazVlr::from_buffer(payload).map_err(|e| LasError::Laz(e.to_string()))?;
            let decompressor =
                catch_unwind(AssertUnwindSafe(|| laz::LasZipDecompressor::new(file, vlr)))
                    .map_err(|_| LasError::Laz("the compressed point data is corrupt".into()))?
                    .map_err(|e| LasError::Laz(e.to_string()))?;
            Source::Laz(Box::new(decompressor))
        }
    })
}

/// A LAS or LAZ file written a block of records at a time: the reader's
/// file with X/Y/Z re-quantised, bounds updated where a point moved.
pub struct LasFileWriter {
    path: PathBuf,
    shell: LasCloud,
    /// Where the input's tail is copied from when there is no conversion.
    tail_from: Option<(PathBuf, u64, u64)>,
    sink: Sink,
    bounds: RecordBounds,
    report: QuantisationReport,
    written: u64,
}

enum Sink {
    Plain(BufWriter<File>),
    Laz(Box<laz::LasZipCompressor<'static, BufWriter<File>>>),
}

impl LasFileWriter {
    /// Starts `path` as the reader's file, as LAZ if `compressed`.
    pub fn create(path: &Path, reader: &LasFileReader, compressed: bool) -> Result<Self, LasError> {
        let (shell, tail_from) = if compressed == reader.is_compressed() {
            let (s, e) = reader.tail;
            (
                reader.shell.clone(),
                Some((reader.path.clone(), s, e.max(s))),
            )
        } else {
            let mut shell = reader.shell.clone();
            shell.tail = reader.tail_bytes()?;
            (shell.with_compression(compressed)?, None)
        };
        let mut out = BufWriter::with_capacity(
            1 << 20,
            File::create(path).map_err(|e| io_error(path, "create", e))?,
        );
        out.write_all(&shell.prefix)
            .map_err(|e| io_error(path, "header", e))?;
        let sink = match &shell.laz_vlr {
            None => Sink::Plain(out),
            Some(payload) => {
                let vlr =
                    laz::LazVlr::from_buffer(payload).map_err(|e| LasError::Laz(e.to_string()))?;
                let compressor =
                    catch_unwind(AssertUnwindSafe(|| laz::LasZipCompressor::new(out, vlr)))
                        .map_err(|_| LasError::Laz("compression failed".into()))?
                        .map_err(|e| LasError::Laz(e.to_string()))?;
                Sink::Laz(Box::new(compressor))
            }
        };
        Ok(Self {
            path: path.to_path_buf(),
            shell,
            tail_from,
            sink,
            bounds: RecordBounds::default(),
            report: QuantisationReport::default(),
            written: 0,
        })
    }

    /// Writes the next records (as read) with `positions` (one per record)
    /// as their X/Y/Z.
    pub fn write_block(
        &mut self,
        records: &mut [u8],
        positions: &[[f64; 3]],
    ) -> Result<(), LasError> {
        let h = &self.shell.header;
        assert_eq!(
            records.len(),
            positions.len() * h.record_length as usize,
            "one position per record"
        );
        requantise(
            h,
            records,
            positions,
            self.written as usize,
            &mut self.report,
        )?;
        self.bounds.add(h, records);
        match &mut self.sink {
            Sink::Plain(out) => out
                .write_all(records)
                .map_err(|e| io_error(&self.path, "point records", e))?,
            Sink::Laz(compressor) => {
                catch_unwind(AssertUnwindSafe(|| compressor.compress_many(records)))
                    .map_err(|_| LasError::Laz("compression failed".into()))?
                    .map_err(|e| LasError::Laz(e.to_string()))?
            }
        }
        self.written += positions.len() as u64;
        Ok(())
    }

    /// Writes what follows the records and the final header.
    pub fn finish(self) -> Result<QuantisationReport, LasError> {
        let Self {
            path,
            mut shell,
            tail_from,
            sink,
            bounds,
            report,
            written,
        } = self;
        let io = |what, e| io_error(&path, what, e);
        let h = &shell.header;
        if written != h.point_count {
            return Err(LasError::Io(format!(
                "{}: {written} of {} points written",
                path.display(),
                h.point_count
            )));
        }
        let mut out = match sink {
            Sink::Plain(out) => out,
            Sink::Laz(mut compressor) => {
                catch_unwind(AssertUnwindSafe(|| compressor.done()))
                    .map_err(|_| LasError::Laz("compression failed".into()))?
                    .map_err(|e| LasError::Laz(e.to_string()))?;
                compressor.into_inner()
            }
        };
        let tail_start = out.stream_position().map_err(|e| io("seek", e))?;
        let has_tail = match &tail_from {
            Some((_, s, e)) => e > s,
            None => !shell.tail.is_empty(),
        };
        if shell.laz_vlr.is_some() {
            if has_tail {
                shell.prefix[OFF_EVLR_START..OFF_EVLR_START + 8]
                    .copy_from_slice(&tail_start.to_le_bytes());
            }
        } else {
            shift_tail_offsets(&mut shell.prefix, tail_start, h, shell.tail_start);
        }
        match tail_from {
            Some((input, s, e)) => {
                let mut from = File::open(&input).map_err(|e| io_error(&input, "open", e))?;
                from.seek(SeekFrom::Start(s))
                    .map_err(|e| io_error(&input, "seek", e))?;
                let copied =
                    std::io::copy(&mut from.take(e - s), &mut out).map_err(|e| io("tail", e))?;
                if copied != e - s {
                    return Err(LasError::Io(format!(
                        "{}: the input's last {} bytes could not be read",
                        input.display(),
                        e - s
                    )));
                }
            }
            None => out.write_all(&shell.tail).map_err(|e| io("tail", e))?,
        }
        if report.moved > 0 {
            bounds.write(&mut shell.prefix, h);
        }
        out.seek(SeekFrom::Start(0))
            .and_then(|_| out.write_all(&shell.prefix))
            .and_then(|_| out.flush())
            .map_err(|e| io("header", e))?;
        Ok(report)
    }
}

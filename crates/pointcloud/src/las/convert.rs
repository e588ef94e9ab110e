//! LAS ↔ LAZ: the same points and header, with or without LASzip.

use super::LasCloud;
use super::error::LasError;
use super::header::*;
use super::read::{LASZIP_RECORD_ID, LASZIP_USER_ID, vlr_spans};

impl LasCloud {
    /// This cloud as LAZ (`compressed`) or plain LAS. LAZ cannot carry
    /// internal waveform packets; bytes between the records and the EVLRs
    /// (which no reader can find) are not carried into LAZ.
    pub fn with_compression(&self, compressed: bool) -> Result<LasCloud, LasError> {
        if compressed == self.is_compressed() {
            return Ok(self.clone());
        }
        let mut out = self.clone();
        let (spans, vlrs_end) = vlr_spans(&self.prefix, &self.header)?;
        let vlr_count = u32_at(&self.prefix, OFF_VLR_COUNT);
        if compressed {
            if u16_at(&self.prefix, 6) & 0b10 != 0 {
                return Err(LasError::Unsupported(
                    "LAZ cannot carry internal waveform packets".into(),
                ));
            }
            let items = laz::LazItemRecordBuilder::default_for_point_format_id(
                self.header.point_format,
                self.header.extra_bytes(),
            )
            .map_err(|e| LasError::Laz(e.to_string()))?;
            let vlr = laz::LazVlr::from_laz_items(items);
            let mut payload = Vec::new();
            vlr.write_to(&mut payload)
                .map_err(|e| LasError::Laz(e.to_string()))?;
            let mut record = vec![0u8; VLR_HEADER_SIZE];
            record[2..2 + LASZIP_USER_ID.len()].copy_from_slice(LASZIP_USER_ID);
            record[18..20].copy_from_slice(&LASZIP_RECORD_ID.to_le_bytes());
            record[20..22].copy_from_slice(&(payload.len() as u16).to_le_bytes());
            record[22..22 + 12].copy_from_slice(b"by hybridpf\0");
            record.extend_from_slice(&payload);
            out.prefix
                .splice(vlrs_end..vlrs_end, record.iter().copied());
            set_layout(&mut out, vlr_count + 1, record.len() as i64, 0x80);
            out.laz_vlr = Some(payload);
            // Only the EVLRs go on: the LAZ writer places them after the chunk table.
            if self.header.version.1 >= 4 && self.header.evlr_count > 0 {
                let skip = self.header.evlr_start.saturating_sub(self.tail_start) as usize;
                out.tail = self.tail[skip.min(self.tail.len())..].to_vec();
                out.tail_start = self.header.evlr_start;
            } else {
                out.tail.clear();
            }
        } else {
            let Some(&(s, e, _)) = spans.iter().find(|s| s.2) else {
                return Err(LasError::Laz("no laszip VLR to remove".into()));
            };
            out.prefix.drain(s..e);
            set_layout(&mut out, vlr_count - 1, -((e - s) as i64), 0);
            out.laz_vlr = None;
        }
        Ok(out)
    }
}

/// Updates the VLR count, the offset to the point data and the format's
/// compression bits after a VLR was added or removed.
fn set_layout(out: &mut LasCloud, vlr_count: u32, delta: i64, bits: u8) {
    let offset = (out.header.offset_to_point_data as i64 + delta) as u32;
    out.header.offset_to_point_data = offset;
    out.header.vlr_count = vlr_count;
    let p = &mut out.prefix;
    p[OFF_VLR_COUNT..OFF_VLR_COUNT + 4].copy_from_slice(&vlr_count.to_le_bytes());
    p[OFF_POINT_DATA..OFF_POINT_DATA + 4].copy_from_slice(&offset.to_le_bytes());
    p[OFF_POINT_FORMAT] = (p[OFF_POINT_FORMAT] & 0x3f) | bits;
}

//! Extra bytes (LAS 1.4 R15 §2.5.5, used by every version in practice): a
//! per-point float appended to each record and described in the Extra Bytes
//! VLR (user "LASF_Spec", record 4), as CloudCompare and PDAL read them.

use super::LasCloud;
use super::error::LasError;
use super::header::*;
use super::read::vlr_spans;

const SPEC_USER_ID: &[u8] = b"LASF_Spec";
const EXTRA_BYTES_RECORD_ID: u16 = 4;
const DESCRIPTOR_SIZE: usize = 192;
/// Extra-bytes data type 9: float.
const TYPE_FLOAT: u8 = 9;

impl LasCloud {
    /// Appends a float32 extra-bytes field `name` holding `values` (one per point).
    pub fn push_extra_f32(
        &mut self,
        name: &str,
        description: &str,
        values: &[f32],
    ) -> Result<(), LasError> {
        assert_eq!(values.len(), self.len(), "one value per point");
        if name.len() > 32 || description.len() > 32 {
            return Err(LasError::Unsupported(
                "extra-bytes names and descriptions hold 32 bytes".into(),
            ));
        }
        let old_len = self.header.record_length as usize;
        let new_len = old_len + 4;
        if new_len > u16::MAX as usize {
            return Err(LasError::Unsupported(
                "the point records cannot grow past 65535 bytes".into(),
            ));
        }
        let mut descriptor = vec![0u8; DESCRIPTOR_SIZE];
        descriptor[2] = TYPE_FLOAT;
        descriptor[4..4 + name.len()].copy_from_slice(name.as_bytes());
        descriptor[160..160 + description.len()].copy_from_slice(description.as_bytes());

        let (spans, vlrs_end) = vlr_spans(&self.prefix, &self.header)?;
        let existing = spans.iter().find(|&&(s, _, _)| {
            let user = self.prefix[s + 2..s + 18]
                .split(|&b| b == 0)
                .next()
                .unwrap_or(&[]);
            user == SPEC_USER_ID && u16_at(&self.prefix, s + 18) == EXTRA_BYTES_RECORD_ID
        });
        let mut vlr_count = self.header.vlr_count;
        match existing {
            Some(&(s, e, _)) => {
                let length = e - s - VLR_HEADER_SIZE + DESCRIPTOR_SIZE;
                if length > u16::MAX as usize {
                    return Err(LasError::Unsupported("the Extra Bytes VLR is full".into()));
                }
                self.prefix[s + 20..s + 22].copy_from_slice(&(length as u16).to_le_bytes());
                self.prefix.splice(e..e, descriptor.iter().copied());
            }
            None => {
                let mut vlr = vec![0u8; VLR_HEADER_SIZE];
                vlr[2..2 + SPEC_USER_ID.len()].copy_from_slice(SPEC_USER_ID);
                vlr[18..20].copy_from_slice(&EXTRA_BYTES_RECORD_ID.to_le_bytes());
                vlr[20..22].copy_from_slice(&(DESCRIPTOR_SIZE as u16).to_le_bytes());
                vlr[22..33].copy_from_slice(b"Extra Bytes");
                vlr.extend_from_slice(&descriptor);
                self.prefix.splice(vlrs_end..vlrs_end, vlr.iter().copied());
                vlr_count += 1;
            }
        }
        let grown = DESCRIPTOR_SIZE
            + if existing.is_some() {
                0
            } else {
                VLR_HEADER_SIZE
            };
        let offset = self.header.offset_to_point_data + grown as u32;
        self.header.offset_to_point_data = offset;
        self.header.vlr_count = vlr_count;
        self.header.record_length = new_len as u16;
        let p = &mut self.prefix;
        p[OFF_VLR_COUNT..OFF_VLR_COUNT + 4].copy_from_slice(&vlr_count.to_le_bytes());
        p[OFF_POINT_DATA..OFF_POINT_DATA + 4].copy_from_slice(&offset.to_le_bytes());
        p[OFF_RECORD_LENGTH..OFF_RECORD_LENGTH + 2]
            .copy_from_slice(&(new_len as u16).to_le_bytes());

        let mut records = Vec::with_capacity(self.len() * new_len);
        for (rec, v) in self.records.chunks_exact(old_len).zip(values) {
            records.extend_from_slice(rec);
            records.extend_from_slice(&v.to_le_bytes());
        }
        self.records = records;

        if self.is_compressed() {
            // LASzip describes the extra bytes too: a new item list, in place of the old VLR.
            let items = laz::LazItemRecordBuilder::default_for_point_format_id(
                self.header.point_format,
                self.header.extra_bytes(),
            )
            .map_err(|e| LasError::Laz(e.to_string()))?;
            let mut payload = Vec::new();
            laz::LazVlr::from_laz_items(items)
                .write_to(&mut payload)
                .map_err(|e| LasError::Laz(e.to_string()))?;
            let (spans, _) = vlr_spans(&self.prefix, &self.header)?;
            let &(s, e, _) = spans.iter().find(|s| s.2).expect("LAZ has a laszip VLR");
            let delta = payload.len() as i64 - (e - s - VLR_HEADER_SIZE) as i64;
            self.prefix[s + 20..s + 22].copy_from_slice(&(payload.len() as u16).to_le_bytes());
            self.prefix
                .splice(s + VLR_HEADER_SIZE..e, payload.iter().copied());
            let offset = (self.header.offset_to_point_data as i64 + delta) as u32;
            self.header.offset_to_point_data = offset;
            self.prefix[OFF_POINT_DATA..OFF_POINT_DATA + 4].copy_from_slice(&offset.to_le_bytes());
            self.laz_vlr = Some(payload);
        }
        Ok(())
    }
}

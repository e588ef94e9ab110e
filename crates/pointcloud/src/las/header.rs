//! The fields of the LAS public header block that reading and writing need,
//! at their fixed offsets (the same in every version; 1.3 and 1.4 only append).

use super::error::LasError;

/// Record sizes of point formats 0–10 without extra bytes (LAS 1.4 R15, Table 7 ff.).
pub const POINT_FORMAT_SIZES: [u16; 11] = [20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67];

pub(super) const SIGNATURE: &[u8; 4] = b"LASF";
pub(super) const OFF_VERSION_MAJOR: usize = 24;
pub(super) const OFF_HEADER_SIZE: usize = 94;
pub(super) const OFF_POINT_DATA: usize = 96;
pub(super) const OFF_VLR_COUNT: usize = 100;
pub(super) const OFF_POINT_FORMAT: usize = 104;
pub(super) const OFF_RECORD_LENGTH: usize = 105;
pub(super) const OFF_LEGACY_COUNT: usize = 107;
pub(super) const OFF_LEGACY_BY_RETURN: usize = 111;
pub(super) const OFF_SCALE: usize = 131;
pub(super) const OFF_OFFSET: usize = 155;
/// max x, min x, max y, min y, max z, min z.
pub(super) const OFF_BOUNDS: usize = 179;
pub(super) const OFF_WAVEFORM_START: usize = 227;
pub(super) const OFF_EVLR_START: usize = 235;
pub(super) const OFF_EVLR_COUNT: usize = 243;
pub(super) const OFF_COUNT_14: usize = 247;
pub(super) const OFF_BY_RETURN_14: usize = 255;
pub(super) const HEADER_SIZE_12: usize = 227;
pub(super) const HEADER_SIZE_13: usize = 235;
pub(super) const HEADER_SIZE_14: usize = 375;
pub(super) const VLR_HEADER_SIZE: usize = 54;

/// What the reader found in the header.
#[derive(Clone, Debug, PartialEq)]
pub struct LasHeader {
    pub version: (u8, u8),
    /// Point data record format, 0–10 (compression bits removed).
    pub point_format: u8,
    /// Bytes per record: the format's size plus extra bytes.
    pub record_length: u16,
    pub point_count: u64,
    pub scale: [f64; 3],
    pub offset: [f64; 3],
    pub header_size: u16,
    pub offset_to_point_data: u32,
    pub vlr_count: u32,
    /// LAS 1.4: where the EVLRs start and how many there are.
    pub evlr_start: u64,
    pub evlr_count: u32,
    /// Set when points were removed: counts are recomputed on write.
    pub(super) counts_changed: bool,
}

impl LasHeader {
    pub fn extra_bytes(&self) -> u16 {
        self.record_length - POINT_FORMAT_SIZES[self.point_format as usize]
    }

    /// Offset of the classification byte in a record and the bits that hold the class.
    pub(super) fn classification_field(&self) -> (usize, u8) {
        if self.point_format >= 6 {
            (16, 0xff)
        } else {
            (15, 0x1f)
        }
    }

    /// A record's X/Y/Z (stored integer × scale + offset).
    pub fn position(&self, record: &[u8]) -> [f64; 3] {
        let mut p = [0.0; 3];
        for (a, v) in p.iter_mut().enumerate() {
            *v = i32_at(record, 4 * a) as f64 * self.scale[a] + self.offset[a];
        }
        p
    }

    /// A record's ASPRS classification (formats 0–5: the low five bits;
    /// 6–10: the whole byte).
    pub fn classification(&self, record: &[u8]) -> u8 {
        let (offset, mask) = self.classification_field();
        record[offset] & mask
    }

    /// The return number of a record (1-based; 0 where the file says 0).
    pub(super) fn return_number(&self, record: &[u8]) -> u8 {
        if self.point_format >= 6 {
            record[14] & 0x0f
        } else {
            record[14] & 0x07
        }
    }

    pub(super) fn parse(data: &[u8]) -> Result<Self, LasError> {
        if data.len() < 4 || &data[..4] != SIGNATURE {
            return Err(LasError::NotLas);
        }
        if data.len() < HEADER_SIZE_12 {
            return Err(LasError::Header(format!(
                "the file is {} bytes, shorter than a LAS header (227)",
                data.len()
            )));
        }
        let version = (data[OFF_VERSION_MAJOR], data[OFF_VERSION_MAJOR + 1]);
        if version.0 != 1 || version.1 > 4 {
            return Err(LasError::Header(format!(
                "LAS version {}.{} is not supported (1.0–1.4)",
                version.0, version.1
            )));
        }
        let header_size = u16_at(data, OFF_HEADER_SIZE);
        let needed = match version.1 {
            0..=2 => HEADER_SIZE_12,
            3 => HEADER_SIZE_13,
            _ => HEADER_SIZE_14,
        };
        if (header_size as usize) < needed || header_size as usize > data.len() {
            return Err(LasError::Header(format!(
                "header size {header_size} is invalid for LAS {}.{} ({needed} or more, within the file's {} bytes)",
                version.0,
                version.1,
                data.len()
            )));
        }
        let offset_to_point_data = u32_at(data, OFF_POINT_DATA);
        if offset_to_point_data < header_size as u32 || offset_to_point_data as usize > data.len() {
            return Err(LasError::Header(format!(
                "offset to point data {offset_to_point_data} is outside the file (header {header_size} bytes, file {} bytes)",
                data.len()
            )));
        }
        let raw_format = data[OFF_POINT_FORMAT];
        let point_format = raw_format & 0x3f;
        if point_format > 10 {
            return Err(LasError::Header(format!(
                "point data record format {point_format} is not defined (0–10)"
            )));
        }
        let record_length = u16_at(data, OFF_RECORD_LENGTH);
        let min = POINT_FORMAT_SIZES[point_format as usize];
        if record_length < min {
            return Err(LasError::Header(format!(
                "record length {record_length} is shorter than point format {point_format}'s {min} bytes"
            )));
        }
        let legacy = u32_at(data, OFF_LEGACY_COUNT) as u64;
        let (evlr_start, evlr_count, point_count) = if version.1 >= 4 {
            let c14 = u64_at(data, OFF_COUNT_14);
            (
                u64_at(data, OFF_EVLR_START),
                u32_at(data, OFF_EVLR_COUNT),
                if c14 == 0 { legacy } else { c14 },
            )
        } else {
            (0, 0, legacy)
        };
        let mut scale = [0.0; 3];
        let mut offset = [0.0; 3];
        for a in 0..3 {
            scale[a] = f64_at(data, OFF_SCALE + 8 * a);
            offset[a] = f64_at(data, OFF_OFFSET + 8 * a);
            if !(scale[a].is_finite() && scale[a] != 0.0 && offset[a].is_finite()) {
                return Err(LasError::Header(format!(
                    "{} scale {} / offset {} must be finite and the scale non-zero",
                    ['x', 'y', 'z'][a],
                    scale[a],
                    offset[a]
                )));
            }
        }
        Ok(Self {
            version,
            point_format,
            record_length,
            point_count,
            scale,
            offset,
            header_size,
            offset_to_point_data,
            vlr_count: u32_at(data, OFF_VLR_COUNT),
            evlr_start,
            evlr_count,
            counts_changed: false,
        })
    }

    /// True when the format byte carries LASzip's compression bits.
    pub(super) fn compressed_bits(data: &[u8]) -> bool {
        data[OFF_POINT_FORMAT] & 0xc0 != 0
    }
}

pub(super) fn u16_at(d: &[u8], o: usize) -> u16 {
    u16::from_le_bytes(d[o..o + 2].try_into().expect("2 bytes"))
}
pub(super) fn u32_at(d: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(d[o..o + 4].try_into().expect("4 bytes"))
}
pub(super) fn i32_at(d: &[u8], o: usize) -> i32 {
    i32::from_le_bytes(d[o..o + 4].try_into().expect("4 bytes"))
}
pub(super) fn u64_at(d: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(d[o..o + 8].try_into().expect("8 bytes"))
}
pub(super) fn f64_at(d: &[u8], o: usize) -> f64 {
    f64::from_le_bytes(d[o..o + 8].try_into().expect("8 bytes"))
}

//! The standard fields of LAS point records (LAS 1.4 R15 Tables 7–17),
//! decoded per point under laspy's dimension names, for callers that hand
//! them on (the Python package's `Cloud.fields`). Extra bytes are not
//! decoded here.

use super::LasCloud;

/// One field's values, one per point, in the type the record stores.
#[derive(Clone, Debug, PartialEq)]
pub enum FieldValues {
    U8(Vec<u8>),
    I8(Vec<i8>),
    U16(Vec<u16>),
    I16(Vec<i16>),
    U32(Vec<u32>),
    U64(Vec<u64>),
    F32(Vec<f32>),
    F64(Vec<f64>),
    Bool(Vec<bool>),
}

/// Where a field sits in a record and how it is stored.
#[derive(Clone, Copy)]
enum Layout {
    U8(usize),
    I8(usize),
    U16(usize),
    I16(usize),
    U32(usize),
    U64(usize),
    F32(usize),
    F64(usize),
    /// Bits `shift .. shift + width` of the byte at the offset.
    Bits(usize, u8, u8),
    /// One bit of the byte at the offset.
    Flag(usize, u8),
}

/// The fields of point format `format`, in record order.
fn layout(format: u8) -> Vec<(&'static str, Layout)> {
    use Layout::*;
    let mut f = vec![("intensity", U16(12))];
    let (time, colour, wave) = if format <= 5 {
        f.extend([
            ("return_number", Bits(14, 0, 3)),
            ("number_of_returns", Bits(14, 3, 3)),
            ("scan_direction_flag", Flag(14, 6)),
            ("edge_of_flight_line", Flag(14, 7)),
            ("classification", Bits(15, 0, 5)),
            ("synthetic", Flag(15, 5)),
            ("key_point", Flag(15, 6)),
            ("withheld", Flag(15, 7)),
            ("scan_angle_rank", I8(16)),
            ("user_data", U8(17)),
            ("point_source_id", U16(18)),
        ]);
        let time = matches!(format, 1 | 3 | 4 | 5).then_some(20);
        let colour = match format {
            2 => Some(20),
            3 | 5 => Some(28),
            _ => None,
        };
        let wave = match format {
            4 => Some(28),
            5 => Some(34),
            _ => None,
        };
        (time, colour, wave)
    } else {
        f.extend([
            ("return_number", Bits(14, 0, 4)),
            ("number_of_returns", Bits(14, 4, 4)),
            ("synthetic", Flag(15, 0)),
            ("key_point", Flag(15, 1)),
            ("withheld", Flag(15, 2)),
            ("overlap", Flag(15, 3)),
            ("scanner_channel", Bits(15, 4, 2)),
            ("scan_direction_flag", Flag(15, 6)),
            ("edge_of_flight_line", Flag(15, 7)),
            ("classification", U8(16)),
            ("user_data", U8(17)),
            ("scan_angle", I16(18)),
            ("point_source_id", U16(20)),
        ]);
        let colour = matches!(format, 7 | 8 | 10).then_some(30);
        let wave = match format {
            9 => Some(30),
            10 => Some(38),
            _ => None,
        };
        (Some(22), colour, wave)
    };
    if let Some(t) = time {
        f.push(("gps_time", F64(t)));
    }
    if let Some(c) = colour {
        f.extend([("red", U16(c)), ("green", U16(c + 2)), ("blue", U16(c + 4))]);
        if matches!(format, 8 | 10) {
            f.push(("nir", U16(c + 6)));
        }
    }
    if let Some(w) = wave {
        f.extend([
            ("wavepacket_index", U8(w)),
            ("wavepacket_offset", U64(w + 1)),
            ("wavepacket_size", U32(w + 9)),
            ("return_point_wave_location", F32(w + 13)),
            ("x_t", F32(w + 17)),
            ("y_t", F32(w + 21)),
            ("z_t", F32(w + 25)),
        ]);
    }
    f
}

fn bytes<const N: usize>(r: &[u8], at: usize) -> [u8; N] {
    r[at..at + N]
        .try_into()
        .expect("the layout lies within the record")
}

impl LasCloud {
    /// Every standard field of the point format except X, Y and Z, one
    /// value per point, in record order.
    pub fn standard_fields(&self) -> Vec<(&'static str, FieldValues)> {
        let n = self.len();
        let records = (0..n).map(|i| self.record(i));
        layout(self.header.point_format)
            .into_iter()
            .map(|(name, at)| {
                let r = records.clone();
                let values = match at {
                    Layout::U8(o) => FieldValues::U8(r.map(|r| r[o]).collect()),
                    Layout::I8(o) => FieldValues::I8(r.map(|r| r[o] as i8).collect()),
                    Layout::U16(o) => {
                        FieldValues::U16(r.map(|r| u16::from_le_bytes(bytes(r, o))).collect())
                    }
                    Layout::I16(o) => {
                        FieldValues::I16(r.map(|r| i16::from_le_bytes(bytes(r, o))).collect())
                    }
                    Layout::U32(o) => {
                        FieldValues::U32(r.map(|r| u32::from_le_bytes(bytes(r, o))).collect())
                    }
                    Layout::U64(o) => {
                        FieldValues::U64(r.map(|r| u64::from_le_bytes(bytes(r, o))).collect())
                    }
                    Layout::F32(o) => {
                        FieldValues::F32(r.map(|r| f32::from_le_bytes(bytes(r, o))).collect())
                    }
                    Layout::F64(o) => {
                        FieldValues::F64(r.map(|r| f64::from_le_bytes(bytes(r, o))).collect())
                    }
                    Layout::Bits(o, shift, width) => {
                        FieldValues::U8(r.map(|r| (r[o] >> shift) & ((1u8 << width) - 1)).collect())
                    }
                    Layout::Flag(o, bit) => {
                        FieldValues::Bool(r.map(|r| r[o] >> bit & 1 == 1).collect())
                    }
                };
                (name, values)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::las::POINT_FORMAT_SIZES;

    #[test]
    fn every_field_lies_within_its_record_and_none_overlap() {
        for format in 0..=10u8 {
            let size = POINT_FORMAT_SIZES[format as usize] as usize;
            let mut used = vec![0u8; size * 8];
            let mut mark = |from_bit: usize, bits: usize| {
                for b in from_bit..from_bit + bits {
                    assert!(b < size * 8, "format {format}: bit {b} past the record");
                    used[b] += 1;
                    assert_eq!(used[b], 1, "format {format}: bit {b} used twice");
                }
            };
            mark(0, 12 * 8); // X, Y, Z
            for (name, at) in layout(format) {
                let (from, bits) = match at {
                    Layout::U8(o) | Layout::I8(o) => (o * 8, 8),
                    Layout::U16(o) | Layout::I16(o) => (o * 8, 16),
                    Layout::U32(o) | Layout::F32(o) => (o * 8, 32),
                    Layout::U64(o) | Layout::F64(o) => (o * 8, 64),
                    Layout::Bits(o, s, w) => (o * 8 + s as usize, w as usize),
                    Layout::Flag(o, b) => (o * 8 + b as usize, 1),
                };
                assert!(!name.is_empty());
                mark(from, bits);
            }
            // Every bit of the record is some field's.
            assert!(used.iter().all(|&u| u == 1), "format {format}: a gap");
        }
    }
}

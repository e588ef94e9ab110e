//! Typed LAS/LAZ errors.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum LasError {
    #[error("input is {len} bytes, over the {limit}-byte limit")]
    TooLarge { len: usize, limit: usize },
    #[error("not a LAS file: it must start with 'LASF'")]
    NotLas,
    #[error("LAS header: {0}")]
    Header(String),
    #[error("LAS header declares {count} points, over the {limit}-point limit")]
    TooManyPoints { count: u64, limit: usize },
    #[error("the LAS file has no points")]
    EmptyCloud,
    #[error(
        "the header declares {count} records of {record_length} bytes from byte {offset}, but the file ends at byte {available}"
    )]
    DeclaredSizeExceedsBody {
        count: u64,
        record_length: u16,
        offset: u64,
        available: usize,
    },
    #[error("VLR at byte {offset}: {message}")]
    Vlr { offset: usize, message: String },
    #[error("LAZ: {0}")]
    Laz(String),
    #[error(
        "point {index}: the filtered {axis} coordinate {value} does not fit the file's scale and offset (a 32-bit integer)"
    )]
    CoordinateOutOfRange {
        index: usize,
        axis: char,
        value: f64,
    },
    #[error(
        "classification {class} does not fit point format {format} (codes over 31 need formats 6–10)"
    )]
    ClassOutOfRange { class: u8, format: u8 },
    #[error("{0}")]
    Unsupported(String),
    #[error("{0}")]
    Io(String),
}

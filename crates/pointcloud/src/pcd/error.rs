//! Typed PCD errors.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum PcdError {
    #[error("input is {len} bytes, over the {limit}-byte limit")]
    TooLarge { len: usize, limit: usize },
    #[error("not a PCD file: no FIELDS and DATA header lines")]
    NotPcd,
    #[error("header is longer than the {limit}-byte limit without a DATA line")]
    HeaderTooLarge { limit: usize },
    #[error("header line {line}: {message}")]
    Header { line: usize, message: String },
    #[error("the header declares {count} points, over the {limit}-point limit")]
    TooManyPoints { count: u64, limit: usize },
    #[error("the cloud is empty (0 points)")]
    EmptyCloud,
    #[error(
        "the header declares {needed} bytes of points from byte {offset}, but the input ends at byte {available}"
    )]
    DeclaredSizeExceedsBody {
        needed: u128,
        offset: usize,
        available: usize,
    },
    #[error("binary_compressed body: {0}")]
    Compressed(String),
    #[error("row {row} (line {line}): {message}")]
    Row {
        row: usize,
        line: usize,
        message: String,
    },
    #[error("the body has {found} rows but the header declares {declared}")]
    RowCount { found: usize, declared: usize },
}

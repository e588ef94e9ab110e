//! Typed PLY errors: each says what went wrong and where.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum PlyError {
    #[error("input is {len} bytes, over the {limit}-byte limit")]
    TooLarge { len: usize, limit: usize },
    #[error("not a PLY file: the first line must be 'ply'")]
    NotPly,
    #[error("header is longer than the {limit}-byte limit without an 'end_header' line")]
    HeaderTooLarge { limit: usize },
    #[error("header ends at byte {offset} without an 'end_header' line")]
    UnterminatedHeader { offset: usize },
    #[error("header line {line}: {message}")]
    Header { line: usize, message: String },
    #[error("header declares {count} vertices, over the {limit}-point limit")]
    TooManyPoints { count: u64, limit: usize },
    #[error(
        "header declares more data than the body holds: element '{element}' needs at least {needed} bytes from byte {offset}, but the input ends at byte {available}"
    )]
    DeclaredSizeExceedsBody {
        element: String,
        needed: u128,
        offset: usize,
        available: usize,
    },
    #[error(
        "body truncated at byte {offset}: element '{element}' row {row}, property '{property}'"
    )]
    Truncated {
        element: String,
        row: usize,
        property: String,
        offset: usize,
    },
    #[error("element '{element}' row {row}, property '{property}' at byte {offset}: {message}")]
    Value {
        element: String,
        row: usize,
        property: String,
        offset: usize,
        message: String,
    },
    #[error("unexpected data after the last element at byte {offset}")]
    TrailingData { offset: usize },
    #[error("no 'vertex' element")]
    NoVertexElement,
    #[error("the vertex element has no scalar '{0}' property")]
    MissingPosition(char),
    #[error("the cloud is empty (0 vertices)")]
    EmptyCloud,
    #[error("vertex {index} has a non-finite {axis} coordinate ({value})")]
    NonFinite {
        index: usize,
        axis: char,
        value: f64,
    },
}

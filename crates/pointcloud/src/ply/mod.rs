//! PLY codec, written here rather than taken from `ply-rs-bw`: the limits we
//! need (header size, point count, declared counts checked against the bytes
//! present *before* allocating, byte offsets in every error) and exact
//! reproduction of the input (property order, type spellings, comment
//! placement, CRLF, struct-of-arrays storage) do not fit that crate's
//! row-of-maps model, which allocates a map per vertex and trusts header counts.

pub mod error;
#[doc(hidden)]
pub mod fuzzing;
mod read;
pub mod types;
mod write;

pub use error::PlyError;
pub use read::{ReadLimits, read_ply};
pub use types::{ScalarType, Spelling, TypeName};
pub use write::{write_ply, write_ply_to};

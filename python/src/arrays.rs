//! Coordinates across the boundary: the Python side hands over and takes
//! back (N, 3) arrays as little-endian float64 bytes, row-major, and does
//! the numpy work (dtype, memory order) itself. This keeps the numpy crate
//! out of the build: its num-* features would differ from the workspace's
//! and rebuild burn.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;

/// Rows of three coordinates from `bytes` (N × 3 little-endian f64).
pub fn rows(bytes: &[u8]) -> PyResult<Vec<[f64; 3]>> {
    if !bytes.len().is_multiple_of(24) {
        return Err(PyValueError::new_err(format!(
            "{} bytes are not whole rows of three float64",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(24)
        .map(|r| {
            let v = |i: usize| f64::from_le_bytes(r[8 * i..8 * i + 8].try_into().expect("8 bytes"));
            [v(0), v(1), v(2)]
        })
        .collect())
}

/// `rows` as N × 3 little-endian f64 bytes.
pub fn to_bytes<'py>(py: Python<'py>, rows: &[[f64; 3]]) -> Bound<'py, PyBytes> {
    let flat: Vec<u8> = rows
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    PyBytes::new(py, &flat)
}

/// `values` as little-endian f64 bytes.
pub fn f64s_to_bytes<'py>(py: Python<'py>, values: &[f64]) -> Bound<'py, PyBytes> {
    let flat: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    PyBytes::new(py, &flat)
}

/// The rows whose three coordinates are finite: their indices and positions.
pub fn finite_rows(rows: &[[f64; 3]]) -> (Vec<usize>, Vec<[f64; 3]>) {
    rows.iter()
        .enumerate()
        .filter(|(_, p)| p.iter().all(|v| v.is_finite()))
        .map(|(i, p)| (i, *p))
        .unzip()
}

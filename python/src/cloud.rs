//! Files in and out for `hybridpf.read`, `hybridpf.write` and
//! `hybridpf.Cloud`: a file kept as read (so that a write carries every
//! byte but the coordinates through, as `hybridpf filter` does), its
//! coordinates and its other attributes handed to Python as bytes.

use std::path::PathBuf;

use hybridpf::files::{read_cloud, write_cloud};
use hybridpf_pointcloud::cloud::{Column, PropertyKind};
use hybridpf_pointcloud::las::FieldValues;
use hybridpf_pointcloud::pcd::FieldKind;
use hybridpf_pointcloud::ply::{ReadLimits, ScalarType, Spelling, TypeName};
use hybridpf_pointcloud::{CloudFile as File, Encoding, Format, PointCloud};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;

use crate::arrays;
use crate::errors::to_py;

/// A cloud file as read (the native half of `hybridpf.Cloud`).
#[pyclass(module = "hybridpf._native", frozen)]
pub struct CloudFile {
    file: File,
}

/// One attribute: its name, its numpy dtype ("<u2", "|b1", ...) and its
/// values as bytes of that dtype.
type Field<'py> = (String, &'static str, Bound<'py, PyBytes>);

#[pymethods]
impl CloudFile {
    /// "ply", "las", "laz" or "pcd".
    #[getter]
    fn format(&self) -> &'static str {
        match self.file.format() {
            Format::Ply => "ply",
            Format::Las => "las",
            Format::Laz => "laz",
            Format::Pcd => "pcd",
        }
    }

    fn __len__(&self) -> usize {
        self.file.point_count()
    }

    /// One row per point (PCD rows without finite coordinates included, as
    /// read), N × 3 little-endian float64.
    fn xyz<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        arrays::to_bytes(py, &all_rows(&self.file))
    }

    /// Every per-point attribute but x, y, z, in the file's own types. PLY
    /// list properties, PCD fields of several values per point and LAS
    /// extra bytes are left out.
    fn fields<'py>(&self, py: Python<'py>) -> Vec<Field<'py>> {
        fields(py, &self.file)
    }

    /// Writes the file with `xyz` (one row per point) as its coordinates.
    #[pyo3(signature = (path, xyz, format=None, encoding=None))]
    fn write(
        &self,
        py: Python<'_>,
        path: PathBuf,
        xyz: &[u8],
        format: Option<&str>,
        encoding: Option<&str>,
    ) -> PyResult<()> {
        let format = format.map(parse_format).transpose()?;
        let encoding = encoding.map(parse_encoding).transpose()?;
        let mut file = self.file.clone();
        file.set_positions(positions_for(&file, arrays::rows(xyz)?)?);
        py.detach(|| write_cloud(&path, &file, format, encoding))
            .map_err(to_py)?;
        Ok(())
    }
}

/// Reads a PLY, LAS, LAZ or PCD file (`format`: the format the bytes do not show).
#[pyfunction]
#[pyo3(signature = (path, format=None))]
pub fn read(py: Python<'_>, path: PathBuf, format: Option<&str>) -> PyResult<CloudFile> {
    let declared = format.map(parse_format).transpose()?;
    // A library reads what it is given; memory is the caller's to spend.
    let limits = ReadLimits {
        max_bytes: usize::MAX,
        max_points: usize::MAX,
        ..ReadLimits::default()
    };
    let file = py
        .detach(|| read_cloud(&path, &limits, declared))
        .map_err(to_py)?;
    Ok(CloudFile { file })
}

/// Writes `xyz` (N × 3 little-endian float64) as a PLY of x, y, z in
/// `dtype` ("f4" or "f8").
#[pyfunction]
#[pyo3(signature = (path, xyz, dtype, format=None, encoding=None))]
pub fn write_xyz(
    py: Python<'_>,
    path: PathBuf,
    xyz: &[u8],
    dtype: &str,
    format: Option<&str>,
    encoding: Option<&str>,
) -> PyResult<()> {
    let format = format.map(parse_format).transpose()?;
    let encoding = encoding.map(parse_encoding).transpose()?;
    if format.is_some_and(|f| f != Format::Ply)
        || (format.is_none() && Format::from_path(&path).is_some_and(|f| f != Format::Ply))
    {
        return Err(PyValueError::new_err(
            "an array is written as PLY; to write LAS, LAZ or PCD, read a file of that format and write its Cloud",
        ));
    }
    let scalar = match dtype {
        "f4" => ScalarType::F32,
        "f8" => ScalarType::F64,
        _ => {
            return Err(PyValueError::new_err(format!(
                "dtype {dtype:?} is not f4 or f8"
            )));
        }
    };
    let rows = arrays::rows(xyz)?;
    if let Some(row) = rows.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(PyValueError::new_err(format!(
            "row {row} has a coordinate that is not finite"
        )));
    }
    let file = File::Ply(PointCloud::from_positions_typed(
        rows,
        TypeName::new(scalar, Spelling::Classic),
    ));
    py.detach(|| write_cloud(&path, &file, Some(Format::Ply), encoding))
        .map_err(to_py)?;
    Ok(())
}

fn parse_format(s: &str) -> PyResult<Format> {
    hybridpf::files::parse_format(s).map_err(PyValueError::new_err)
}

fn parse_encoding(s: &str) -> PyResult<Encoding> {
    Encoding::parse(s).ok_or_else(|| {
        PyValueError::new_err(format!(
            "encoding {s:?} is not ascii, binary_little_endian or binary_big_endian"
        ))
    })
}

/// One position per point of the file (PCD rows without finite
/// coordinates included, as read).
fn all_rows(file: &File) -> Vec<[f64; 3]> {
    match file {
        File::Pcd(c) => (0..c.len())
            .map(|row| {
                let v = |name| c.scalar(name, row).unwrap_or(f64::NAN);
                [v("x"), v("y"), v("z")]
            })
            .collect(),
        _ => file.positions().to_vec(),
    }
}

/// The positions `file` takes from `xyz` (one row per point): every row,
/// or for PCD the rows that had finite coordinates, the others having to
/// stay without.
fn positions_for(file: &File, xyz: Vec<[f64; 3]>) -> PyResult<Vec<[f64; 3]>> {
    let finite = |p: &[f64; 3]| p.iter().all(|v| v.is_finite());
    if xyz.len() != file.point_count() {
        return Err(PyValueError::new_err(format!(
            "xyz has {} rows for {} points",
            xyz.len(),
            file.point_count()
        )));
    }
    match file {
        File::Pcd(c) => {
            let mut has = vec![false; c.len()];
            for &r in &c.position_rows {
                has[r] = true;
            }
            if let Some(row) = (0..xyz.len()).find(|&r| has[r] != finite(&xyz[r])) {
                return Err(PyValueError::new_err(format!(
                    "xyz row {row}: a PCD row keeps finite coordinates or none, as read"
                )));
            }
            Ok(c.position_rows.iter().map(|&r| xyz[r]).collect())
        }
        _ => match xyz.iter().position(|p| !finite(p)) {
            Some(row) => Err(PyValueError::new_err(format!(
                "xyz row {row} has a coordinate that is not finite"
            ))),
            None => Ok(xyz),
        },
    }
}

fn le_bytes<'py, T: Copy, const N: usize>(
    py: Python<'py>,
    values: impl IntoIterator<Item = T>,
    to: impl Fn(T) -> [u8; N],
) -> Bound<'py, PyBytes> {
    let flat: Vec<u8> = values.into_iter().flat_map(to).collect();
    PyBytes::new(py, &flat)
}

fn fields<'py>(py: Python<'py>, file: &File) -> Vec<Field<'py>> {
    let mut out = Vec::new();
    match file {
        File::Ply(c) => {
            for p in c.attributes() {
                // Columns hold little-endian values of the property's type.
                if let (PropertyKind::Scalar(t), Column::Scalar(bytes)) = (&p.kind, &p.column) {
                    let dtype = match t.scalar {
                        ScalarType::I8 => "|i1",
                        ScalarType::U8 => "|u1",
                        ScalarType::I16 => "<i2",
                        ScalarType::U16 => "<u2",
                        ScalarType::I32 => "<i4",
                        ScalarType::U32 => "<u4",
                        ScalarType::F32 => "<f4",
                        ScalarType::F64 => "<f8",
                    };
                    out.push((p.name.clone(), dtype, PyBytes::new(py, bytes)));
                }
            }
        }
        File::Las(c) => {
            for (name, values) in c.standard_fields() {
                let (dtype, bytes) = match values {
                    FieldValues::U8(v) => ("|u1", PyBytes::new(py, &v)),
                    FieldValues::I8(v) => ("|i1", le_bytes(py, v, i8::to_le_bytes)),
                    FieldValues::U16(v) => ("<u2", le_bytes(py, v, u16::to_le_bytes)),
                    FieldValues::I16(v) => ("<i2", le_bytes(py, v, i16::to_le_bytes)),
                    FieldValues::U32(v) => ("<u4", le_bytes(py, v, u32::to_le_bytes)),
                    FieldValues::U64(v) => ("<u8", le_bytes(py, v, u64::to_le_bytes)),
                    FieldValues::F32(v) => ("<f4", le_bytes(py, v, f32::to_le_bytes)),
                    FieldValues::F64(v) => ("<f8", le_bytes(py, v, f64::to_le_bytes)),
                    FieldValues::Bool(v) => ("|b1", le_bytes(py, v, |b| [b as u8])),
                };
                out.push((name.to_string(), dtype, bytes));
            }
        }
        File::Pcd(c) => {
            for f in c.fields.iter().filter(|f| f.count == 1) {
                if matches!(f.name.as_str(), "x" | "y" | "z") {
                    continue;
                }
                // Every PCD value fits an f64 exactly but 64-bit integers
                // beyond 2^53, which no point attribute reaches in practice.
                let v = (0..c.len()).map(|row| c.scalar(&f.name, row).unwrap_or(f64::NAN));
                let (dtype, bytes) = match (f.kind, f.size) {
                    (FieldKind::Float, 4) => ("<f4", le_bytes(py, v, |x| (x as f32).to_le_bytes())),
                    (FieldKind::Float, _) => ("<f8", le_bytes(py, v, f64::to_le_bytes)),
                    (FieldKind::Unsigned, 1) => ("|u1", le_bytes(py, v, |x| [x as u8])),
                    (FieldKind::Unsigned, 2) => {
                        ("<u2", le_bytes(py, v, |x| (x as u16).to_le_bytes()))
                    }
                    (FieldKind::Unsigned, 4) => {
                        ("<u4", le_bytes(py, v, |x| (x as u32).to_le_bytes()))
                    }
                    (FieldKind::Unsigned, _) => {
                        ("<u8", le_bytes(py, v, |x| (x as u64).to_le_bytes()))
                    }
                    (FieldKind::Signed, 1) => ("|i1", le_bytes(py, v, |x| (x as i8).to_le_bytes())),
                    (FieldKind::Signed, 2) => {
                        ("<i2", le_bytes(py, v, |x| (x as i16).to_le_bytes()))
                    }
                    (FieldKind::Signed, 4) => {
                        ("<i4", le_bytes(py, v, |x| (x as i32).to_le_bytes()))
                    }
                    (FieldKind::Signed, _) => {
                        ("<i8", le_bytes(py, v, |x| (x as i64).to_le_bytes()))
                    }
                };
                out.push((f.name.clone(), dtype, bytes));
            }
        }
    }
    out
}

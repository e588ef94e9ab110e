//! Every cloud format the service reads and writes, behind one type: a file
//! is read into its own format's faithful representation, the filter sees
//! only positions, and the answer is written back in the same format.

use thiserror::Error;

use crate::las::{self, LasCloud, LasError, QuantisationReport};
use crate::pcd::{self, PcdCloud, PcdError};
use crate::ply::{self, PlyError, ReadLimits};
use crate::{Encoding, PointCloud};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    Ply,
    Las,
    Laz,
    Pcd,
}

impl Format {
    pub const ALL: [Format; 4] = [Format::Ply, Format::Las, Format::Laz, Format::Pcd];

    pub fn name(self) -> &'static str {
        match self {
            Format::Ply => "PLY",
            Format::Las => "LAS",
            Format::Laz => "LAZ",
            Format::Pcd => "PCD",
        }
    }

    /// `ply`, `las`, `laz` or `pcd` (any case), as flags and file extensions spell them.
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().as_str() {
            "ply" => Some(Format::Ply),
            "las" => Some(Format::Las),
            "laz" => Some(Format::Laz),
            "pcd" => Some(Format::Pcd),
            _ => None,
        }
    }

    pub fn from_path(path: &std::path::Path) -> Option<Self> {
        path.extension()
            .and_then(|e| e.to_str())
            .and_then(Self::parse)
    }

    /// The media type a response in this format carries.
    pub fn media_type(self) -> &'static str {
        match self {
            Format::Ply => "application/ply",
            Format::Las => "application/vnd.las",
            Format::Laz => "application/vnd.laszip",
            Format::Pcd => "application/x-pcd",
        }
    }

    /// The format a request's media type names: `Ok(None)` for types that
    /// leave it to the body (`application/octet-stream`, none), `Err` for
    /// types that are no point cloud we read.
    pub fn from_media_type(media_type: &str) -> Result<Option<Self>, ()> {
        match media_type {
            "" | "application/octet-stream" => Ok(None),
            "application/ply" | "model/ply" | "text/plain" => Ok(Some(Format::Ply)),
            "application/vnd.las" | "application/las" => Ok(Some(Format::Las)),
            "application/vnd.laszip" | "application/laz" => Ok(Some(Format::Laz)),
            "application/x-pcd" | "application/pcd" | "model/x-pcd" => Ok(Some(Format::Pcd)),
            _ => Err(()),
        }
    }

    /// The format the first bytes show: `ply`, `LASF` (LAZ when the point
    /// format carries LASzip's compression bits), or a PCD header line.
    pub fn sniff(data: &[u8]) -> Option<Self> {
        if data.starts_with(b"ply") {
            return Some(Format::Ply);
        }
        if data.starts_with(b"LASF") {
            let compressed = data.get(104).is_some_and(|b| b & 0xc0 != 0);
            return Some(if compressed { Format::Laz } else { Format::Las });
        }
        let head = &data[..data.len().min(256)];
        let text = String::from_utf8_lossy(head);
        let first = text
            .lines()
            .map(str::trim)
            .find(|l| !l.is_empty() && !l.starts_with('#'))
            .unwrap_or("");
        let keyword = first.split_ascii_whitespace().next().unwrap_or("");
        if text.trim_start().starts_with("# .PCD")
            || ["VERSION", "FIELDS", "COLUMNS"].contains(&keyword)
        {
            return Some(Format::Pcd);
        }
        None
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum FormatError {
    #[error(transparent)]
    Ply(#[from] PlyError),
    #[error(transparent)]
    Las(#[from] LasError),
    #[error(transparent)]
    Pcd(#[from] PcdError),
    #[error("the data is not PLY, LAS, LAZ or PCD")]
    Unrecognised,
    #[error("the data was declared {declared} but is {found}")]
    Mismatch { declared: Format, found: Format },
    #[error("{0}")]
    Edit(String),
    #[error(
        "a {from} cloud cannot be written as {to}: its attributes have no place there (LAS and LAZ convert into each other)"
    )]
    Conversion { from: Format, to: Format },
}

impl FormatError {
    /// True for input too large for the limits (HTTP 413).
    pub fn is_too_large(&self) -> bool {
        matches!(
            self,
            FormatError::Ply(
                PlyError::TooLarge { .. }
                    | PlyError::HeaderTooLarge { .. }
                    | PlyError::TooManyPoints { .. }
            ) | FormatError::Las(LasError::TooLarge { .. } | LasError::TooManyPoints { .. })
                | FormatError::Pcd(
                    PcdError::TooLarge { .. }
                        | PcdError::HeaderTooLarge { .. }
                        | PcdError::TooManyPoints { .. }
                )
        )
    }

    /// True when the body is not (or not the declared) point-cloud format (HTTP 415).
    pub fn is_unsupported_format(&self) -> bool {
        matches!(
            self,
            FormatError::Unrecognised
                | FormatError::Mismatch { .. }
                | FormatError::Conversion { .. }
                | FormatError::Ply(PlyError::NotPly)
                | FormatError::Las(LasError::NotLas | LasError::Unsupported(_))
                | FormatError::Pcd(PcdError::NotPcd)
        )
    }
}

/// A cloud in the format it came in.
#[derive(Clone, Debug, PartialEq)]
pub enum CloudFile {
    Ply(PointCloud),
    Las(LasCloud),
    Pcd(PcdCloud),
}

/// A written cloud and, for LAS/LAZ, what re-quantising did.
#[derive(Clone, Debug, PartialEq)]
pub struct Written {
    pub bytes: Vec<u8>,
    pub format: Format,
    pub quantisation: Option<QuantisationReport>,
}

impl CloudFile {
    /// Reads `data` as `declared` (checked against the bytes) or as whatever
    /// the bytes show.
    pub fn read(
        data: &[u8],
        limits: &ReadLimits,
        declared: Option<Format>,
    ) -> Result<Self, FormatError> {
        let found = Format::sniff(data);
        let format = match (declared, found) {
            (Some(d), Some(f)) if d == f => d,
            (Some(d), Some(f)) => {
                return Err(FormatError::Mismatch {
                    declared: d,
                    found: f,
                });
            }
            // A declared PCD may start with anything a header allows; the
            // reader decides.
            (Some(d), None) => d,
            (None, Some(f)) => f,
            (None, None) => return Err(FormatError::Unrecognised),
        };
        Ok(match format {
            Format::Ply => CloudFile::Ply(ply::read_ply(data, limits)?),
            Format::Las | Format::Laz => CloudFile::Las(las::read_las(data, limits)?),
            Format::Pcd => CloudFile::Pcd(pcd::read_pcd(data, limits)?),
        })
    }

    pub fn format(&self) -> Format {
        match self {
            CloudFile::Ply(_) => Format::Ply,
            CloudFile::Las(c) if c.is_compressed() => Format::Laz,
            CloudFile::Las(_) => Format::Las,
            CloudFile::Pcd(_) => Format::Pcd,
        }
    }

    /// The positions the filter moves: every point, except PCD points with
    /// a NaN or infinite coordinate, which stay where they are.
    pub fn positions(&self) -> &[[f64; 3]] {
        match self {
            CloudFile::Ply(c) => &c.positions,
            CloudFile::Las(c) => &c.positions,
            CloudFile::Pcd(c) => &c.positions,
        }
    }

    pub fn take_positions(&mut self) -> Vec<[f64; 3]> {
        std::mem::take(self.positions_mut())
    }

    /// Puts filtered positions back; `positions` must have one entry per
    /// entry of [`CloudFile::positions`] as read.
    pub fn set_positions(&mut self, positions: Vec<[f64; 3]>) {
        *self.positions_mut() = positions;
    }

    fn positions_mut(&mut self) -> &mut Vec<[f64; 3]> {
        match self {
            CloudFile::Ply(c) => &mut c.positions,
            CloudFile::Las(c) => &mut c.positions,
            CloudFile::Pcd(c) => &mut c.positions,
        }
    }

    /// Every point in the file, those that are not filtered included.
    pub fn point_count(&self) -> usize {
        match self {
            CloudFile::Ply(c) => c.vertex().count,
            CloudFile::Las(c) => c.len(),
            CloudFile::Pcd(c) => c.len(),
        }
    }

    /// Writes the cloud in `format` (default: its own). PLY may change
    /// encoding; LAS and LAZ convert into each other; nothing else converts.
    pub fn write(
        &self,
        format: Option<Format>,
        ply_encoding: Option<Encoding>,
    ) -> Result<Written, FormatError> {
        let from = self.format();
        let to = format.unwrap_or(from);
        match self {
            CloudFile::Ply(c) if to == Format::Ply => Ok(Written {
                bytes: ply::write_ply(c, ply_encoding),
                format: to,
                quantisation: None,
            }),
            CloudFile::Pcd(c) if to == Format::Pcd => Ok(Written {
                bytes: pcd::write_pcd(c),
                format: to,
                quantisation: None,
            }),
            CloudFile::Las(c) if to == from => {
                let (bytes, report) = las::write_las(c)?;
                Ok(Written {
                    bytes,
                    format: to,
                    quantisation: Some(report),
                })
            }
            CloudFile::Las(c) if matches!(to, Format::Las | Format::Laz) => {
                let converted = c.with_compression(to == Format::Laz)?;
                let (bytes, report) = las::write_las(&converted)?;
                Ok(Written {
                    bytes,
                    format: to,
                    quantisation: Some(report),
                })
            }
            _ => Err(FormatError::Conversion { from, to }),
        }
    }
}

impl CloudFile {
    /// Marks the points flagged (one flag per entry of `positions()`) with
    /// `class`: LAS classification (codes over 31 need formats 6–10); PLY and
    /// PCD get a `classification` property (uchar / U1, 0 for the others) or
    /// have theirs set.
    pub fn classify(&mut self, flags: &[bool], class: u8) -> Result<(), FormatError> {
        match self {
            CloudFile::Ply(c) => {
                let t = crate::ply::TypeName::new(
                    crate::ply::ScalarType::U8,
                    crate::ply::Spelling::Classic,
                );
                c.set_scalar("classification", t, 0.0, flags, class as f64)
                    .map_err(FormatError::Edit)
            }
            CloudFile::Las(c) => {
                for (i, _) in flags.iter().enumerate().filter(|(_, f)| **f) {
                    c.set_classification(i, class)?;
                }
                Ok(())
            }
            CloudFile::Pcd(c) => {
                let values = per_row(c, flags, |f| f.then_some(class as f64));
                c.set_scalar(
                    "classification",
                    crate::pcd::FieldKind::Unsigned,
                    1,
                    &values,
                )
                .map_err(FormatError::Edit)
            }
        }
    }

    /// Drops the points flagged (one flag per entry of `positions()`); an
    /// organized PCD keeps its grid with those points set to NaN. Returns how
    /// many went.
    pub fn remove(&mut self, flags: &[bool]) -> Result<usize, FormatError> {
        let n = flags.iter().filter(|f| **f).count();
        let keep: Vec<bool> = flags.iter().map(|f| !f).collect();
        match self {
            CloudFile::Ply(c) => c.retain_vertices(&keep).map_err(FormatError::Edit)?,
            CloudFile::Las(c) => c.retain(&keep),
            CloudFile::Pcd(c) => {
                c.remove(flags);
            }
        }
        Ok(n)
    }

    /// Adds each point's displacement (one per entry of `positions()`) as a
    /// float property: PLY `displacement`, PCD field `displacement` (NaN for
    /// points that were not filtered), LAS/LAZ extra bytes.
    pub fn push_displacement(&mut self, moved: &[f32]) -> Result<(), FormatError> {
        const NAME: &str = "displacement";
        match self {
            CloudFile::Ply(c) => {
                let t = crate::ply::TypeName::new(
                    crate::ply::ScalarType::F32,
                    crate::ply::Spelling::Classic,
                );
                let bytes = moved.iter().flat_map(|v| v.to_le_bytes()).collect();
                c.push_attribute(NAME, t, bytes).map_err(FormatError::Edit)
            }
            CloudFile::Las(c) => {
                Ok(c.push_extra_f32(NAME, "length of the filter's move", moved)?)
            }
            CloudFile::Pcd(c) => {
                if c.field(NAME).is_some() {
                    return Err(FormatError::Edit(format!(
                        "the cloud already has a '{NAME}' field"
                    )));
                }
                let mut values = vec![Some(f64::NAN); c.len()];
                for (&row, &m) in c.position_rows.iter().zip(moved) {
                    values[row] = Some(m as f64);
                }
                c.set_scalar(NAME, crate::pcd::FieldKind::Float, 4, &values)
                    .map_err(FormatError::Edit)
            }
        }
    }
}

/// Which points a request filters: the outlier test's flags (when it runs)
/// and every point held back (outliers, classes not selected).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Selection {
    pub flags: Option<Vec<bool>>,
    pub held: Option<Vec<bool>>,
}

impl Selection {
    /// Splits the positions as read into (the positions to filter, the
    /// originals [`CloudFile::apply_filtered`] needs). The originals are kept
    /// only where points are held back or displacements are asked for;
    /// otherwise they move into the first half uncopied and the second is
    /// empty (the common case: no copy of a large cloud).
    pub fn split(
        &self,
        original: Vec<[f64; 3]>,
        displacement: bool,
    ) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
        match &self.held {
            Some(h) => (crate::outliers::inliers(&original, h), original),
            None if displacement => (original.clone(), original),
            None => (original, Vec::new()),
        }
    }
}

impl CloudFile {
    /// The selection for `original` (the positions as taken from this
    /// file): the outlier test if `outliers` asks for it, and the classes
    /// to filter if `classes` is given (the others are held as they are).
    pub fn select(
        &self,
        original: &[[f64; 3]],
        outliers: &crate::outliers::OutlierOptions,
        classes: Option<&[u8]>,
    ) -> Result<Selection, FormatError> {
        let of = classes.map(|_| self.classes()).transpose()?;
        let flags = outliers.flag(original);
        let held =
            crate::outliers::held(flags.as_deref(), of.as_deref().zip(classes), original.len());
        Ok(Selection { flags, held })
    }

    /// The class code of each entry of `positions()`: LAS classification,
    /// or a PLY/PCD `classification` (or `class`, `label`) property.
    pub fn classes(&self) -> Result<Vec<u8>, FormatError> {
        const NAMES: [&str; 3] = ["classification", "class", "label"];
        let missing = || {
            FormatError::Edit(
                "the cloud has no classification to select classes by (LAS classification, or a classification/class/label property)".into(),
            )
        };
        match self {
            CloudFile::Las(c) => Ok((0..c.len()).map(|i| c.classification(i)).collect()),
            CloudFile::Ply(c) => {
                let p = NAMES
                    .iter()
                    .find_map(|n| c.vertex().property(n))
                    .ok_or_else(missing)?;
                (0..c.vertex().count)
                    .map(|i| p.scalar_f64(i).map(|v| v as u8).ok_or_else(missing))
                    .collect()
            }
            CloudFile::Pcd(c) => {
                let name = NAMES
                    .iter()
                    .find(|n| c.field(n).is_some())
                    .ok_or_else(missing)?;
                c.position_rows
                    .iter()
                    .map(|&r| c.scalar(name, r).map(|v| v as u8).ok_or_else(missing))
                    .collect()
            }
        }
    }
}

/// What [`CloudFile::apply_filtered`] did besides moving points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FilterReport {
    /// Points the outlier test flagged (0 when it did not run).
    pub outliers: usize,
    /// Points removed (`outliers=remove`; organized PCD: set to NaN).
    pub removed: usize,
}

impl CloudFile {
    /// Puts a filter's result into the file: `original` are the positions as
    /// read (as [`Selection::split`] kept them: empty where not needed), `held` the points that were not filtered (outliers, classes not
    /// selected), `flags` the outlier test's (if it ran), `filtered` one
    /// position per point not held. Held points keep their place; outliers
    /// are then classified or removed as `outliers` says; with
    /// `displacement`, each point's move is added.
    pub fn apply_filtered(
        &mut self,
        original: &[[f64; 3]],
        selection: &Selection,
        filtered: Vec<[f64; 3]>,
        outliers: &crate::outliers::OutlierOptions,
        displacement: bool,
    ) -> Result<FilterReport, FormatError> {
        use crate::outliers::{OutlierAction, merge_inliers};
        let flags = selection.flags.as_deref();
        let positions = match selection.held.as_deref() {
            Some(f) => {
                let mut p = original.to_vec();
                merge_inliers(&mut p, f, &filtered);
                p
            }
            None => filtered,
        };
        let moved: Vec<f32> = if displacement {
            positions
                .iter()
                .zip(original)
                .map(|(a, b)| crate::cloud::dist2(a, b).sqrt() as f32)
                .collect()
        } else {
            Vec::new()
        };
        self.set_positions(positions);
        if displacement {
            self.push_displacement(&moved)?;
        }
        let mut report = FilterReport::default();
        if let Some(f) = flags {
            report.outliers = f.iter().filter(|x| **x).count();
            match outliers.action {
                OutlierAction::Keep => {}
                OutlierAction::Classify => self.classify(f, outliers.class)?,
                OutlierAction::Remove => report.removed = self.remove(f)?,
            }
        }
        Ok(report)
    }
}

/// One value per PCD row from one flag per finite point (`None` elsewhere).
fn per_row(c: &PcdCloud, flags: &[bool], f: impl Fn(bool) -> Option<f64>) -> Vec<Option<f64>> {
    let mut values = vec![None; c.len()];
    for (&row, &flag) in c.position_rows.iter().zip(flags) {
        values[row] = f(flag);
    }
    values
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_are_told_apart_by_their_bytes() {
        assert_eq!(Format::sniff(b"ply\nformat ascii 1.0\n"), Some(Format::Ply));
        assert_eq!(
            Format::sniff(b"# .PCD v0.7 - Point Cloud Data\nVERSION 0.7\n"),
            Some(Format::Pcd)
        );
        assert_eq!(
            Format::sniff(b"VERSION .7\nFIELDS x y z\n"),
            Some(Format::Pcd)
        );
        let mut las = vec![0u8; 227];
        las[..4].copy_from_slice(b"LASF");
        assert_eq!(Format::sniff(&las), Some(Format::Las));
        las[104] = 0x83;
        assert_eq!(Format::sniff(&las), Some(Format::Laz));
        assert_eq!(Format::sniff(b"\x89PNG"), None);
        assert_eq!(
            CloudFile::read(b"ply\n", &ReadLimits::default(), Some(Format::Pcd)),
            Err(FormatError::Mismatch {
                declared: Format::Pcd,
                found: Format::Ply
            })
        );
    }

    #[test]
    fn media_types() {
        for f in Format::ALL {
            assert_eq!(Format::from_media_type(f.media_type()), Ok(Some(f)));
        }
        assert_eq!(
            Format::from_media_type("application/octet-stream"),
            Ok(None)
        );
        assert!(Format::from_media_type("image/png").is_err());
    }
}

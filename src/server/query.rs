//! The query of `POST /filter` and `POST /v1/jobs` (the same parameters):
//! read once by the HTTP handler, and again by the jobs worker from the
//! job's record.

use hybridpf_pointcloud::outliers::{OutlierAction, OutlierOptions};

use super::errors::ServiceError;
use super::state::FilterOptions;

/// What a request asks of the file besides denoising.
#[derive(Clone, Copy, Debug, Default)]
pub struct FileOptions {
    pub outliers: OutlierOptions,
    pub displacement: bool,
    /// `classes=2,6`: filter only these classes (up to 8 codes).
    pub classes: Option<ClassList>,
}

/// A short list of class codes, `Copy` like the other options.
#[derive(Clone, Copy, Debug, Default)]
pub struct ClassList {
    codes: [u8; 8],
    len: usize,
}

impl ClassList {
    pub fn as_slice(&self) -> &[u8] {
        &self.codes[..self.len]
    }
}

/// The query's `key=value` pairs, percent- and `+`-decoded as HTML forms
/// and `URLSearchParams` encode them (`classes=2%2C6` is `classes=2,6`).
pub fn pairs(
    query: Option<&str>,
) -> impl Iterator<Item = (std::borrow::Cow<'_, str>, std::borrow::Cow<'_, str>)> {
    form_urlencoded::parse(query.unwrap_or("").as_bytes())
}

pub fn parse_query(query: Option<&str>) -> Result<(FilterOptions, FileOptions), ServiceError> {
    let mut options = FilterOptions::default();
    let mut file = FileOptions::default();
    let number = |key: &str, value: &str| -> Result<f64, ServiceError> {
        value
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| {
                ServiceError::Malformed(format!("{key} '{value}' is not a non-negative number"))
            })
    };
    for (key, value) in pairs(query) {
        let (key, value) = (key.as_ref(), value.as_ref());
        match key {
            "alpha" if value == "auto" => options.alpha = None,
            "alpha" => {
                let a: f32 = value.parse().map_err(|_| {
                    ServiceError::Malformed(format!(
                        "alpha '{value}' is neither 'auto' nor a number"
                    ))
                })?;
                options.alpha = Some(a);
            }
            "iterations" => {
                options.iterations = Some(value.parse().map_err(|_| {
                    ServiceError::Malformed(format!("iterations '{value}' is not a count"))
                })?);
            }
            "format" => {}
            "outliers" => {
                file.outliers.action = OutlierAction::parse(value).ok_or_else(|| {
                    ServiceError::Malformed(format!(
                        "outliers '{value}' is not keep, classify or remove"
                    ))
                })?;
            }
            "outlier_k" => {
                let k = number(key, value)?;
                if k < 1.0 || k > 64.0 || k.fract() != 0.0 {
                    return Err(ServiceError::Malformed(format!(
                        "outlier_k '{value}' is not a count from 1 to 64"
                    )));
                }
                file.outliers.test.k = k as usize;
            }
            "outlier_multiplier" => file.outliers.test.multiplier = number(key, value)?,
            "outlier_class" => {
                file.outliers.class = value.parse().map_err(|_| {
                    ServiceError::Malformed(format!("outlier_class '{value}' is not 0–255"))
                })?;
            }
            "classes" => {
                let mut list = ClassList::default();
                for code in value.split(',').filter(|c| !c.is_empty()) {
                    let c: u8 = code.parse().map_err(|_| {
                        ServiceError::Malformed(format!(
                            "classes: '{code}' is not a class code 0–255"
                        ))
                    })?;
                    if list.len == list.codes.len() {
                        return Err(ServiceError::Malformed("classes: at most 8 codes".into()));
                    }
                    list.codes[list.len] = c;
                    list.len += 1;
                }
                if list.len == 0 {
                    return Err(ServiceError::Malformed(
                        "classes: no class code given".into(),
                    ));
                }
                file.classes = Some(list);
            }
            "emit" if value == "displacement" => file.displacement = true,
            "emit" => {
                return Err(ServiceError::Malformed(format!(
                    "emit '{value}' is not 'displacement'"
                )));
            }
            other => {
                return Err(ServiceError::Malformed(format!(
                    "unknown query parameter '{other}'"
                )));
            }
        }
    }
    options.check()?;
    Ok((options, file))
}

#[cfg(test)]
mod tests {
    use super::parse_query;

    #[test]
    fn values_are_decoded_as_clients_encode_them() {
        // URLSearchParams and urllib encode ',' and '+'.
        let (options, file) =
            parse_query(Some("classes=2%2C6&outlier_multiplier=1e%2B0&alpha=0.5")).unwrap();
        assert_eq!(file.classes.unwrap().as_slice(), &[2, 6]);
        assert_eq!(file.outliers.test.multiplier, 1.0);
        assert_eq!(options.alpha, Some(0.5));
        let (_, file) = parse_query(Some("classes=2,6")).unwrap();
        assert_eq!(file.classes.unwrap().as_slice(), &[2, 6]);
        assert!(
            parse_query(Some("clas%73es=2")).is_ok(),
            "keys are decoded too"
        );
        assert!(
            parse_query(Some("classes=2%2")).is_err(),
            "a broken escape is no class code"
        );
    }
}

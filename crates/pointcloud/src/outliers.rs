//! Statistical outlier test in the manner of PDAL's `filters.outlier`
//! (method "statistical") and PCL's StatisticalOutlierRemoval, on each
//! point's mean distance to its `k` nearest neighbours, with robust
//! statistics: a point is an outlier when that distance lies beyond the
//! median + `multiplier` × the MAD-estimated spread, and beyond `min_ratio` ×
//! the median. PDAL's mean + 2 standard deviations flags about 2 % of any
//! cloud, clean and even ones too (62 of 3000 points of an even sphere), and
//! lets many strays inflate the deviation that hides them; the median and
//! the MAD do neither, and the ratio floor keeps an even cloud whole. A
//! denoiser that moves points towards the surface leaves strays where they
//! are (and lets them drag their neighbours), so they are found on the
//! input, before denoising.

use rayon::prelude::*;

use crate::neighbours::KdIndex;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StatisticalOutliers {
    /// Neighbours per point (PDAL's `mean_k`, default 8).
    pub k: usize,
    /// Spreads (1.4826 × MAD) beyond the median.
    pub multiplier: f64,
    /// And at least this many times the median.
    pub min_ratio: f64,
}

impl Default for StatisticalOutliers {
    fn default() -> Self {
        Self {
            k: 8,
            multiplier: 3.0,
            min_ratio: 2.0,
        }
    }
}

impl StatisticalOutliers {
    /// One flag per point, true for an outlier. Clouds of `k` points or fewer
    /// have no outliers (there is no neighbourhood to compare with).
    pub fn flag(&self, points: &[[f64; 3]]) -> Vec<bool> {
        let n = points.len();
        let k = self.k.max(1);
        if n <= k {
            return vec![false; n];
        }
        let index = KdIndex::new(points);
        // k + 1: the nearest is the point itself.
        let mean_distance: Vec<f64> = points
            .par_iter()
            .map(|p| {
                let nn = index.knn(p, k + 1);
                nn.iter().skip(1).map(|m| m.dist2.sqrt()).sum::<f64>() / (nn.len() - 1) as f64
            })
            .collect();
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let centre = median(&mut mean_distance.clone());
        let mad = median(&mut mean_distance.iter().map(|d| (d - centre).abs()).collect());
        let limit = (centre + self.multiplier * 1.4826 * mad).max(self.min_ratio * centre);
        mean_distance.iter().map(|&d| d > limit).collect()
    }
}

/// What to do with the points the test flags.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OutlierAction {
    /// Nothing: no test is run and every point is filtered.
    #[default]
    Keep,
    /// Leave them where they are, mark them with a class code, filter the rest.
    Classify,
    /// Drop them (organized PCD: set them to NaN in place), filter the rest.
    Remove,
}

impl OutlierAction {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "keep" => Some(Self::Keep),
            "classify" => Some(Self::Classify),
            "remove" => Some(Self::Remove),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Keep => "keep",
            Self::Classify => "classify",
            Self::Remove => "remove",
        }
    }
}

/// ASPRS class 7, "low point (noise)": what PDAL's `filters.outlier` writes.
pub const NOISE_CLASS: u8 = 7;

/// An outlier request: the action, the test, the class code for `Classify`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutlierOptions {
    pub action: OutlierAction,
    pub test: StatisticalOutliers,
    pub class: u8,
}

impl Default for OutlierOptions {
    fn default() -> Self {
        Self {
            action: OutlierAction::Keep,
            test: StatisticalOutliers::default(),
            class: NOISE_CLASS,
        }
    }
}

impl OutlierOptions {
    /// The flags (one per point) the action needs; `None` for `Keep`.
    pub fn flag(&self, points: &[[f64; 3]]) -> Option<Vec<bool>> {
        (self.action != OutlierAction::Keep).then(|| self.test.flag(points))
    }
}

/// Points held out of filtering: flagged outliers, and points whose class is
/// not among `classes` (when given). `None` when nothing is held.
pub fn held(
    flags: Option<&[bool]>,
    classes: Option<(&[u8], &[u8])>,
    n: usize,
) -> Option<Vec<bool>> {
    if flags.is_none() && classes.is_none() {
        return None;
    }
    Some(
        (0..n)
            .map(|i| {
                flags.is_some_and(|f| f[i])
                    || classes.is_some_and(|(of, keep)| !keep.contains(&of[i]))
            })
            .collect(),
    )
}

/// The points not flagged, in order.
pub fn inliers(points: &[[f64; 3]], flags: &[bool]) -> Vec<[f64; 3]> {
    points
        .iter()
        .zip(flags)
        .filter(|(_, f)| !**f)
        .map(|(p, _)| *p)
        .collect()
}

/// Writes `filtered` (one per inlier, in order) back over the inliers.
pub fn merge_inliers(points: &mut [[f64; 3]], flags: &[bool], filtered: &[[f64; 3]]) {
    let mut next = filtered.iter();
    for (p, _) in points.iter_mut().zip(flags).filter(|(_, f)| !**f) {
        *p = *next.next().expect("one filtered point per inlier");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on the unit sphere (a Fibonacci lattice) and `extra` points
    /// spread through a box three times its size.
    fn sphere_with_strays(n: usize, extra: usize) -> Vec<[f64; 3]> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let mut pts: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let t = golden * i as f64;
                [r * t.cos(), r * t.sin(), z]
            })
            .collect();
        for i in 0..extra {
            let h = |s: u64| ((i as u64 * 2654435761 + s * 40503) % 10007) as f64 / 10007.0;
            pts.push([
                3.0 * (h(1) - 0.5) * 2.0,
                3.0 * (h(2) - 0.5) * 2.0,
                3.0 * (h(3) - 0.5) * 2.0,
            ]);
        }
        pts
    }

    #[test]
    fn strays_are_found_and_the_surface_is_kept() {
        let (n, extra) = (5000, 50);
        let pts = sphere_with_strays(n, extra);
        let flags = StatisticalOutliers::default().flag(&pts);
        let true_pos = flags[n..].iter().filter(|&&f| f).count();
        let false_pos = flags[..n].iter().filter(|&&f| f).count();
        assert!(true_pos >= 45, "found {true_pos} of {extra} strays");
        assert!(false_pos <= 5, "{false_pos} surface points flagged");
    }

    #[test]
    fn a_clean_even_cloud_and_tiny_clouds_have_none() {
        let pts = sphere_with_strays(3000, 0);
        let flagged = StatisticalOutliers::default()
            .flag(&pts)
            .iter()
            .filter(|&&f| f)
            .count();
        assert!(flagged <= 3, "{flagged}");
        assert_eq!(
            StatisticalOutliers::default().flag(&pts[..8]),
            vec![false; 8]
        );
        assert!(StatisticalOutliers::default().flag(&[]).is_empty());
    }
}

//! `hybridpf render IN OUT.png [--compare FILTERED]`: a picture of a cloud,
//! or of a cloud and its filtered version side by side, coloured by how far
//! each point moved (both in the same order, as `hybridpf filter` keeps it).

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use hybridpf_pointcloud::ply::ReadLimits;

use crate::files::{CliError, read_cloud};
use crate::render::{Camera, ColorMap, Image, View, auto_point_px, draw_legend, render_panel};

#[derive(Args)]
pub struct RenderArgs {
    /// The cloud (PLY); with --compare, the input of the filter.
    pub input: PathBuf,
    /// The PNG to write.
    pub output: PathBuf,
    /// The filtered cloud: input and output side by side, coloured by displacement.
    #[arg(long)]
    pub compare: Option<PathBuf>,
    /// Camera azimuth about the z axis, degrees.
    #[arg(long, default_value_t = 35.0, allow_negative_numbers = true)]
    pub azimuth: f64,
    /// Camera elevation above the xy plane, degrees.
    #[arg(long, default_value_t = 20.0, allow_negative_numbers = true)]
    pub elevation: f64,
    /// Size of one panel, WIDTHxHEIGHT pixels.
    #[arg(long, default_value = "800x800")]
    pub size: String,
    /// Splat size in pixels (default: from the point density).
    #[arg(long)]
    pub point_size: Option<usize>,
    #[arg(long, value_enum, default_value_t = ColorMap::Turbo)]
    pub colormap: ColorMap,
    /// The displacement at the top of the colour scale, in the cloud's units
    /// (default: the 99th percentile, so a few far movers do not flatten the map).
    #[arg(long)]
    pub max_displacement: Option<f64>,
}

const BACKGROUND: [u8; 3] = [250, 250, 250];
const LEGEND_WIDTH: usize = 190;

fn parse_size(s: &str) -> Option<(usize, usize)> {
    let (w, h) = s.split_once(['x', 'X'])?;
    let (w, h) = (w.trim().parse().ok()?, h.trim().parse().ok()?);
    ((16..=8192).contains(&w) && (16..=8192).contains(&h)).then_some((w, h))
}

pub fn run(args: RenderArgs) -> Result<(), CliError> {
    let started = Instant::now();
    let limits = ReadLimits {
        max_bytes: usize::MAX,
        max_header_bytes: 1 << 20,
        max_points: 50_000_000,
    };
    let input = read_cloud(&args.input, &limits, None)?;
    let filtered = match &args.compare {
        Some(path) => Some(read_cloud(path, &limits, None)?),
        None => None,
    };
    let image = picture(
        input.positions(),
        filtered.as_ref().map(|f| f.positions()),
        &args,
    )?;
    let bytes = image.encode_png().map_err(CliError::Pipeline)?;
    std::fs::write(&args.output, bytes).map_err(|source| CliError::Io {
        path: args.output.clone(),
        source,
    })?;
    eprintln!(
        "{}: {}x{} in {:.2} s",
        args.output.display(),
        image.width,
        image.height,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The picture `run` writes, of `input` alone or beside `filtered` (the
/// same points in the same order), drawn as `args` says (its paths unused).
pub fn picture(
    input: &[[f64; 3]],
    filtered: Option<&[[f64; 3]]>,
    args: &RenderArgs,
) -> Result<Image, CliError> {
    let (w, h) = parse_size(&args.size).ok_or_else(|| {
        CliError::Usage(format!(
            "--size {:?}: want WIDTHxHEIGHT, 16 to 8192 each",
            args.size
        ))
    })?;
    if !(args.azimuth.is_finite() && (-90.0..=90.0).contains(&args.elevation)) {
        return Err(CliError::Usage(
            "--elevation must be within ±90 degrees".into(),
        ));
    }
    if args.point_size.is_some_and(|p| !(1..=32).contains(&p)) {
        return Err(CliError::Usage("--point-size must be 1 to 32".into()));
    }
    let view = View {
        azimuth_deg: args.azimuth,
        elevation_deg: args.elevation,
    };
    match filtered {
        None => {
            let camera = Camera::framing(&[input], view, w, h)
                .ok_or_else(|| CliError::Usage("the cloud is empty".into()))?;
            let px = args
                .point_size
                .unwrap_or_else(|| auto_point_px(input.len(), w, h));
            // One cloud: coloured by height along the view's up axis.
            let (lo, hi) = hybridpf_pointcloud::cloud::bounds(input).expect("non-empty");
            let span = (hi[2] - lo[2]).max(1e-12);
            Ok(render_panel(
                input,
                |i| args.colormap.at(0.15 + 0.7 * (input[i][2] - lo[2]) / span),
                &camera,
                w,
                h,
                px,
                BACKGROUND,
            ))
        }
        Some(filtered) => {
            if filtered.len() != input.len() {
                return Err(CliError::Usage(format!(
                    "the filtered cloud has {} points and the input {}: a comparison needs the same points in the same order",
                    filtered.len(),
                    input.len()
                )));
            }
            compare(input, filtered, args, view, w, h)
        }
    }
}

fn compare(
    input: &[[f64; 3]],
    filtered: &[[f64; 3]],
    args: &RenderArgs,
    view: View,
    w: usize,
    h: usize,
) -> Result<Image, CliError> {
    let moved: Vec<f64> = input
        .iter()
        .zip(filtered)
        .map(|(a, b)| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        })
        .collect();
    let max = match args.max_displacement {
        Some(m) if m.is_finite() && m > 0.0 => m,
        Some(_) => {
            return Err(CliError::Usage(
                "--max-displacement must be positive".into(),
            ));
        }
        None => {
            let mut sorted = moved.clone();
            sorted.sort_by(f64::total_cmp);
            sorted[((sorted.len() - 1) as f64 * 0.99) as usize].max(1e-12)
        }
    };
    // One camera for both panels, so they line up.
    let camera = Camera::framing(&[input, filtered], view, w, h)
        .ok_or_else(|| CliError::Usage("the cloud is empty".into()))?;
    let px = args
        .point_size
        .unwrap_or_else(|| auto_point_px(input.len(), w, h));
    let colour = |i: usize| args.colormap.at(moved[i] / max);
    let left = render_panel(input, colour, &camera, w, h, px, BACKGROUND);
    let right = render_panel(filtered, colour, &camera, w, h, px, BACKGROUND);
    let mut image = Image::new(2 * w + LEGEND_WIDTH, h, BACKGROUND);
    image.blit(&left, 0, 0);
    image.blit(&right, w, 0);
    image.fill_rect(w, 0, 1, h, [200, 200, 200]);
    image.text(12, 12, "INPUT", 3, [30, 30, 30]);
    image.text(w + 12, 12, "FILTERED", 3, [30, 30, 30]);
    let bar = (h / 2).max(40);
    draw_legend(
        &mut image,
        2 * w + 16,
        (h - bar) / 2 - 24,
        bar,
        args.colormap,
        max,
        "MOVED",
    );
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::parse_size;

    #[test]
    fn sizes() {
        assert_eq!(parse_size("800x600"), Some((800, 600)));
        assert_eq!(parse_size("64X64"), Some((64, 64)));
        assert_eq!(parse_size("8x8"), None);
        assert_eq!(parse_size("800"), None);
        assert_eq!(parse_size("axb"), None);
    }
}

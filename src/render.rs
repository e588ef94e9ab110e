//! Software point rendering (`hybridpf render`): an orthographic camera that
//! frames the cloud, z-buffered square splats shaded by depth, colour by each
//! point's displacement with a legend in the cloud's units, PNG out. Written
//! here because a server or CI machine has no display or GPU to draw with, and
//! a splat renderer is a page of code; the PNG encoding is the `png` crate's.

/// Which way the camera looks, degrees: azimuth about the vertical (z) axis,
/// elevation above the horizontal plane.
#[derive(Clone, Copy, Debug)]
pub struct View {
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ColorMap {
    Turbo,
    Viridis,
}

/// An RGB image.
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

impl Image {
    pub fn new(width: usize, height: usize, background: [u8; 3]) -> Self {
        Self {
            width,
            height,
            rgb: background.repeat(width * height),
        }
    }

    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = 3 * (y * self.width + x);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    pub fn fill_rect(&mut self, x0: usize, y0: usize, w: usize, h: usize, c: [u8; 3]) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// Text in the 5×7 font at `scale` pixels per font pixel.
    pub fn text(&mut self, x: usize, y: usize, s: &str, scale: usize, c: [u8; 3]) {
        for (i, ch) in s.chars().enumerate() {
            let glyph = glyph(ch);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0b10000 >> col) != 0 {
                        self.fill_rect(x + (i * 6 + col) * scale, y + row * scale, scale, scale, c);
                    }
                }
            }
        }
    }

    /// Copies `other` in at (x, y).
    pub fn blit(&mut self, other: &Image, x: usize, y: usize) {
        for row in 0..other.height {
            for col in 0..other.width {
                let i = 3 * (row * other.width + col);
                self.put(
                    x + col,
                    y + row,
                    [other.rgb[i], other.rgb[i + 1], other.rgb[i + 2]],
                );
            }
        }
    }

    pub fn encode_png(&self) -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
        writer
            .write_image_data(&self.rgb)
            .map_err(|e| e.to_string())?;
        writer.finish().map_err(|e| e.to_string())?;
        Ok(out)
    }
}

/// The camera shared by every panel of one picture.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    centre: [f64; 3],
    right: [f64; 3],
    up: [f64; 3],
    forward: [f64; 3],
    /// Pixels per cloud unit.
    scale: f64,
    depth_range: (f64, f64),
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Camera {
    /// Frames every point of `clouds` in a `width`×`height` panel with a margin.
    pub fn framing(
        clouds: &[&[[f64; 3]]],
        view: View,
        width: usize,
        height: usize,
    ) -> Option<Self> {
        let (az, el) = (
            view.azimuth_deg.to_radians(),
            view.elevation_deg.to_radians(),
        );
        // Looking from (cos el cos az, cos el sin az, sin el) towards the centre, z up.
        let eye = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
        let forward = eye.map(|v| -v);
        let right = [-az.sin(), az.cos(), 0.0];
        // right × forward: z up on screen for any azimuth below the pole.
        let up = [
            right[1] * forward[2] - right[2] * forward[1],
            right[2] * forward[0] - right[0] * forward[2],
            right[0] * forward[1] - right[1] * forward[0],
        ];
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in clouds.iter().flat_map(|c| c.iter()) {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if !lo[0].is_finite() {
            return None;
        }
        let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
        let (mut half_w, mut half_h) = (0.0f64, 0.0f64);
        let mut depth = (f64::INFINITY, f64::NEG_INFINITY);
        for p in clouds.iter().flat_map(|c| c.iter()) {
            let d = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
            half_w = half_w.max(dot(d, right).abs());
            half_h = half_h.max(dot(d, up).abs());
            let z = dot(d, forward);
            depth = (depth.0.min(z), depth.1.max(z));
        }
        let margin = 0.9;
        let scale = (margin * 0.5 * width as f64 / half_w.max(1e-12))
            .min(margin * 0.5 * height as f64 / half_h.max(1e-12));
        Some(Self {
            centre,
            right,
            up,
            forward,
            scale,
            depth_range: depth,
        })
    }

    /// Pixel position and normalised depth (0 nearest) of a point.
    fn project(&self, p: [f64; 3], width: usize, height: usize) -> (f64, f64, f64) {
        let d = [
            p[0] - self.centre[0],
            p[1] - self.centre[1],
            p[2] - self.centre[2],
        ];
        let x = 0.5 * width as f64 + self.scale * dot(d, self.right);
        let y = 0.5 * height as f64 - self.scale * dot(d, self.up);
        let (near, far) = self.depth_range;
        let z = (dot(d, self.forward) - near) / (far - near).max(1e-12);
        (x, y, z)
    }
}

/// Splat size that keeps a cloud of `n` points about solid in the panel.
pub fn auto_point_px(n: usize, width: usize, height: usize) -> usize {
    let spacing = ((width * height) as f64 / n.max(1) as f64).sqrt();
    (spacing * 0.5).round().clamp(1.0, 6.0) as usize
}

/// Draws points coloured by `colour(i)`, nearer points over farther, shaded by depth.
pub fn render_panel(
    points: &[[f64; 3]],
    colour: impl Fn(usize) -> [u8; 3],
    camera: &Camera,
    width: usize,
    height: usize,
    point_px: usize,
    background: [u8; 3],
) -> Image {
    let mut image = Image::new(width, height, background);
    let mut depth = vec![f32::INFINITY; width * height];
    let half = point_px as f64 / 2.0;
    for (i, &p) in points.iter().enumerate() {
        let (x, y, z) = camera.project(p, width, height);
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        let shade = 1.0 - 0.45 * z;
        let c = colour(i).map(|v| (v as f64 * shade).round() as u8);
        let (x0, y0) = ((x - half).round(), (y - half).round());
        for dy in 0..point_px {
            for dx in 0..point_px {
                let (px, py) = (x0 + dx as f64, y0 + dy as f64);
                if px < 0.0 || py < 0.0 || px >= width as f64 || py >= height as f64 {
                    continue;
                }
                let k = py as usize * width + px as usize;
                if (z as f32) < depth[k] {
                    depth[k] = z as f32;
                    image.rgb[3 * k..3 * k + 3].copy_from_slice(&c);
                }
            }
        }
    }
    image
}

impl ColorMap {
    /// The colour at t in [0, 1].
    pub fn at(self, t: f64) -> [u8; 3] {
        let stops: &[[u8; 3]] = match self {
            // Matplotlib's maps, sampled at nine evenly spaced points.
            ColorMap::Viridis => &[
                [68, 1, 84],
                [71, 44, 122],
                [59, 81, 139],
                [44, 113, 142],
                [33, 144, 141],
                [39, 173, 129],
                [92, 200, 99],
                [170, 220, 50],
                [253, 231, 37],
            ],
            ColorMap::Turbo => &[
                [48, 18, 59],
                [70, 107, 227],
                [40, 187, 236],
                [49, 242, 153],
                [162, 252, 60],
                [237, 208, 58],
                [251, 128, 34],
                [208, 47, 5],
                [122, 4, 3],
            ],
        };
        let t = if t.is_finite() {
            t.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let f = t * (stops.len() - 1) as f64;
        let i = (f.floor() as usize).min(stops.len() - 2);
        let w = f - i as f64;
        [0, 1, 2]
            .map(|k| (stops[i][k] as f64 * (1.0 - w) + stops[i + 1][k] as f64 * w).round() as u8)
    }
}

/// A vertical colour bar with its top and bottom values.
pub fn draw_legend(
    image: &mut Image,
    x: usize,
    y: usize,
    h: usize,
    map: ColorMap,
    max: f64,
    caption: &str,
) {
    let text = [30, 30, 30];
    image.text(x, y, caption, 2, text);
    let top = y + 24;
    for row in 0..h {
        let t = 1.0 - row as f64 / (h - 1).max(1) as f64;
        image.fill_rect(x, top + row, 24, 1, map.at(t));
    }
    image.text(x + 32, top, &format_value(max), 2, text);
    image.text(x + 32, top + h - 14, "0", 2, text);
}

/// A short, exact-enough label: 3 significant digits, exponent beyond 1e±4.
pub fn format_value(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e4 || v.abs() < 1e-3 {
        format!("{v:.2e}")
    } else {
        let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
        format!("{v:.digits$}")
    }
}

/// 5×7 glyphs for digits, a few signs and upper-case letters (lower case is drawn upper).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        _ => [0; 7],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_maps_run_end_to_end() {
        assert_eq!(ColorMap::Viridis.at(0.0), [68, 1, 84]);
        assert_eq!(ColorMap::Viridis.at(1.0), [253, 231, 37]);
        assert_eq!(ColorMap::Turbo.at(f64::NAN), ColorMap::Turbo.at(0.0));
        assert_eq!(ColorMap::Turbo.at(7.0), ColorMap::Turbo.at(1.0));
    }

    #[test]
    fn the_camera_frames_the_cloud_and_nearer_points_win() {
        // Two points on the x axis seen from +x: the nearer one is drawn.
        let pts = [
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 1.0, 1.0],
            [0.0, -1.0, -1.0],
        ];
        let view = View {
            azimuth_deg: 0.0,
            elevation_deg: 0.0,
        };
        let cam = Camera::framing(&[&pts], view, 100, 100).unwrap();
        let img = render_panel(
            &pts,
            |i| [i as u8 * 60 + 10, 0, 0],
            &cam,
            100,
            100,
            3,
            [255; 3],
        );
        let at = |x: usize, y: usize| img.rgb[3 * (y * 100 + x)];
        // Point 0 (nearest, depth 0: unshaded) covers the centre, not point 1.
        assert_eq!(at(50, 50), 10);
        // The others land inside the frame, at its margins.
        let (x2, y2, _) = cam.project(pts[2], 100, 100);
        assert!(
            (4.0..=96.0).contains(&x2) && (4.0..=96.0).contains(&y2),
            "{x2} {y2}"
        );
        assert!(
            x2 > 50.0 && y2 < 50.0,
            "+y is to the right and +z up from +x: {x2} {y2}"
        );
    }

    #[test]
    fn png_round_trips_and_labels_are_short() {
        let mut img = Image::new(40, 20, [255; 3]);
        img.text(1, 1, "0.5 MM", 1, [0; 3]);
        let bytes = img.encode_png().unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (40, 20));
        assert_eq!(&buf[..info.buffer_size()], &img.rgb[..]);
        assert_eq!(format_value(0.01234), "0.0123");
        assert_eq!(format_value(12.5), "12.5");
        assert_eq!(format_value(123456.0), "1.23e5");
        assert_eq!(format_value(0.0), "0");
    }
}

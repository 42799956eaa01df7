//! Error-over-time plots like the paper's Figures 4-5, as PNG: four panels (position,
//! velocity, attitude, rates), three components each; and heat maps (the replay's
//! coverage).
//!
//! Drawn here on a plain RGB raster with a built-in 5x7 pixel font and encoded with the
//! `png` crate. A plotting library would need a font from the system (fontconfig) or one
//! shipped in the repository to write its labels; a companion computer has neither
//! reliably, and four line charts do not need more than this.

use std::path::Path;

use crate::model::STATE;

const WIDTH: usize = 900;
const PANEL_HEIGHT: usize = 200;
const MARGIN_LEFT: usize = 80;
const MARGIN_RIGHT: usize = 130;
const MARGIN_TOP: usize = 40;
const GAP: usize = 30;
const SCALE: usize = 2;

type Rgb = [u8; 3];
const BLACK: Rgb = [0, 0, 0];
const GREY: Rgb = [200, 200, 200];
const COLOURS: [Rgb; 4] = [[214, 39, 40], [31, 119, 180], [44, 160, 44], [255, 127, 14]];

struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

impl Canvas {
    fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            pixels: vec![255; width * height * 3],
        }
    }

    fn set(&mut self, x: i64, y: i64, colour: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&colour);
        }
    }

    fn line(&mut self, from: (f64, f64), to: (f64, f64), colour: Rgb, thick: bool) {
        let steps = ((to.0 - from.0).abs().max((to.1 - from.1).abs()).ceil() as usize).max(1);
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let x = (from.0 + t * (to.0 - from.0)).round() as i64;
            let y = (from.1 + t * (to.1 - from.1)).round() as i64;
            self.set(x, y, colour);
            if thick {
                self.set(x + 1, y, colour);
                self.set(x, y + 1, colour);
            }
        }
    }

    fn text(&mut self, x: usize, y: usize, text: &str, colour: Rgb) {
        for (i, c) in text.chars().enumerate() {
            let rows = glyph(c.to_ascii_uppercase());
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        for dy in 0..SCALE {
                            for dx in 0..SCALE {
                                self.set(
                                    (x + (i * 6 + col) * SCALE + dx) as i64,
                                    (y + r * SCALE + dy) as i64,
                                    colour,
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    fn text_width(text: &str) -> usize {
        text.chars().count() * 6 * SCALE
    }
}

/// Plots `series[t][12]` against time (`period_s` apart) into a PNG at `path`.
///
/// # Errors
/// When the file cannot be written.
pub fn error_over_time(
    path: &Path,
    title: &str,
    series: &[[f64; STATE]],
    period_s: f64,
) -> std::io::Result<()> {
    let groups = [
        ("POSITION [M]", ["N", "E", "D"]),
        ("VELOCITY [M/S]", ["F", "R", "D"]),
        ("ATTITUDE [RAD]", ["ROLL", "PITCH", "YAW"]),
        ("RATES [RAD/S]", ["P", "Q", "R"]),
    ];
    let panels: Vec<Panel<'_>> = groups
        .iter()
        .enumerate()
        .map(|(g, (name, labels))| Panel {
            name,
            lines: labels
                .iter()
                .enumerate()
                .map(|(c, label)| (*label, series.iter().map(|row| row[3 * g + c]).collect()))
                .collect(),
        })
        .collect();
    lines(path, title, &panels, period_s)
}

/// One panel of [`lines`]: its title and up to four labelled lines.
pub struct Panel<'a> {
    pub name: &'a str,
    pub lines: Vec<(&'a str, Vec<f64>)>,
}

impl Panel<'_> {
    /// The values' range, zero included, with a twentieth of its span either side.
    fn range(&self) -> (f64, f64) {
        let values = || {
            self.lines
                .iter()
                .flat_map(|(_, v)| v.iter().copied())
                .filter(|v| v.is_finite())
        };
        let low = values().fold(0.0f64, f64::min);
        let high = values().fold(0.0f64, f64::max);
        let span = (high - low).max(1e-6);
        (low - 0.05 * span, high + 0.05 * span)
    }
}

/// From a panel's right edge to its legend's text (past the legend's line).
const LEGEND_TEXT: usize = 36;

/// Where a line chart's parts go: margins wide enough for its widest value label and
/// legend, and a canvas wide enough for its title, so that no label is cut off.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    left: usize,
    right: usize,
    width: usize,
}

impl Frame {
    fn of(title: &str, panels: &[Panel<'_>]) -> Self {
        let widest = |texts: &mut dyn Iterator<Item = String>| {
            texts.map(|t| Canvas::text_width(&t)).max().unwrap_or(0)
        };
        let values = widest(&mut panels.iter().flat_map(|p| {
            let (low, high) = p.range();
            [format!("{high:.2}"), format!("{low:.2}")]
        }));
        let legend = widest(
            &mut panels
                .iter()
                .flat_map(|p| p.lines.iter().map(|(l, _)| l.to_string())),
        );
        let left = MARGIN_LEFT.max(values + 12);
        let right = MARGIN_RIGHT.max(LEGEND_TEXT + legend + 8);
        let width = WIDTH.max(left + Canvas::text_width(title) + 8);
        Self { left, right, width }
    }
}

/// Plots each panel's lines against time (`period_s` apart) into a PNG at `path`, panels
/// stacked; a non-finite value leaves a gap.
///
/// # Errors
/// When the file cannot be written.
pub fn lines(path: &Path, title: &str, panels: &[Panel<'_>], period_s: f64) -> std::io::Result<()> {
    let frame = Frame::of(title, panels);
    let height = MARGIN_TOP + panels.len() * (PANEL_HEIGHT + GAP) + 30;
    let mut canvas = Canvas::new(frame.width, height);
    canvas.text(frame.left, 10, title, BLACK);
    let plot_width = (frame.width - frame.left - frame.right) as f64;
    let steps = panels
        .iter()
        .flat_map(|p| p.lines.iter().map(|(_, v)| v.len()))
        .max()
        .unwrap_or(0);
    let duration = (steps.max(2) - 1) as f64 * period_s;
    for (g, panel) in panels.iter().enumerate() {
        let top = MARGIN_TOP + g * (PANEL_HEIGHT + GAP);
        let (low, high) = panel.range();
        let to_y = |v: f64| top as f64 + (high - v) / (high - low) * PANEL_HEIGHT as f64;
        let to_x = |k: usize| frame.left as f64 + k as f64 * period_s / duration * plot_width;
        // Frame, zero line, labels.
        let (left, right) = (frame.left as f64, frame.left as f64 + plot_width);
        let bottom = (top + PANEL_HEIGHT) as f64;
        for (a, b) in [
            ((left, top as f64), (right, top as f64)),
            ((left, bottom), (right, bottom)),
            ((left, top as f64), (left, bottom)),
            ((right, top as f64), (right, bottom)),
        ] {
            canvas.line(a, b, BLACK, false);
        }
        if low < 0.0 && high > 0.0 {
            canvas.line((left, to_y(0.0)), (right, to_y(0.0)), GREY, false);
        }
        canvas.text(frame.left + 6, top + 6, panel.name, BLACK);
        for value in [high, low] {
            let label = format!("{value:.2}");
            let x = frame.left.saturating_sub(Canvas::text_width(&label) + 6);
            canvas.text(x, (to_y(value) as usize).saturating_sub(7), &label, BLACK);
        }
        for (c, (label, series)) in panel.lines.iter().enumerate() {
            let colour = COLOURS[c % COLOURS.len()];
            let y = top + 20 + c * 24;
            canvas.line(
                (right + 10.0, y as f64 + 7.0),
                (right + 30.0, y as f64 + 7.0),
                colour,
                true,
            );
            canvas.text(right as usize + LEGEND_TEXT, y, label, colour);
            let mut previous: Option<(f64, f64)> = None;
            for (k, &v) in series.iter().enumerate() {
                if !v.is_finite() {
                    previous = None;
                    continue;
                }
                let point = (to_x(k), to_y(v));
                if let Some(p) = previous {
                    canvas.line(p, point, colour, true);
                }
                previous = Some(point);
            }
        }
    }
    let axis = format!("TIME [S], 0 TO {duration:.1}");
    canvas.text(frame.left, height - 24, &axis, BLACK);
    write_png(path, &canvas)
}

/// A grid of `cells[row][column]` (seconds flown) as a heat map into a PNG at `path`:
/// white for none, darker blue for more (on a square-root scale, so a sparse cell still
/// shows), each cell's figure written in it.
///
/// # Errors
/// When the file cannot be written.
pub fn heat_map(
    path: &Path,
    title: &str,
    (rows_label, rows): (&str, &[String]),
    (columns_label, columns): (&str, &[String]),
    cells: &[Vec<f64>],
) -> std::io::Result<()> {
    const CELL_W: usize = 90;
    const CELL_H: usize = 50;
    let (left, top) = (MARGIN_LEFT + 40, MARGIN_TOP + 40);
    let width = left + columns.len() * CELL_W + 40;
    let height = top + rows.len() * CELL_H + 50;
    let mut canvas = Canvas::new(width, height);
    canvas.text(MARGIN_LEFT, 10, title, BLACK);
    let most = cells
        .iter()
        .flatten()
        .copied()
        .fold(0.0f64, f64::max)
        .max(1e-9);
    for (r, row) in cells.iter().enumerate() {
        for (c, &value) in row.iter().enumerate() {
            let share = (value / most).sqrt();
            let shade = |full: u8| (255.0 - share * (255.0 - f64::from(full))) as u8;
            let colour = [shade(31), shade(119), shade(180)];
            let (x0, y0) = (left + c * CELL_W, top + r * CELL_H);
            for y in y0..y0 + CELL_H {
                for x in x0..x0 + CELL_W {
                    canvas.set(x as i64, y as i64, colour);
                }
            }
            let ink = if share > 0.6 { [255; 3] } else { BLACK };
            canvas.text(x0 + 8, y0 + 18, &format!("{value:.1}"), ink);
        }
        canvas.text(8, top + r * CELL_H + 18, &rows[r], BLACK);
    }
    for (c, label) in columns.iter().enumerate() {
        canvas.text(left + c * CELL_W + 8, top - 22, label, BLACK);
    }
    canvas.text(8, top - 22, rows_label, BLACK);
    canvas.text(left, height - 28, columns_label, BLACK);
    write_png(path, &canvas)
}

fn write_png(path: &Path, canvas: &Canvas) -> std::io::Result<()> {
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, canvas.width as u32, canvas.height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
        writer
            .write_image_data(&canvas.pixels)
            .map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)?;
    }
    crate::durable::replace(path, &bytes)
}

/// 5x7 glyphs, one byte per row, the high five bits of the low byte used left to right.
fn glyph(c: char) -> [u8; 7] {
    match c {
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
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '(' | '[' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' | ']' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        _ => [0; 7],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_heat_map_is_a_readable_png_with_its_fullest_cell_darkest() {
        let scratch = crate::scratch::Scratch::new("falcon-heat-");
        let dir = scratch.path();
        let path = dir.join("coverage.png");
        let labels = |n: usize| (0..n).map(|i| i.to_string()).collect::<Vec<_>>();
        let cells = vec![vec![0.0, 1.0, 4.0], vec![9.0, 0.0, 0.0]];
        heat_map(&path, "T", ("R", &labels(2)), ("C", &labels(3)), &cells).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut pixels).unwrap();
        let width = info.width as usize;
        // A corner of each cell, clear of its figure.
        let at = |r: usize, c: usize| {
            let (x, y) = (MARGIN_LEFT + 40 + c * 90 + 2, MARGIN_TOP + 40 + r * 50 + 2);
            let i = (y * width + x) * 3;
            [pixels[i], pixels[i + 1], pixels[i + 2]]
        };
        assert_eq!(at(0, 0), [255; 3], "no seconds: white");
        assert_eq!(at(1, 0), [31, 119, 180], "the fullest cell: full colour");
        assert!(at(0, 2)[0] < at(0, 1)[0], "more seconds, darker");
    }

    /// The policy's plot names a line AUTOPILOT, which the fixed margin cut to AUTOPILO.
    #[test]
    fn every_label_of_a_line_chart_fits_on_its_canvas() {
        let panels = [Panel {
            name: "VELOCITY N",
            lines: vec![
                ("COMMANDED", vec![0.0, 1.0]),
                ("AUTOPILOT", vec![-1234.5, 2.0]),
            ],
        }];
        let title = "POLICY AGAINST THE AUTOPILOT'S VELOCITY CONTROLLER, THE SAME SCHEDULE";
        let frame = Frame::of(title, &panels);
        let plot_right = frame.width - frame.right;
        assert!(plot_right + LEGEND_TEXT + Canvas::text_width("AUTOPILOT") <= frame.width);
        assert!(
            Canvas::text_width("-1296.23") + 6 <= frame.left,
            "{frame:?}"
        );
        assert!(
            frame.left + Canvas::text_width(title) <= frame.width,
            "{frame:?}"
        );
        // Short labels keep the usual layout.
        let short = [Panel {
            name: "P",
            lines: vec![("N", vec![0.5])],
        }];
        let usual = Frame::of("T", &short);
        assert_eq!(
            (usual.left, usual.right, usual.width),
            (MARGIN_LEFT, MARGIN_RIGHT, WIDTH)
        );
    }

    #[test]
    fn a_plot_is_a_readable_png_of_the_expected_size() {
        let scratch = crate::scratch::Scratch::new("falcon-plot-");
        let dir = scratch.path();
        let path = dir.join("errors.png");
        let series: Vec<[f64; STATE]> = (0..50)
            .map(|k| std::array::from_fn(|c| (k as f64 * 0.1 + c as f64).sin()))
            .collect();
        error_over_time(&path, "TEST 1.5", &series, 0.05).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let reader = decoder.read_info().unwrap();
        let info = reader.info();
        assert_eq!(info.width as usize, WIDTH);
        assert!(info.height as usize > 4 * PANEL_HEIGHT);
    }
}

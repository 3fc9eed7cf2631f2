//! Plots on plotters' bitmap backend without fonts: plotters draws text only through
//! system fonts or a TrueType feature this build does not have, so tick labels and
//! titles use a 3 × 5 pixel font of our own, drawn as filled squares.
//!
//! A [`Panel`] maps data to a pixel rectangle (linear or log10 axes), draws its frame,
//! grid, tick labels and title, and draws long series by keeping the minimum and
//! maximum of every pixel column, so a 60 000-sample run keeps its spikes.

use plotters::coord::Shift;
use plotters::prelude::*;

/// The drawing area of one picture.
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
/// What drawing returns.
pub type DrawResult<T = ()> = Result<T, Box<dyn std::error::Error>>;

/// Series colours (a colour-blind-safe set).
pub const BLUE: RGBColor = RGBColor(31, 119, 180);
/// Series colour.
pub const ORANGE: RGBColor = RGBColor(255, 127, 14);
/// Series colour.
pub const GREEN: RGBColor = RGBColor(44, 160, 44);
/// Series colour.
pub const RED: RGBColor = RGBColor(214, 39, 40);
/// Series colour.
pub const PURPLE: RGBColor = RGBColor(148, 103, 189);
/// Series colour.
pub const BROWN: RGBColor = RGBColor(140, 86, 75);
/// Text and frames.
pub const INK: RGBColor = RGBColor(30, 30, 30);
/// Grid lines.
pub const GRID: RGBColor = RGBColor(225, 225, 225);
/// Series colours in order.
pub const PALETTE: [RGBColor; 6] = [BLUE, ORANGE, GREEN, RED, PURPLE, BROWN];

/// The glyphs: five rows of three pixels, most significant bit on the left.
const GLYPHS: &[(char, [u8; 5])] = &[
    ('0', [0b111, 0b101, 0b101, 0b101, 0b111]),
    ('1', [0b010, 0b110, 0b010, 0b010, 0b111]),
    ('2', [0b111, 0b001, 0b111, 0b100, 0b111]),
    ('3', [0b111, 0b001, 0b111, 0b001, 0b111]),
    ('4', [0b101, 0b101, 0b111, 0b001, 0b001]),
    ('5', [0b111, 0b100, 0b111, 0b001, 0b111]),
    ('6', [0b111, 0b100, 0b111, 0b101, 0b111]),
    ('7', [0b111, 0b001, 0b001, 0b010, 0b010]),
    ('8', [0b111, 0b101, 0b111, 0b101, 0b111]),
    ('9', [0b111, 0b101, 0b111, 0b001, 0b111]),
    ('A', [0b010, 0b101, 0b111, 0b101, 0b101]),
    ('B', [0b110, 0b101, 0b110, 0b101, 0b110]),
    ('C', [0b011, 0b100, 0b100, 0b100, 0b011]),
    ('D', [0b110, 0b101, 0b101, 0b101, 0b110]),
    ('E', [0b111, 0b100, 0b110, 0b100, 0b111]),
    ('F', [0b111, 0b100, 0b110, 0b100, 0b100]),
    ('G', [0b011, 0b100, 0b101, 0b101, 0b011]),
    ('H', [0b101, 0b101, 0b111, 0b101, 0b101]),
    ('I', [0b111, 0b010, 0b010, 0b010, 0b111]),
    ('J', [0b001, 0b001, 0b001, 0b101, 0b010]),
    ('K', [0b101, 0b101, 0b110, 0b101, 0b101]),
    ('L', [0b100, 0b100, 0b100, 0b100, 0b111]),
    ('M', [0b101, 0b111, 0b111, 0b101, 0b101]),
    ('N', [0b110, 0b101, 0b101, 0b101, 0b101]),
    ('O', [0b010, 0b101, 0b101, 0b101, 0b010]),
    ('P', [0b110, 0b101, 0b110, 0b100, 0b100]),
    ('Q', [0b010, 0b101, 0b101, 0b110, 0b011]),
    ('R', [0b110, 0b101, 0b110, 0b101, 0b101]),
    ('S', [0b011, 0b100, 0b010, 0b001, 0b110]),
    ('T', [0b111, 0b010, 0b010, 0b010, 0b010]),
    ('U', [0b101, 0b101, 0b101, 0b101, 0b111]),
    ('V', [0b101, 0b101, 0b101, 0b101, 0b010]),
    ('W', [0b101, 0b101, 0b111, 0b111, 0b101]),
    ('X', [0b101, 0b101, 0b010, 0b101, 0b101]),
    ('Y', [0b101, 0b101, 0b010, 0b010, 0b010]),
    ('Z', [0b111, 0b001, 0b010, 0b100, 0b111]),
    ('.', [0b000, 0b000, 0b000, 0b000, 0b010]),
    (',', [0b000, 0b000, 0b000, 0b010, 0b100]),
    (':', [0b000, 0b010, 0b000, 0b010, 0b000]),
    ('-', [0b000, 0b000, 0b111, 0b000, 0b000]),
    ('+', [0b000, 0b010, 0b111, 0b010, 0b000]),
    ('=', [0b000, 0b111, 0b000, 0b111, 0b000]),
    ('/', [0b001, 0b001, 0b010, 0b100, 0b100]),
    ('(', [0b010, 0b100, 0b100, 0b100, 0b010]),
    (')', [0b010, 0b001, 0b001, 0b001, 0b010]),
    ('%', [0b101, 0b001, 0b010, 0b100, 0b101]),
    ('_', [0b000, 0b000, 0b000, 0b000, 0b111]),
    (' ', [0; 5]),
];

fn glyph(c: char) -> [u8; 5] {
    let c = c.to_ascii_uppercase();
    GLYPHS
        .iter()
        .find(|(g, _)| *g == c)
        .map_or([0b111, 0b101, 0b101, 0b101, 0b111], |(_, rows)| *rows)
}

/// Width in pixels of `s` drawn at `scale` (each glyph 3 × 5 dots plus one of spacing).
pub fn text_width(s: &str, scale: i32) -> i32 {
    (s.chars().count() as i32 * 4 - 1).max(0) * scale
}

/// Height in pixels of a line of text at `scale`.
pub fn text_height(scale: i32) -> i32 {
    5 * scale
}

/// Draws `s` (upper case; unknown characters as a box) with its top-left corner at
/// `(x, y)`, each dot `scale` pixels square.
pub fn text(area: &Area, x: i32, y: i32, s: &str, scale: i32, color: RGBColor) -> DrawResult {
    for (i, c) in s.chars().enumerate() {
        let gx = x + i as i32 * 4 * scale;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..3 {
                if bits & (0b100 >> col) != 0 {
                    let px = gx + col * scale;
                    let py = y + row as i32 * scale;
                    area.draw(&Rectangle::new(
                        [(px, py), (px + scale - 1, py + scale - 1)],
                        color.filled(),
                    ))?;
                }
            }
        }
    }
    Ok(())
}

/// One axis: a data range, linear or log10.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axis {
    /// Lower end (data units; > 0 on a log axis).
    pub min: f64,
    /// Upper end.
    pub max: f64,
    /// Log10 scale.
    pub log: bool,
}

fn nice_step(range: f64, target: f64) -> f64 {
    let raw = range / target;
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let k = if norm <= 1.0 {
        1.0
    } else if norm <= 2.0 {
        2.0
    } else if norm <= 5.0 {
        5.0
    } else {
        10.0
    };
    k * mag
}

/// A number as a tick label with `decimals` places; a zero never has a minus sign.
pub fn number_label(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

impl Axis {
    /// A linear axis over `[min, max]`; an empty or invalid range becomes `[-1, 1]`
    /// around it.
    pub fn linear(min: f64, max: f64) -> Self {
        let (min, max) = if !(min.is_finite() && max.is_finite()) {
            (-1.0, 1.0)
        } else if max - min <= f64::EPSILON * max.abs().max(min.abs()).max(1e-300) {
            let pad = if min == 0.0 { 1.0 } else { min.abs() * 0.1 };
            (min - pad, max + pad)
        } else {
            (min, max)
        };
        Self {
            min,
            max,
            log: false,
        }
    }

    /// A linear axis over the finite values, widened by `pad` (a fraction of the range)
    /// on each side; `include_zero` extends it to 0.
    pub fn fit(values: impl IntoIterator<Item = f64>, pad: f64, include_zero: bool) -> Self {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in values.into_iter().filter(|v| v.is_finite()) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if include_zero {
            lo = lo.min(0.0);
            hi = hi.max(0.0);
        }
        if lo > hi {
            return Self::linear(-1.0, 1.0);
        }
        let p = (hi - lo) * pad;
        Self::linear(lo - p, hi + p)
    }

    /// A log10 axis over the positive finite values, out to whole decades.
    pub fn log_fit(values: impl IntoIterator<Item = f64>) -> Self {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in values.into_iter().filter(|v| v.is_finite() && *v > 0.0) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if lo > hi {
            lo = 1.0;
            hi = 10.0;
        }
        let (a, b) = (
            lo.log10().floor(),
            hi.log10().ceil().max(lo.log10().floor() + 1.0),
        );
        Self {
            min: 10f64.powf(a),
            max: 10f64.powf(b),
            log: true,
        }
    }

    /// Where `v` lies on the axis, 0 at `min` and 1 at `max` (outside for values beyond).
    pub fn unit(&self, v: f64) -> f64 {
        if self.log {
            let v = v.max(self.min * 1e-3);
            (v.log10() - self.min.log10()) / (self.max.log10() - self.min.log10())
        } else {
            (v - self.min) / (self.max - self.min)
        }
    }

    /// Tick positions and labels: about `target` round steps, or every decade on a log axis.
    pub fn ticks(&self, target: f64) -> Vec<(f64, String)> {
        if self.log {
            let (a, b) = (
                self.min.log10().round() as i32,
                self.max.log10().round() as i32,
            );
            return (a..=b)
                .map(|k| {
                    let v = 10f64.powi(k);
                    (v, number_label(v, (-k).max(0) as usize))
                })
                .collect();
        }
        let step = nice_step(self.max - self.min, target);
        let decimals = (-step.log10().floor()).max(0.0) as usize;
        let mut v = (self.min / step).ceil() * step;
        let mut out = Vec::new();
        while v <= self.max + step * 1e-9 && out.len() < 100 {
            out.push((v, number_label(v, decimals)));
            v += step;
        }
        out
    }
}

/// A plot rectangle in pixels with its two axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Panel {
    /// Left edge of the plot area (px).
    pub x0: i32,
    /// Top edge (px).
    pub y0: i32,
    /// Right edge (px).
    pub x1: i32,
    /// Bottom edge (px).
    pub y1: i32,
    /// The horizontal axis.
    pub x: Axis,
    /// The vertical axis.
    pub y: Axis,
}

/// Scale of tick labels and titles.
pub const LABEL_SCALE: i32 = 2;

impl Panel {
    /// The pixel of data point `(x, y)`, clamped to a little outside the frame.
    pub fn px(&self, x: f64, y: f64) -> (i32, i32) {
        let u = self.x.unit(x).clamp(-0.01, 1.01);
        let v = self.y.unit(y).clamp(-0.01, 1.01);
        (
            self.x0 + (u * f64::from(self.x1 - self.x0)).round() as i32,
            self.y1 - (v * f64::from(self.y1 - self.y0)).round() as i32,
        )
    }

    /// Frame, grid, tick labels from the axes, and a title above the frame.
    pub fn frame(&self, area: &Area, title: &str) -> DrawResult {
        self.frame_with(area, title, &self.x.ticks(8.0), &self.y.ticks(5.0))
    }

    /// Frame, grid, the given ticks with their labels, and a title above the frame.
    pub fn frame_with(
        &self,
        area: &Area,
        title: &str,
        xticks: &[(f64, String)],
        yticks: &[(f64, String)],
    ) -> DrawResult {
        let s = LABEL_SCALE;
        let right = area.dim_in_pixel().0 as i32 - 2;
        for (v, label) in xticks {
            let (px, _) = self.px(*v, self.y.min);
            if px < self.x0 || px > self.x1 {
                continue;
            }
            area.draw(&PathElement::new(vec![(px, self.y0), (px, self.y1)], GRID))?;
            area.draw(&PathElement::new(
                vec![(px, self.y1), (px, self.y1 + 4)],
                INK,
            ))?;
            // Centred under the tick, but kept inside the picture.
            let width = text_width(label, s);
            let left = (px - width / 2).min(right - width);
            text(area, left, self.y1 + 8, label, s, INK)?;
        }
        for (v, label) in yticks {
            let (_, py) = self.px(self.x.min, *v);
            if py < self.y0 || py > self.y1 {
                continue;
            }
            area.draw(&PathElement::new(vec![(self.x0, py), (self.x1, py)], GRID))?;
            area.draw(&PathElement::new(
                vec![(self.x0 - 4, py), (self.x0, py)],
                INK,
            ))?;
            text(
                area,
                self.x0 - 8 - text_width(label, s),
                py - text_height(s) / 2,
                label,
                s,
                INK,
            )?;
        }
        area.draw(&Rectangle::new(
            [(self.x0, self.y0), (self.x1, self.y1)],
            INK.stroke_width(1),
        ))?;
        text(area, self.x0, self.y0 - text_height(s) - 8, title, s, INK)
    }

    /// Draws `(xs[i], ys[i])` as a line, keeping each pixel column's first, lowest,
    /// highest and last value; non-finite values break the line.
    pub fn series(
        &self,
        area: &Area,
        xs: &[f64],
        ys: &[f64],
        color: RGBColor,
        width: u32,
    ) -> DrawResult {
        let mut line: Vec<(i32, i32)> = Vec::new();
        let mut column: Option<(i32, i32, i32, i32, i32)> = None; // x, first, min, max, last
        let flush = |line: &mut Vec<(i32, i32)>, c: (i32, i32, i32, i32, i32)| {
            let (x, first, lo, hi, last) = c;
            line.extend([(x, first), (x, lo), (x, hi), (x, last)]);
        };
        for (&x, &y) in xs.iter().zip(ys) {
            if !(x.is_finite() && y.is_finite()) {
                if let Some(c) = column.take() {
                    flush(&mut line, c);
                }
                if line.len() > 1 {
                    area.draw(&PathElement::new(
                        std::mem::take(&mut line),
                        color.stroke_width(width),
                    ))?;
                }
                line.clear();
                continue;
            }
            let (px, py) = self.px(x, y);
            column = match column {
                Some((cx, first, lo, hi, _)) if cx == px => {
                    Some((cx, first, lo.min(py), hi.max(py), py))
                }
                Some(c) => {
                    flush(&mut line, c);
                    Some((px, py, py, py, py))
                }
                None => Some((px, py, py, py, py)),
            };
        }
        if let Some(c) = column {
            flush(&mut line, c);
        }
        if line.len() > 1 {
            area.draw(&PathElement::new(line, color.stroke_width(width)))?;
        }
        Ok(())
    }

    /// A dashed vertical line at `x` across the panel.
    pub fn vline(&self, area: &Area, x: f64, color: RGBColor) -> DrawResult {
        let (px, _) = self.px(x, self.y.min);
        if px < self.x0 || px > self.x1 {
            return Ok(());
        }
        let mut y = self.y0;
        while y < self.y1 {
            let end = (y + 8).min(self.y1);
            area.draw(&PathElement::new(
                vec![(px, y), (px, end)],
                color.stroke_width(2),
            ))?;
            y += 14;
        }
        Ok(())
    }

    /// A thin horizontal line at `y` across the panel.
    pub fn hline(&self, area: &Area, y: f64, color: RGBColor) -> DrawResult {
        let (_, py) = self.px(self.x.min, y);
        if py < self.y0 || py > self.y1 {
            return Ok(());
        }
        area.draw(&PathElement::new(vec![(self.x0, py), (self.x1, py)], color))?;
        Ok(())
    }
}

/// A legend row at `(x, y)`: a colour swatch and a label per entry.
pub fn legend(area: &Area, x: i32, y: i32, entries: &[(&str, RGBColor)]) -> DrawResult {
    let s = LABEL_SCALE;
    let mut at = x;
    for (label, color) in entries {
        area.draw(&Rectangle::new(
            [(at, y), (at + 20, y + text_height(s))],
            color.filled(),
        ))?;
        text(area, at + 28, y, label, s, INK)?;
        at += 28 + text_width(label, s) + 30;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_printable_character_of_the_labels_has_a_glyph() {
        let unknown = glyph('#');
        for c in "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ.,:-+=/()%_ ".chars() {
            if c != '0' && c != 'O' {
                assert_ne!(glyph(c), unknown, "{c}");
            }
        }
        assert_eq!(glyph('a'), glyph('A'));
        assert_eq!(text_width("AB", 2), 14);
    }

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let t = Axis::linear(-0.013, 0.021).ticks(5.0);
        let labels: Vec<&str> = t.iter().map(|(_, l)| l.as_str()).collect();
        assert_eq!(labels, ["-0.01", "0.00", "0.01", "0.02"]);
        let t = Axis::log_fit([3.0, 4500.0]).ticks(5.0);
        let labels: Vec<&str> = t.iter().map(|(_, l)| l.as_str()).collect();
        assert_eq!(labels, ["1", "10", "100", "1000", "10000"]);
        assert_eq!(number_label(-0.0001, 2), "0.00");
    }

    #[test]
    fn degenerate_ranges_still_make_an_axis() {
        let a = Axis::fit([2.0, 2.0], 0.05, false);
        assert!(a.max > a.min);
        let a = Axis::fit([f64::NAN], 0.05, false);
        assert_eq!((a.min, a.max), (-1.0, 1.0));
    }
}

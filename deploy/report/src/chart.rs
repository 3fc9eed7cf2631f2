//! What every picture shares: the font, the text sizes and colours, and the few things
//! plotters does not do for us.
//!
//! Text, axes, ticks, axis titles and legends are plotters' own (`ChartBuilder`,
//! `configure_mesh`, series labels). Its text goes through `ab_glyph` from a font
//! embedded in the binary ([`FONT`], DejaVu Sans, licence in `deploy/assets/fonts/`),
//! registered once ([`register_font`]) as plotters' `sans-serif` family, so a picture
//! looks the same on every machine and needs no system fonts.
//!
//! Ours, because plotters has no equivalent: fitting an axis range to data ([`fit`],
//! [`log_fit`]) and tick labels without needless decimals ([`number`], [`log_label`]);
//! thinning a long series to what its pixels can show while keeping its spikes and
//! its gaps ([`lines`], [`thin_path`]); the percentile axis of a latency plot
//! ([`nines`], [`percentile_label`]) and axes with ticks where we want them
//! ([`Ticked`]); and a legend in a column beside the plots, off the data ([`Legend`]).

use plotters::chart::MeshStyle;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::ops::Range;
use std::sync::OnceLock;

/// The drawing area of one picture.
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
/// A chart of the pictures: linear axes in data units.
pub type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
/// What drawing returns.
pub type DrawResult<T = ()> = Result<T, Box<dyn std::error::Error>>;

/// The font of every picture: DejaVu Sans 2.37 (Bitstream Vera licence, in
/// `deploy/assets/fonts/LICENSE`).
pub const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// The family name [`FONT`] is registered under: plotters' default family, so text
/// drawn with plotters' defaults uses it too.
pub const FAMILY: &str = "sans-serif";

/// The embedded font could not be registered with plotters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the embedded font (DejaVu Sans) is not a font plotters can load")]
pub struct FontError;

/// Registers [`FONT`] with plotters as [`FAMILY`]; the first call does it, later
/// calls return its outcome. Every picture calls it before drawing text.
pub fn register_font() -> Result<(), FontError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(FontError) }
}

/// Text size of a picture's caption (px).
pub const CAPTION_SIZE: u32 = 24;
/// Text size of axis titles (px).
pub const DESC_SIZE: u32 = 18;
/// Text size of tick labels and legends (px).
pub const LABEL_SIZE: u32 = 16;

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
/// Text, frames, and P0's start.
pub const INK: RGBColor = RGBColor(30, 30, 30);
/// Grid lines at labelled ticks.
pub const GRID: RGBColor = RGBColor(215, 215, 215);
/// Finer grid lines between them.
pub const GRID_LIGHT: RGBColor = RGBColor(238, 238, 238);
/// The zero line of a time panel.
pub const ZERO: RGBColor = RGBColor(150, 150, 150);
/// Series colours in order.
pub const PALETTE: [RGBColor; 6] = [BLUE, ORANGE, GREEN, RED, PURPLE, BROWN];

/// The text style of `size` px in [`INK`].
pub fn text(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&INK)
}

/// Our look of plotters' mesh: the fonts and the grid colours; finer lines up to
/// `light` times as many as the labelled ones (0 or 1: none).
pub fn style_mesh<'m, 'a, 'b, X, Y, DB>(
    mesh: &'m mut MeshStyle<'a, 'b, X, Y, DB>,
    light: usize,
) -> &'m mut MeshStyle<'a, 'b, X, Y, DB>
where
    X: Ranged,
    Y: Ranged,
    DB: DrawingBackend,
{
    mesh.label_style(text(LABEL_SIZE))
        .axis_desc_style(text(DESC_SIZE))
        .bold_line_style(GRID)
        .light_line_style(GRID_LIGHT)
        .max_light_lines(light)
}

/// A tick label: the value with no more decimals than it needs (plotters' own writes
/// `2.0`), and never `-0`.
pub fn number(v: &f64) -> String {
    let s = format!("{v:.9}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

/// The picture's caption above `area`, centred; returns the area below it.
pub fn titled<'a>(area: &Area<'a>, caption: &str) -> DrawResult<Area<'a>> {
    Ok(area.titled(caption, text(CAPTION_SIZE))?)
}

/// Width of `s` in the legend's font (px).
pub fn label_width(s: &str) -> DrawResult<u32> {
    Ok(text(LABEL_SIZE).font.box_size(s)?.0)
}

/// Gap between the plots and their legend (px).
const LEGEND_GAP: u32 = 12;
/// Width of a legend's key (the line or swatch before a label, px).
const LEGEND_KEY: u32 = 30;
/// Padding inside a legend's frame (px).
const LEGEND_PAD: u32 = 8;

/// What a legend entry shows before its label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Key {
    /// A line of a colour and a width (px).
    Line(RGBColor, u32),
    /// A dashed line.
    Dash(RGBColor),
    /// A line with a dot on it (a polyline with its vertices).
    LineDot(RGBColor),
    /// A filled square (an area).
    Swatch(RGBColor),
    /// A filled dot (a point).
    Dot(RGBColor),
    /// Nothing: the label continues the entry above it.
    Text,
}

/// A picture's legend, drawn beside its plots in a column of its own so it never
/// covers data. plotters draws it (its series labels, on a chart of the column):
/// plotters keeps every element of a chart inside the chart's plot, so a legend
/// drawn from the data chart could only sit on the data.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Legend {
    entries: Vec<(String, Key)>,
}

impl Legend {
    /// An empty legend.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds an entry.
    pub fn add(&mut self, label: impl Into<String>, key: Key) -> &mut Self {
        self.entries.push((label.into(), key));
        self
    }

    /// The entries' labels, in order.
    pub fn labels(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|(l, _)| l.as_str())
    }

    /// Width of the column the legend needs (px): its widest label, key, padding and
    /// the gap to the plots.
    pub fn width(&self) -> DrawResult<u32> {
        let mut widest = 0;
        for l in self.labels() {
            widest = widest.max(label_width(l)?);
        }
        Ok(LEGEND_GAP + LEGEND_KEY + 2 * LEGEND_PAD + widest + 6)
    }

    /// Splits `area` into the plots' part and the legend's column on its right.
    pub fn split<'a>(&self, area: &Area<'a>) -> DrawResult<(Area<'a>, Area<'a>)> {
        let (w, _) = area.dim_in_pixel();
        let column = self.width()?.min(w / 2);
        Ok(area.split_horizontally(w - column))
    }

    /// Draws the legend in `column` (from [`Legend::split`]), its top `top` px down.
    pub fn draw(&self, column: &Area, top: i32) -> DrawResult {
        if self.entries.is_empty() {
            return Ok(());
        }
        let mut c = ChartBuilder::on(column).build_cartesian_2d(0.0..1.0, 0.0..1.0)?;
        for (label, key) in &self.entries {
            let anno = c.draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?;
            anno.label(label.as_str());
            match *key {
                Key::Line(color, width) => {
                    anno.legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(width))
                    });
                }
                Key::Dash(color) => {
                    let style = color.stroke_width(2);
                    anno.legend(move |(x, y)| {
                        EmptyElement::at((x, y))
                            + PathElement::new(vec![(0, 0), (8, 0)], style)
                            + PathElement::new(vec![(14, 0), (22, 0)], style)
                    });
                }
                Key::LineDot(color) => {
                    anno.legend(move |(x, y)| {
                        EmptyElement::at((x, y))
                            + PathElement::new(vec![(0, 0), (22, 0)], color)
                            + Circle::new((11, 0), 4, color.filled())
                    });
                }
                Key::Swatch(color) => {
                    anno.legend(move |(x, y)| {
                        Rectangle::new([(x + 2, y - 7), (x + 20, y + 7)], color.filled())
                    });
                }
                Key::Dot(color) => {
                    anno.legend(move |(x, y)| Circle::new((x + 11, y), 6, color.filled()));
                }
                Key::Text => {}
            }
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::Coordinate(LEGEND_GAP as i32, top))
            .margin(LEGEND_PAD)
            .legend_area_size(LEGEND_KEY)
            .label_font(text(LABEL_SIZE))
            .background_style(WHITE)
            .border_style(GRID)
            .draw()?;
        Ok(())
    }
}

/// A linear range over the finite values, widened by `pad` (a fraction of the range)
/// on each side; `include_zero` extends it to 0. An empty or degenerate range becomes
/// one around its value (or `-1..1`).
pub fn fit(values: impl IntoIterator<Item = f64>, pad: f64, include_zero: bool) -> Range<f64> {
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
        return -1.0..1.0;
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(lo.abs()).max(1e-300) {
        let p = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        return lo - p..hi + p;
    }
    let p = (hi - lo) * pad;
    lo - p..hi + p
}

/// A log10 range over the positive finite values, out to whole decades (at least one).
pub fn log_fit(values: impl IntoIterator<Item = f64>) -> Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.into_iter().filter(|v| v.is_finite() && *v > 0.0) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return 1.0..10.0;
    }
    let a = lo.log10().floor();
    let b = hi.log10().ceil().max(a + 1.0);
    10f64.powf(a)..10f64.powf(b)
}

/// A tick label on a log10 axis: `v` to one significant digit (the axis' ticks are
/// 1, 2, ... 9 times a power of ten), without a fraction at or above 1.
pub fn log_label(v: f64) -> String {
    if !(v.is_finite() && v > 0.0) {
        return String::new();
    }
    let k = v.log10().floor();
    let mag = 10f64.powf(k);
    let digit = (v / mag).round();
    let decimals = (-k).max(0.0) as usize;
    format!("{:.decimals$}", digit * mag)
}

/// The series `(xs[i], ys[i])` as polylines to draw across `x` on a plot `columns` px
/// wide: non-finite values break the line, and in each pixel column only the first,
/// lowest, highest and last point stay (in time order), so a 60 000-sample run keeps
/// its one-cycle spikes at a few thousand points.
pub fn lines(xs: &[f64], ys: &[f64], x: &Range<f64>, columns: u32) -> Vec<Vec<(f64, f64)>> {
    let span = x.end - x.start;
    let column = |v: f64| -> i64 {
        if span > 0.0 {
            ((v - x.start) / span * f64::from(columns)).floor() as i64
        } else {
            0
        }
    };
    let mut out = Vec::new();
    let mut line: Vec<(f64, f64)> = Vec::new();
    // The current column: its index and the indices of first, lowest, highest, last.
    let mut current: Option<(i64, [usize; 4])> = None;
    let flush = |line: &mut Vec<(f64, f64)>, keep: [usize; 4]| {
        let mut keep = keep;
        keep.sort_unstable();
        let mut last = None;
        for i in keep {
            if last != Some(i) {
                line.push((xs[i], ys[i]));
                last = Some(i);
            }
        }
    };
    for (i, (&xv, &yv)) in xs.iter().zip(ys).enumerate() {
        if !(xv.is_finite() && yv.is_finite()) {
            if let Some((_, keep)) = current.take() {
                flush(&mut line, keep);
            }
            if !line.is_empty() {
                out.push(std::mem::take(&mut line));
            }
            continue;
        }
        let c = column(xv);
        current = match current {
            Some((cc, [first, lo, hi, _])) if cc == c => Some((
                cc,
                [
                    first,
                    if yv < ys[lo] { i } else { lo },
                    if yv > ys[hi] { i } else { hi },
                    i,
                ],
            )),
            other => {
                if let Some((_, keep)) = other {
                    flush(&mut line, keep);
                }
                Some((c, [i; 4]))
            }
        };
    }
    if let Some((_, keep)) = current {
        flush(&mut line, keep);
    }
    if !line.is_empty() {
        out.push(line);
    }
    out
}

/// A path simplified to within `tolerance` of every dropped point (Ramer–Douglas–
/// Peucker; its ends stay), broken where a point is not finite. A thick line drawn
/// through thousands of sub-pixel steps gets a bump at every joint; through the few
/// points that matter it is straight where the path is.
pub fn thin_path(
    points: impl IntoIterator<Item = [f64; 2]>,
    tolerance: f64,
) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut run: Vec<(f64, f64)> = Vec::new();
    for p in points {
        if p[0].is_finite() && p[1].is_finite() {
            run.push((p[0], p[1]));
        } else if !run.is_empty() {
            runs.push(simplify(&std::mem::take(&mut run), tolerance));
        }
    }
    if !run.is_empty() {
        runs.push(simplify(&run, tolerance));
    }
    runs
}

/// Ramer–Douglas–Peucker on one polyline, without recursion.
fn simplify(line: &[(f64, f64)], tolerance: f64) -> Vec<(f64, f64)> {
    if line.len() < 3 {
        return line.to_vec();
    }
    let mut keep = vec![false; line.len()];
    keep[0] = true;
    keep[line.len() - 1] = true;
    let mut stack = vec![(0, line.len() - 1)];
    while let Some((a, b)) = stack.pop() {
        let (p, q) = (line[a], line[b]);
        let (dx, dy) = (q.0 - p.0, q.1 - p.1);
        let len = dx.hypot(dy);
        let distance = |r: (f64, f64)| {
            if len > 0.0 {
                ((r.0 - p.0) * dy - (r.1 - p.1) * dx).abs() / len
            } else {
                (r.0 - p.0).hypot(r.1 - p.1)
            }
        };
        let far = (a + 1..b)
            .map(|i| (i, distance(line[i])))
            .max_by(|x, y| x.1.total_cmp(&y.1));
        if let Some((i, d)) = far
            && d > tolerance
        {
            keep[i] = true;
            stack.push((a, i));
            stack.push((i, b));
        }
    }
    line.iter()
        .zip(keep)
        .filter_map(|(p, k)| k.then_some(*p))
        .collect()
}

/// A linear axis whose ticks are exactly the given values, labelled by the chart's
/// formatter: a percentile axis at whole nines, a bar chart's groups at their centres.
/// (plotters' `with_key_points` gives an `f64` axis no label formatter.)
pub struct Ticked {
    inner: RangedCoordf64,
    ticks: Vec<f64>,
}

impl Ticked {
    /// The axis over `range` with ticks at `ticks`.
    pub fn new(range: Range<f64>, ticks: Vec<f64>) -> Self {
        Self {
            inner: range.into(),
            ticks,
        }
    }
}

impl Ranged for Ticked {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> Range<f64> {
        self.inner.range()
    }
}

/// Where percentile `q` (in [0, 1)) lies on a latency plot's axis: the number of
/// nines, log10(1 / (1 − q)), capped at `max_nines`.
pub fn nines(q: f64, max_nines: f64) -> f64 {
    (1.0 / (1.0 - q)).log10().min(max_nines)
}

/// The tick label at `n` nines: `0 %`, `90 %`, `99 %`, `99.9 %`, ...
pub fn percentile_label(n: f64) -> String {
    match n.round() as i64 {
        i64::MIN..=0 => "0 %".to_string(),
        1 => "90 %".to_string(),
        2 => "99 %".to_string(),
        k => format!("99.{} %", "9".repeat((k - 2) as usize)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_font_loads_and_a_label_draws_ink() {
        register_font().expect("the embedded font loads");
        register_font().expect("a second registration is harmless");
        let (w, h) = (240u32, 60u32);
        let mut pixels = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
            root.draw(&Text::new("Latency (µs) φ", (10, 20), text(LABEL_SIZE)))
                .unwrap();
            root.present().unwrap();
        }
        let dark = pixels
            .chunks(3)
            .filter(|p| p.iter().all(|&c| c < 128))
            .count();
        assert!(dark > 100, "{dark} dark pixels: the label drew no text");
        // Mixed case has the font's proportions, not a fixed cell per character.
        assert!(label_width("iiii").unwrap() < label_width("MMMM").unwrap());
    }

    #[test]
    fn a_legend_sits_beside_the_plots_as_wide_as_its_longest_label() {
        register_font().unwrap();
        let mut short = Legend::new();
        short.add("x", Key::Line(RED, 2));
        let mut long = short.clone();
        long.add("a much longer label", Key::Swatch(BLUE));
        assert_eq!(
            long.width().unwrap() - short.width().unwrap(),
            label_width("a much longer label").unwrap() - label_width("x").unwrap()
        );
        // Drawn in its column, the legend's keys and text are all right of the plots.
        let (w, h) = (600u32, 200u32);
        let mut pixels = vec![255u8; (w * h * 3) as usize];
        let plots_w;
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
            let (plots, column) = long.split(&root).unwrap();
            plots_w = plots.dim_in_pixel().0;
            long.draw(&column, 10).unwrap();
            root.present().unwrap();
        }
        assert_eq!(plots_w, w - long.width().unwrap());
        let at = |x: u32, y: u32| {
            let i = ((y * w + x) * 3) as usize;
            (pixels[i], pixels[i + 1], pixels[i + 2])
        };
        let marked: Vec<(u32, u32)> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .filter(|&(x, y)| at(x, y) != (255, 255, 255))
            .collect();
        assert!(
            marked.iter().all(|&(x, _)| x >= plots_w),
            "legend on the plots"
        );
        let red = marked
            .iter()
            .filter(|&&(x, y)| at(x, y) == (RED.0, RED.1, RED.2));
        let blue = marked
            .iter()
            .filter(|&&(x, y)| at(x, y) == (BLUE.0, BLUE.1, BLUE.2));
        assert!(red.count() > 20 && blue.count() > 100, "the keys are drawn");
        let ink = marked.iter().filter(|&&(x, y)| at(x, y).0 < 100).count();
        assert!(ink > 100, "the labels are drawn");
    }

    #[test]
    fn ranges_fit_the_data_and_degenerate_ones_still_make_an_axis() {
        assert_eq!(fit([1.0, 3.0], 0.0, false), 1.0..3.0);
        assert_eq!(fit([1.0, 3.0], 0.0, true), 0.0..3.0);
        assert_eq!(fit([1.0, 3.0, f64::NAN], 0.5, false), 0.0..4.0);
        let r = fit([2.0, 2.0], 0.05, false);
        assert!(r.end > r.start && r.contains(&2.0));
        assert_eq!(fit([f64::NAN], 0.05, false), -1.0..1.0);
        assert_eq!(log_fit([3.0, 4500.0]), 1.0..10_000.0);
        assert_eq!(log_fit([10.0, 10.0]), 10.0..100.0);
        assert_eq!(log_fit([-1.0]), 1.0..10.0);
        assert_eq!(number(&2.0), "2");
        assert_eq!(number(&-0.0000000001), "0");
        assert_eq!(number(&0.30000000000000004), "0.3");
        assert_eq!(number(&-0.0005), "-0.0005");
        assert_eq!(log_label(1000.0), "1000");
        assert_eq!(log_label(200.0000001), "200");
        assert_eq!(log_label(0.01), "0.01");
        assert_eq!(log_label(0.05), "0.05");
    }

    #[test]
    fn thinning_keeps_spikes_corners_gaps_and_ends() {
        // 10 000 samples over 100 columns, one single-sample spike.
        let xs: Vec<f64> = (0..10_000).map(|i| i as f64 * 1e-3).collect();
        let mut ys = vec![0.0; 10_000];
        ys[4321] = 7.0;
        ys[6000] = f64::NAN;
        let l = lines(&xs, &ys, &(0.0..10.0), 100);
        assert_eq!(l.len(), 2, "the NaN breaks the line");
        let n: usize = l.iter().map(Vec::len).sum();
        assert!(n <= 4 * 101, "{n} points");
        assert!(l[0].contains(&(xs[4321], 7.0)), "the spike is kept");
        assert_eq!(l[0][0], (0.0, 0.0));
        assert_eq!(*l[1].last().unwrap(), (xs[9999], 0.0));
        assert!(
            l.iter()
                .flatten()
                .all(|p| p.0.is_finite() && p.1.is_finite())
        );
        // Time order within a column.
        assert!(l[0].windows(2).all(|w| w[0].0 <= w[1].0));

        // A straight run becomes its ends; a corner stays; a NaN breaks the path.
        let mut pts: Vec<[f64; 2]> = (0..=1000).map(|i| [i as f64 * 1e-3, 0.0]).collect();
        pts.extend((1..=1000).map(|i| [1.0, i as f64 * 1e-3]));
        pts.push([f64::NAN, 0.0]);
        pts.extend([[5.0, 5.0], [6.0, 6.0]]);
        let path = thin_path(pts, 1e-3);
        assert_eq!(
            path,
            vec![
                vec![(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)],
                vec![(5.0, 5.0), (6.0, 6.0)]
            ]
        );
        // Within the tolerance, a gentle arc keeps few points; every dropped one is near.
        let arc: Vec<[f64; 2]> = (0..=1000)
            .map(|i| {
                let a = i as f64 * 1e-3;
                [a.cos(), a.sin()]
            })
            .collect();
        let kept = &thin_path(arc.iter().copied(), 1e-3)[0];
        assert!(kept.len() > 5 && kept.len() < 50, "{}", kept.len());
    }

    #[test]
    fn the_percentile_axis_counts_nines() {
        assert!((nines(0.99, 6.0) - 2.0).abs() < 1e-9);
        assert_eq!(nines(1.0 - 1e-9, 6.0), 6.0);
        let labels: Vec<String> = (0..5).map(|n| percentile_label(f64::from(n))).collect();
        assert_eq!(labels, ["0 %", "90 %", "99 %", "99.9 %", "99.99 %"]);
    }
}

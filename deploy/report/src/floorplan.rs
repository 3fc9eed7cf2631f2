//! The floor plan, one drawing for `wmr plan --plot` and for a run's `path.png`: the
//! floor's outline, the obstacles (grey), where the enclosing circle does not fit, so
//! the robot may not turn in place and drives only where its footprint at its heading
//! clears (light red, a plan only), the waypoints after string pulling (orange, a plan only),
//! the paths (P0's planned path; or a run's planned and actual path of Pc), the
//! stations (green, named) and P0's start (black), in metres on axes of one scale,
//! with the legend beside the plot.

use super::chart::{self, Area, DrawResult, Key, Legend};
use planner_proc::grid::Grid;
use plotters::prelude::*;
use std::ops::Range;

/// Margin around the chart (px).
const MARGIN: u32 = 15;
/// Height of the x axis' tick labels and title (px).
const X_LABEL_AREA: u32 = 55;
/// Width of the y axis' tick labels and title (px).
const Y_LABEL_AREA: u32 = 70;

/// Obstacles.
pub const OBSTACLE: RGBColor = RGBColor(120, 120, 120);
/// Where the enclosing circle does not fit: no turning in place; P0 may pass only
/// where the footprint at its heading clears everything.
pub const INFLATED: RGBColor = RGBColor(250, 205, 205);
/// Waypoints after string pulling.
pub const WAYPOINT: RGBColor = RGBColor(240, 150, 40);
/// Stations.
pub const STATION: RGBColor = chart::GREEN;
/// P0's start.
pub const START: RGBColor = chart::INK;
/// A cusp of the path.
pub const CUSP: RGBColor = chart::RED;
/// P0's path where it is driven backwards.
pub const REVERSE: RGBColor = chart::PURPLE;

/// A path on the floor plan: one or more polylines under one legend entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// The legend's label.
    pub label: String,
    /// The polylines (m), e.g. one per plan of a run.
    pub lines: Vec<Vec<[f64; 2]>>,
    /// Line colour.
    pub color: RGBColor,
    /// Line width (px).
    pub width: u32,
}

/// What a floor plan shows; each layer may be empty.
#[derive(Debug, Clone, Default)]
pub struct FloorPlan<'a> {
    /// The caption above the plot.
    pub caption: String,
    /// The floor `[width, height]` (m), the rectangle from the origin; without one
    /// (a run on no layout), the plot spans what it draws.
    pub floor: Option<[f64; 2]>,
    /// Obstacle outlines (m).
    pub obstacles: &'a [Vec<[f64; 2]>],
    /// The occupancy grid of a plan: its blocked cells are where the enclosing circle
    /// does not fit.
    pub inflated: Option<&'a Grid>,
    /// Waypoint polylines of a plan, one per leg (m).
    pub waypoints: &'a [Vec<[f64; 2]>],
    /// The paths, drawn in order over everything but the stations and the start.
    pub tracks: Vec<Track>,
    /// Named stations `(name, [x, y])` of P0 (m).
    pub stations: Vec<(&'a str, [f64; 2])>,
    /// P0's start (m).
    pub start: Option<[f64; 2]>,
    /// Where the driving direction changes (m).
    pub cusps: Vec<[f64; 2]>,
}

impl FloorPlan<'_> {
    /// The legend, in the order things are drawn.
    fn legend(&self) -> Legend {
        let mut l = Legend::new();
        for t in &self.tracks {
            l.add(t.label.as_str(), Key::Line(t.color, t.width));
        }
        if !self.waypoints.is_empty() {
            l.add("waypoints", Key::LineDot(WAYPOINT));
        }
        if !self.obstacles.is_empty() {
            l.add("obstacle", Key::Swatch(OBSTACLE));
        }
        if self.inflated.is_some() {
            l.add("enclosing circle does not fit", Key::Swatch(INFLATED));
            l.add("(no turn in place)", Key::Text);
        }
        if !self.stations.is_empty() {
            l.add("station", Key::Dot(STATION));
        }
        if self.start.is_some() {
            l.add("start of P0", Key::Dot(START));
        }
        if !self.cusps.is_empty() {
            l.add("cusp (rest, then the other way)", Key::Dot(CUSP));
        }
        l
    }

    /// The part of the plane to show: the floor, or everything drawn with a margin.
    fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        if let Some(f) = self.floor {
            return ([0.0, 0.0], f);
        }
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let points = self
            .tracks
            .iter()
            .flat_map(|t| t.lines.iter().flatten().copied())
            .chain(self.obstacles.iter().flatten().copied())
            .chain(self.stations.iter().map(|s| s.1))
            .chain(self.start);
        for p in points {
            for k in 0..2 {
                if p[k].is_finite() {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        if lo[0] > hi[0] || lo[1] > hi[1] {
            return ([-1.0, -1.0], [1.0, 1.0]);
        }
        let pad = ((hi[0] - lo[0]).max(hi[1] - lo[1]) * 0.08).max(0.5);
        ([lo[0] - pad, lo[1] - pad], [hi[0] + pad, hi[1] + pad])
    }

    /// The size of a picture `width` px wide whose plot has the floor's aspect (what
    /// `wmr plan --plot` draws), its height within 100..=4000 px.
    pub fn picture_size(&self, width: u32) -> DrawResult<(u32, u32)> {
        chart::register_font()?;
        let legend = self.legend().width()?;
        let plot_w = width
            .saturating_sub(2 * MARGIN + legend + Y_LABEL_AREA)
            .max(1);
        let (lo, hi) = self.bounds();
        let plot_h = f64::from(plot_w) * (hi[1] - lo[1]) / (hi[0] - lo[0]);
        // `titled`: the caption's height and half of it (at most 5 px) above and below.
        let caption_h = chart::text(chart::CAPTION_SIZE)
            .font
            .box_size(&self.caption)?
            .1;
        let overhead = caption_h + 2 * (caption_h / 2).min(5) + 2 * MARGIN + X_LABEL_AREA;
        let height = (plot_h.ceil() as u32).saturating_add(overhead);
        Ok((width, height.clamp(100, 4000)))
    }

    /// Draws the floor plan on `area` (white, of any size).
    pub fn draw(&self, area: &Area) -> DrawResult {
        chart::register_font()?;
        let legend = self.legend();
        let body = chart::titled(area, &self.caption)?;
        let (plot, column) = legend.split(&body)?;
        let build = |x: Range<f64>, y: Range<f64>| {
            ChartBuilder::on(&plot)
                .margin(MARGIN)
                .x_label_area_size(X_LABEL_AREA)
                .y_label_area_size(Y_LABEL_AREA)
                .build_cartesian_2d(x, y)
        };
        // The plot's size in pixels decides the ranges: one scale on both axes.
        let (pw, ph) = build(0.0..1.0, 0.0..1.0)?.plotting_area().dim_in_pixel();
        let (lo, hi) = self.bounds();
        let (x, y) = one_scale(lo, hi, (pw, ph));
        let px_per_m = f64::from(pw) / (x.end - x.start);
        let mut c = build(x, y)?;
        // Finer lines halve the labelled steps: a metre grid on a shop floor.
        chart::style_mesh(&mut c.configure_mesh(), 2)
            .x_desc("x (m)")
            .y_desc("y (m)")
            .x_label_formatter(&chart::number)
            .y_label_formatter(&chart::number)
            .draw()?;

        if let Some(grid) = self.inflated {
            let floor = self.floor.unwrap_or([f64::INFINITY; 2]);
            c.draw_series(
                blocked_runs(grid, floor)
                    .into_iter()
                    .map(|[a, b]| Rectangle::new([(a[0], a[1]), (b[0], b[1])], INFLATED.filled())),
            )?;
        }
        c.draw_series(self.obstacles.iter().map(|o| {
            Polygon::new(
                o.iter().map(|p| (p[0], p[1])).collect::<Vec<_>>(),
                OBSTACLE.filled(),
            )
        }))?;
        if let Some(f) = self.floor {
            c.draw_series(std::iter::once(Rectangle::new(
                [(0.0, 0.0), (f[0], f[1])],
                chart::INK.stroke_width(3),
            )))?;
        }
        for leg in self.waypoints {
            let pts: Vec<(f64, f64)> = leg.iter().map(|p| (p[0], p[1])).collect();
            c.draw_series(std::iter::once(PathElement::new(pts.clone(), WAYPOINT)))?;
            c.draw_series(
                pts.into_iter()
                    .map(|p| Circle::new(p, 4, WAYPOINT.filled())),
            )?;
        }
        // Half a pixel off is as good as on.
        let tolerance = 0.5 / px_per_m;
        for t in &self.tracks {
            for line in &t.lines {
                for part in chart::thin_path(line.iter().copied(), tolerance) {
                    c.draw_series(LineSeries::new(part, t.color.stroke_width(t.width)))?;
                }
            }
        }
        let font = chart::text(chart::LABEL_SIZE);
        c.draw_series(self.stations.iter().map(|(name, p)| {
            EmptyElement::at((p[0], p[1]))
                + Circle::new((0, 0), 8, STATION.filled())
                + Text::new(name.to_string(), (10, -24), font.clone())
        }))?;
        c.draw_series(
            self.start
                .map(|s| Circle::new((s[0], s[1]), 8, START.filled())),
        )?;
        c.draw_series(
            self.cusps
                .iter()
                .map(|s| Circle::new((s[0], s[1]), 6, CUSP.filled())),
        )?;
        // The legend's top level with the plot's.
        legend.draw(&column, MARGIN as i32)
    }
}

/// Ranges showing `[lo, hi]` centred on a plot of `px` pixels, one scale on both axes.
fn one_scale(lo: [f64; 2], hi: [f64; 2], px: (u32, u32)) -> (Range<f64>, Range<f64>) {
    let (pw, ph) = (f64::from(px.0.max(1)), f64::from(px.1.max(1)));
    let scale = (pw / (hi[0] - lo[0])).min(ph / (hi[1] - lo[1]));
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    let (hw, hh) = (pw / 2.0 / scale, ph / 2.0 / scale);
    (cx - hw..cx + hw, cy - hh..cy + hh)
}

/// The grid's blocked cells as rectangles `[lower-left, upper-right]` (m), one per run
/// of blocked cells along a row, clipped to the floor.
fn blocked_runs(grid: &Grid, floor: [f64; 2]) -> Vec<[[f64; 2]; 2]> {
    let res = grid.resolution();
    let mask = grid.blocked_mask();
    let cols = grid.cols();
    let mut out = Vec::new();
    for (j, row) in mask.chunks(cols.max(1)).enumerate() {
        let y0 = j as f64 * res;
        let y1 = ((j + 1) as f64 * res).min(floor[1]);
        let mut i = 0;
        while i < row.len() {
            if !row[i] {
                i += 1;
                continue;
            }
            let start = i;
            while i < row.len() && row[i] {
                i += 1;
            }
            let x1 = (i as f64 * res).min(floor[0]);
            out.push([[start as f64 * res, y0], [x1, y1]]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_scale_keeps_the_aspect_and_shows_everything() {
        let (x, y) = one_scale([0.0, 0.0], [18.0, 13.0], (900, 500));
        let sx = 900.0 / (x.end - x.start);
        let sy = 500.0 / (y.end - y.start);
        assert!((sx - sy).abs() < 1e-9);
        assert!(x.start <= 0.0 && x.end >= 18.0 && y.start <= 0.0 && y.end >= 13.0);
        // The tight axis is exactly the data.
        assert!((y.start - 0.0).abs() < 1e-9 && (y.end - 13.0).abs() < 1e-9);
    }

    #[test]
    fn a_plan_picture_has_the_floor_aspect() {
        let plan = FloorPlan {
            caption: "Floor".into(),
            floor: Some([20.0, 10.0]),
            start: Some([1.0, 1.0]),
            ..FloorPlan::default()
        };
        let (w, h) = plan.picture_size(1200).unwrap();
        assert_eq!(w, 1200);
        let wide = FloorPlan {
            floor: Some([40.0, 10.0]),
            ..plan.clone()
        };
        let (_, h_wide) = wide.picture_size(1200).unwrap();
        assert!(h > h_wide && h < 1200, "{h} {h_wide}");
        // Drawn at that size, the floor's outline has the floor's aspect.
        let mut pixels = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
            root.fill(&WHITE).unwrap();
            plan.draw(&root).unwrap();
            root.present().unwrap();
        }
        let ink = |x: u32, y: u32| {
            let i = ((y * w + x) * 3) as usize;
            pixels[i..i + 3] == [chart::INK.0, chart::INK.1, chart::INK.2]
        };
        let longest = |n: u32, m: u32, at: &dyn Fn(u32, u32) -> bool| {
            (0..m)
                .map(|b| {
                    let (mut best, mut run) = (0, 0);
                    for a in 0..n {
                        run = if at(a, b) { run + 1 } else { 0 };
                        best = best.max(run);
                    }
                    best
                })
                .max()
                .unwrap_or(0)
        };
        let across = longest(w, h, &|x, y| ink(x, y));
        let down = longest(h, w, &|y, x| ink(x, y));
        let aspect = f64::from(across) / f64::from(down);
        assert!((aspect - 2.0).abs() < 0.02, "{across} × {down}");
    }
}

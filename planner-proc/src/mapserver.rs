//! # ROS map_server maps
//!
//! A map_server map is a YAML file plus an occupancy image:
//!
//! ```yaml
//! image: factory-map.pgm      # relative to the YAML file
//! resolution: 0.05            # m / pixel, > 0
//! origin: [0.0, 0.0, 0.0]     # pose (x, y, yaw) of the lower-left pixel's corner
//! occupied_thresh: 0.65       # in [0, 1]
//! free_thresh: 0.196          # in [0, 1], < occupied_thresh
//! negate: 0                   # 0 or 1 (true / false also accepted)
//! mode: trinary               # optional: trinary (default) or scale; raw is refused
//! ```
//!
//! Only these keys are read; the format is flat `key: value` lines (`#` starts a
//! comment, a leading `---` is skipped). Unknown or repeated keys, wrong types,
//! non-finite numbers, `resolution <= 0`, thresholds outside `[0, 1]` or
//! `free_thresh >= occupied_thresh` are one-line errors naming the key and line.
//!
//! The image is PGM (`P5` binary or `P2` ASCII, maxval ≤ 255) or PNG (8-bit or less
//! grayscale; RGB/RGBA/palette are averaged over the colour channels, alpha ignored),
//! at most [`MAX_SIDE`] pixels each way. Row 0 is the top (largest y). Occupancy as in
//! map_server: `p = (255 - v) / 255` (`v / 255` with `negate`), `p > occupied_thresh`
//! is occupied, `p < free_thresh` free, anything else unknown. The planner treats
//! unknown as occupied. `mode: scale` differs from trinary only in the grey levels it
//! publishes between the thresholds, which the planner treats as occupied anyway, so
//! both give the same layout; `mode: raw` (pixel values are occupancy percentages) is
//! refused.
//!
//! ## Conversion to a [`Layout`]
//!
//! The floor is the image extent, `[0, cols res] × [0, rows res]`; floor coordinates
//! are map coordinates minus the origin's `(x, y)`. A non-zero origin yaw is refused.
//! Every pixel that is not free becomes part of an axis-aligned [`Obstacle::Rect`]:
//! runs of blocked pixels in a row are merged, and identical runs in consecutive rows
//! are merged into one rectangle. Poses handed to the conversion (start, goal,
//! stations) are in **map** coordinates and are shifted into the floor frame; so the
//! resulting plan is in floor coordinates (add the origin to get back map coordinates,
//! see [`MapMeta::origin`]).
//!
//! ## Map requests (TOML)
//!
//! [`Layout::from_map_request`] reads a companion TOML file that names the map and the
//! job: the layout format of [`crate::layout`] without `[floor]` and `[[obstacle]]`,
//! plus a top-level `map` key (path of the YAML file, relative to the request's
//! directory as the caller's loader resolves it). Poses are in map coordinates:
//!
//! ```toml
//! map = "factory-map.yaml"
//! visit = ["press", "rack"]     # or a [goal] table
//! [[station]]
//! name = "press"
//! x = 14.2
//! y = 7.3
//! phi = 0.0
//! [start]
//! x = 2.2
//! y = 2.6
//! phi = 0.0
//! [planner]                     # optional, as in layouts (resolution is the planner's
//! clearance = 0.2               # grid cell, independent of the map's resolution)
//! ```
//!
//! An error in the YAML or the image is reported after the file's path as the request
//! (or the YAML) gives it, e.g. `factory-map.yaml: map yaml line 3: ...`.

use crate::geom::{Point, point_in_polygon};
use crate::layout::{Floor, Layout, LayoutError, Obstacle, PlannerLimits, Pose, Route, Station};
use serde::Deserialize;
use shared_types::params::escape_controls;
use std::fmt;

/// Largest accepted image width and height (pixels).
pub const MAX_SIDE: usize = 4096;

/// How map_server interprets pixel values (`mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Free / occupied / unknown by the thresholds (the default).
    Trinary,
    /// Like trinary, with grey levels between the thresholds (treated as occupied here).
    Scale,
}

/// The keys of a map_server YAML file.
#[derive(Debug, Clone, PartialEq)]
pub struct MapMeta {
    /// Image path, relative to the YAML file.
    pub image: String,
    /// Metres per pixel.
    pub resolution: f64,
    /// Pose `[x, y, yaw]` of the lower-left pixel's corner in the map frame.
    pub origin: [f64; 3],
    /// Occupancy probability above which a pixel is occupied.
    pub occupied_thresh: f64,
    /// Occupancy probability below which a pixel is free.
    pub free_thresh: f64,
    /// Whether white means occupied.
    pub negate: bool,
    /// Interpretation mode.
    pub mode: Mode,
}

/// A decoded 8-bit grayscale image, row-major, row 0 at the top.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    /// Width (pixels).
    pub width: usize,
    /// Height (pixels).
    pub height: usize,
    /// `height × width` values, row 0 first.
    pub pixels: Vec<u8>,
}

/// Occupancy of one pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cell {
    /// `p < free_thresh`.
    Free,
    /// `p > occupied_thresh`.
    Occupied,
    /// Neither.
    Unknown,
}

/// Why a map could not be read.
#[derive(Debug, Clone, PartialEq)]
pub enum MapError {
    /// A YAML line is malformed or a value breaks a rule; `line` is 1-based.
    Yaml {
        /// Line of the problem.
        line: usize,
        /// Message, naming the key when there is one.
        message: String,
    },
    /// A required YAML key is absent.
    Missing(&'static str),
    /// The image does not decode or is too large.
    Image(String),
    /// The resulting layout (or a map request) is invalid.
    Layout(LayoutError),
    /// The loader could not provide a file.
    Load {
        /// The path asked for.
        path: String,
        /// The loader's message.
        message: String,
    },
    /// A file a map request names (its YAML or image) is invalid.
    InFile {
        /// The path as the request (or its YAML) gives it.
        path: String,
        /// What is wrong with the file.
        error: Box<MapError>,
    },
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MapError::Yaml { line, message } => write!(f, "map yaml line {line}: {message}"),
            MapError::Missing(key) => write!(f, "map yaml: missing key '{key}'"),
            MapError::Image(m) => write!(f, "map image: {m}"),
            MapError::Layout(e) => write!(f, "{e}"),
            MapError::Load { path, message } => {
                let (path, message) = (escape_controls(path), escape_controls(message));
                write!(f, "cannot load '{path}': {message}")
            }
            MapError::InFile { path, error } => write!(f, "{}: {error}", escape_controls(path)),
        }
    }
}

impl std::error::Error for MapError {}

impl From<LayoutError> for MapError {
    fn from(e: LayoutError) -> Self {
        MapError::Layout(e)
    }
}

fn image_err(m: impl Into<String>) -> MapError {
    MapError::Image(m.into())
}

fn strip_comment(line: &str) -> &str {
    let b = line.as_bytes();
    for (i, &c) in b.iter().enumerate() {
        if c == b'#' && (i == 0 || b[i - 1].is_ascii_whitespace()) {
            return &line[..i];
        }
    }
    line
}

impl MapMeta {
    /// Parses the YAML text of a map_server map (see the module documentation).
    pub fn parse(text: &str) -> Result<Self, MapError> {
        const KEYS: [&str; 7] = [
            "image",
            "resolution",
            "origin",
            "occupied_thresh",
            "free_thresh",
            "negate",
            "mode",
        ];
        let mut image = None;
        let mut resolution = None;
        let mut origin = None;
        let mut occ = None;
        let mut free = None;
        let mut negate = None;
        let mut mode = Mode::Trinary;
        let mut seen = [0usize; 7];
        for (n, raw) in text.lines().enumerate() {
            let line = n + 1;
            // Everything echoed from the line goes through `escape_controls`: a lone
            // `\r` or an escape code must not break the one-line message.
            let err = |message: String| MapError::Yaml {
                line,
                message: escape_controls(&message),
            };
            let s = strip_comment(raw).trim();
            if s.is_empty() || (s == "---" && seen.iter().all(|&l| l == 0)) {
                continue;
            }
            let Some((key, value)) = s.split_once(':') else {
                return Err(err(format!("expected 'key: value', found '{s}'")));
            };
            let (key, value) = (key.trim(), value.trim());
            let Some(k) = KEYS.iter().position(|&k| k == key) else {
                return Err(err(format!(
                    "unknown key '{key}' (expected one of {})",
                    KEYS.join(", ")
                )));
            };
            if seen[k] != 0 {
                return Err(err(format!("{key}: repeated (first on line {})", seen[k])));
            }
            seen[k] = line;
            let number = |v: &str| -> Result<f64, MapError> {
                let x: f64 = v
                    .parse()
                    .map_err(|_| err(format!("{key}: expected a number, found '{v}'")))?;
                if x.is_finite() {
                    Ok(x)
                } else {
                    Err(err(format!("{key}: {x} is not finite")))
                }
            };
            let unit = |v: &str| -> Result<f64, MapError> {
                let x = number(v)?;
                if (0.0..=1.0).contains(&x) {
                    Ok(x)
                } else {
                    Err(err(format!("{key}: {x} is outside [0, 1]")))
                }
            };
            match key {
                "image" => {
                    let v = unquote(value);
                    if v.is_empty() {
                        return Err(err("image: empty path".into()));
                    }
                    image = Some(v.to_string());
                }
                "resolution" => {
                    let x = number(value)?;
                    if x <= 0.0 {
                        return Err(err(format!("resolution: {x} must be > 0")));
                    }
                    resolution = Some(x);
                }
                "origin" => {
                    let inner = value
                        .strip_prefix('[')
                        .and_then(|v| v.strip_suffix(']'))
                        .ok_or_else(|| {
                            err(format!("origin: expected [x, y, yaw], found '{value}'"))
                        })?;
                    let parts: Vec<&str> = inner.split(',').map(str::trim).collect();
                    if parts.len() != 3 {
                        return Err(err(format!(
                            "origin: expected 3 numbers [x, y, yaw], found {}",
                            parts.len()
                        )));
                    }
                    origin = Some([number(parts[0])?, number(parts[1])?, number(parts[2])?]);
                }
                "occupied_thresh" => occ = Some(unit(value)?),
                "free_thresh" => free = Some(unit(value)?),
                "negate" => {
                    negate = Some(match value {
                        "0" | "false" => false,
                        "1" | "true" => true,
                        _ => return Err(err(format!("negate: expected 0 or 1, found '{value}'"))),
                    })
                }
                _ => {
                    mode = match unquote(value) {
                        "trinary" => Mode::Trinary,
                        "scale" => Mode::Scale,
                        "raw" => {
                            return Err(err(
                                "mode: raw is not supported (use trinary or scale)".into()
                            ));
                        }
                        v => {
                            return Err(err(format!(
                                "mode: expected trinary, scale or raw, found '{v}'"
                            )));
                        }
                    }
                }
            }
        }
        let meta = MapMeta {
            image: image.ok_or(MapError::Missing("image"))?,
            resolution: resolution.ok_or(MapError::Missing("resolution"))?,
            origin: origin.ok_or(MapError::Missing("origin"))?,
            occupied_thresh: occ.ok_or(MapError::Missing("occupied_thresh"))?,
            free_thresh: free.ok_or(MapError::Missing("free_thresh"))?,
            negate: negate.ok_or(MapError::Missing("negate"))?,
            mode,
        };
        if meta.free_thresh >= meta.occupied_thresh {
            return Err(MapError::Yaml {
                line: seen[4],
                message: format!(
                    "free_thresh: {} must be < occupied_thresh {}",
                    meta.free_thresh, meta.occupied_thresh
                ),
            });
        }
        if meta.origin[2] != 0.0 {
            return Err(MapError::Yaml {
                line: seen[2],
                message: format!(
                    "origin: yaw {} is not supported (only axis-aligned maps, yaw 0)",
                    meta.origin[2]
                ),
            });
        }
        Ok(meta)
    }

    /// The occupancy of a pixel value under these thresholds.
    pub fn classify(&self, value: u8) -> Cell {
        let v = f64::from(value);
        let p = if self.negate {
            v / 255.0
        } else {
            (255.0 - v) / 255.0
        };
        if p > self.occupied_thresh {
            Cell::Occupied
        } else if p < self.free_thresh {
            Cell::Free
        } else {
            Cell::Unknown
        }
    }
}

fn unquote(v: &str) -> &str {
    for q in ['"', '\''] {
        if let Some(inner) = v.strip_prefix(q).and_then(|v| v.strip_suffix(q)) {
            return inner;
        }
    }
    v
}

fn check_size(width: usize, height: usize) -> Result<(), MapError> {
    if width == 0 || height == 0 {
        return Err(image_err(format!("empty image {width} x {height}")));
    }
    if width > MAX_SIDE || height > MAX_SIDE {
        return Err(image_err(format!(
            "{width} x {height} pixels is too large (at most {MAX_SIDE} x {MAX_SIDE})"
        )));
    }
    Ok(())
}

/// Decodes a PGM (`P5`/`P2`, maxval ≤ 255) or PNG image, detected by its magic bytes.
pub fn decode_image(bytes: &[u8]) -> Result<GrayImage, MapError> {
    if bytes.starts_with(b"P5") || bytes.starts_with(b"P2") {
        decode_pgm(bytes)
    } else if bytes.starts_with(b"\x89PNG") {
        decode_png(bytes)
    } else {
        Err(image_err("not a PGM (P5/P2) or PNG image"))
    }
}

/// Decodes a PGM image (`P5` binary or `P2` ASCII, maxval ≤ 255), scaled to 0–255.
pub fn decode_pgm(bytes: &[u8]) -> Result<GrayImage, MapError> {
    let binary = match bytes.get(..2) {
        Some(b"P5") => true,
        Some(b"P2") => false,
        _ => return Err(image_err("PGM: expected magic P5 or P2")),
    };
    let mut pos = 2;
    // Reads the next unsigned integer token, skipping whitespace and comments.
    let next = |pos: &mut usize, what: &str| -> Result<u32, MapError> {
        loop {
            match bytes.get(*pos) {
                Some(c) if c.is_ascii_whitespace() => *pos += 1,
                Some(b'#') => {
                    while bytes.get(*pos).is_some_and(|&c| c != b'\n') {
                        *pos += 1;
                    }
                }
                _ => break,
            }
        }
        let start = *pos;
        while bytes.get(*pos).is_some_and(u8::is_ascii_digit) {
            *pos += 1;
        }
        std::str::from_utf8(&bytes[start..*pos])
            .ok()
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| image_err(format!("PGM: bad or missing {what}")))
    };
    let width = next(&mut pos, "width")? as usize;
    let height = next(&mut pos, "height")? as usize;
    check_size(width, height)?;
    let maxval = next(&mut pos, "maxval")?;
    if !(1..=255).contains(&maxval) {
        return Err(image_err(format!(
            "PGM: maxval {maxval} is not supported (1 to 255)"
        )));
    }
    let n = width * height;
    let raw: Vec<u32> = if binary {
        if !bytes.get(pos).is_some_and(u8::is_ascii_whitespace) {
            return Err(image_err("PGM: expected whitespace after maxval"));
        }
        pos += 1;
        let data = bytes.get(pos..pos + n).ok_or_else(|| {
            image_err(format!(
                "PGM: truncated, expected {n} pixel bytes, found {}",
                bytes.len().saturating_sub(pos)
            ))
        })?;
        data.iter().map(|&b| u32::from(b)).collect()
    } else {
        let mut v = Vec::with_capacity(n);
        for k in 0..n {
            v.push(next(&mut pos, &format!("pixel {k} (of {n})"))?);
        }
        v
    };
    let mut pixels = Vec::with_capacity(n);
    for v in raw {
        if v > maxval {
            return Err(image_err(format!(
                "PGM: pixel value {v} above maxval {maxval}"
            )));
        }
        pixels.push(((v * 255 + maxval / 2) / maxval) as u8);
    }
    Ok(GrayImage {
        width,
        height,
        pixels,
    })
}

/// Decodes a PNG image to 8-bit grayscale (colour channels averaged, alpha ignored).
pub fn decode_png(bytes: &[u8]) -> Result<GrayImage, MapError> {
    let mut decoder = png::Decoder::new(bytes);
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .map_err(|e| image_err(format!("PNG: {e}")))?;
    let (w, h) = (reader.info().width as usize, reader.info().height as usize);
    check_size(w, h)?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let frame = reader
        .next_frame(&mut buf)
        .map_err(|e| image_err(format!("PNG: {e}")))?;
    if frame.bit_depth != png::BitDepth::Eight {
        return Err(image_err(format!(
            "PNG: unsupported bit depth {:?}",
            frame.bit_depth
        )));
    }
    let (channels, colour): (usize, usize) = match frame.color_type {
        png::ColorType::Grayscale => (1, 1),
        png::ColorType::GrayscaleAlpha => (2, 1),
        png::ColorType::Rgb => (3, 3),
        png::ColorType::Rgba => (4, 3),
        png::ColorType::Indexed => return Err(image_err("PNG: palette was not expanded")),
    };
    let mut pixels = Vec::with_capacity(w * h);
    for row in buf[..frame.buffer_size()].chunks(frame.line_size).take(h) {
        for px in row.chunks(channels).take(w) {
            let sum: usize = px[..colour].iter().map(|&c| usize::from(c)).sum();
            pixels.push(((sum + colour / 2) / colour) as u8);
        }
    }
    Ok(GrayImage {
        width: w,
        height: h,
        pixels,
    })
}

/// Merges the blocked pixels (`blocked[r * width + c]`, row 0 at the top) into
/// axis-aligned rectangles in the floor frame (pixel `(c, r)` covers
/// `[c res, (c+1) res] × [(height-1-r) res, (height-r) res]`).
pub fn blocked_rects(blocked: &[bool], width: usize, height: usize, res: f64) -> Vec<Obstacle> {
    let mut out = Vec::new();
    let emit = |out: &mut Vec<Obstacle>, (c0, c1, j0): (usize, usize, usize), j1: usize| {
        out.push(Obstacle::Rect {
            x: c0 as f64 * res,
            y: j0 as f64 * res,
            width: (c1 - c0) as f64 * res,
            height: (j1 - j0) as f64 * res,
            angle: 0.0,
        });
    };
    // Open rectangles (c0, c1, first row j from the bottom), sorted by c0.
    let mut open: Vec<(usize, usize, usize)> = Vec::new();
    for j in 0..height {
        let row = &blocked[(height - 1 - j) * width..(height - j) * width];
        let mut next = Vec::new();
        let mut c = 0;
        while c < width {
            if !row[c] {
                c += 1;
                continue;
            }
            let c0 = c;
            while c < width && row[c] {
                c += 1;
            }
            let j0 = match open.binary_search_by_key(&c0, |r| r.0) {
                Ok(k) if open[k].1 == c => open[k].2,
                _ => j,
            };
            next.push((c0, c, j0));
        }
        for r in &open {
            if !next.iter().any(|n| n.0 == r.0 && n.1 == r.1) {
                emit(&mut out, *r, j);
            }
        }
        open = next;
    }
    for r in open {
        emit(&mut out, r, height);
    }
    out
}

/// Rasterises `layout`'s obstacles at `res` m/pixel into a map_server image covering
/// the floor (`ceil(width / res) × ceil(height / res)` pixels): a pixel whose centre
/// lies in an obstacle is 0 (occupied), any other 254 (free). The walls are not drawn
/// (they are implicit in layouts made from maps too).
pub fn rasterise(layout: &Layout, res: f64) -> Result<GrayImage, MapError> {
    if !(res.is_finite() && res > 0.0) {
        return Err(image_err(format!("resolution {res} must be > 0")));
    }
    let width = (layout.floor.width / res).ceil().max(1.0) as usize;
    let height = (layout.floor.height / res).ceil().max(1.0) as usize;
    check_size(width, height)?;
    let outlines: Vec<Vec<Point>> = layout.obstacles.iter().map(|o| o.outline()).collect();
    let mut pixels = vec![254u8; width * height];
    for r in 0..height {
        let y = (height - 1 - r) as f64 * res + res / 2.0;
        for c in 0..width {
            let p = [c as f64 * res + res / 2.0, y];
            if outlines.iter().any(|o| point_in_polygon(p, o)) {
                pixels[r * width + c] = 0;
            }
        }
    }
    Ok(GrayImage {
        width,
        height,
        pixels,
    })
}

/// Encodes an image as binary PGM (`P5`, maxval 255).
pub fn encode_pgm(img: &GrayImage) -> Vec<u8> {
    let mut out = format!("P5\n{} {}\n255\n", img.width, img.height).into_bytes();
    out.extend_from_slice(&img.pixels);
    out
}

/// Where a map job goes after the start (poses in map coordinates).
#[derive(Debug, Clone, PartialEq)]
pub enum MapRoute {
    /// Straight to one goal pose.
    Goal(Pose),
    /// Through the named stations in order.
    Visit(Vec<String>),
}

/// The job to plan on a map: start, stations, route and limits, in map coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct MapJob {
    /// Start pose of P0.
    pub start: Pose,
    /// Named stations.
    pub stations: Vec<Station>,
    /// The route after the start.
    pub route: MapRoute,
    /// Planner limits.
    pub planner: PlannerLimits,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRequest {
    map: String,
    #[serde(default)]
    station: Vec<Station>,
    start: Pose,
    goal: Option<Pose>,
    visit: Option<Vec<String>>,
    #[serde(default)]
    planner: PlannerLimits,
}

fn shift(p: Pose, o: [f64; 3]) -> Pose {
    Pose {
        x: p.x - o[0],
        y: p.y - o[1],
        phi: p.phi,
    }
}

fn invalid(what: &str, problem: String) -> MapError {
    MapError::Layout(LayoutError::Invalid {
        what: what.into(),
        problem,
    })
}

impl Layout {
    /// Builds a layout from a map_server YAML text and its image bytes, to go from
    /// `start` to `goal` (both in map coordinates) with default planner limits.
    pub fn from_map_server(
        yaml_text: &str,
        image_bytes: &[u8],
        start: Pose,
        goal: Pose,
    ) -> Result<Layout, MapError> {
        Self::from_map_job(
            yaml_text,
            image_bytes,
            MapJob {
                start,
                stations: Vec::new(),
                route: MapRoute::Goal(goal),
                planner: PlannerLimits::default(),
            },
        )
    }

    /// Builds a layout from a map_server YAML text, its image bytes and a job whose
    /// poses are in map coordinates (see the module documentation).
    pub fn from_map_job(
        yaml_text: &str,
        image_bytes: &[u8],
        job: MapJob,
    ) -> Result<Layout, MapError> {
        let meta = MapMeta::parse(yaml_text)?;
        let img = decode_image(image_bytes)?;
        layout_from_map(&meta, &img, job)
    }

    /// Reads a map request (TOML, see the module documentation); `load(path)` returns
    /// the bytes of the map's YAML (`path` as written in `map`) and of its image (the
    /// YAML's `image` joined to the directory part of `map`). The library does no I/O.
    pub fn from_map_request(
        request_toml: &str,
        mut load: impl FnMut(&str) -> Result<Vec<u8>, String>,
    ) -> Result<Layout, MapError> {
        let raw: RawRequest = toml::from_str(request_toml).map_err(|e| {
            let (line, message) = shared_types::params::toml_error_parts(request_toml, &e);
            MapError::Layout(LayoutError::Syntax { line, message })
        })?;
        let mut get = |path: &str| {
            load(path).map_err(|message| MapError::Load {
                path: path.to_string(),
                message,
            })
        };
        let yaml_bytes = get(&raw.map)?;
        let yaml = String::from_utf8(yaml_bytes).map_err(|_| MapError::Load {
            path: raw.map.clone(),
            message: "not UTF-8".into(),
        })?;
        let in_file = |path: &str| {
            let path = path.to_string();
            move |e| MapError::InFile {
                path,
                error: Box::new(e),
            }
        };
        let meta = MapMeta::parse(&yaml).map_err(in_file(&raw.map))?;
        let image_path = if meta.image.starts_with('/') {
            meta.image.clone()
        } else {
            match raw.map.rfind('/') {
                Some(k) => format!("{}/{}", &raw.map[..k], meta.image),
                None => meta.image.clone(),
            }
        };
        let img = decode_image(&get(&image_path)?).map_err(in_file(&image_path))?;
        let route = match (raw.goal, raw.visit) {
            (Some(g), None) => MapRoute::Goal(g),
            (None, Some(v)) => MapRoute::Visit(v),
            (Some(_), Some(_)) => {
                return Err(invalid(
                    "goal",
                    "give either [goal] or visit, not both".into(),
                ));
            }
            (None, None) => return Err(invalid("goal", "missing (give [goal] or visit)".into())),
        };
        let job = MapJob {
            start: raw.start,
            stations: raw.station,
            route,
            planner: raw.planner,
        };
        layout_from_map(&meta, &img, job)
    }
}

/// Converts a parsed map and its image into a validated layout for `job` (poses in
/// map coordinates, shifted by the origin into the floor frame).
pub fn layout_from_map(meta: &MapMeta, img: &GrayImage, job: MapJob) -> Result<Layout, MapError> {
    let res = meta.resolution;
    let blocked: Vec<bool> = img
        .pixels
        .iter()
        .map(|&v| meta.classify(v) != Cell::Free)
        .collect();
    let obstacles = blocked_rects(&blocked, img.width, img.height, res);
    let o = meta.origin;
    let stations: Vec<Station> = job
        .stations
        .into_iter()
        .map(|s| Station {
            x: s.x - o[0],
            y: s.y - o[1],
            ..s
        })
        .collect();
    let route = match job.route {
        MapRoute::Goal(g) => Route::Goal(shift(g, o)),
        MapRoute::Visit(names) => {
            if names.is_empty() {
                return Err(invalid(
                    "visit",
                    "is empty (name at least one station)".into(),
                ));
            }
            let mut idx = Vec::with_capacity(names.len());
            for name in &names {
                match stations.iter().position(|s| &s.name == name) {
                    Some(i) => idx.push(i),
                    None => {
                        return Err(invalid(
                            "visit",
                            format!("unknown station '{}'", escape_controls(name)),
                        ));
                    }
                }
            }
            Route::Visit(idx)
        }
    };
    let layout = Layout {
        floor: Floor {
            width: img.width as f64 * res,
            height: img.height as f64 * res,
        },
        obstacles,
        stations,
        start: shift(job.start, o),
        route,
        planner: job.planner,
    };
    layout.validate()?;
    Ok(layout)
}

#[cfg(test)]
mod tests {
    use super::*;

    const YAML: &str = "image: tiny.pgm\nresolution: 0.5\norigin: [-1.0, 2.0, 0.0]\n\
        occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n";

    fn yaml_err(text: &str) -> String {
        let e = MapMeta::parse(text).unwrap_err();
        let m = e.to_string();
        assert!(!m.contains('\n'), "{m}");
        m
    }

    #[test]
    fn yaml_parses_with_comments_and_quotes() {
        let m = MapMeta::parse(&format!("# a map\n{YAML}mode: trinary # default\n")).unwrap();
        assert_eq!(m.image, "tiny.pgm");
        assert_eq!(m.origin, [-1.0, 2.0, 0.0]);
        assert_eq!(m.mode, Mode::Trinary);
        assert!(!m.negate);
        let m = MapMeta::parse(&YAML.replace("tiny.pgm", "'my map.pgm'")).unwrap();
        assert_eq!(m.image, "my map.pgm");
    }

    #[test]
    fn yaml_errors_name_key_and_line() {
        assert_eq!(
            yaml_err(&format!("{YAML}speed: 3\n")),
            "map yaml line 7: unknown key 'speed' (expected one of image, resolution, origin, \
             occupied_thresh, free_thresh, negate, mode)"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.65", "1.5")),
            "map yaml line 4: occupied_thresh: 1.5 is outside [0, 1]"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.196", "0.7")),
            "map yaml line 5: free_thresh: 0.7 must be < occupied_thresh 0.65"
        );
        assert_eq!(
            yaml_err(&YAML.replace("image: tiny.pgm\n", "")),
            "map yaml: missing key 'image'"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.5", "0")),
            "map yaml line 2: resolution: 0 must be > 0"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.5", "nan")),
            "map yaml line 2: resolution: NaN is not finite"
        );
        assert_eq!(
            yaml_err(&YAML.replace("0.5", "fine")),
            "map yaml line 2: resolution: expected a number, found 'fine'"
        );
        assert_eq!(
            yaml_err(&YAML.replace("negate: 0", "negate: 2")),
            "map yaml line 6: negate: expected 0 or 1, found '2'"
        );
        assert!(yaml_err(&YAML.replace(", 0.0]", ", 0.3]")).contains("line 3: origin: yaw 0.3"));
        assert!(yaml_err(&YAML.replace(", 0.0]", "]")).contains("line 3: origin: expected 3"));
        assert!(yaml_err(&format!("{YAML}mode: raw\n")).contains("line 7: mode: raw"));
        assert!(yaml_err(&format!("{YAML}negate: 1\n")).contains("line 7: negate: repeated"));
    }

    #[test]
    fn pgm_p5_and_p2_decode_alike() {
        let p5 = [
            b"P5\n# comment\n3 2\n255\n".as_slice(),
            &[0, 128, 255, 10, 20, 30],
        ]
        .concat();
        let p2 = b"P2 3 2 255\n0 128 255\n# c\n10 20 30\n";
        let a = decode_image(&p5).unwrap();
        assert_eq!((a.width, a.height), (3, 2));
        assert_eq!(a.pixels, vec![0, 128, 255, 10, 20, 30]);
        assert_eq!(decode_image(p2).unwrap(), a);
        // maxval < 255 scales to 0..255.
        let p2 = decode_pgm(b"P2 2 1 15\n0 15\n").unwrap();
        assert_eq!(p2.pixels, vec![0, 255]);
    }

    #[test]
    fn bad_images_are_refused() {
        let e = decode_image(b"P5 3 2 255\n\x00\x01")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "map image: PGM: truncated, expected 6 pixel bytes, found 2"
        );
        let e = decode_image(b"P5 5000 2 255\n").unwrap_err().to_string();
        assert!(e.contains("too large"), "{e}");
        let e = decode_image(b"P5 2 1 65535\n").unwrap_err().to_string();
        assert!(e.contains("maxval 65535"), "{e}");
        let e = decode_image(b"P2 2 1 9\n3 12\n").unwrap_err().to_string();
        assert!(e.contains("above maxval"), "{e}");
        assert!(decode_image(b"GIF89a").is_err());
    }

    #[test]
    fn png_grayscale_and_rgb_decode() {
        let encode = |colour: png::ColorType, data: &[u8]| {
            let mut out = Vec::new();
            let mut enc = png::Encoder::new(&mut out, 2, 1);
            enc.set_color(colour);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header().unwrap().write_image_data(data).unwrap();
            out
        };
        let g = decode_image(&encode(png::ColorType::Grayscale, &[0, 200])).unwrap();
        assert_eq!(g.pixels, vec![0, 200]);
        let rgb = decode_image(&encode(png::ColorType::Rgb, &[0, 30, 60, 255, 255, 255])).unwrap();
        assert_eq!(rgb.pixels, vec![30, 255]);
        let rgba = encode(png::ColorType::Rgba, &[90, 90, 90, 0, 3, 3, 3, 255]);
        assert_eq!(decode_image(&rgba).unwrap().pixels, vec![90, 3]);
    }

    #[test]
    fn thresholds_and_negate_classify_like_map_server() {
        let mut m = MapMeta::parse(YAML).unwrap();
        // p = (255 - v) / 255: black occupied, white free, mid-grey unknown.
        assert_eq!(m.classify(0), Cell::Occupied);
        assert_eq!(m.classify(255), Cell::Free);
        assert_eq!(m.classify(205), Cell::Unknown); // p = 0.196..., not < 0.196
        assert_eq!(m.classify(206), Cell::Free);
        assert_eq!(m.classify(89), Cell::Occupied); // p = 0.651
        assert_eq!(m.classify(90), Cell::Unknown); // p = 0.647
        m.negate = true;
        assert_eq!(m.classify(0), Cell::Free);
        assert_eq!(m.classify(255), Cell::Occupied);
        assert_eq!(m.classify(128), Cell::Unknown);
    }

    #[test]
    fn runs_merge_into_few_rectangles() {
        // 4 x 3, row 0 at the top: an L of blocked pixels.
        let b = [
            true, false, false, false, //
            true, false, false, false, //
            true, true, true, false,
        ];
        let rects = blocked_rects(&b, 4, 3, 0.5);
        assert_eq!(rects.len(), 2, "{rects:?}");
        assert!(rects.contains(&Obstacle::Rect {
            x: 0.0,
            y: 0.0,
            width: 1.5,
            height: 0.5,
            angle: 0.0
        }));
        assert!(rects.contains(&Obstacle::Rect {
            x: 0.0,
            y: 0.5,
            width: 0.5,
            height: 1.0,
            angle: 0.0
        }));
        // A full map is one rectangle.
        assert_eq!(blocked_rects(&[true; 12 * 7], 12, 7, 0.1).len(), 1);
    }

    #[test]
    fn origin_shifts_poses_and_unknown_blocks() {
        // 3 x 2 at 0.5 m: top-left pixel unknown (grey), bottom-right occupied.
        let img = [b"P5 3 2 255\n".as_slice(), &[128, 255, 255, 255, 255, 0]].concat();
        let p = |x, y| Pose { x, y, phi: 0.0 };
        let l = Layout::from_map_server(YAML, &img, p(-0.5, 2.5), p(0.0, 2.5)).unwrap();
        assert_eq!((l.floor.width, l.floor.height), (1.5, 1.0));
        assert_eq!(l.start, p(0.5, 0.5));
        assert_eq!(l.route, Route::Goal(p(1.0, 0.5)));
        assert_eq!(l.obstacles.len(), 2);
        let e = Layout::from_map_server(YAML, &img, p(0.0, 0.0), p(0.0, 2.5)).unwrap_err();
        assert!(e.to_string().contains("start"), "{e}");
    }

    #[test]
    fn map_request_loads_yaml_and_image_relative_to_the_map() {
        let img = [b"P5 3 2 255\n".as_slice(), &[255; 6]].concat();
        let req = "map = \"maps/tiny.yaml\"\nvisit = [\"a\"]\n[[station]]\nname = \"a\"\n\
            x = 0.0\ny = 2.5\nphi = 1.0\n[start]\nx = -0.5\ny = 2.5\nphi = 0.0\n";
        let mut asked = Vec::new();
        let l = Layout::from_map_request(req, |path| {
            asked.push(path.to_string());
            match path {
                "maps/tiny.yaml" => Ok(YAML.as_bytes().to_vec()),
                "maps/tiny.pgm" => Ok(img.clone()),
                _ => Err("no such file".into()),
            }
        })
        .unwrap();
        assert_eq!(asked, ["maps/tiny.yaml", "maps/tiny.pgm"]);
        assert_eq!(
            l.stations[0].pose(),
            Pose {
                x: 1.0,
                y: 0.5,
                phi: 1.0
            }
        );
        assert!(l.obstacles.is_empty());
        let e = Layout::from_map_request(req, |_| Err("gone".into())).unwrap_err();
        assert_eq!(e.to_string(), "cannot load 'maps/tiny.yaml': gone");
        // A bad YAML or image is named as the request names it.
        let e = Layout::from_map_request(req, |path| match path {
            "maps/tiny.yaml" => Ok(YAML.replace("0.5", "nan").into_bytes()),
            _ => Ok(img.clone()),
        })
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "maps/tiny.yaml: map yaml line 2: resolution: NaN is not finite"
        );
        let e = Layout::from_map_request(req, |path| match path {
            "maps/tiny.yaml" => Ok(YAML.as_bytes().to_vec()),
            _ => Ok(b"P5 3 2 255\n\0".to_vec()),
        })
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "maps/tiny.pgm: map image: PGM: truncated, expected 6 pixel bytes, found 1"
        );
        let e = MapMeta::parse("spe\u{1b}[2Jed: 1\r5\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("map yaml line 1: unknown key 'spe\\u{1b}[2Jed'"),
            "{e}"
        );
        let e =
            Layout::from_map_request(&format!("{req}[floor]\nwidth = 1.0\n"), |_| Ok(Vec::new()))
                .unwrap_err();
        assert!(e.to_string().contains("floor"), "{e}");
    }
}

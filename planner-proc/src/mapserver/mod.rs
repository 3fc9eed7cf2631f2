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
//! The file is one YAML document, in block style as above or in flow style
//! (`{image: map.pgm, resolution: 0.05, origin: [0, 0, 0], ...}`), read by
//! [`MapMeta::parse`]. Only these keys are read; scalars are taken by their text as
//! map_server's yaml-cpp does (`"0.05"` is a number, `negate: true` is 1). Unknown or
//! repeated keys, wrong types, non-finite numbers, `resolution <= 0`, thresholds
//! outside `[0, 1]` or `free_thresh >= occupied_thresh`, like YAML syntax errors, are
//! one-line errors naming the line (and the key).
//!
//! The image is PGM (`P5` binary or `P2` ASCII, maxval ≤ 255; 16-bit PGMs and samples
//! above maxval are refused) or PNG (grayscale of any depth; RGB/RGBA/palette are
//! averaged over the colour channels, alpha ignored), at most [`MAX_SIDE`] pixels each
//! way, checked from the header before the pixels are decoded ([`decode_image`]).
//! Row 0 is the top (largest y). Occupancy as in map_server: `p = (255 - v) / 255` (`v / 255` with `negate`), `p > occupied_thresh`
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

mod raster;
mod yaml;

pub use raster::{
    GrayImage, MAX_SIDE, MapImageError, decode_image, decode_pgm, decode_png, encode_pgm, rasterise,
};
pub use yaml::{Cell, MapMeta, Mode};

use crate::layout::{Floor, Layout, LayoutError, Obstacle, PlannerLimits, Pose, Route, Station};
use serde::Deserialize;
use shared_types::params::escape_controls;

/// What a loader of a map request's files may fail with.
pub type LoadError = Box<dyn std::error::Error + Send + Sync>;

/// Why a map could not be read. Each message is one line; its cause, where it has
/// one, is also kept as [`source`](std::error::Error::source).
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The text is not one YAML document the parser accepts (syntax, several
    /// documents, its budget exceeded); `line` is 1-based when the parser knows it.
    #[error("map yaml{}: {message}", line.map(|l| format!(" line {l}")).unwrap_or_default())]
    Syntax {
        /// Line of the problem.
        line: Option<usize>,
        /// The parser's message, control characters escaped.
        message: String,
        /// The parser's error.
        source: Box<serde_saphyr::Error>,
    },
    /// A key or value breaks a rule; `line` is 1-based.
    #[error("map yaml line {line}: {message}")]
    Yaml {
        /// Line of the problem.
        line: usize,
        /// Message, naming the key when there is one.
        message: String,
    },
    /// A required YAML key is absent.
    #[error("map yaml: missing key '{0}'")]
    Missing(&'static str),
    /// The image does not decode or is refused.
    #[error("map image: {0}")]
    Image(#[from] MapImageError),
    /// The resulting layout (or a map request) is invalid.
    #[error(transparent)]
    Layout(#[from] LayoutError),
    /// The loader could not provide a file.
    #[error("cannot load '{}': {}", escape_controls(path), escape_controls(&source.to_string()))]
    Load {
        /// The path asked for.
        path: String,
        /// The loader's error.
        source: LoadError,
    },
    /// The map's YAML is not UTF-8 text.
    #[error("cannot load '{}': not UTF-8", escape_controls(path))]
    NotUtf8 {
        /// The path as the request gives it.
        path: String,
        /// Where the text stops being UTF-8.
        source: std::string::FromUtf8Error,
    },
    /// A file a map request names (its YAML or image) is invalid.
    #[error("{}: {source}", escape_controls(path))]
    InFile {
        /// The path as the request (or its YAML) gives it.
        path: String,
        /// What is wrong with the file.
        source: Box<MapError>,
    },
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
    pub fn from_map_request<E: Into<LoadError>>(
        request_toml: &str,
        mut load: impl FnMut(&str) -> Result<Vec<u8>, E>,
    ) -> Result<Layout, MapError> {
        let raw: RawRequest = toml::from_str(request_toml).map_err(|e| {
            let (line, message) = shared_types::params::toml_error_parts(request_toml, &e);
            MapError::Layout(LayoutError::Syntax { line, message })
        })?;
        let mut get = |path: &str| {
            load(path).map_err(|e| MapError::Load {
                path: path.to_string(),
                source: e.into(),
            })
        };
        let yaml_bytes = get(&raw.map)?;
        let yaml = String::from_utf8(yaml_bytes).map_err(|source| MapError::NotUtf8 {
            path: raw.map.clone(),
            source,
        })?;
        let in_file = |path: &str| {
            let path = path.to_string();
            move |e| MapError::InFile {
                path,
                source: Box::new(e),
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
                _ => Err("no such file".to_string()),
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
        let e = Layout::from_map_request(req, |_| Err("gone".to_string())).unwrap_err();
        assert_eq!(e.to_string(), "cannot load 'maps/tiny.yaml': gone");
        // A bad YAML or image is named as the request names it.
        let e = Layout::from_map_request(req, |path| match path {
            "maps/tiny.yaml" => Ok(YAML.replace("0.5", "nan").into_bytes()),
            _ => Ok::<_, String>(img.clone()),
        })
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "maps/tiny.yaml: map yaml line 2: resolution: NaN is not finite"
        );
        let e = Layout::from_map_request(req, |path| match path {
            "maps/tiny.yaml" => Ok(YAML.as_bytes().to_vec()),
            _ => Ok::<_, String>(b"P5 3 2 255\n\0".to_vec()),
        })
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "maps/tiny.pgm: map image: PGM: truncated, expected 6 pixel bytes, found 1"
        );
        let e = Layout::from_map_request(req, |path| match path {
            "maps/tiny.yaml" => Ok(b"image: caf\xe9.pgm\n".to_vec()),
            _ => Ok::<_, String>(img.clone()),
        })
        .unwrap_err();
        assert_eq!(e.to_string(), "cannot load 'maps/tiny.yaml': not UTF-8");
        // A loader may fail with any error type; its message is echoed on one line.
        let e = Layout::from_map_request(req, |_| Err(std::io::Error::other("gone\nfor good")))
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "cannot load 'maps/tiny.yaml': gone\\nfor good"
        );
        assert!(std::error::Error::source(&e).is_some());
        let e = Layout::from_map_request(&format!("{req}[floor]\nwidth = 1.0\n"), |_| {
            Ok::<_, String>(Vec::new())
        })
        .unwrap_err();
        assert!(e.to_string().contains("floor"), "{e}");
    }
}

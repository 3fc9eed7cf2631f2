//! ROS map_server maps: the shipped factory map is the rasterised factory layout, and
//! planning on it gives the same route as the TOML layout, within the raster's error.

use planner_proc::layout::Route;
use planner_proc::mapserver::{self, MapMeta};
use planner_proc::{Layout, Style, plan, validate};
use shared_types::WmrParams;
use std::path::{Path, PathBuf};
use std::time::Instant;

const FACTORY: &str = include_str!("../layouts/factory.toml");

fn layouts_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/layouts")
}

fn load(path: &str) -> Result<Vec<u8>, String> {
    std::fs::read(layouts_dir().join(path)).map_err(|e| e.to_string())
}

/// The shipped PGM is factory.toml rasterised at the YAML's resolution; set
/// `REGENERATE_FACTORY_MAP=1` to rewrite it after changing factory.toml.
#[test]
fn shipped_factory_map_is_the_rasterised_factory_layout() {
    let layout = Layout::from_toml(FACTORY).unwrap();
    let yaml = String::from_utf8(load("factory-map.yaml").unwrap()).unwrap();
    let meta = MapMeta::parse(&yaml).unwrap();
    let img = mapserver::rasterise(&layout, meta.resolution).unwrap();
    assert_eq!((img.width, img.height), (360, 260));
    let pgm = mapserver::encode_pgm(&img);
    let path = layouts_dir().join(&meta.image);
    if std::env::var_os("REGENERATE_FACTORY_MAP").is_some() {
        std::fs::write(&path, &pgm).unwrap();
    }
    let shipped = std::fs::read(&path).unwrap();
    assert!(
        shipped == pgm,
        "{} is stale: rerun with REGENERATE_FACTORY_MAP=1",
        path.display()
    );
    assert_eq!(mapserver::decode_image(&shipped).unwrap(), img);
}

#[test]
fn map_and_toml_factory_plans_have_the_same_length_within_the_raster_error() {
    let toml_layout = Layout::from_toml(FACTORY).unwrap();
    let request = String::from_utf8(load("factory-map-job.toml").unwrap()).unwrap();
    let t0 = Instant::now();
    let map_layout = Layout::from_map_request(&request, load).unwrap();
    println!(
        "map layout built in {:?}: {} rectangles",
        t0.elapsed(),
        map_layout.obstacles.len()
    );
    assert!(
        map_layout.obstacles.len() < 1000,
        "{}",
        map_layout.obstacles.len()
    );
    assert_eq!(map_layout.floor, toml_layout.floor);
    assert_eq!(map_layout.start, toml_layout.start);
    assert_eq!(map_layout.targets(), toml_layout.targets());
    let robot = WmrParams::default();
    let res = 0.05;
    for style in [Style::Smooth, Style::Crisp] {
        let t0 = Instant::now();
        let a = plan(&toml_layout, &robot, style, 0.001).unwrap();
        let ta = t0.elapsed();
        let t0 = Instant::now();
        let b = plan(&map_layout, &robot, style, 0.001).unwrap();
        let tb = t0.elapsed();
        validate(&b.samples, &map_layout, &robot).unwrap();
        // The map plan also clears the exact obstacles it approximates.
        validate(&b.samples, &toml_layout, &robot).unwrap();
        let corners: usize = a.waypoints.iter().map(|w| w.len().saturating_sub(2)).sum();
        let tol = 2.0 * res * (corners as f64 + 1.0);
        println!(
            "{style:?}: toml path {:.3} m ({ta:?}), map path {:.3} m ({tb:?}), {corners} corners, tolerance {tol:.2} m",
            a.path_length, b.path_length
        );
        assert!(
            (a.path_length - b.path_length).abs() <= tol,
            "{style:?}: toml {} m vs map {} m (tolerance {tol} m)",
            a.path_length,
            b.path_length
        );
    }
}

#[test]
fn tiny_map_with_an_offset_origin_plans_over_the_wall() {
    let yaml = String::from_utf8(load("tiny-map.yaml").unwrap()).unwrap();
    let image = load("tiny-map.pgm").unwrap();
    let pose = |x, y| planner_proc::layout::Pose { x, y, phi: 0.0 };
    // Map coordinates: origin (-5, -2), so floor (1.5, 1.5) is map (-3.5, -0.5).
    let layout = Layout::from_map_server(&yaml, &image, pose(-3.5, -0.5), pose(3.5, -0.5)).unwrap();
    assert_eq!((layout.floor.width, layout.floor.height), (10.0, 7.5));
    assert_eq!(layout.start, pose(1.5, 1.5));
    assert_eq!(layout.route, Route::Goal(pose(8.5, 1.5)));
    // The wall (one rectangle) and the unknown 4 x 4 patch (one rectangle).
    assert_eq!(layout.obstacles.len(), 2, "{:?}", layout.obstacles);
    let robot = WmrParams::default();
    let p = plan(&layout, &robot, Style::Smooth, 0.01).unwrap();
    validate(&p.samples, &layout, &robot).unwrap();
    let top = p.path.iter().map(|q| q[1]).fold(f64::MIN, f64::max);
    assert!(top > 5.2, "goes over the 4 m wall: highest y {top}");
}

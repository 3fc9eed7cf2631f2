//! Planning-time benchmark.
//!
//! ```text
//! cargo run --release -p planner-proc --example plan_bench
//! ```
//!
//! Prints (a) the time to plan `planner-proc/layouts/factory.toml` in both styles, (b) a
//! 100 m × 100 m floor at 0.05 m with 200 random rectangles, and (c) how planning time
//! grows with area and with obstacle count, split into grid building, search and
//! smoothing + timing, as markdown tables, and (d) how the heading-aware search grows
//! with the number of aisles narrower than the enclosing circle on the way, and (e)
//! L-shaped aisles whose corner is turned while driving, and (f) a dead-end bay driven
//! into, left backwards and entered backwards. Times are medians; the random
//! layouts are deterministic (fixed seeds, a tiny inline RNG). With the argument
//! `quick`, only (a), (e) and (f) run.

use planner_proc::grid::Grid;
use planner_proc::layout::{Floor, Obstacle, PlannerLimits, Pose, Route};
use planner_proc::reverse::leg_pieces;
use planner_proc::search::{Reversing, find_leg};
use planner_proc::smooth::Piece;
use planner_proc::timing::{Limits, sample_pieces};
use planner_proc::{Layout, Style, plan};
use shared_types::WmrParams;
use std::time::{Duration, Instant};

const FACTORY: &str = include_str!("../layouts/factory.toml");
/// Sampling period used throughout (the control loop's).
const DT: f64 = 0.001;
/// Runs per measurement for the headline figures (a) and (b).
const RUNS: usize = 11;
/// Runs per row of the scaling tables.
const TABLE_RUNS: usize = 5;

/// SplitMix64: tiny, deterministic, good enough for layouts.
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)`.
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + u * (hi - lo)
    }
}

/// Distance from `p` to the axis-aligned box `[lo, hi]` (0 inside).
fn box_dist(p: [f64; 2], lo: [f64; 2], hi: [f64; 2]) -> f64 {
    let dx = (lo[0] - p[0]).max(p[0] - hi[0]).max(0.0);
    let dy = (lo[1] - p[1]).max(p[1] - hi[1]).max(0.0);
    dx.hypot(dy)
}

/// A `size × size` m floor at 0.05 m with `n` random rectangles (0.5–3 m sides, any
/// angle), start near the lower-left corner and goal near the upper-right one, both
/// kept 2.5 m clear of every obstacle.
fn random_layout(size: f64, n: usize, seed: u64) -> Layout {
    let mut rng = SplitMix(seed);
    let start = Pose {
        x: 3.0,
        y: 3.0,
        phi: 0.0,
    };
    let goal = Pose {
        x: size - 3.0,
        y: size - 3.0,
        phi: std::f64::consts::FRAC_PI_2,
    };
    let mut obstacles = Vec::with_capacity(n);
    while obstacles.len() < n {
        let (width, height) = (rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0));
        let o = Obstacle::Rect {
            x: rng.uniform(0.0, size - width),
            y: rng.uniform(0.0, size - height),
            width,
            height,
            angle: rng.uniform(0.0, std::f64::consts::PI),
        };
        let outline = o.outline();
        let lo = [0, 1].map(|k| outline.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min));
        let hi = [0, 1].map(|k| {
            outline
                .iter()
                .map(|p| p[k])
                .fold(f64::NEG_INFINITY, f64::max)
        });
        if [start, goal]
            .iter()
            .all(|p| box_dist([p.x, p.y], lo, hi) > 2.5)
        {
            obstacles.push(o);
        }
    }
    let layout = Layout {
        floor: Floor {
            width: size,
            height: size,
        },
        obstacles,
        stations: Vec::new(),
        start,
        route: Route::Goal(goal),
        planner: PlannerLimits::default(),
    };
    layout.validate().expect("generated layout is valid");
    layout
}

/// A floor 12 m high with `k` walls 2 m thick across it, 5 m apart, each with one aisle
/// `width` wide, alternately low (y = 4 m) and high (y = 8 m), from a start on the left
/// to a goal on the right: below 2.4 m (the enclosing circle) only the heading-aware
/// search crosses them.
fn aisle_layout(k: usize, width: f64) -> Layout {
    let mut obstacles = Vec::with_capacity(2 * k);
    for i in 0..k {
        let x = 4.0 + 7.0 * i as f64;
        let yc = if i % 2 == 0 { 4.0 } else { 8.0 };
        let h = width / 2.0;
        for (y0, y1) in [(0.0, yc - h), (yc + h, 12.0)] {
            obstacles.push(Obstacle::Rect {
                x,
                y: y0,
                width: 2.0,
                height: y1 - y0,
                angle: 0.0,
            });
        }
    }
    let length = 7.0 * k as f64 + 4.0;
    let layout = Layout {
        floor: Floor {
            width: length,
            height: 12.0,
        },
        obstacles,
        stations: Vec::new(),
        start: Pose {
            x: 2.0,
            y: 6.0,
            phi: 0.0,
        },
        route: Route::Goal(Pose {
            x: length - 2.0,
            y: 6.0,
            phi: 0.0,
        }),
        planner: PlannerLimits::default(),
    };
    layout.validate().expect("aisle layout is valid");
    layout
}

/// The first seed from `base` whose random layout has a path; returns it and its layout.
fn solvable_layout(size: f64, n: usize, base: u64, robot: &WmrParams) -> (u64, Layout) {
    for seed in base..base + 50 {
        let l = random_layout(size, n, seed);
        let g = Grid::new(&l, robot);
        let ok = l
            .targets()
            .iter()
            .try_fold(
                ([l.start.x, l.start.y], l.start.phi),
                |(from, phi), (name, t)| {
                    find_leg(
                        &g,
                        from,
                        phi,
                        [t.x, t.y],
                        t.phi,
                        name,
                        &Reversing::from(&l.planner),
                    )
                    .map(|_| ([t.x, t.y], t.phi))
                },
            )
            .is_ok();
        if ok {
            return (seed, l);
        }
    }
    panic!("no solvable layout for {size} m, {n} obstacles in 50 seeds");
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// One measurement: medians of the whole `plan()` and of its three stages (timed
/// separately, by running the same public pieces `plan()` chains).
#[derive(Clone)]
struct Timing {
    total: Duration,
    grid: Duration,
    search: Duration,
    smooth_timing: Duration,
    path_length: f64,
    cells: usize,
}

fn measure(layout: &Layout, robot: &WmrParams, style: Style, runs: usize) -> Timing {
    let mut total = Vec::with_capacity(runs);
    let (mut grid_t, mut search_t, mut rest_t) = (Vec::new(), Vec::new(), Vec::new());
    let mut path_length = 0.0;
    let mut cells = 0;
    for _ in 0..runs {
        let t0 = Instant::now();
        let p = plan(layout, robot, style, DT).expect("layout plans");
        total.push(t0.elapsed());
        path_length = p.path_length;
        cells = p.grid.cols() * p.grid.rows();

        // The same chain, stage by stage.
        let t0 = Instant::now();
        let grid = Grid::new(layout, robot);
        let t1 = Instant::now();
        let mut legs = Vec::new();
        let mut from = [layout.start.x, layout.start.y];
        let mut phi_from = layout.start.phi;
        for (name, target) in layout.targets() {
            let to = [target.x, target.y];
            let line = find_leg(
                &grid,
                from,
                phi_from,
                to,
                target.phi,
                &name,
                &Reversing::from(&layout.planner),
            )
            .expect("leg");
            legs.push((line, target.phi));
            from = to;
            phi_from = target.phi;
        }
        let t2 = Instant::now();
        let mut phi = layout.start.phi;
        let mut pieces = Vec::new();
        for (line, phi_end) in &legs {
            let (leg, end) = leg_pieces(&grid, line, phi, *phi_end, style);
            phi = end;
            pieces.extend(leg);
        }
        let lim = Limits::new(&layout.planner, robot);
        let (samples, _) = sample_pieces(
            &pieces,
            [layout.start.x, layout.start.y],
            layout.start.phi,
            &lim,
            robot.cg_offset,
            DT,
        )
        .expect("the shipped layouts fit in a trajectory");
        let len: f64 = pieces.iter().map(Piece::length).sum();
        let t3 = Instant::now();
        assert_eq!(len.to_bits(), path_length.to_bits());
        assert_eq!(samples.len(), p.samples.len());
        grid_t.push(t1 - t0);
        search_t.push(t2 - t1);
        rest_t.push(t3 - t2);
    }
    Timing {
        total: median(total),
        grid: median(grid_t),
        search: median(search_t),
        smooth_timing: median(rest_t),
        path_length,
        cells,
    }
}

const HEADER: &str = "| layout | obstacles | cells | style | plan (ms) | grid (ms) | search (ms) | smooth + timing (ms) | path (m) |\n\
                      |---|---:|---:|---|---:|---:|---:|---:|---:|";

fn row(name: &str, obstacles: usize, style: Style, t: &Timing) -> String {
    format!(
        "| {name} | {obstacles} | {} | {style:?} | {:.1} | {:.1} | {:.1} | {:.1} | {:.3} |",
        t.cells,
        ms(t.total),
        ms(t.grid),
        ms(t.search),
        ms(t.smooth_timing),
        t.path_length
    )
}

fn main() {
    let robot = WmrParams::default();
    if cfg!(debug_assertions) {
        eprintln!("warning: debug build; run with --release for meaningful figures");
    }

    println!("## (a) factory.toml, median of {RUNS} runs, dt = {DT} s\n");
    println!("{HEADER}");
    let factory = Layout::from_toml(FACTORY).expect("factory.toml parses");
    let mut worst_factory = Duration::ZERO;
    for style in [Style::Smooth, Style::Crisp] {
        let t = measure(&factory, &robot, style, RUNS);
        worst_factory = worst_factory.max(t.total);
        println!(
            "{}",
            row("factory 18×13 m", factory.obstacles.len(), style, &t)
        );
    }
    println!(
        "\ngoal < 50 ms: {}\n",
        if worst_factory < Duration::from_millis(50) {
            "met"
        } else {
            "MISSED"
        }
    );

    dead_ends(&robot);
    if std::env::args().nth(1).as_deref() == Some("quick") {
        l_aisles(&robot);
        return;
    }

    println!("## (b) 100 m × 100 m, 0.05 m, 200 random rectangles, median of {RUNS} runs\n");
    println!("{HEADER}");
    let (seed, big) = solvable_layout(100.0, 200, 1, &robot);
    let big_t = measure(&big, &robot, Style::Smooth, RUNS);
    println!(
        "{}",
        row(
            &format!("random 100×100 m (seed {seed})"),
            200,
            Style::Smooth,
            &big_t
        )
    );
    println!(
        "\ngoal < 1 s: {}\n",
        if big_t.total < Duration::from_secs(1) {
            "met"
        } else {
            "MISSED"
        }
    );

    println!(
        "## (c) scaling (smooth style, 0.05 m, median of {TABLE_RUNS} runs; 100×100 m / 200 from (b))\n"
    );
    println!("### with area (2 obstacles per 100 m²)\n");
    println!("{HEADER}");
    for size in [25.0, 50.0, 100.0] {
        let n = (200.0 * size * size / 1.0e4) as usize;
        let (seed, t) = if size == 100.0 {
            (seed, big_t.clone())
        } else {
            let (seed, l) = solvable_layout(size, n, 1, &robot);
            (seed, measure(&l, &robot, Style::Smooth, TABLE_RUNS))
        };
        println!(
            "{}",
            row(
                &format!("random {size}×{size} m (seed {seed})"),
                n,
                Style::Smooth,
                &t
            )
        );
    }
    println!("\n### with obstacle count (100 m × 100 m)\n");
    println!("{HEADER}");
    for n in [50, 100, 200, 400] {
        let (seed, t) = if n == 200 {
            (seed, big_t.clone())
        } else {
            let (seed, l) = solvable_layout(100.0, n, 1, &robot);
            (seed, measure(&l, &robot, Style::Smooth, TABLE_RUNS))
        };
        println!(
            "{}",
            row(
                &format!("random 100×100 m (seed {seed})"),
                n,
                Style::Smooth,
                &t
            )
        );
    }

    println!(
        "\n## (d) heading-aware search: walls with one aisle each, 5 m apart (smooth style, median of {TABLE_RUNS} runs)\n"
    );
    println!("{HEADER}");
    for k in [1, 2, 4, 8] {
        for width in [2.1, 2.6] {
            let l = aisle_layout(k, width);
            let t = measure(&l, &robot, Style::Smooth, TABLE_RUNS);
            println!(
                "{}",
                row(
                    &format!("{k} aisle(s) {width} m wide, {:.0}×12 m", l.floor.width),
                    l.obstacles.len(),
                    Style::Smooth,
                    &t
                )
            );
        }
    }
    l_aisles(&robot);
}

/// The L-shaped aisle of `planner-proc/tests/aisles.rs` (at 0°), `width` wide: along x
/// from a bay round the start to a corner, then up along y to a bay round the goal.
fn l_layout(width: f64) -> Layout {
    l_layout_between(
        width,
        [2.0, 0.0, 0.0],
        [10.0, 10.0, std::f64::consts::FRAC_PI_2],
    )
}

/// The L-shaped aisle with the start and goal poses of P0 given in its local frame
/// (the corner at x = 10, the aisle along x at y = 0).
fn l_layout_between(width: f64, start: [f64; 3], goal: [f64; 3]) -> Layout {
    let h = width / 2.0;
    let rects = [
        [4.0, 15.0, -4.0, -h],
        [-1.0, 4.0, -4.0, -2.5],
        [-1.0, 4.0, 2.5, 13.0],
        [4.0, 10.0 - h, h, 8.0],
        [4.0, 7.5, 8.0, 13.0],
        [10.0 + h, 15.0, -4.0, 8.0],
        [12.5, 15.0, 8.0, 13.0],
        [-1.0, 15.0, 12.0, 13.0],
    ];
    let mut text = String::from("[floor]\nwidth = 16.0\nheight = 17.0\n");
    for r in rects {
        text += &format!(
            "[[obstacle]]\nkind = \"rect\"\nx = {}\ny = {}\nwidth = {}\nheight = {}\n",
            r[0] + 1.0,
            r[2] + 4.0,
            r[1] - r[0],
            r[3] - r[2]
        );
    }
    for (key, p) in [("start", start), ("goal", goal)] {
        text += &format!(
            "[{key}]\nx = {}\ny = {}\nphi = {}\n",
            p[0] + 1.0,
            p[1] + 4.0,
            p[2]
        );
    }
    Layout::from_toml(&text).expect("L layout parses")
}

/// (e): L-shaped aisles, 2.2 m (the corner only while driving), 2.3 m (rays, turning
/// in place at the corner) and 2.5 m (the circle fits).
fn l_aisles(robot: &WmrParams) {
    println!("\n## (e) L-shaped aisle, 16×17 m (smooth style, median of {TABLE_RUNS} runs)\n");
    println!("{HEADER}");
    for width in [2.2, 2.3, 2.5] {
        let l = l_layout(width);
        let t = measure(&l, robot, Style::Smooth, TABLE_RUNS);
        println!(
            "{}",
            row(
                &format!("L aisle {width} m wide"),
                l.obstacles.len(),
                Style::Smooth,
                &t
            )
        );
    }
    // Ends inside the aisles, where the robot cannot turn: the search starts from the
    // start pose itself and joins the goal's approach line with one corner.
    let up = std::f64::consts::FRAC_PI_2;
    for (what, start, goal) in [
        ("start inside", [6.0, 0.0, 0.0], [10.0, 10.0, up]),
        ("goal inside", [2.0, 0.0, 0.0], [10.0, 5.5, up]),
        ("both inside", [6.0, 0.0, 0.0], [10.0, 5.5, up]),
    ] {
        let l = l_layout_between(2.2, start, goal);
        let t = measure(&l, robot, Style::Smooth, TABLE_RUNS);
        println!(
            "{}",
            row(
                &format!("L aisle 2.2 m, {what}"),
                l.obstacles.len(),
                Style::Smooth,
                &t
            )
        );
    }
}

/// A dead-end bay 2.1 m wide and 6 m deep off a 20 × 14 m floor; `start` and `goal`
/// poses of P0 (x, y, φ).
fn bay_layout(start: [f64; 3], goal: [f64; 3]) -> Layout {
    let text = format!(
        "[floor]\nwidth = 20.0\nheight = 14.0\n\
         [[obstacle]]\nkind = \"rect\"\nx = 8.65\ny = 8.0\nwidth = 0.3\nheight = 6.0\n\
         [[obstacle]]\nkind = \"rect\"\nx = 11.05\ny = 8.0\nwidth = 0.3\nheight = 6.0\n\
         [start]\nx = {}\ny = {}\nphi = {}\n[goal]\nx = {}\ny = {}\nphi = {}\n",
        start[0], start[1], start[2], goal[0], goal[1], goal[2]
    );
    Layout::from_toml(&text).expect("the bay layout parses")
}

/// (f): planning into, out of and backwards into a dead-end bay.
fn dead_ends(robot: &WmrParams) {
    use std::f64::consts::{FRAC_PI_2, PI};
    println!("## (f) a dead-end bay 2.1 m × 6 m, 20 × 14 m floor, median of {RUNS} runs\n");
    println!("{HEADER}");
    let end = [10.0, 13.0, FRAC_PI_2];
    let cases = [
        (
            "into the bay forwards",
            [4.0, 4.0, 0.0],
            [10.0, 13.0, FRAC_PI_2],
        ),
        ("out, reversing, to heading 0", end, [4.0, 4.0, 0.0]),
        ("out, reversing, to heading π", end, [16.0, 4.0, PI]),
        (
            "into it backwards",
            [4.0, 4.0, 0.0],
            [10.0, 13.0, -FRAC_PI_2],
        ),
    ];
    for (name, start, goal) in cases {
        let layout = bay_layout(start, goal);
        let t = measure(&layout, robot, Style::Smooth, RUNS);
        println!("{}", row(name, layout.obstacles.len(), Style::Smooth, &t));
    }
    println!();
}

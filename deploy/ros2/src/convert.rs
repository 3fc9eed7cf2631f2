//! The stack's samples as ROS 2 messages, with ROS conventions (REP-103: SI units, x
//! forward, y left, z up; REP-105: `map` → `odom` → `base_link`). Pure: no clocks, no
//! transport.
//!
//! - `base_link` is P0, the axle midpoint, on the floor; the stack's world frame (the
//!   layout's) is `odom`, and `map` → `odom` is the identity until a localization source
//!   publishes it.
//! - The wheels' frames sit on the axle, `±b` to the left and right, at the wheel
//!   radius above the floor; their joints turn about y.
//! - The plan is the path of Pc (the stack's reference), at most one pose per
//!   [`PATH_STEP_S`] and its last.

use crate::msgs::*;
use shared_types::messages::{DriverState, SceneSegment, SensorSample, TrajectoryPoint};

/// The odometry frame: the stack's world frame.
pub const ODOM: &str = "odom";
/// The map frame (identity to `odom` until a localization source exists).
pub const MAP: &str = "map";
/// The robot's frame, at P0.
pub const BASE: &str = "base_link";
/// The wheels' joints, right then left.
pub const JOINTS: [&str; 2] = ["wheel_right_joint", "wheel_left_joint"];
/// The wheels' frames, right then left.
pub const WHEEL_LINKS: [&str; 2] = ["wheel_right_link", "wheel_left_link"];
/// Time between the poses of `/plan` (s).
pub const PATH_STEP_S: f64 = 0.02;
/// The odometry's pose covariance: x, y, yaw of encoder odometry (1 cm, 0.03 rad), and
/// what a planar robot does not measure (z, roll, pitch) as very large, as ROS 2's
/// diff_drive_controller reports them.
pub const POSE_COVARIANCE: [f64; 6] = [1e-4, 1e-4, 1e6, 1e6, 1e6, 1e-3];
/// The odometry's twist covariance: v and ω (1 cm/s, 0.01 rad/s), the rest unmeasured.
pub const TWIST_COVARIANCE: [f64; 6] = [1e-4, 1e6, 1e6, 1e6, 1e6, 1e-4];

/// What the messages need of the robot (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Wheel radius.
    pub wheel_radius: f64,
    /// Half the wheel track.
    pub half_track: f64,
    /// P0 → Pc along the heading.
    pub cg_offset: f64,
}

impl Geometry {
    /// The geometry of `robot`.
    pub fn of(robot: &shared_types::params::WmrParams) -> Self {
        Self {
            wheel_radius: robot.wheel_radius,
            half_track: robot.half_track,
            cg_offset: robot.cg_offset,
        }
    }
}

fn header(stamp: Time, frame: &str) -> Header {
    Header {
        stamp,
        frame_id: frame.to_string(),
    }
}

/// The pose of P0 of the pose of Pc `[x, y, φ]`.
pub fn p0_of_pc(pc: [f64; 3], d: f64) -> [f64; 3] {
    [pc[0] - d * pc[2].cos(), pc[1] - d * pc[2].sin(), pc[2]]
}

fn pose_of(p: [f64; 3]) -> Pose {
    Pose {
        position: Point {
            x: p[0],
            y: p[1],
            z: 0.0,
        },
        orientation: Quaternion::yaw(p[2]),
    }
}

/// `/odom` of a sensor sample: the pose of `base_link` (P0) in `odom`, the twist in
/// `base_link` (forward speed `v`, yaw rate `ω`; a differential drive has no sideways
/// speed at P0).
pub fn odometry(s: &SensorSample, g: &Geometry, stamp: Time) -> Odometry {
    let p0 = p0_of_pc(s.pose, g.cg_offset);
    let (c, sn) = (s.pose[2].cos(), s.pose[2].sin());
    // ẋc cos φ + ẏc sin φ = v: Pc's sideways speed d ω is across the heading.
    let v = s.velocity[0] * c + s.velocity[1] * sn;
    Odometry {
        header: header(stamp, ODOM),
        child_frame_id: BASE.into(),
        pose: PoseWithCovariance {
            pose: pose_of(p0),
            covariance: Covariance::diagonal(POSE_COVARIANCE),
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: Vector3 {
                    x: v,
                    ..Vector3::default()
                },
                angular: Vector3 {
                    z: s.velocity[2],
                    ..Vector3::default()
                },
            },
            covariance: Covariance::diagonal(TWIST_COVARIANCE),
        },
    }
}

/// `odom` → `base_link` of an odometry message.
pub fn odom_transform(o: &Odometry) -> TransformStamped {
    let p = o.pose.pose;
    TransformStamped {
        header: o.header.clone(),
        child_frame_id: o.child_frame_id.clone(),
        transform: Transform {
            translation: p.position,
            rotation: p.orientation,
        },
    }
}

/// `base_link` → each wheel's frame (`/tf_static`).
pub fn wheel_transforms(g: &Geometry, stamp: Time) -> Vec<TransformStamped> {
    [-g.half_track, g.half_track]
        .iter()
        .zip(WHEEL_LINKS)
        .map(|(&y, link)| TransformStamped {
            header: header(stamp, BASE),
            child_frame_id: link.into(),
            transform: Transform {
                translation: Vector3 {
                    x: 0.0,
                    y,
                    z: g.wheel_radius,
                },
                rotation: Quaternion::default(),
            },
        })
        .collect()
}

/// `/joint_states` of a driver report: the wheels' angles and speeds.
pub fn joint_state(d: &DriverState, stamp: Time) -> JointState {
    JointState {
        header: header(stamp, ""),
        name: JOINTS.iter().map(|j| j.to_string()).collect(),
        position: d.wheel_angle.to_vec(),
        velocity: d.wheel_speed.to_vec(),
        effort: Vec::new(),
    }
}

/// `/plan` of a plan's samples (the path of Pc in `odom`).
pub fn path(points: &[TrajectoryPoint], stamp: Time) -> Path {
    let mut poses = Vec::new();
    let mut next_t = f64::NEG_INFINITY;
    for (i, p) in points.iter().enumerate() {
        let [t, x, y, phi, ..] = p.v;
        if t >= next_t || i + 1 == points.len() {
            next_t = t + PATH_STEP_S;
            poses.push(PoseStamped {
                header: header(stamp, ODOM),
                pose: pose_of([x, y, phi]),
            });
        }
    }
    Path {
        header: header(stamp, ODOM),
        poses,
    }
}

/// The scene's closed outlines: chains of segments, each ending where it began.
fn outlines(segments: &[SceneSegment]) -> Vec<Vec<[f64; 2]>> {
    let mut out = Vec::new();
    let mut cur: Vec<[f64; 2]> = Vec::new();
    for s in segments {
        cur.push(s.a);
        if s.b == cur[0] {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Occupied cell value.
pub const OCCUPIED: i8 = 100;

/// `/map` of the layout's scene: the floor inside its walls (the first outline) at
/// `resolution` (m), one cell of wall round it, every obstacle filled and its edges
/// drawn. `None` for a stack without a layout (no edges).
pub fn occupancy(segments: &[SceneSegment], resolution: f64, stamp: Time) -> Option<OccupancyGrid> {
    let shapes = outlines(segments);
    let floor = shapes.first()?;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in floor {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let origin = [lo[0] - resolution, lo[1] - resolution];
    let cells = |k: usize| ((hi[k] - lo[k]) / resolution).ceil() as usize + 2;
    let (w, h) = (cells(0), cells(1));
    let mut data = vec![0i8; w * h];
    // The wall round the floor.
    for i in 0..w {
        data[i] = OCCUPIED;
        data[(h - 1) * w + i] = OCCUPIED;
    }
    for j in 0..h {
        data[j * w] = OCCUPIED;
        data[j * w + w - 1] = OCCUPIED;
    }
    // Each obstacle: the cells whose centres are inside it (even-odd, row by row).
    let mut xs = Vec::new();
    for shape in &shapes[1..] {
        for j in 0..h {
            let y = origin[1] + (j as f64 + 0.5) * resolution;
            xs.clear();
            for (i, a) in shape.iter().enumerate() {
                let b = shape[(i + 1) % shape.len()];
                if (a[1] > y) != (b[1] > y) {
                    xs.push(a[0] + (y - a[1]) / (b[1] - a[1]) * (b[0] - a[0]));
                }
            }
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks_exact(2) {
                let from = ((pair[0] - origin[0]) / resolution - 0.5).ceil().max(0.0) as usize;
                let to = ((pair[1] - origin[0]) / resolution - 0.5).floor();
                if to < 0.0 {
                    continue;
                }
                for i in from..=(to as usize).min(w - 1) {
                    data[j * w + i] = OCCUPIED;
                }
            }
        }
    }
    // Every obstacle's edge, so thin ones show (the floor's are the wall round it).
    let floor_edges = floor.len();
    for s in &segments[floor_edges..] {
        let len = ((s.b[0] - s.a[0]).hypot(s.b[1] - s.a[1]) / (0.5 * resolution)).ceil() as usize;
        for k in 0..=len {
            let f = k as f64 / len.max(1) as f64;
            let p = [
                s.a[0] + f * (s.b[0] - s.a[0]),
                s.a[1] + f * (s.b[1] - s.a[1]),
            ];
            let i = ((p[0] - origin[0]) / resolution).floor();
            let j = ((p[1] - origin[1]) / resolution).floor();
            if i >= 0.0 && j >= 0.0 && (i as usize) < w && (j as usize) < h {
                data[j as usize * w + i as usize] = OCCUPIED;
            }
        }
    }
    Some(OccupancyGrid {
        header: header(stamp, MAP),
        info: MapMetaData {
            map_load_time: stamp,
            resolution: resolution as f32,
            width: w as u32,
            height: h as u32,
            origin: pose_of([origin[0], origin[1], 0.0]),
        },
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: Geometry = Geometry {
        wheel_radius: 0.15,
        half_track: 0.75,
        cg_offset: 0.1,
    };

    #[test]
    fn odometry_is_of_p0_in_odom_with_the_twist_in_base_link() {
        // Pc of a robot at P0 = (2, 1) heading π/2, driving forward at 0.5 m/s and
        // turning at 0.2 rad/s: Pc moves sideways at d ω.
        let phi = std::f64::consts::FRAC_PI_2;
        let (v, w, d) = (0.5, 0.2, G.cg_offset);
        let s = SensorSample {
            pose: [2.0 + d * phi.cos(), 1.0 + d * phi.sin(), phi],
            velocity: [
                v * phi.cos() - d * w * phi.sin(),
                v * phi.sin() + d * w * phi.cos(),
                w,
            ],
            ..SensorSample::default()
        };
        let o = odometry(&s, &G, Time { sec: 3, nanosec: 4 });
        let p = o.pose.pose;
        assert!((p.position.x - 2.0).abs() < 1e-12 && (p.position.y - 1.0).abs() < 1e-12);
        let yaw = wmr_operator::answer::yaw_of_quaternion(
            p.orientation.x,
            p.orientation.y,
            p.orientation.z,
            p.orientation.w,
        );
        assert!((yaw - phi).abs() < 1e-12);
        let t = o.twist.twist;
        assert!((t.linear.x - v).abs() < 1e-12, "{}", t.linear.x);
        assert_eq!((t.linear.y, t.angular.z), (0.0, w));
        assert_eq!(
            (o.header.frame_id.as_str(), o.child_frame_id.as_str()),
            (ODOM, BASE)
        );
        assert_eq!(o.pose.covariance.0[0], POSE_COVARIANCE[0]);
        assert_eq!(o.pose.covariance.0[35], POSE_COVARIANCE[5]);
        assert_eq!(o.pose.covariance.0[1], 0.0);
        let tf = odom_transform(&o);
        assert_eq!(tf.transform.translation, p.position);
        assert_eq!(tf.header.stamp, Time { sec: 3, nanosec: 4 });
    }

    #[test]
    fn the_wheels_sit_on_the_axle_left_and_right() {
        let t = wheel_transforms(&G, Time::default());
        assert_eq!(t[0].child_frame_id, WHEEL_LINKS[0]);
        assert_eq!(t[0].transform.translation.y, -0.75);
        assert_eq!(t[1].transform.translation.y, 0.75);
        assert_eq!(t[1].transform.translation.z, 0.15);
    }

    #[test]
    fn a_plan_is_decimated_and_keeps_its_end() {
        let points: Vec<TrajectoryPoint> = (0..=1000)
            .map(|k| {
                let t = k as f64 * 1e-3;
                TrajectoryPoint {
                    v: [t, t, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                }
            })
            .collect();
        let p = path(&points, Time::default());
        assert_eq!(p.poses.len(), 51);
        assert_eq!(p.poses.last().unwrap().pose.position.x, 1.0);
    }

    fn square(x0: f64, y0: f64, s: f64) -> Vec<SceneSegment> {
        let c = [[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]];
        (0..4)
            .map(|i| SceneSegment {
                a: c[i],
                b: c[(i + 1) % 4],
            })
            .collect()
    }

    #[test]
    fn the_map_is_the_floor_in_its_walls_with_its_obstacles_filled() {
        // A 10 m floor, a 2 m box at (4, 4).
        let mut segs = square(0.0, 0.0, 10.0);
        segs.extend(square(4.0, 4.0, 2.0));
        let m = occupancy(&segs, 0.1, Time::default()).unwrap();
        let (w, h) = (m.info.width as usize, m.info.height as usize);
        assert_eq!((w, h), (102, 102));
        assert_eq!(
            (m.info.origin.position.x, m.info.origin.position.y),
            (-0.1, -0.1)
        );
        let at = |x: f64, y: f64| {
            let i = ((x + 0.1) / 0.1).floor() as usize;
            let j = ((y + 0.1) / 0.1).floor() as usize;
            m.data[j * w + i]
        };
        assert_eq!(at(5.0, 5.0), OCCUPIED, "inside the box");
        assert_eq!(at(2.0, 2.0), 0, "the free floor");
        assert_eq!(at(6.5, 5.0), 0, "beside the box");
        assert_eq!(at(-0.05, 5.0), OCCUPIED, "the wall");
        assert_eq!(at(10.05, 9.0), OCCUPIED, "the far wall");
        // The box is 2 m on a side: 20 × 20 cells inside, and its edges.
        let filled = m.data.iter().filter(|&&c| c == OCCUPIED).count();
        let walls = 2 * w + 2 * (h - 2);
        assert!((20 * 20..=22 * 22).contains(&(filled - walls)), "{filled}");
        assert!(occupancy(&[], 0.1, Time::default()).is_none());
    }
}

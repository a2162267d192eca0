//! Drawing the world: the textured table, the cubes (flat-shaded faces), the gripper (in the
//! external view) and the fingers at the edge of the eye-in-hand image.
//!
//! Shading depends only on a face's normal relative to the world's vertical (tops 1.0, sides
//! 0.72, bottoms 0.5), and the table texture lives in the table's own frame, so a planar rigid
//! transform of the whole world leaves the eye-in-hand image unchanged.

use equi_core::se3::Pose;
use nalgebra::{Vector2, Vector3};

use super::camera::CameraConfig;
use super::raster::Raster;
use crate::sim::world::{rot2, World, FINGER_DEPTH, FINGER_LENGTH, FINGER_THICKNESS, MAX_WIDTH};

/// Half extent of the square table top (m).
pub const TABLE_HALF: f64 = 0.6;
/// Side of one square of the table's checker texture (m).
pub const TEXTURE_SQUARE: f64 = 0.04;
const TABLE_COLORS: [[u8; 3]; 2] = [[184, 150, 110], [160, 126, 88]];
const FLOOR: [u8; 3] = [90, 90, 96];
const SKY: [u8; 3] = [200, 210, 225];
const GRIPPER: [u8; 3] = [70, 70, 78];

/// What to draw besides the table and the cubes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Overlay {
    /// Nothing else.
    None,
    /// The fingers at the left and right image edges, their width growing as they close (the
    /// eye-in-hand view).
    Fingers,
    /// The gripper's palm and fingers as boxes (the external view).
    Gripper,
}

/// An oriented box: centre, yaw about world z, half extents, colour.
struct Cuboid {
    centre: Vector3<f64>,
    yaw: f64,
    half: Vector3<f64>,
    color: [u8; 3],
}

fn shade(c: [u8; 3], s: f64) -> [u8; 3] {
    c.map(|v| (v as f64 * s).round().min(255.0) as u8)
}

/// Renders `world` seen from `camera` (pose of the OpenCV camera frame in the world) into
/// `rgb` (`n x n x 3`, HWC); `inv_depth` is scratch of `n x n`.
pub fn render(
    world: &World,
    camera: &Pose,
    config: &CameraConfig,
    overlay: Overlay,
    rgb: &mut [u8],
    inv_depth: &mut [f64],
) {
    let n = config.resolution;
    assert_eq!(rgb.len(), n * n * 3, "render: rgb buffer of {} bytes for {n}x{n}", rgb.len());
    assert_eq!(inv_depth.len(), n * n, "render: depth buffer of {} for {n}x{n}", inv_depth.len());
    let f = config.focal();
    draw_table(world, camera, n, f, rgb, inv_depth);
    let to_cam = camera.iso.inverse();
    let mut raster = Raster { n, f, rgb, inv_depth };
    let mut boxes: Vec<Cuboid> = world
        .cubes
        .iter()
        .map(|c| Cuboid {
            centre: c.pos,
            yaw: c.yaw,
            half: Vector3::repeat(c.size / 2.0),
            color: c.color,
        })
        .collect();
    if overlay == Overlay::Gripper {
        boxes.extend(gripper_boxes(world));
    }
    for b in &boxes {
        draw_cuboid(&mut raster, &to_cam, b);
    }
    if overlay == Overlay::Fingers {
        draw_fingers(n, world.gripper.width, rgb);
    }
}

/// The columns each finger covers at the image edges for an opening `width`.
pub fn finger_band(n: usize, width: f64) -> usize {
    let closed = 1.0 - (width / MAX_WIDTH).clamp(0.0, 1.0);
    ((n as f64) * (0.04 + 0.10 * closed)).round() as usize
}

/// The rows the fingers cover (middle 40% of the image).
pub fn finger_rows(n: usize) -> std::ops::Range<usize> {
    (n * 3 / 10)..(n * 7 / 10)
}

fn draw_fingers(n: usize, width: f64, rgb: &mut [u8]) {
    let band = finger_band(n, width);
    for row in finger_rows(n) {
        for col in (0..band).chain(n - band..n) {
            let i = 3 * (row * n + col);
            rgb[i..i + 3].copy_from_slice(&GRIPPER);
        }
    }
}

/// Table (checker texture in the table frame), floor beyond it, sky above the horizon; one
/// ray-plane intersection per pixel.
fn draw_table(world: &World, camera: &Pose, n: usize, f: f64, rgb: &mut [u8], inv: &mut [f64]) {
    let r = camera.iso.rotation.to_rotation_matrix();
    let o = camera.iso.translation.vector;
    let h = n as f64 / 2.0;
    let (ct, st) = (world.table.yaw.cos(), world.table.yaw.sin());
    let (tx, ty) = (world.table.origin.x, world.table.origin.y);
    let (cx, cy, cz) = (r.matrix().column(0), r.matrix().column(1), r.matrix().column(2));
    for row in 0..n {
        let v = (row as f64 + 0.5 - h) / f;
        let base = cz + cy * v;
        for col in 0..n {
            let u = (col as f64 + 0.5 - h) / f;
            let d = base + cx * u;
            let i = row * n + col;
            let color = if d.z < 0.0 && o.z > 0.0 {
                let t = -o.z / d.z;
                inv[i] = 1.0 / t;
                let (wx, wy) = (o.x + t * d.x - tx, o.y + t * d.y - ty);
                let (lx, ly) = (ct * wx + st * wy, -st * wx + ct * wy);
                if lx.abs() <= TABLE_HALF && ly.abs() <= TABLE_HALF {
                    let k =
                        (lx / TEXTURE_SQUARE).floor() as i64 + (ly / TEXTURE_SQUARE).floor() as i64;
                    TABLE_COLORS[k.rem_euclid(2) as usize]
                } else {
                    FLOOR
                }
            } else {
                inv[i] = 0.0;
                SKY
            };
            rgb[3 * i..3 * i + 3].copy_from_slice(&color);
        }
    }
}

/// Back faces are culled; each front face is one flat-shaded polygon.
fn draw_cuboid(raster: &mut Raster<'_>, to_cam: &nalgebra::Isometry3<f64>, b: &Cuboid) {
    let (c, s) = (b.yaw.cos(), b.yaw.sin());
    let axes = [Vector3::new(c, s, 0.0), Vector3::new(-s, c, 0.0), Vector3::z()];
    let corner = |sx: f64, sy: f64, sz: f64| {
        to_cam
            .transform_point(&nalgebra::Point3::from(
                b.centre
                    + axes[0] * (sx * b.half.x)
                    + axes[1] * (sy * b.half.y)
                    + axes[2] * (sz * b.half.z),
            ))
            .coords
    };
    // Faces as (normal axis, sign, shade).
    let faces: [(usize, f64, f64); 6] = [
        (2, 1.0, 1.0),
        (2, -1.0, 0.5),
        (0, 1.0, 0.72),
        (0, -1.0, 0.72),
        (1, 1.0, 0.72),
        (1, -1.0, 0.72),
    ];
    for (axis, sign, light) in faces {
        let (u, w) = ((axis + 1) % 3, (axis + 2) % 3);
        let mut pt = [0.0f64; 3];
        let mut quad = [Vector3::zeros(); 4];
        for (k, (su, sw)) in
            [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].into_iter().enumerate()
        {
            pt[axis] = sign;
            pt[u] = su;
            pt[w] = sw;
            quad[k] = corner(pt[0], pt[1], pt[2]);
        }
        let normal = (quad[1] - quad[0]).cross(&(quad[2] - quad[0]));
        let outward = to_cam.rotation * (axes[axis] * sign);
        let facing = outward.dot(&quad[0]) < 0.0;
        if facing && normal.norm() > 0.0 {
            raster.polygon(&quad, shade(b.color, light));
        }
    }
}

/// The palm, two fingers and a wrist above them.
fn gripper_boxes(world: &World) -> Vec<Cuboid> {
    let g = &world.gripper;
    let up = |dz: f64, x: f64| {
        let xy = g.pos.xy() + rot2(g.yaw, Vector2::new(x, 0.0));
        Vector3::new(xy.x, xy.y, g.pos.z + dz)
    };
    let finger_x = g.width / 2.0 + FINGER_THICKNESS / 2.0;
    let finger = |x: f64| Cuboid {
        centre: up(FINGER_LENGTH / 2.0, x),
        yaw: g.yaw,
        half: Vector3::new(FINGER_THICKNESS / 2.0, FINGER_DEPTH / 2.0, FINGER_LENGTH / 2.0),
        color: GRIPPER,
    };
    vec![
        finger(-finger_x),
        finger(finger_x),
        Cuboid {
            centre: up(FINGER_LENGTH + 0.012, 0.0),
            yaw: g.yaw,
            half: Vector3::new(MAX_WIDTH / 2.0 + FINGER_THICKNESS, 0.015, 0.012),
            color: GRIPPER,
        },
        Cuboid {
            centre: up(FINGER_LENGTH + 0.024 + 0.1, 0.0),
            yaw: g.yaw,
            half: Vector3::new(0.02, 0.02, 0.1),
            color: [120, 120, 130],
        },
    ]
}

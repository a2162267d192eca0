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

/// Buffers a render reuses from call to call: the supersampled colour and the inverse depth.
#[derive(Clone, Debug, Default)]
pub struct Scratch {
    rgb: Vec<u8>,
    inv_depth: Vec<f64>,
}

/// Renders `world` seen from `camera` (pose of the OpenCV camera frame in the world) into
/// `rgb` (`n x n x 3`, HWC, `n = config.resolution`).
///
/// With `s = config.samples` the scene is drawn at `sn x sn` (focal length `s f`) and each
/// `s x s` block averaged into one pixel: the sub-pixel grid is symmetric about the optical
/// axis, so a quarter turn about it still permutes the pixels exactly. The fingers are drawn
/// afterwards at `n x n`.
pub fn render(
    world: &World,
    camera: &Pose,
    config: &CameraConfig,
    overlay: Overlay,
    rgb: &mut [u8],
    scratch: &mut Scratch,
) {
    let n = config.resolution;
    assert_eq!(rgb.len(), n * n * 3, "render: rgb buffer of {} bytes for {n}x{n}", rgb.len());
    let s = config.samples.max(1);
    let big = n * s;
    let f = config.focal() * s as f64;
    scratch.inv_depth.resize(big * big, 0.0);
    if s == 1 {
        draw_scene(world, camera, overlay, Raster { n, f, rgb, inv_depth: &mut scratch.inv_depth });
    } else {
        scratch.rgb.resize(big * big * 3, 0);
        let raster = Raster { n: big, f, rgb: &mut scratch.rgb, inv_depth: &mut scratch.inv_depth };
        draw_scene(world, camera, overlay, raster);
        box_average(&scratch.rgb, s, n, rgb);
    }
    if overlay == Overlay::Fingers {
        draw_fingers(n, world.gripper.width, rgb);
    }
}

/// Table, cubes and (external view) the gripper into `raster`.
fn draw_scene(world: &World, camera: &Pose, overlay: Overlay, mut raster: Raster<'_>) {
    draw_table(world, camera, &mut raster);
    let to_cam = camera.iso.inverse();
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
}

/// `out[r][c]` = the rounded mean of the `s x s` block of `big` (`sn x sn x 3`) at `(sr, sc)`.
fn box_average(big: &[u8], s: usize, n: usize, out: &mut [u8]) {
    let (side, count) = (n * s, (s * s) as u32);
    for row in 0..n {
        for col in 0..n {
            let mut sum = [0u32; 3];
            for r in row * s..row * s + s {
                for c in col * s..col * s + s {
                    let i = 3 * (r * side + c);
                    for (acc, &v) in sum.iter_mut().zip(&big[i..i + 3]) {
                        *acc += v as u32;
                    }
                }
            }
            let o = 3 * (row * n + col);
            for (dst, acc) in out[o..o + 3].iter_mut().zip(sum) {
                *dst = ((acc + count / 2) / count) as u8;
            }
        }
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
fn draw_table(world: &World, camera: &Pose, raster: &mut Raster<'_>) {
    let (n, f) = (raster.n, raster.f);
    let (rgb, inv) = (&mut *raster.rgb, &mut *raster.inv_depth);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::eye_in_hand_pose;
    use crate::sim::{Level, Task, TaskKind};

    const N: usize = 40;

    /// The red cube alone, `dx` metres along world x from below the gripper (yaw 0).
    fn world(dx: f64) -> World {
        let mut w = Task { kind: TaskKind::Stack, level: Level::D1 }.spawn(0);
        w.gripper.yaw = 0.0;
        w.cubes.truncate(1);
        w.cubes[0].yaw = 0.3;
        w.cubes[0].pos.x = w.gripper.pos.x + 0.01 + dx;
        w.cubes[0].pos.y = w.gripper.pos.y - 0.02;
        w
    }

    /// Image columns of red (weight `R - G` above the table's 34), and their mean.
    fn red_centroid(world: &World, samples: usize) -> f64 {
        let cam = CameraConfig { samples, ..CameraConfig::new(N, 90.0) };
        let mut rgb = vec![0; N * N * 3];
        let pose = eye_in_hand_pose(world);
        render(world, &pose, &cam, Overlay::None, &mut rgb, &mut Scratch::default());
        let (mut sum, mut total) = (0.0, 0.0);
        for (i, px) in rgb.chunks(3).enumerate() {
            let w = (px[0] as f64 - px[1] as f64 - 34.0).max(0.0);
            sum += w * (i % N) as f64;
            total += w;
        }
        assert!(total > 0.0, "the cube is in view");
        sum / total
    }

    #[test]
    fn supersampling_shows_a_quarter_pixel_shift_that_one_ray_per_pixel_rounds_away() {
        let w = world(0.0);
        let cam = CameraConfig::new(N, 90.0);
        let depth = eye_in_hand_pose(&w).position()[2] - w.cubes[0].top();
        let quarter = 0.25 * depth / cam.focal();
        let shifts = |samples| {
            let base = red_centroid(&world(0.0), samples);
            (1..=3).map(move |k| red_centroid(&world(k as f64 * quarter), samples) - base)
        };
        // 4 x 4 rays: each quarter pixel moves the red coverage by a quarter pixel.
        for (k, shift) in shifts(4).enumerate() {
            let want = 0.25 * (k + 1) as f64;
            assert!((shift - want).abs() < 0.06, "4x4: shift {shift} for {want} px");
        }
        // One ray: the image moves in whole-pixel steps at the cube's edges only.
        let coarse: Vec<f64> = shifts(1).collect();
        assert!(coarse.iter().any(|s| (s - 0.25).abs() > 0.1), "1x1 shifts {coarse:?}");
    }

    #[test]
    fn a_reused_scratch_leaves_no_trace_and_blocks_average_with_rounding() {
        let w = world(0.0);
        let pose = eye_in_hand_pose(&w);
        let mut a = vec![0; N * N * 3];
        let mut b = vec![0; N * N * 3];
        let mut scratch = Scratch::default();
        render(&w, &pose, &CameraConfig::new(N, 90.0), Overlay::Fingers, &mut a, &mut scratch);
        // The same scratch, reused at another size and back, leaves no trace.
        let big = CameraConfig { samples: 3, ..CameraConfig::new(N, 90.0) };
        render(&w, &pose, &big, Overlay::Fingers, &mut b, &mut scratch);
        assert_ne!(a, b);
        render(&w, &pose, &CameraConfig::new(N, 90.0), Overlay::Fingers, &mut b, &mut scratch);
        assert_eq!(a, b);
        let mut out = vec![0; 3];
        box_average(&[7, 8, 9].repeat(9), 3, 1, &mut out);
        assert_eq!(out, [7, 8, 9]);
        box_average(&[0, 0, 0, 0, 0, 0, 0, 0, 0, 255, 255, 1], 2, 1, &mut out);
        assert_eq!(out, [64, 64, 0]);
    }
}

//! A small z-buffered rasteriser: RGB8 colour and inverse-depth buffers, convex polygons
//! clipped at the near plane and filled with one flat colour.

use nalgebra::Vector3;

/// Near clipping distance (m).
pub const NEAR: f64 = 0.005;

/// Colour and depth buffers of one `n x n` image.
pub struct Raster<'a> {
    /// Side length in pixels.
    pub n: usize,
    /// Focal length in pixels.
    pub f: f64,
    /// RGB8, row-major HWC.
    pub rgb: &'a mut [u8],
    /// Inverse depth `1/z` per pixel (0 = nothing drawn yet).
    pub inv_depth: &'a mut [f64],
}

impl Raster<'_> {
    /// Fills the convex polygon `poly` (camera-frame vertices, counter-clockwise or clockwise)
    /// with `color` where it is nearer than what is drawn.
    pub fn polygon(&mut self, poly: &[Vector3<f64>], color: [u8; 3]) {
        let mut clipped: [Vector3<f64>; 8] = [Vector3::zeros(); 8];
        let mut m = 0;
        for i in 0..poly.len() {
            let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
            let (ina, inb) = (a.z >= NEAR, b.z >= NEAR);
            if ina {
                clipped[m] = a;
                m += 1;
            }
            if ina != inb && m < 8 {
                let t = (NEAR - a.z) / (b.z - a.z);
                clipped[m] = a + (b - a) * t;
                m += 1;
            }
        }
        if m < 3 {
            return;
        }
        let h = self.n as f64 / 2.0;
        let mut screen = [(0.0, 0.0, 0.0); 8];
        for (s, v) in screen.iter_mut().zip(&clipped[..m]) {
            *s = (v.x / v.z * self.f + h, v.y / v.z * self.f + h, 1.0 / v.z);
        }
        for k in 1..m - 1 {
            self.triangle(screen[0], screen[k], screen[k + 1], color);
        }
    }

    /// Fills a screen-space triangle `(x, y, 1/z)`; pixel centres on an edge are inside.
    fn triangle(
        &mut self,
        a: (f64, f64, f64),
        b: (f64, f64, f64),
        c: (f64, f64, f64),
        color: [u8; 3],
    ) {
        let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        if area == 0.0 || !area.is_finite() {
            return;
        }
        let n = self.n as f64;
        let x0 = a.0.min(b.0).min(c.0).floor().max(0.0) as usize;
        let x1 = (a.0.max(b.0).max(c.0).ceil().min(n) as usize).min(self.n);
        let y0 = a.1.min(b.1).min(c.1).floor().max(0.0) as usize;
        let y1 = (a.1.max(b.1).max(c.1).ceil().min(n) as usize).min(self.n);
        let inv_area = 1.0 / area;
        for row in y0..y1 {
            let py = row as f64 + 0.5;
            for col in x0..x1 {
                let px = col as f64 + 0.5;
                let w0 = ((b.0 - px) * (c.1 - py) - (b.1 - py) * (c.0 - px)) * inv_area;
                let w1 = ((c.0 - px) * (a.1 - py) - (c.1 - py) * (a.0 - px)) * inv_area;
                let w2 = ((a.0 - px) * (b.1 - py) - (a.1 - py) * (b.0 - px)) * inv_area;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let iz = w0 * a.2 + w1 * b.2 + w2 * c.2;
                let i = row * self.n + col;
                if iz > self.inv_depth[i] {
                    self.inv_depth[i] = iz;
                    self.rgb[3 * i..3 * i + 3].copy_from_slice(&color);
                }
            }
        }
    }
}

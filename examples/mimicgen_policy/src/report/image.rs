//! RGB8 images: side-by-side composition, nearest-neighbour upscaling and PNG files.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use crate::error::{Error, Result};

/// An RGB8 image, row-major HWC.
#[derive(Clone, Debug, PartialEq)]
pub struct Rgb {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height * width * 3` bytes.
    pub data: Vec<u8>,
}

impl Rgb {
    /// A square image from HWC bytes.
    pub fn square(n: usize, data: &[u8]) -> Self {
        Self { width: n, height: n, data: data.to_vec() }
    }

    /// Nearest-neighbour upscaling by an integer `factor`.
    pub fn upscale(&self, factor: usize) -> Self {
        let (w, h) = (self.width * factor, self.height * factor);
        let mut data = vec![0; w * h * 3];
        for r in 0..h {
            for c in 0..w {
                let s = 3 * ((r / factor) * self.width + c / factor);
                data[3 * (r * w + c)..3 * (r * w + c) + 3].copy_from_slice(&self.data[s..s + 3]);
            }
        }
        Self { width: w, height: h, data }
    }

    /// Images placed left to right (top-aligned, `gap` white pixels between them).
    pub fn hstack(images: &[Rgb], gap: usize) -> Self {
        let height = images.iter().map(|i| i.height).max().unwrap_or(0);
        let width =
            images.iter().map(|i| i.width).sum::<usize>() + gap * images.len().saturating_sub(1);
        let mut data = vec![255; width * height * 3];
        let mut x0 = 0;
        for img in images {
            for r in 0..img.height {
                let dst = 3 * (r * width + x0);
                data[dst..dst + 3 * img.width]
                    .copy_from_slice(&img.data[3 * r * img.width..3 * (r + 1) * img.width]);
            }
            x0 += img.width + gap;
        }
        Self { width, height, data }
    }

    /// Writes a PNG file.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        let io = |e: std::io::Error| Error::Io { path: path.into(), source: e };
        let file = File::create(path).map_err(io)?;
        let mut enc =
            png::Encoder::new(BufWriter::new(file), self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let bad = |e: png::EncodingError| Error::Invalid(format!("{}: {e}", path.display()));
        let mut w = enc.write_header().map_err(bad)?;
        w.write_image_data(&self.data).map_err(bad)
    }
}

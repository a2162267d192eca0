//! An animated GIF of a rollout: the eye-in-hand and external views side by side.

use std::fs::File;
use std::path::Path;

use super::image::Rgb;
use crate::error::{Error, Result};

/// Writes `frames` (eye-in-hand, external; `n x n x 3` each, the external one may be empty) as
/// a looping GIF, upscaled by `scale`, `delay_cs` hundredths of a second per frame.
pub fn save_rollout(
    path: &Path,
    n: usize,
    frames: &[(Vec<u8>, Vec<u8>)],
    scale: usize,
    delay_cs: u16,
) -> Result<()> {
    if frames.is_empty() {
        return Err(Error::Invalid(format!("{}: no frames to write", path.display())));
    }
    let compose = |(a, b): &(Vec<u8>, Vec<u8>)| {
        let mut views = vec![Rgb::square(n, a)];
        if !b.is_empty() {
            views.push(Rgb::square(n, b));
        }
        Rgb::hstack(&views, 2).upscale(scale)
    };
    let first = compose(&frames[0]);
    let (w, h) = (first.width as u16, first.height as u16);
    let tmp = std::path::PathBuf::from(format!("{}.tmp", path.display()));
    let io = |source| Error::Io { path: path.into(), source };
    let bad = |e: ::gif::EncodingError| Error::Invalid(format!("{}: {e}", path.display()));
    {
        let file = File::create(&tmp).map_err(io)?;
        let mut enc = ::gif::Encoder::new(file, w, h, &[]).map_err(bad)?;
        enc.set_repeat(::gif::Repeat::Infinite).map_err(bad)?;
        for f in frames {
            let img = compose(f);
            let mut frame = ::gif::Frame::from_rgb_speed(w, h, &img.data, 10);
            frame.delay = delay_cs;
            enc.write_frame(&frame).map_err(bad)?;
        }
    }
    std::fs::rename(&tmp, path).map_err(io)
}

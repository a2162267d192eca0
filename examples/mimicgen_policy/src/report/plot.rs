//! PNG charts drawn with plotters into an RGB buffer, text in the embedded DejaVu Sans Mono
//! (no system fonts needed).

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use super::image::Rgb;
use crate::error::{Error, Result};

static FONT: Once = Once::new();
const FAMILY: &str = "equi-mono";

fn font() {
    FONT.call_once(|| {
        plotters::style::register_font(
            FAMILY,
            FontStyle::Normal,
            include_bytes!("../../assets/DejaVuSansMono.ttf"),
        )
        .map_err(|_| ())
        .expect("the embedded font parses");
    });
}

fn plot_err(path: &Path) -> impl Fn(String) -> Error + '_ {
    move |e| Error::Invalid(format!("drawing {}: {e}", path.display()))
}

/// A tick label with as many decimals as its magnitude needs.
fn tick(v: f64) -> String {
    match v.abs() {
        a if a >= 10.0 || a == 0.0 => format!("{v:.0}"),
        a if a >= 1.0 => format!("{v:.1}"),
        a if a >= 0.1 => format!("{v:.2}"),
        _ => format!("{v:.3}"),
    }
}

/// One named line.
pub struct Series {
    /// Legend text.
    pub label: String,
    /// `(x, y)` points.
    pub points: Vec<(f64, f64)>,
}

const COLORS: [RGBColor; 4] =
    [RGBColor(31, 119, 180), RGBColor(255, 127, 14), RGBColor(44, 160, 44), RGBColor(214, 39, 40)];

/// The y axis of a line chart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum YAxis {
    /// Linear, fitted to the data.
    Linear,
    /// Linear over a fixed range.
    Fixed(f64, f64),
    /// Logarithmic, fitted to the data.
    Log,
}

/// A line chart saved as PNG.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    y_axis: YAxis,
) -> Result<()> {
    let log_y = y_axis == YAxis::Log;
    font();
    let (w, h) = (720u32, 420u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let all: Vec<(f64, f64)> = series.iter().flat_map(|s| s.points.iter().copied()).collect();
    if all.is_empty() {
        return Err(Error::Invalid(format!("{}: nothing to plot", path.display())));
    }
    let fold = |f: fn(f64, f64) -> f64, init: f64, k: usize| {
        all.iter().map(|p| if k == 0 { p.0 } else { p.1 }).fold(init, f)
    };
    let (x0, x1) = (
        fold(f64::min, f64::INFINITY, 0),
        fold(f64::max, f64::NEG_INFINITY, 0).max(fold(f64::min, f64::INFINITY, 0) + 1.0),
    );
    let (mut y0, mut y1) = (fold(f64::min, f64::INFINITY, 1), fold(f64::max, f64::NEG_INFINITY, 1));
    if log_y {
        y0 = y0.max(1e-6) * 0.8;
        y1 = y1.max(y0 * 2.0) * 1.2;
    } else if let YAxis::Fixed(lo, hi) = y_axis {
        (y0, y1) = (lo, hi);
    } else {
        let pad = ((y1 - y0) * 0.05).max(0.01);
        (y0, y1) = (y0 - pad, y1 + pad);
    }
    let e = plot_err(path);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
        let mut builder = ChartBuilder::on(&root);
        builder.caption(title, (FAMILY, 18)).margin(12).x_label_area_size(36).y_label_area_size(64);
        macro_rules! draw {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc(x_label)
                    .y_desc(y_label)
                    .x_label_formatter(&|v| format!("{v:.0}"))
                    .y_label_formatter(&|v| tick(*v))
                    .light_line_style(RGBColor(238, 238, 238))
                    .label_style((FAMILY, 13))
                    .draw()
                    .map_err(|x| e(x.to_string()))?;
                for (i, s) in series.iter().enumerate() {
                    let c = COLORS[i % COLORS.len()];
                    chart
                        .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
                        .map_err(|x| e(x.to_string()))?
                        .label(s.label.clone())
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2))
                        });
                    if s.points.len() < 30 {
                        chart
                            .draw_series(s.points.iter().map(|&p| Circle::new(p, 3, c.filled())))
                            .map_err(|x| e(x.to_string()))?;
                    }
                }
                chart
                    .configure_series_labels()
                    .label_font((FAMILY, 13))
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()
                    .map_err(|x| e(x.to_string()))?;
            }};
        }
        if log_y {
            draw!(builder
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(|x| e(x.to_string()))?);
        } else {
            draw!(builder.build_cartesian_2d(x0..x1, y0..y1).map_err(|x| e(x.to_string()))?);
        }
        root.present().map_err(|x| e(x.to_string()))?;
    }
    Rgb { width: w as usize, height: h as usize, data: buf }.save_png(path)
}

/// One bar: label, value, error-bar half-width, and a reference value drawn over it.
pub struct Bar {
    /// Axis label.
    pub label: String,
    /// Height.
    pub value: f64,
    /// Half-width of the error bar.
    pub error: f64,
    /// A figure to compare with (e.g. a paper's), drawn as a black line across the bar.
    pub reference: Option<f64>,
    /// Colour index: bars of one series share a colour.
    pub series: usize,
}

/// A bar chart with error bars and reference lines (values in [0, 100]) saved as PNG.
pub fn bar_chart(path: &Path, title: &str, y_label: &str, bars: &[Bar]) -> Result<()> {
    bar_image(path, title, y_label, bars)?.save_png(path)
}

/// The bar chart's pixels (`path` names it in errors).
fn bar_image(path: &Path, title: &str, y_label: &str, bars: &[Bar]) -> Result<Rgb> {
    font();
    let (w, h) = (160 + 110 * bars.len().max(1) as u32, 440u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let e = plot_err(path);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
        let n = bars.len();
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FAMILY, 18))
            .margin(12)
            .x_label_area_size(70)
            .y_label_area_size(56)
            .build_cartesian_2d(-0.5f64..n as f64 - 0.5, 0f64..100f64)
            .map_err(|x| e(x.to_string()))?;
        let labels: Vec<String> = bars.iter().map(|b| b.label.clone()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n.max(1))
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                    labels[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .y_desc(y_label)
            .label_style((FAMILY, 12))
            .draw()
            .map_err(|x| e(x.to_string()))?;
        for (i, b) in bars.iter().enumerate() {
            let x = i as f64;
            let c = COLORS[b.series % COLORS.len()];
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.35, 0.0), (x + 0.35, b.value)],
                    c.filled(),
                )))
                .map_err(|x| e(x.to_string()))?;
            let (lo, hi) = ((b.value - b.error).max(0.0), (b.value + b.error).min(100.0));
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, lo), (x, hi)],
                    BLACK.stroke_width(2),
                )))
                .map_err(|x| e(x.to_string()))?;
            if let Some(r) = b.reference {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x - 0.45, r), (x + 0.45, r)],
                        BLACK.stroke_width(3),
                    )))
                    .map_err(|x| e(x.to_string()))?;
            }
        }
        root.present().map_err(|x| e(x.to_string()))?;
    }
    Ok(Rgb { width: w as usize, height: h as usize, data: buf })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Black pixels in a column through a one-bar chart's bar, above the bar's top.
    fn black_above_bar(reference: Option<f64>) -> usize {
        let bar = Bar { label: "a".into(), value: 20.0, error: 0.0, reference, series: 0 };
        let img = bar_image(Path::new("test.png"), "t", "y", &[bar]).unwrap();
        let x = img.width / 2 + 28; // through the bar (the plot area starts 56 px in)
        let px = |y: usize| &img.data[3 * (y * img.width + x)..][..3];
        let top = (0..img.height).find(|&y| px(y) == [31, 119, 180]).expect("the bar is drawn");
        (0..top).filter(|&y| px(y) == [0, 0, 0]).count()
    }

    #[test]
    fn a_reference_is_drawn_across_its_bar() {
        assert_eq!(black_above_bar(None), 0);
        assert!(black_above_bar(Some(90.0)) >= 2);
    }
}

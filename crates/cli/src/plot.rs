//! Learning-curve figures shared by the subcommands: a median line with a
//! shaded band (interquartile range) per series, on a linear or log y-axis,
//! drawn with plotters into a PNG. The font is embedded (DejaVu Sans), so no
//! system font library is needed.

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::Once;

/// One curve: `median[k]` at `x[k]` with the band `[lo[k], hi[k]]`.
///
/// Non-finite values (an infinite value error, say) leave a gap in the line;
/// a band whose upper end is infinite is drawn up to the top edge of the
/// plot, and the figure's caption says so (see [`BandPlot::note`]).
#[derive(Debug, Clone)]
pub struct BandSeries {
    /// Legend text.
    pub label: String,
    /// Line and band colour.
    pub color: RGBColor,
    /// Dashed line instead of solid.
    pub dashed: bool,
    /// Abscissae.
    pub x: Vec<f64>,
    /// The line.
    pub median: Vec<f64>,
    /// Lower end of the band.
    pub lo: Vec<f64>,
    /// Upper end of the band.
    pub hi: Vec<f64>,
}

/// A figure of several [`BandSeries`].
#[derive(Debug, Clone)]
pub struct BandPlot {
    /// Title above the plot.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// Logarithmic y-axis.
    pub log_y: bool,
    /// Logarithmic x-axis (positive x only), so that curves of 400k and 5M samples both read.
    pub log_x: bool,
    /// A line of small print under the title (e.g. what a band at the top edge means).
    pub note: Option<String>,
    /// The curves.
    pub series: Vec<BandSeries>,
}

static FONT: Once = Once::new();

/// Register the embedded DejaVu Sans as plotters' `sans-serif`.
pub fn register_fonts() {
    FONT.call_once(|| {
        // The bytes are a valid TrueType font shipped by the `dejavu` crate.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

/// A tick label: at most 6 significant digits, no trailing `.0`.
fn tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = 5 - v.abs().log10().floor() as i32;
    let scale = 10f64.powi(digits.clamp(-300, 300));
    format!("{}", (v * scale).round() / scale)
}

/// Several figures side by side in one PNG of `width x height` pixels each, written
/// atomically (a temporary file renamed into place).
pub fn save_row(plots: &[BandPlot], path: &Path, width: u32, height: u32) -> Result<()> {
    register_fonts();
    if plots.is_empty() {
        bail!("nothing to draw into {}", path.display());
    }
    for p in plots {
        p.check()?;
    }
    // plotters picks the encoder from the extension, so the temporary name ends in .png.
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("plot");
    let tmp = path.with_file_name(format!(".{stem}.tmp.png"));
    {
        let n = plots.len() as u32;
        let root = BitMapBackend::new(&tmp, (width * n, height)).into_drawing_area();
        root.fill(&WHITE)?;
        for (p, area) in plots.iter().zip(root.split_evenly((1, plots.len()))) {
            p.draw_on(area)?;
        }
        root.present()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// A label on a logarithmic axis: plotters puts a tick at every `k 10^n`, whose labels run
/// into each other near a decade's end, so only `1, 2, 5 x 10^n` are labelled, compactly
/// (`200k`, `1M`).
fn log_tick(v: f64) -> String {
    if !(v > 0.0 && v.is_finite()) {
        return String::new();
    }
    let decade = 10f64.powf(v.log10().floor());
    let m = v / decade;
    if ![1.0, 2.0, 5.0].iter().any(|t| (m - t).abs() < 1e-6 * t) {
        return String::new();
    }
    let (div, unit) = if v >= 1e6 {
        (1e6, "M")
    } else if v >= 1e3 {
        (1e3, "k")
    } else {
        (1.0, "")
    };
    format!("{}{unit}", tick(v / div))
}

/// Split `(x, y)` into runs of consecutive finite points.
fn finite_runs(x: &[f64], y: &[f64]) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![];
    let mut cur = vec![];
    for (&a, &b) in x.iter().zip(y) {
        if b.is_finite() && a.is_finite() {
            cur.push((a, b));
        } else if !cur.is_empty() {
            runs.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        runs.push(cur);
    }
    runs
}

impl BandPlot {
    /// Finite range of everything drawn: `(x_min, x_max, y_min, y_max)`,
    /// positive values only on a log axis.
    fn ranges(&self) -> Result<(f64, f64, f64, f64)> {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for s in &self.series {
            for &x in &s.x {
                if !self.log_x || x > 0.0 {
                    x0 = x0.min(x);
                    x1 = x1.max(x);
                }
            }
            for &y in s.median.iter().chain(&s.lo).chain(&s.hi) {
                if y.is_finite() && (!self.log_y || y > 0.0) {
                    y0 = y0.min(y);
                    y1 = y1.max(y);
                }
            }
        }
        if x0 > x1 || y0 > y1 {
            bail!("plot '{}' has no finite values to draw", self.title);
        }
        if x1 == x0 {
            x1 = x0 + 1.0;
        }
        if self.log_y {
            let (l0, l1) = (y0.log10(), y1.log10());
            let pad = ((l1 - l0) * 0.05).max(0.05);
            Ok((x0, x1, 10f64.powf(l0 - pad), 10f64.powf(l1 + pad)))
        } else {
            let pad = ((y1 - y0) * 0.05).max(1e-9 * (1.0 + y1.abs()));
            Ok((x0, x1, y0 - pad, y1 + pad))
        }
    }

    /// Draw into `path` (PNG, `width x height` pixels), atomically: the image
    /// is written to a temporary file and renamed into place.
    pub fn save(&self, path: &Path, width: u32, height: u32) -> Result<()> {
        save_row(std::slice::from_ref(self), path, width, height)
    }

    fn check(&self) -> Result<()> {
        for s in &self.series {
            let n = s.x.len();
            if s.median.len() != n || s.lo.len() != n || s.hi.len() != n {
                bail!(
                    "series '{}' has x, median, lo, hi of different lengths",
                    s.label
                );
            }
        }
        Ok(())
    }

    /// Draw the figure into `root`, a part of a picture.
    fn draw_on(&self, root: DrawingArea<BitMapBackend<'_>, Shift>) -> Result<()> {
        // Everything infinite (every iterate unstable, say) is a result too:
        // the figure says so instead of the run failing.
        let ranges = self.ranges().ok();
        {
            let root = match &self.note {
                Some(note) => {
                    let (top, rest) = root.split_vertically(22);
                    top.draw(&Text::new(
                        note.clone(),
                        (10, 4),
                        ("sans-serif", 13).into_font().color(&RGBColor(90, 90, 90)),
                    ))?;
                    rest
                }
                None => root,
            };
            let Some(ranges) = ranges else {
                root.draw(&Text::new(
                    format!("{}: no finite values to draw (all infinite)", self.title),
                    (20, 40),
                    ("sans-serif", 18).into_font(),
                ))?;
                return Ok(());
            };
            let builder = || {
                let mut b = ChartBuilder::on(&root);
                b.caption(&self.title, ("sans-serif", 20))
                    .margin(12)
                    .x_label_area_size(40)
                    .y_label_area_size(70);
                b
            };
            let (xs, ys) = (ranges.0..ranges.1, ranges.2..ranges.3);
            match (self.log_x, self.log_y) {
                (false, false) => {
                    self.draw_series(builder().build_cartesian_2d(xs, ys)?, ranges)?
                }
                (false, true) => {
                    self.draw_series(builder().build_cartesian_2d(xs, ys.log_scale())?, ranges)?
                }
                (true, false) => {
                    self.draw_series(builder().build_cartesian_2d(xs.log_scale(), ys)?, ranges)?
                }
                (true, true) => self.draw_series(
                    builder().build_cartesian_2d(xs.log_scale(), ys.log_scale())?,
                    ranges,
                )?,
            }
        }
        Ok(())
    }

    fn draw_series<'a, X, Y>(
        &self,
        mut chart: ChartContext<'a, BitMapBackend<'a>, Cartesian2d<X, Y>>,
        ranges: (f64, f64, f64, f64),
    ) -> Result<()>
    where
        X: Ranged<ValueType = f64> + ValueFormatter<f64>,
        Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .x_label_formatter(&|v| if self.log_x { log_tick(*v) } else { tick(*v) })
            .y_label_formatter(&|v| if self.log_y { log_tick(*v) } else { tick(*v) })
            .y_desc(&self.y_label)
            .label_style(("sans-serif", 14))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        let (y_floor, y_top) = (ranges.2, ranges.3);
        for s in &self.series {
            // Band: an infinite upper quartile reaches the top edge; a lower
            // end that is not drawable (inf, or <= 0 on a log axis) means the
            // band has no finite part there, so it is left out.
            let clamp_hi = |v: f64| if v.is_finite() { v.min(y_top) } else { y_top };
            let mut band_x = vec![];
            let mut band_lo = vec![];
            let mut band_hi = vec![];
            let mut flush =
                |xs: &mut Vec<f64>, lo: &mut Vec<f64>, hi: &mut Vec<f64>| -> Result<()> {
                    if xs.len() >= 2 {
                        let poly: Vec<(f64, f64)> = xs
                            .iter()
                            .zip(hi.iter())
                            .map(|(a, b)| (*a, *b))
                            .chain(xs.iter().rev().zip(lo.iter().rev()).map(|(a, b)| (*a, *b)))
                            .collect();
                        chart.draw_series(std::iter::once(Polygon::new(
                            poly,
                            s.color.mix(0.18).filled(),
                        )))?;
                    }
                    xs.clear();
                    lo.clear();
                    hi.clear();
                    Ok(())
                };
            for k in 0..s.x.len() {
                let lo = s.lo[k];
                let ok = lo.is_finite() && (!self.log_y || lo > 0.0);
                if ok {
                    band_x.push(s.x[k]);
                    band_lo.push(lo.max(y_floor));
                    band_hi.push(clamp_hi(s.hi[k]));
                } else {
                    flush(&mut band_x, &mut band_lo, &mut band_hi)?;
                }
            }
            flush(&mut band_x, &mut band_lo, &mut band_hi)?;

            let style = ShapeStyle::from(&s.color).stroke_width(2);
            let mut first = true;
            for run in finite_runs(&s.x, &s.median) {
                let anno = if s.dashed {
                    chart.draw_series(DashedLineSeries::new(run, 8, 5, style))?
                } else {
                    chart.draw_series(LineSeries::new(run, style))?
                };
                if first {
                    let color = s.color;
                    let dashed = s.dashed;
                    anno.label(s.label.clone()).legend(move |(x, y)| {
                        let st = ShapeStyle::from(&color).stroke_width(2);
                        if dashed {
                            PathElement::new(vec![(x, y), (x + 7, y)], st)
                        } else {
                            PathElement::new(vec![(x, y), (x + 20, y)], st)
                        }
                    });
                    first = false;
                }
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .label_font(("sans-serif", 15))
            .draw()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::log_tick;

    /// Log-axis labels: only 1, 2 and 5 per decade, with k and M.
    #[test]
    fn log_ticks_label_one_two_five() {
        let got: Vec<String> = [1e5, 2e5, 3e5, 5e5, 9e5, 1e6, 2e6, 4e6, 5e6, 0.5, 20.0]
            .iter()
            .map(|&v| log_tick(v))
            .collect();
        assert_eq!(
            got,
            [
                "100k", "200k", "", "500k", "", "1M", "2M", "", "5M", "0.5", "20"
            ]
        );
        assert_eq!(log_tick(0.0), "");
    }

    use super::*;

    fn series(label: &str, hi_inf_from: usize) -> BandSeries {
        let x: Vec<f64> = (0..50).map(|i| i as f64).collect();
        let median: Vec<f64> = x.iter().map(|i| 10.0 / (1.0 + i)).collect();
        BandSeries {
            label: label.into(),
            color: BLUE,
            dashed: label.contains("dash"),
            lo: median.iter().map(|m| m * 0.5).collect(),
            hi: median
                .iter()
                .enumerate()
                .map(|(k, m)| {
                    if k >= hi_inf_from {
                        f64::INFINITY
                    } else {
                        m * 2.0
                    }
                })
                .collect(),
            x,
            median,
        }
    }

    #[test]
    fn draws_log_and_linear_plots_with_infinite_bands() {
        let dir = tempfile::tempdir().unwrap();
        for (log_y, log_x) in [(true, false), (false, false), (false, true), (true, true)] {
            let plot = BandPlot {
                title: "test".into(),
                x_label: "iteration".into(),
                y_label: "error".into(),
                log_y,
                log_x,
                note: Some("band at the top edge: upper quartile infinite".into()),
                series: vec![series("solid", 40), series("dash", 50)],
            };
            let path = dir.path().join(format!("p{log_y}{log_x}.png"));
            plot.save(&path, 640, 400).unwrap();
            let bytes = std::fs::read(&path).unwrap();
            assert_eq!(&bytes[1..4], b"PNG");
            assert!(
                !dir.path()
                    .join(format!(".p{log_y}{log_x}.tmp.png"))
                    .exists()
            );
        }
    }

    #[test]
    fn all_infinite_draws_a_notice() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = series("x", 0);
        s.median.iter_mut().for_each(|v| *v = f64::INFINITY);
        s.lo.iter_mut().for_each(|v| *v = f64::INFINITY);
        let plot = BandPlot {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log_y: true,
            log_x: false,
            note: None,
            series: vec![s],
        };
        assert!(plot.ranges().is_err());
        plot.save(&dir.path().join("a.png"), 300, 200).unwrap();
        assert!(dir.path().join("a.png").exists());
    }

    /// Panels side by side: one PNG as wide as the panels together.
    #[test]
    fn panels_share_one_picture() {
        let dir = tempfile::tempdir().unwrap();
        let panel = |t: &str| BandPlot {
            title: t.into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log_y: false,
            log_x: true,
            note: None,
            series: vec![series(t, 30)],
        };
        let path = dir.path().join("row.png");
        super::save_row(&[panel("a"), panel("b")], &path, 300, 200).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        // The IHDR chunk: width and height, big-endian, at bytes 16 and 20.
        let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let height = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((width, height), (600, 200));
        assert!(super::save_row(&[], &path, 300, 200).is_err());
    }
}

//! Pictures of episodes without a GPU: each environment describes its state as a few
//! 2-D shapes in world coordinates ([`Frame`]), and this module paints a sequence of
//! frames as a strip of panels (PNG) or as an animated GIF with `plotters`.

use crate::EnvError;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// One primitive of a drawing, in world coordinates (metres, `y` up).
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// A thick line segment, e.g. a limb or the floor.
    Line {
        a: [f64; 2],
        b: [f64; 2],
        /// Stroke width in pixels.
        width: u32,
        rgb: [u8; 3],
    },
    /// A disc, e.g. a joint, the point robot or its goal.
    Disc {
        c: [f64; 2],
        /// Radius in metres.
        r: f64,
        rgb: [u8; 3],
        filled: bool,
    },
}

/// A drawing of one state: its shapes and the window of the world to show.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub shapes: Vec<Shape>,
    /// World point at the centre of the panel (a moving walker is followed).
    pub center: [f64; 2],
    /// Half of the visible width (and height) in metres.
    pub half_extent: f64,
    /// A caption such as `t=40`, drawn in the panel's corner.
    pub caption: String,
}

static FONT: Once = Once::new();

/// Registers the embedded DejaVu font once, so captions need no system fonts.
fn ensure_font() {
    FONT.call_once(|| {
        // Registration only fails when the font bytes are invalid, which the embedded
        // font is not; a failure would just leave captions out.
        let _ = plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Maps world coordinates of `frame` to pixels of a `size x size` panel.
fn to_px(frame: &Frame, size: u32, p: [f64; 2]) -> (i32, i32) {
    let s = size as f64 / (2.0 * frame.half_extent);
    let x = (p[0] - frame.center[0]) * s + size as f64 / 2.0;
    let y = size as f64 / 2.0 - (p[1] - frame.center[1]) * s;
    (x.round() as i32, y.round() as i32)
}

/// Paints one frame onto a square drawing area of side `size` pixels.
fn paint<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    frame: &Frame,
    size: u32,
) -> Result<(), EnvError> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| EnvError::Io(format!("drawing: {e}"));
    area.fill(&WHITE).map_err(err)?;
    for shape in &frame.shapes {
        match shape {
            Shape::Line { a, b, width, rgb } => {
                let style = RGBColor(rgb[0], rgb[1], rgb[2]).stroke_width(*width);
                area.draw(&PathElement::new(
                    vec![to_px(frame, size, *a), to_px(frame, size, *b)],
                    style,
                ))
                .map_err(err)?;
            }
            Shape::Disc { c, r, rgb, filled } => {
                let px = (r * size as f64 / (2.0 * frame.half_extent)).max(1.0) as i32;
                let color = RGBColor(rgb[0], rgb[1], rgb[2]);
                let style = if *filled {
                    color.filled()
                } else {
                    color.stroke_width(2)
                };
                area.draw(&Circle::new(to_px(frame, size, *c), px, style))
                    .map_err(err)?;
            }
        }
    }
    if !frame.caption.is_empty() {
        ensure_font();
        area.draw(&Text::new(
            frame.caption.clone(),
            (6, 4),
            ("sans-serif", 14).into_font().color(&BLACK),
        ))
        .map_err(err)?;
    }
    // A thin border separates the panels of a strip.
    area.draw(&Rectangle::new(
        [(0, 0), (size as i32 - 1, size as i32 - 1)],
        RGBColor(180, 180, 180).stroke_width(1),
    ))
    .map_err(err)?;
    Ok(())
}

/// Writes `frames` as a PNG strip: `cols` panels per row of `panel` pixels each.
pub fn frame_strip(frames: &[Frame], path: &Path, cols: usize, panel: u32) -> Result<(), EnvError> {
    if frames.is_empty() || cols == 0 || panel < 16 {
        return Err(EnvError::Io(
            "frame strip needs frames, cols > 0 and panels of 16 px or more".into(),
        ));
    }
    let cols = cols.min(frames.len());
    let rows = frames.len().div_ceil(cols);
    let root =
        BitMapBackend::new(path, (cols as u32 * panel, rows as u32 * panel)).into_drawing_area();
    let io = |e: DrawingAreaErrorKind<_>| EnvError::Io(format!("{}: {e}", path.display()));
    root.fill(&WHITE).map_err(io)?;
    let panels = root.split_evenly((rows, cols));
    for (area, frame) in panels.iter().zip(frames) {
        paint(area, frame, panel)?;
    }
    root.present().map_err(io)?;
    Ok(())
}

/// Paints `frame` into a `size x size` RGB image, row-major `[size, size, 3]` bytes (the
/// `rgb_array` of Gymnasium's render API; the same drawing as one panel of [`frame_strip`]).
pub fn render_rgb(frame: &Frame, size: u32) -> Result<Vec<u8>, EnvError> {
    if size < 16 {
        return Err(EnvError::Io(format!(
            "render size {size} px is too small; use 16 px or more"
        )));
    }
    let mut buf = vec![0u8; size as usize * size as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (size, size)).into_drawing_area();
        paint(&root, frame, size)?;
        root.present()
            .map_err(|e| EnvError::Io(format!("drawing: {e}")))?;
    }
    Ok(buf)
}

/// Writes `frames` as an animated GIF with `delay_ms` between frames.
pub fn animated_gif(
    frames: &[Frame],
    path: &Path,
    size: u32,
    delay_ms: u32,
) -> Result<(), EnvError> {
    if frames.is_empty() {
        return Err(EnvError::Io("animation needs at least one frame".into()));
    }
    let root = BitMapBackend::gif(path, (size, size), delay_ms)
        .map_err(|e| EnvError::Io(format!("{}: {e}", path.display())))?
        .into_drawing_area();
    for frame in frames {
        paint(&root, frame, size)?;
        root.present()
            .map_err(|e| EnvError::Io(format!("{}: {e}", path.display())))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_rgb_paints_the_shapes_in_place() {
        // A filled red disc at the centre of a white panel: the centre pixel is red, a
        // corner pixel is white (the grey border aside), and the size is checked.
        let frame = Frame {
            shapes: vec![Shape::Disc {
                c: [0.0, 0.0],
                r: 0.3,
                rgb: [200, 0, 0],
                filled: true,
            }],
            center: [0.0, 0.0],
            half_extent: 1.0,
            caption: String::new(),
        };
        let size = 64;
        let img = render_rgb(&frame, size).unwrap();
        assert_eq!(img.len(), 64 * 64 * 3);
        let px = |x: usize, y: usize| {
            let i = (y * size as usize + x) * 3;
            [img[i], img[i + 1], img[i + 2]]
        };
        assert_eq!(px(32, 32), [200, 0, 0]);
        assert_eq!(px(5, 5), [255, 255, 255]);
        assert!(render_rgb(&frame, 8).is_err());
    }
}

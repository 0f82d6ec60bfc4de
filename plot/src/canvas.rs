//! An RGB8 raster canvas with clipped lines, filled shapes, 8×8 bitmap text and atomic PNG output.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use font8x8::legacy::BASIC_LEGACY;

use crate::PlotError;

/// An RGB8 image, row-major, origin at the top-left; all drawing is clipped to a clip rectangle
/// (the whole canvas unless [`Canvas::set_clip`] narrows it).
#[derive(Debug, Clone)]
pub struct Canvas {
    width: u32,
    height: u32,
    pixels: Vec<u8>,
    clip: (i64, i64, i64, i64),
}

impl Canvas {
    /// A `width`×`height` canvas filled with `background`.
    pub fn new(width: u32, height: u32, background: [u8; 3]) -> Self {
        let n = width as usize * height as usize;
        let pixels = background.iter().copied().cycle().take(n * 3).collect();
        let clip = (0, 0, i64::from(width), i64::from(height));
        Self {
            width,
            height,
            pixels,
            clip,
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The raw RGB8 bytes, row-major.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    /// The colour at `(x, y)`, or `None` outside the canvas.
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]])
    }

    /// Restricts drawing to the half-open rectangle `[x0, x1) × [y0, y1)` (intersected with the
    /// canvas); `None` restores the whole canvas.
    pub fn set_clip(&mut self, rect: Option<(i64, i64, i64, i64)>) {
        let (w, h) = (i64::from(self.width), i64::from(self.height));
        self.clip = match rect {
            Some((x0, y0, x1, y1)) => (x0.max(0), y0.max(0), x1.min(w), y1.min(h)),
            None => (0, 0, w, h),
        };
    }

    /// Sets one pixel, if inside the clip rectangle.
    pub fn set(&mut self, x: i64, y: i64, color: [u8; 3]) {
        let (x0, y0, x1, y1) = self.clip;
        if x >= x0 && x < x1 && y >= y0 && y < y1 {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&color);
        }
    }

    /// Fills the `w`×`h` rectangle with top-left corner `(x, y)`.
    pub fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, color: [u8; 3]) {
        let (cx0, cy0, cx1, cy1) = self.clip;
        for yy in y.max(cy0)..(y.saturating_add(h)).min(cy1) {
            for xx in x.max(cx0)..(x.saturating_add(w)).min(cx1) {
                self.set(xx, yy, color);
            }
        }
    }

    /// Draws the 1-px outline of the `w`×`h` rectangle with top-left corner `(x, y)`.
    pub fn rect_outline(&mut self, x: i64, y: i64, w: i64, h: i64, color: [u8; 3]) {
        self.fill_rect(x, y, w, 1, color);
        self.fill_rect(x, y + h - 1, w, 1, color);
        self.fill_rect(x, y, 1, h, color);
        self.fill_rect(x + w - 1, y, 1, h, color);
    }

    /// Fills the disc of radius `r` (pixels) around `(cx, cy)` (pixel-space, pixel `(i, j)`
    /// covers `[i, i+1) × [j, j+1)`); the pixel holding the centre is always set.
    pub fn fill_circle(&mut self, cx: f64, cy: f64, r: f64, color: [u8; 3]) {
        if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
            return;
        }
        let r = r.clamp(0.0, 1.0e4);
        let (x0, y0, x1, y1) = self.clip;
        let (ylo, yhi) = (
            (cy - r).floor().max(y0 as f64),
            (cy + r).ceil().min(y1 as f64),
        );
        let (xlo, xhi) = (
            (cx - r).floor().max(x0 as f64),
            (cx + r).ceil().min(x1 as f64),
        );
        for y in ylo as i64..yhi as i64 {
            for x in xlo as i64..xhi as i64 {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    self.set(x, y, color);
                }
            }
        }
        if cx.abs() < 1.0e9 && cy.abs() < 1.0e9 {
            self.set(cx.floor() as i64, cy.floor() as i64, color);
        }
    }

    /// Draws a line `width_px` wide (at least 1) from `a` to `b` in pixel space; non-finite ends
    /// draw nothing, and far-off ends are clipped first.
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), width_px: u32, color: [u8; 3]) {
        let m = f64::from(width_px) + 2.0;
        let (x0, y0, x1, y1) = self.clip;
        let lo = (x0 as f64 - m, y0 as f64 - m);
        let hi = (x1 as f64 + m, y1 as f64 + m);
        let Some((a, b)) = clip_segment(a, b, lo, hi) else {
            return;
        };
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let n = dx.abs().max(dy.abs()).ceil().max(1.0) as usize;
        let r = f64::from(width_px.max(1)) / 2.0;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (a.0 + t * dx, a.1 + t * dy);
            if width_px <= 1 {
                self.set(x.floor() as i64, y.floor() as i64, color);
            } else {
                self.fill_circle(x, y, r, color);
            }
        }
    }

    /// Width in pixels of `text` drawn at `scale`.
    pub fn text_width(text: &str, scale: u32) -> i64 {
        text.chars().count() as i64 * 8 * i64::from(scale.max(1))
    }

    /// Draws `text` with its top-left corner at `(x, y)`, each glyph 8×8 pixels times `scale`
    /// (non-ASCII characters draw as `?`).
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: u32, color: [u8; 3]) {
        self.glyphs(text, scale, color, |u, v| (x + u, y + v));
    }

    /// Draws `text` horizontally centred on `cx`, its top at `y`.
    pub fn text_centered(&mut self, cx: i64, y: i64, text: &str, scale: u32, color: [u8; 3]) {
        self.text(
            cx - Self::text_width(text, scale) / 2,
            y,
            text,
            scale,
            color,
        );
    }

    /// Draws `text` turned 90° anticlockwise (reading upwards), with the bottom-left corner of the
    /// unturned text at `(x, y)`: the glyph tops face left.
    pub fn text_vertical(&mut self, x: i64, y: i64, text: &str, scale: u32, color: [u8; 3]) {
        let s = i64::from(scale.max(1));
        self.glyphs(text, scale, color, |u, v| (x + v, y - u - s));
    }

    fn glyphs(
        &mut self,
        text: &str,
        scale: u32,
        color: [u8; 3],
        at: impl Fn(i64, i64) -> (i64, i64),
    ) {
        let s = i64::from(scale.max(1));
        for (k, ch) in text.chars().enumerate() {
            let glyph = BASIC_LEGACY[if ch.is_ascii() {
                ch as usize
            } else {
                b'?' as usize
            }];
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits >> col & 1 == 1 {
                        let (px, py) = at((k as i64 * 8 + col) * s, row as i64 * s);
                        self.fill_rect(px, py, s, s, color);
                    }
                }
            }
        }
    }

    /// Writes the canvas as an RGB8 PNG atomically: to `<path>.tmp`, then renamed over `path`, so a
    /// failed write leaves an existing file as it was.
    pub fn save_png(&self, path: &Path) -> Result<(), PlotError> {
        let name = path.display().to_string();
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        let io = |source| PlotError::Io {
            path: name.clone(),
            source,
        };
        let result = self
            .write_png(&tmp, &name)
            .and_then(|()| fs::rename(&tmp, path).map_err(io));
        if result.is_err() {
            let _ = fs::remove_file(&tmp);
        }
        result
    }

    fn write_png(&self, tmp: &Path, name: &str) -> Result<(), PlotError> {
        let io = |source| PlotError::Io {
            path: name.to_string(),
            source,
        };
        let enc = |source| PlotError::Encode {
            path: name.to_string(),
            source,
        };
        let mut out = BufWriter::new(File::create(tmp).map_err(io)?);
        let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(enc)?;
        writer.write_image_data(&self.pixels).map_err(enc)?;
        writer.finish().map_err(enc)?;
        out.flush().map_err(io)?;
        out.get_ref().sync_all().map_err(io)
    }
}

/// Liang–Barsky clipping of segment `a`–`b` to the rectangle `lo`..`hi`.
fn clip_segment(
    a: (f64, f64),
    b: (f64, f64),
    lo: (f64, f64),
    hi: (f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let d = (b.0 - a.0, b.1 - a.1);
    if !(a.0.is_finite() && a.1.is_finite() && d.0.is_finite() && d.1.is_finite()) {
        return None;
    }
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-d.0, a.0 - lo.0),
        (d.0, hi.0 - a.0),
        (-d.1, a.1 - lo.1),
        (d.1, hi.1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else if p < 0.0 {
            t0 = t0.max(q / p);
        } else {
            t1 = t1.min(q / p);
        }
    }
    let at = |t: f64| (a.0 + t * d.0, a.1 + t * d.1);
    (t0 <= t1).then(|| (at(t0), at(t1)))
}

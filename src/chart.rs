//! Horizontal bar charts for `capstan analyze`, as SVG and as PNG.
//!
//! The PNG is drawn here with a built-in 5x7 bitmap font, so that it has its labels on any
//! machine: plotters without a font feature draws no text, and its font features need system
//! fonts that a bare CI machine does not have.

use std::fmt::Write as _;

/// One bar: a label, a length in 0..1 and a note beside it ("7/10").
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Bar {
    pub(crate) label: String,
    pub(crate) fraction: f64,
    pub(crate) note: String,
}

/// A titled chart of bars, one per row.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct BarChart {
    pub(crate) title: String,
    pub(crate) bars: Vec<Bar>,
}

const BAR_COLOUR: [u8; 3] = [0x3b, 0x7d, 0xd8];
const TRACK_COLOUR: [u8; 3] = [0xee, 0xee, 0xee];
const INK: [u8; 3] = [0x20, 0x20, 0x20];
/// Bar length at 100%, px.
const BAR_WIDTH_PX: usize = 360;

/// Text made safe for XML and HTML.
pub(crate) fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

impl BarChart {
    /// The chart as an SVG document.
    pub(crate) fn svg(&self) -> String {
        let (row, left, width) = (26.0, 190.0, BAR_WIDTH_PX as f64);
        let height = 40.0 + row * self.bars.len() as f64;
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"640\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"12\">\
             <text x=\"8\" y=\"18\" font-weight=\"bold\">{}</text>",
            escape(&self.title)
        );
        for (i, bar) in self.bars.iter().enumerate() {
            let y = 30.0 + row * i as f64;
            let w = width * bar.fraction.clamp(0.0, 1.0);
            let _ = write!(
                s,
                "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>\
                 <rect x=\"{left}\" y=\"{y}\" width=\"{width}\" height=\"18\" fill=\"#eee\"/>\
                 <rect x=\"{left}\" y=\"{y}\" width=\"{w:.1}\" height=\"18\" fill=\"#3b7dd8\"/>\
                 <text x=\"{}\" y=\"{}\">{}</text>",
                left - 6.0,
                y + 13.0,
                escape(&bar.label),
                left + width + 6.0,
                y + 13.0,
                escape(&bar.note)
            );
        }
        s.push_str("</svg>");
        s
    }

    /// The chart as a PNG image.
    pub(crate) fn png(&self) -> Vec<u8> {
        let label_px = self.bars.iter().map(|b| text_width_px(&b.label)).max().unwrap_or(0);
        let note_px = self.bars.iter().map(|b| text_width_px(&b.note)).max().unwrap_or(0);
        let (margin, row) = (10, 28);
        let left = margin + label_px + 8;
        let width = (left + BAR_WIDTH_PX + 8 + note_px + margin).max(margin * 2 + text_width_px(&self.title));
        let height = 40 + row * self.bars.len() + margin;
        let mut canvas = Canvas::new(width, height);
        canvas.text(margin, 10, &self.title, INK);
        for (i, bar) in self.bars.iter().enumerate() {
            let y = 36 + row * i;
            canvas.text(left - 8 - text_width_px(&bar.label), y + 2, &bar.label, INK);
            canvas.rect(left, y - 2, BAR_WIDTH_PX, 20, TRACK_COLOUR);
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            let w = (BAR_WIDTH_PX as f64 * bar.fraction.clamp(0.0, 1.0)).round() as usize;
            canvas.rect(left, y - 2, w, 20, BAR_COLOUR);
            canvas.text(left + BAR_WIDTH_PX + 8, y + 2, &bar.note, INK);
        }
        canvas.png()
    }
}

/// An RGB image to draw on, white to start with.
struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

/// Glyphs are drawn at twice the font's size.
const SCALE: usize = 2;
/// Advance per character, px.
const ADVANCE_PX: usize = 6 * SCALE;

fn text_width_px(text: &str) -> usize {
    text.chars().count() * ADVANCE_PX
}

impl Canvas {
    fn new(width: usize, height: usize) -> Self {
        Self { width, height, rgb: vec![255; width * height * 3] }
    }

    fn put(&mut self, x: usize, y: usize, colour: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = (y * self.width + x) * 3;
            self.rgb[i..i + 3].copy_from_slice(&colour);
        }
    }

    fn rect(&mut self, x: usize, y: usize, w: usize, h: usize, colour: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, colour);
            }
        }
    }

    /// Draws `text` with its top-left corner at (x, y); characters outside printable ASCII
    /// are drawn as `?`.
    fn text(&mut self, x: usize, y: usize, text: &str, colour: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            let glyph = glyph(c);
            for (col, bits) in glyph.iter().enumerate() {
                for row in 0..8 {
                    if bits >> row & 1 == 1 {
                        let (px, py) = (x + i * ADVANCE_PX + col * SCALE, y + row * SCALE);
                        self.rect(px, py, SCALE, SCALE, colour);
                    }
                }
            }
        }
    }

    fn png(&self) -> Vec<u8> {
        #[allow(clippy::cast_possible_truncation)]
        let (w, h) = (self.width as u32, self.height as u32);
        capstan_agent::recording::png_bytes(w, h, png::ColorType::Rgb, png::BitDepth::Eight, &self.rgb)
    }
}

/// The 5x7 glyph of a character (descenders in an eighth row): five columns, bit 0 at the top.
fn glyph(c: char) -> [u8; 5] {
    let code = c as usize;
    if (32..127).contains(&code) { FONT[code - 32] } else { FONT['?' as usize - 32] }
}

/// The classic 5x7 font for printable ASCII, one column per byte.
const FONT: [[u8; 5]; 95] = [
    [0x00, 0x00, 0x00, 0x00, 0x00], // space
    [0x00, 0x00, 0x5f, 0x00, 0x00], // !
    [0x00, 0x07, 0x00, 0x07, 0x00], // "
    [0x14, 0x7f, 0x14, 0x7f, 0x14], // #
    [0x24, 0x2a, 0x7f, 0x2a, 0x12], // $
    [0x23, 0x13, 0x08, 0x64, 0x62], // %
    [0x36, 0x49, 0x55, 0x22, 0x50], // &
    [0x00, 0x05, 0x03, 0x00, 0x00], // '
    [0x00, 0x1c, 0x22, 0x41, 0x00], // (
    [0x00, 0x41, 0x22, 0x1c, 0x00], // )
    [0x08, 0x2a, 0x1c, 0x2a, 0x08], // *
    [0x08, 0x08, 0x3e, 0x08, 0x08], // +
    [0x00, 0x50, 0x30, 0x00, 0x00], // ,
    [0x08, 0x08, 0x08, 0x08, 0x08], // -
    [0x00, 0x60, 0x60, 0x00, 0x00], // .
    [0x20, 0x10, 0x08, 0x04, 0x02], // /
    [0x3e, 0x51, 0x49, 0x45, 0x3e], // 0
    [0x00, 0x42, 0x7f, 0x40, 0x00], // 1
    [0x42, 0x61, 0x51, 0x49, 0x46], // 2
    [0x21, 0x41, 0x45, 0x4b, 0x31], // 3
    [0x18, 0x14, 0x12, 0x7f, 0x10], // 4
    [0x27, 0x45, 0x45, 0x45, 0x39], // 5
    [0x3c, 0x4a, 0x49, 0x49, 0x30], // 6
    [0x01, 0x71, 0x09, 0x05, 0x03], // 7
    [0x36, 0x49, 0x49, 0x49, 0x36], // 8
    [0x06, 0x49, 0x49, 0x29, 0x1e], // 9
    [0x00, 0x36, 0x36, 0x00, 0x00], // :
    [0x00, 0x56, 0x36, 0x00, 0x00], // ;
    [0x08, 0x14, 0x22, 0x41, 0x00], // <
    [0x14, 0x14, 0x14, 0x14, 0x14], // =
    [0x00, 0x41, 0x22, 0x14, 0x08], // >
    [0x02, 0x01, 0x51, 0x09, 0x06], // ?
    [0x32, 0x49, 0x79, 0x41, 0x3e], // @
    [0x7e, 0x11, 0x11, 0x11, 0x7e], // A
    [0x7f, 0x49, 0x49, 0x49, 0x36], // B
    [0x3e, 0x41, 0x41, 0x41, 0x22], // C
    [0x7f, 0x41, 0x41, 0x22, 0x1c], // D
    [0x7f, 0x49, 0x49, 0x49, 0x41], // E
    [0x7f, 0x09, 0x09, 0x09, 0x01], // F
    [0x3e, 0x41, 0x49, 0x49, 0x7a], // G
    [0x7f, 0x08, 0x08, 0x08, 0x7f], // H
    [0x00, 0x41, 0x7f, 0x41, 0x00], // I
    [0x20, 0x40, 0x41, 0x3f, 0x01], // J
    [0x7f, 0x08, 0x14, 0x22, 0x41], // K
    [0x7f, 0x40, 0x40, 0x40, 0x40], // L
    [0x7f, 0x02, 0x0c, 0x02, 0x7f], // M
    [0x7f, 0x04, 0x08, 0x10, 0x7f], // N
    [0x3e, 0x41, 0x41, 0x41, 0x3e], // O
    [0x7f, 0x09, 0x09, 0x09, 0x06], // P
    [0x3e, 0x41, 0x51, 0x21, 0x5e], // Q
    [0x7f, 0x09, 0x19, 0x29, 0x46], // R
    [0x46, 0x49, 0x49, 0x49, 0x31], // S
    [0x01, 0x01, 0x7f, 0x01, 0x01], // T
    [0x3f, 0x40, 0x40, 0x40, 0x3f], // U
    [0x1f, 0x20, 0x40, 0x20, 0x1f], // V
    [0x3f, 0x40, 0x38, 0x40, 0x3f], // W
    [0x63, 0x14, 0x08, 0x14, 0x63], // X
    [0x07, 0x08, 0x70, 0x08, 0x07], // Y
    [0x61, 0x51, 0x49, 0x45, 0x43], // Z
    [0x00, 0x7f, 0x41, 0x41, 0x00], // [
    [0x02, 0x04, 0x08, 0x10, 0x20], // backslash
    [0x00, 0x41, 0x41, 0x7f, 0x00], // ]
    [0x04, 0x02, 0x01, 0x02, 0x04], // ^
    [0x40, 0x40, 0x40, 0x40, 0x40], // _
    [0x00, 0x01, 0x02, 0x04, 0x00], // `
    [0x20, 0x54, 0x54, 0x54, 0x78], // a
    [0x7f, 0x48, 0x44, 0x44, 0x38], // b
    [0x38, 0x44, 0x44, 0x44, 0x20], // c
    [0x38, 0x44, 0x44, 0x48, 0x7f], // d
    [0x38, 0x54, 0x54, 0x54, 0x18], // e
    [0x08, 0x7e, 0x09, 0x01, 0x02], // f
    [0x18, 0xa4, 0xa4, 0xa4, 0x7c], // g
    [0x7f, 0x08, 0x04, 0x04, 0x78], // h
    [0x00, 0x44, 0x7d, 0x40, 0x00], // i
    [0x40, 0x80, 0x84, 0x7d, 0x00], // j
    [0x7f, 0x10, 0x28, 0x44, 0x00], // k
    [0x00, 0x41, 0x7f, 0x40, 0x00], // l
    [0x7c, 0x04, 0x18, 0x04, 0x78], // m
    [0x7c, 0x08, 0x04, 0x04, 0x78], // n
    [0x38, 0x44, 0x44, 0x44, 0x38], // o
    [0xfc, 0x24, 0x24, 0x24, 0x18], // p
    [0x18, 0x24, 0x24, 0x18, 0xfc], // q
    [0x7c, 0x08, 0x04, 0x04, 0x08], // r
    [0x48, 0x54, 0x54, 0x54, 0x20], // s
    [0x04, 0x3f, 0x44, 0x40, 0x20], // t
    [0x3c, 0x40, 0x40, 0x20, 0x7c], // u
    [0x1c, 0x20, 0x40, 0x20, 0x1c], // v
    [0x3c, 0x40, 0x30, 0x40, 0x3c], // w
    [0x44, 0x28, 0x10, 0x28, 0x44], // x
    [0x1c, 0xa0, 0xa0, 0xa0, 0x7c], // y
    [0x44, 0x64, 0x54, 0x4c, 0x44], // z
    [0x00, 0x08, 0x36, 0x41, 0x00], // {
    [0x00, 0x00, 0x7f, 0x00, 0x00], // |
    [0x00, 0x41, 0x36, 0x08, 0x00], // }
    [0x08, 0x04, 0x08, 0x10, 0x08], // ~
];

#[cfg(test)]
mod tests {
    use super::*;

    fn chart() -> BarChart {
        BarChart {
            title: "pick: success by distractors".into(),
            bars: vec![
                Bar { label: "0 distractor(s)".into(), fraction: 1.0, note: "5/5".into() },
                Bar { label: "1 distractor(s)".into(), fraction: 0.25, note: "1/4".into() },
            ],
        }
    }

    fn decode(png_data: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut reader = png::Decoder::new(std::io::Cursor::new(png_data)).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        (info.width, info.height, buf)
    }

    #[test]
    fn the_png_draws_bars_to_length_and_has_text() {
        let c = chart();
        let (w, h, rgb) = decode(&c.png());
        let pixel = |x: usize, y: usize| &rgb[(y * w as usize + x) * 3..][..3];
        let left = 10 + text_width_px("0 distractor(s)") + 8;
        // Row 0 is full length, row 1 a quarter.
        let (y0, y1) = (36 + 8, 36 + 28 + 8);
        assert_eq!(pixel(left + BAR_WIDTH_PX - 2, y0), BAR_COLOUR);
        assert_eq!(pixel(left + BAR_WIDTH_PX / 4 - 2, y1), BAR_COLOUR);
        assert_eq!(pixel(left + BAR_WIDTH_PX / 4 + 2, y1), TRACK_COLOUR);
        // The title is drawn: ink in its band, and the image is as tall as its rows.
        let inked = (0..w as usize).any(|x| (10..24).any(|y| pixel(x, y) == INK));
        assert!(inked);
        assert_eq!(h as usize, 40 + 28 * 2 + 10);
    }

    #[test]
    fn glyphs_cover_printable_ascii_and_replace_the_rest() {
        assert_eq!(glyph(' '), [0; 5]);
        assert_eq!(glyph('~'), FONT[94]);
        assert_eq!(glyph('é'), glyph('?'));
        assert!(('!'..='~').all(|c| glyph(c) != [0; 5]), "every printable character has ink");
    }

    #[test]
    fn svg_escapes_labels() {
        let mut c = chart();
        c.bars[0].label = "a<b & c".into();
        assert!(c.svg().contains("a&lt;b &amp; c"));
    }
}

//! Text in a built-in 3x5 pixel font (digits, capital letters, a little punctuation), white on
//! a black box so that it reads on any background, scaled by whole pixels.

use image::{Rgb, RgbImage};

/// Glyph width and height in font cells; glyphs are set one cell apart, with a one-cell margin
/// all round the text box.
const GLYPH_W: i64 = 3;
const GLYPH_H: i64 = 5;

/// 3x5 bitmaps, one row per entry, the top bit of 3 is the left column.
const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

const LETTERS: [[u8; 5]; 26] = [
    [0b010, 0b101, 0b111, 0b101, 0b101], // A
    [0b110, 0b101, 0b110, 0b101, 0b110], // B
    [0b011, 0b100, 0b100, 0b100, 0b011], // C
    [0b110, 0b101, 0b101, 0b101, 0b110], // D
    [0b111, 0b100, 0b110, 0b100, 0b111], // E
    [0b111, 0b100, 0b110, 0b100, 0b100], // F
    [0b011, 0b100, 0b101, 0b101, 0b011], // G
    [0b101, 0b101, 0b111, 0b101, 0b101], // H
    [0b111, 0b010, 0b010, 0b010, 0b111], // I
    [0b001, 0b001, 0b001, 0b101, 0b010], // J
    [0b101, 0b101, 0b110, 0b101, 0b101], // K
    [0b100, 0b100, 0b100, 0b100, 0b111], // L
    [0b101, 0b111, 0b111, 0b101, 0b101], // M
    [0b110, 0b101, 0b101, 0b101, 0b101], // N
    [0b010, 0b101, 0b101, 0b101, 0b010], // O
    [0b110, 0b101, 0b110, 0b100, 0b100], // P
    [0b010, 0b101, 0b101, 0b110, 0b011], // Q
    [0b110, 0b101, 0b110, 0b101, 0b101], // R
    [0b011, 0b100, 0b010, 0b001, 0b110], // S
    [0b111, 0b010, 0b010, 0b010, 0b010], // T
    [0b101, 0b101, 0b101, 0b101, 0b111], // U
    [0b101, 0b101, 0b101, 0b101, 0b010], // V
    [0b101, 0b101, 0b111, 0b111, 0b101], // W
    [0b101, 0b101, 0b010, 0b101, 0b101], // X
    [0b101, 0b101, 0b010, 0b010, 0b010], // Y
    [0b111, 0b001, 0b010, 0b100, 0b111], // Z
];

/// The glyph of `c`: lower case is drawn as upper case, anything without a glyph as `?`.
fn glyph(c: char) -> [u8; 5] {
    let c = c.to_ascii_uppercase();
    match c {
        '0'..='9' => DIGITS[c as usize - '0' as usize],
        'A'..='Z' => LETTERS[c as usize - 'A' as usize],
        ' ' => [0; 5],
        '.' => [0, 0, 0, 0, 0b010],
        ',' => [0, 0, 0, 0b010, 0b100],
        ':' => [0, 0b010, 0, 0b010, 0],
        ';' => [0, 0b010, 0, 0b010, 0b100],
        '-' => [0, 0, 0b111, 0, 0],
        '+' => [0, 0b010, 0b111, 0b010, 0],
        '=' => [0, 0b111, 0, 0b111, 0],
        '/' => [0b001, 0b001, 0b010, 0b100, 0b100],
        '%' => [0b101, 0b001, 0b010, 0b100, 0b101],
        '(' => [0b010, 0b100, 0b100, 0b100, 0b010],
        ')' => [0b010, 0b001, 0b001, 0b001, 0b010],
        '[' => [0b110, 0b100, 0b100, 0b100, 0b110],
        ']' => [0b011, 0b001, 0b001, 0b001, 0b011],
        '#' => [0b101, 0b111, 0b101, 0b111, 0b101],
        '>' => [0b100, 0b010, 0b001, 0b010, 0b100],
        '<' => [0b001, 0b010, 0b100, 0b010, 0b001],
        '_' => [0, 0, 0, 0, 0b111],
        _ => [0b111, 0b001, 0b010, 0, 0b010],
    }
}

fn put_clipped(img: &mut RgbImage, x: i64, y: i64, colour: Rgb<u8>) {
    if x >= 0 && y >= 0 && x < img.width() as i64 && y < img.height() as i64 {
        img.put_pixel(x as u32, y as u32, colour);
    }
}

fn fill_clipped(img: &mut RgbImage, x0: i64, y0: i64, w: i64, h: i64, colour: Rgb<u8>) {
    for y in y0.max(0)..(y0 + h).min(img.height() as i64) {
        for x in x0.max(0)..(x0 + w).min(img.width() as i64) {
            img.put_pixel(x as u32, y as u32, colour);
        }
    }
}

/// Pixel size of `text`'s box at `scale`: (4 n + 1) x 7 cells.
pub fn text_size(text: &str, scale: u32) -> (u32, u32) {
    let scale = scale.max(1);
    let n = text.chars().count() as u32;
    ((4 * n + 1) * scale, (GLYPH_H as u32 + 2) * scale)
}

/// Draw `text` with the top-left corner of its box at (`x`, `y`), clipped to the image.
pub fn draw_text(img: &mut RgbImage, text: &str, x: i64, y: i64, scale: u32) {
    let (w, h) = text_size(text, scale);
    let scale = i64::from(scale.max(1));
    fill_clipped(img, x, y, i64::from(w), i64::from(h), Rgb([0, 0, 0]));
    for (k, c) in text.chars().enumerate() {
        let gx = x + (1 + (GLYPH_W + 1) * k as i64) * scale;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..GLYPH_W {
                if bits & (0b100 >> col) != 0 {
                    for sy in 0..scale {
                        for sx in 0..scale {
                            put_clipped(
                                img,
                                gx + col * scale + sx,
                                y + (1 + row as i64) * scale + sy,
                                Rgb([255, 255, 255]),
                            );
                        }
                    }
                }
            }
        }
    }
}

/// Draw `number` centred at pixel (`cx`, `cy`), clipped to the image.
pub fn draw_number(img: &mut RgbImage, number: u32, cx: i64, cy: i64, scale: u32) {
    let text = number.to_string();
    let (w, h) = text_size(&text, scale);
    draw_text(
        img,
        &text,
        cx - i64::from(w) / 2,
        cy - i64::from(h) / 2,
        scale,
    );
}

/// `img` with `lines` of text in a black band below it (the band is at least as wide as the
/// longest line, so no caption is cut off).
pub fn with_caption(img: &RgbImage, lines: &[String], scale: u32) -> RgbImage {
    let line_h = text_size("", scale).1;
    let text_w = lines
        .iter()
        .map(|l| text_size(l, scale).0)
        .max()
        .unwrap_or(0);
    let width = img.width().max(text_w);
    let height = img.height() + line_h * lines.len() as u32;
    let mut out = RgbImage::from_pixel(width, height, Rgb([0, 0, 0]));
    image::imageops::replace(&mut out, img, 0, 0);
    for (k, line) in lines.iter().enumerate() {
        let y = img.height() + line_h * k as u32;
        draw_text(&mut out, line, 0, i64::from(y), scale);
    }
    out
}

/// `items` set into lines of at most `width` pixels at `scale`, one space apart, at most
/// `max_lines` (at least one) of them: when they do not all fit, the last line ends with
/// "+N MORE", N the items not shown. An item wider than `width` gets a line of its own.
pub fn wrap_items(items: &[String], width: u32, scale: u32, max_lines: usize) -> Vec<String> {
    let fits = |words: &[String]| text_size(&words.join(" "), scale).0 <= width;
    let mut lines: Vec<Vec<String>> = Vec::new();
    for item in items {
        match lines.last_mut() {
            Some(line) if fits(&[line.join(" "), item.clone()]) => line.push(item.clone()),
            _ => lines.push(vec![item.clone()]),
        }
    }
    let max_lines = max_lines.max(1);
    if lines.len() > max_lines {
        lines.truncate(max_lines);
        loop {
            let shown: usize = lines.iter().map(Vec::len).sum();
            let more = format!("+{} MORE", items.len() - shown);
            let Some(last) = lines.last_mut() else { break };
            let mut with_more = last.clone();
            with_more.push(more);
            if last.is_empty() || fits(&with_more) {
                *last = with_more;
                break;
            }
            last.pop();
        }
    }
    lines.into_iter().map(|l| l.join(" ")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const GREY: Rgb<u8> = Rgb([128, 128, 128]);
    const WHITE: Rgb<u8> = Rgb([255, 255, 255]);

    #[test]
    fn numbers_use_the_bitmap_font() {
        let mut img = RgbImage::from_pixel(30, 20, GREY);
        draw_number(&mut img, 8, 15, 10, 2);
        let white = img.pixels().filter(|p| **p == WHITE).count();
        // The glyph 8 has 13 lit cells, each 2x2.
        assert_eq!(white, 13 * 4);
        let black = img.pixels().filter(|p| **p == Rgb([0, 0, 0])).count();
        assert_eq!(black + white, 10 * 14);
    }

    #[test]
    fn letters_are_set_one_cell_apart_and_unknown_characters_show_as_a_question_mark() {
        let mut img = RgbImage::from_pixel(20, 7, GREY);
        draw_text(&mut img, "Hi", 0, 0, 1);
        assert_eq!(text_size("Hi", 1), (9, 7));
        // H's left column and I's top bar.
        for y in 1..6 {
            assert_eq!(*img.get_pixel(1, y), WHITE);
        }
        for x in 5..8 {
            assert_eq!(*img.get_pixel(x, 1), WHITE);
        }
        assert_eq!(*img.get_pixel(4, 1), Rgb([0, 0, 0]));
        assert_eq!(*img.get_pixel(9, 1), GREY);
        assert_eq!(glyph('\u{e9}'), glyph('?'));
        assert_eq!(glyph('q'), glyph('Q'));
    }

    #[test]
    fn items_wrap_to_the_width_and_the_rest_is_counted() {
        let items: Vec<String> = ["[0]", "[1 2]", "[3]", "[4 5 6]", "[7]", "[8]"]
            .map(String::from)
            .to_vec();
        let lines = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        // Scale 1: a line of n characters is 4 n + 1 pixels, so 41 px hold 10 characters.
        assert_eq!(
            wrap_items(&items, 41, 1, 9),
            lines(&["[0] [1 2]", "[3]", "[4 5 6]", "[7] [8]"])
        );
        // Two lines: "[3] +3 MORE" is too wide, so [3] goes too.
        assert_eq!(
            wrap_items(&items, 41, 1, 2),
            lines(&["[0] [1 2]", "+4 MORE"])
        );
        assert_eq!(wrap_items(&items, 41, 1, 0), lines(&["+6 MORE"]));
        // An item wider than the width is a line of its own, never split.
        assert_eq!(wrap_items(&items[3..4], 21, 1, 3), lines(&["[4 5 6]"]));
        assert!(wrap_items(&[], 41, 1, 3).is_empty());
    }

    #[test]
    fn a_caption_widens_the_picture_to_its_longest_line() {
        let img = RgbImage::from_pixel(10, 4, GREY);
        let out = with_caption(&img, &["ABCDEF".into(), "X".into()], 1);
        assert_eq!(out.dimensions(), (25, 4 + 14));
        assert_eq!(*out.get_pixel(0, 0), GREY);
        assert_eq!(*out.get_pixel(12, 0), Rgb([0, 0, 0]));
        // Drawing far off the image is clipped, never a panic.
        let mut tiny = RgbImage::new(1, 1);
        draw_text(&mut tiny, "OFF", -100, 50, 3);
        draw_number(&mut tiny, 12345, -3, -2, 3);
    }
}

//! Drawing primitives for the figures the commands write (training curves, result charts): a
//! built-in 5×7 pixel font and lines, so no font files or plotting crates are needed.

use image::{Rgb, RgbImage};

/// 5×7 glyphs, rows top to bottom, 5 bits each (MSB = left).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [30, 1, 1, 14, 1, 1, 30],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [30, 17, 17, 17, 17, 17, 30],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '<' => [2, 4, 8, 16, 8, 4, 2],
        '@' => [14, 17, 23, 21, 23, 16, 14],
        '/' => [1, 1, 2, 4, 8, 16, 16],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        _ => [0; 7],
    }
}

/// Draw `s` (upper-cased) with its top-left corner at (x, y); 6 px per character.
pub fn text(img: &mut RgbImage, x: u32, y: u32, s: &str, col: Rgb<u8>) {
    for (i, c) in s.chars().enumerate() {
        for (r, bits) in glyph(c).iter().enumerate() {
            for b in 0..5 {
                if bits & (16 >> b) != 0 {
                    let (px, py) = (x + i as u32 * 6 + b, y + r as u32);
                    if px < img.width() && py < img.height() {
                        img.put_pixel(px, py, col);
                    }
                }
            }
        }
    }
}

pub fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), col: Rgb<u8>) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, col);
        }
    }
}

/// Fill the rectangle [x0, x1) × [y0, y1), clipped to the image.
pub fn rect(img: &mut RgbImage, (x0, y0): (u32, u32), (x1, y1): (u32, u32), col: Rgb<u8>) {
    for y in y0..y1.min(img.height()) {
        for x in x0..x1.min(img.width()) {
            img.put_pixel(x, y, col);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_and_shapes_land_where_asked() {
        let mut img = RgbImage::from_pixel(40, 12, Rgb([255, 255, 255]));
        text(&mut img, 1, 1, "1%", Rgb([0, 0, 0]));
        // '1' has its stem at column 2 of its glyph, rows 0-6.
        assert_eq!(img.get_pixel(3, 4), &Rgb([0, 0, 0]));
        assert_eq!(img.get_pixel(1, 4), &Rgb([255, 255, 255]));
        rect(&mut img, (30, 2), (50, 5), Rgb([9, 9, 9]));
        assert_eq!(img.get_pixel(39, 4), &Rgb([9, 9, 9]));
        assert_eq!(img.get_pixel(39, 5), &Rgb([255, 255, 255]));
        line(&mut img, (20.0, 10.0), (28.0, 10.0), Rgb([1, 2, 3]));
        assert_eq!(img.get_pixel(24, 10), &Rgb([1, 2, 3]));
    }
}

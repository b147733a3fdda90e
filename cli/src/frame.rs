//! Camera frames: any format the `image` crate decodes, converted to RGB8, with decoder
//! limits so that a file claiming a huge size is refused before allocating.

use std::path::Path;

use image::RgbImage;

/// Largest frame side accepted (pixels); the engine resizes frames to its input anyway.
pub const MAX_SIDE: u32 = 8192;

fn limits() -> image::Limits {
    let mut l = image::Limits::default();
    l.max_image_width = Some(MAX_SIDE);
    l.max_image_height = Some(MAX_SIDE);
    l.max_alloc = Some(512 << 20);
    l
}

/// Decodes an encoded frame (PNG, JPEG, ...); `name` is used in messages.
pub fn decode(name: &str, bytes: &[u8]) -> Result<RgbImage, String> {
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("{name}: {e}"))?;
    reader.limits(limits());
    let img = reader.decode().map_err(|e| {
        format!(
            "{name}: {e} (frames up to {MAX_SIDE}x{MAX_SIDE} in a format the image crate reads)"
        )
    })?;
    if img.width() == 0 || img.height() == 0 {
        return Err(format!(
            "{name}: the frame is empty ({}x{})",
            img.width(),
            img.height()
        ));
    }
    Ok(img.to_rgb8())
}

pub fn load(path: &Path) -> Result<RgbImage, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    decode(&path.display().to_string(), &bytes)
}

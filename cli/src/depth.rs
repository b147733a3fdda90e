//! Depth files: 16-bit grayscale PNG in millimetres (the RealSense convention, 0 = no
//! return) or safetensors with one f32 tensor `depth` of shape [height, width] in metres.

use std::path::Path;

use embodied_diffusion::geometry::DepthImage;
use embodied_diffusion::weights::TensorStore;

pub fn load(path: &Path) -> Result<DepthImage, String> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    decode(&path.display().to_string(), &ext, &bytes)
}

/// Decodes a depth file's bytes; `ext` (lower case, no dot) says which format.
pub fn decode(name: &str, ext: &str, bytes: &[u8]) -> Result<DepthImage, String> {
    match ext {
        "png" => {
            let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), image::ImageFormat::Png);
            let mut limits = image::Limits::default();
            (limits.max_image_width, limits.max_image_height) = (Some(crate::frame::MAX_SIDE), Some(crate::frame::MAX_SIDE));
            reader.limits(limits);
            let img = reader.decode().map_err(|e| format!("{name}: {e}"))?;
            match img {
                image::DynamicImage::ImageLuma16(d) => {
                    let (w, h) = d.dimensions();
                    DepthImage::from_millimetres(w as usize, h as usize, d.as_raw()).map_err(|e| e.to_string())
                }
                other => Err(format!(
                    "{name}: a depth PNG must be 16-bit grayscale in millimetres, this one is {:?} (8-bit PNGs cannot hold depth)",
                    other.color()
                )),
            }
        }
        "safetensors" => {
            let mut store = TensorStore::from_bytes(bytes, name).map_err(|e| e.to_string())?;
            let t = store.take_raw("depth").map_err(|e| e.to_string())?;
            let [h, w] = t.shape[..] else {
                return Err(format!("{name}: tensor `depth` must be [height, width], got {:?}", t.shape));
            };
            DepthImage::from_metres(w, h, t.data).map_err(|e| e.to_string())
        }
        _ => Err(format!("{name}: unknown depth format `.{ext}`; use a 16-bit PNG (millimetres) or .safetensors (tensor `depth`, f32 metres)")),
    }
}

//! Depth files: 16-bit grayscale PNG in millimetres (the RealSense convention, 0 = no
//! return) or safetensors with one f32 tensor `depth` of shape [height, width] in metres.

use std::path::Path;

use embodied_diffusion::geometry::DepthImage;
use embodied_diffusion::weights::TensorStore;

pub fn load(path: &Path) -> Result<DepthImage, String> {
    let name = path.display();
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "png" => {
            let img = image::open(path).map_err(|e| format!("{name}: {e}"))?;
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
            let mut store = TensorStore::load(path).map_err(|e| e.to_string())?;
            let t = store.take_raw("depth").map_err(|e| e.to_string())?;
            let [h, w] = t.shape[..] else {
                return Err(format!("{name}: tensor `depth` must be [height, width], got {:?}", t.shape));
            };
            DepthImage::from_metres(w, h, t.data).map_err(|e| e.to_string())
        }
        _ => Err(format!("{name}: unknown depth format `.{ext}`; use a 16-bit PNG (millimetres) or .safetensors (tensor `depth`, f32 metres)")),
    }
}

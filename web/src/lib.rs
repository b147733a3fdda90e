//! The engine in a browser: JavaScript bindings (wasm-bindgen) over the crate's async API
//! on wgpu's WebGPU backend. In a page the adapter, the device and every readback arrive
//! on the event loop, so everything here is a promise; the engine's blocking calls return
//! `Error::Blocking` there, naming the async call to use.
//!
//! From JavaScript (after `wasm-bindgen --target web`):
//!
//! ```js
//! import init, { Planner } from "./pkg/embodied_diffusion_web.js";
//! await init();
//! const planner = await Planner.create(new Uint8Array(weights));
//! const plan = await planner.plan(rgba, width, height, "ugv", [0, 0, 0.3, 0, 0.1, 0], 4, 20);
//! plan.traversability; // Float32Array, map_size x map_size
//! ```

/// The case both sides of the browser conformance test run: the browser on WebGPU, the
/// committed fixture (`tests/fixtures/`) on the native CPU backend.
pub mod fixture {
    use embodied_diffusion::{Frame, InferOptions, PixelFormat, RobotState};

    /// Random tiny-preset weights of this seed.
    pub const WEIGHTS_SEED: u32 = 7;
    pub const WIDTH: usize = 96;
    pub const HEIGHT: usize = 72;
    /// The fixture file: traversability, then each candidate's heatmap, f32 little-endian.
    pub const FILE: &str = "tests/fixtures/tiny_k2_s4.f32";

    /// An RGBA frame with structure at several scales (gradients and a bright box).
    pub fn frame_bytes() -> Vec<u8> {
        let mut bytes = Vec::with_capacity(WIDTH * HEIGHT * 4);
        for y in 0..HEIGHT {
            for x in 0..WIDTH {
                let inside = (30..60).contains(&x) && (20..44).contains(&y);
                let (r, g, b) = if inside {
                    (230, 220, 40)
                } else {
                    (
                        (x * 255 / WIDTH) as u8,
                        (y * 255 / HEIGHT) as u8,
                        ((x * y) % 251) as u8,
                    )
                };
                bytes.extend_from_slice(&[r, g, b, 255]);
            }
        }
        bytes
    }

    pub fn frame(bytes: &[u8]) -> Frame<'_> {
        Frame::new(WIDTH, HEIGHT, PixelFormat::Rgba8, WIDTH * 4, bytes)
    }

    pub fn state() -> RobotState<'static> {
        RobotState {
            pose: [0.0, 0.0, 0.3, 0.0, 0.1, 0.0],
            embodiment: "ugv",
        }
    }

    pub fn options() -> InferOptions {
        InferOptions {
            candidates: 2,
            steps: 4,
            seed: 3,
            ..Default::default()
        }
    }

    /// A prediction's maps as the fixture stores them.
    pub fn floats(traversability: &[f32], heatmaps: &[Vec<f32>]) -> Vec<f32> {
        traversability
            .iter()
            .chain(heatmaps.iter().flatten())
            .copied()
            .collect()
    }

    pub fn to_bytes(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    pub fn from_bytes(bytes: &[u8]) -> Vec<f32> {
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }
}

#[cfg(target_arch = "wasm32")]
mod bindings;
#[cfg(target_arch = "wasm32")]
pub use bindings::{Plan, Planner};

//! Run inputs as the kernels read them: a frame's bytes packed into u32 words and the
//! goal request tensor written before each inference.

use crate::error::{Error, Result};

/// Number of u32 words holding `bytes` bytes of a frame.
pub fn frame_words(bytes: usize) -> usize {
    bytes.div_ceil(4)
}

/// Packs a frame's bytes into little-endian u32 words (the layout `preprocess_frame` reads).
pub fn pack_frame(bytes: &[u8]) -> Vec<u32> {
    let mut words = Vec::new();
    pack_frame_into(bytes, &mut words);
    words
}

/// [`pack_frame`] into a reused buffer (no allocation once it has the frame's size).
pub fn pack_frame_into(bytes: &[u8], words: &mut Vec<u32>) {
    words.clear();
    words.extend(bytes.chunks(4).map(|c| {
        let mut w = [0u8; 4];
        w[..c.len()].copy_from_slice(c);
        u32::from_le_bytes(w)
    }));
}

/// Floats of the goal request tensor (see [`GoalRequest::to_floats`]).
pub const GOAL_REQUEST_FLOATS: usize = 8;
/// Indices into the goal request, as the `REQUEST_*` constants of `shaders/planning.wgsl`.
pub const REQUEST_FLAG: usize = 0;
pub const REQUEST_X: usize = 1;
pub const REQUEST_Y: usize = 2;
pub const REQUEST_START_X: usize = 3;
pub const REQUEST_START_Y: usize = 4;
pub const REQUEST_BLOB_SIGMA: usize = 5;
pub const REQUEST_START_GOAL_GAIN: usize = 6;
pub const REQUEST_TRAVERSABILITY_GAIN: usize = 7;

/// The planning kernels' run inputs, written into the plan's request tensor before each
/// inference (never part of a plan key): a robot whose start, goal or gains change every
/// frame runs one plan. Layout (`shaders/planning.wgsl`): [flag (0 none, 1 goal, 2 hint),
/// x, y, start_x, start_y, blob_sigma, start_goal_gain, traversability_gain].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalRequest {
    /// The caller's goal cell; wins over `hint`.
    pub goal: Option<[f32; 2]>,
    /// Where the caller wants to go; the goal is chosen toward it.
    pub hint: Option<[f32; 2]>,
    pub start: [f32; 2],
    /// Sigma (cells) of the Gaussian blobs of the start-goal map.
    pub blob_sigma: f32,
    /// Gains of the UNet's two conditioning channels, S_g and T: 1 as trained; 0 removes
    /// the input (the input ablations of closed-loop evaluation).
    pub start_goal_gain: f32,
    pub traversability_gain: f32,
}

impl GoalRequest {
    /// No goal or hint, both conditioning inputs on.
    pub fn new(start: [f32; 2], blob_sigma: f32) -> Self {
        GoalRequest {
            goal: None,
            hint: None,
            start,
            blob_sigma,
            start_goal_gain: 1.0,
            traversability_gain: 1.0,
        }
    }

    /// Checks the cells lie on a `map` x `map` map and the sigma and gains are usable.
    pub fn check(&self, map: usize) -> Result<()> {
        for (what, p) in [
            ("start", Some(self.start)),
            ("goal", self.goal),
            ("goal hint", self.hint),
        ] {
            if let Some([x, y]) = p {
                if !(x.is_finite()
                    && y.is_finite()
                    && (0.0..map as f32).contains(&x)
                    && (0.0..map as f32).contains(&y))
                {
                    return Err(Error::InvalidValue {
                        what: what.into(),
                        detail: format!(
                            "({x}, {y}) is outside the {map}x{map} map; give a cell with 0 <= x, y < {map}"
                        ),
                    });
                }
            }
        }
        if !(self.blob_sigma.is_finite() && self.blob_sigma > 0.0) {
            return Err(Error::InvalidValue {
                what: "blob sigma".into(),
                detail: format!("{} (need a finite sigma > 0 cells)", self.blob_sigma),
            });
        }
        for (what, g) in [
            ("start-goal gain", self.start_goal_gain),
            ("traversability gain", self.traversability_gain),
        ] {
            if !g.is_finite() {
                return Err(Error::InvalidValue {
                    what: what.into(),
                    detail: format!("{g} (need a finite gain; 1 as trained, 0 ablates)"),
                });
            }
        }
        Ok(())
    }

    pub fn to_floats(self) -> [f32; GOAL_REQUEST_FLOATS] {
        let (flag, [x, y]) = match (self.goal, self.hint) {
            (Some(g), _) => (1.0, g),
            (None, Some(h)) => (2.0, h),
            (None, None) => (0.0, [0.0; 2]),
        };
        let mut r = [0.0; GOAL_REQUEST_FLOATS];
        r[REQUEST_FLAG] = flag;
        r[REQUEST_X] = x;
        r[REQUEST_Y] = y;
        r[REQUEST_START_X] = self.start[0];
        r[REQUEST_START_Y] = self.start[1];
        r[REQUEST_BLOB_SIGMA] = self.blob_sigma;
        r[REQUEST_START_GOAL_GAIN] = self.start_goal_gain;
        r[REQUEST_TRAVERSABILITY_GAIN] = self.traversability_gain;
        r
    }
}

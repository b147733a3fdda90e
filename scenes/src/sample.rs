//! One sample of a dataset: what the dataset writes and reads back and the preview draws.

use crate::scene::Scene;

/// One sample of a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub embodiment: u8,
    pub state: [f32; 6],
    pub rgb: Vec<u8>,
    pub depth_mm: Vec<u16>,
    pub teacher: Vec<f32>,
    /// S traces, each map_size^2 (0/1).
    pub trajectories: Vec<Vec<u8>>,
    pub start: Vec<[f32; 2]>,
    pub goal: Vec<[f32; 2]>,
    /// The scene (present when generated; read back from the scenes file).
    pub scene: Option<Scene>,
    pub rejected_paths: usize,
    pub rejected_frames: usize,
}

//! Held-out metrics of the traversability head: L1 against the teacher and IoU of T > 0.5,
//! per embodiment, with the trainer's own forward pass (the engine reproduces it; see the
//! agreement test).

use std::collections::BTreeMap;

use candle_core::Tensor;
use embodied_diffusion_scenes::embodiment::EMBODIMENTS;
use serde::Serialize;

use crate::trainer::TrainData;
use crate::{Error, Model};

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TraversabilityMetrics {
    pub samples: usize,
    /// Mean |T - T_teacher|.
    pub l1: f64,
    /// |T > 0.5 and teacher > 0.5| / |T > 0.5 or teacher > 0.5|, pooled over the samples.
    pub iou: f64,
}

pub fn traversability_metrics(model: &Model, data: &TrainData, batch: usize) -> Result<BTreeMap<String, TraversabilityMetrics>, Error> {
    let (h, w) = model.config.input_size;
    let map = data.map_size;
    let mut acc: BTreeMap<String, (usize, f64, u64, u64)> = BTreeMap::new();
    for start in (0..data.len()).step_by(batch.max(1)) {
        let idx: Vec<usize> = (start..(start + batch).min(data.len())).collect();
        let b = idx.len();
        let px: Vec<f32> = idx.iter().flat_map(|&i| data.pixels[i].iter().copied()).collect();
        let st: Vec<f32> = idx
            .iter()
            .flat_map(|&i| {
                let s = &model.config.embodiments[EMBODIMENTS[data.embodiment[i] as usize]];
                (0..6).map(move |c| (data.states[i][c] - s.state_mean[c]) / s.state_std[c])
            })
            .collect();
        let pixels = Tensor::from_vec(px, (b, 3, h, w), &model.device)?;
        let state = Tensor::from_vec(st, (b, 6), &model.device)?;
        let t = model.perceive(&pixels, &state)?.student.traversability.flatten_all()?.to_vec1::<f32>()?;
        for (k, &i) in idx.iter().enumerate() {
            let e = acc.entry(EMBODIMENTS[data.embodiment[i] as usize].to_string()).or_default();
            let pred = &t[k * map * map..(k + 1) * map * map];
            e.0 += 1;
            e.1 += pred.iter().zip(&data.teacher[i]).map(|(p, q)| (p - q).abs() as f64).sum::<f64>() / (map * map) as f64;
            e.2 += pred.iter().zip(&data.teacher[i]).filter(|(p, q)| **p > 0.5 && **q > 0.5).count() as u64;
            e.3 += pred.iter().zip(&data.teacher[i]).filter(|(p, q)| **p > 0.5 || **q > 0.5).count() as u64;
        }
    }
    Ok(acc.into_iter().map(|(k, (n, l1, inter, union))| (k, TraversabilityMetrics { samples: n, l1: l1 / n as f64, iou: if union == 0 { 1.0 } else { inter as f64 / union as f64 } })).collect())
}

use crate::ops::EmbedParams;

/// CPU mirror of `shaders/embed.wgsl::vit_tokens`.
pub fn vit_tokens(p: &EmbedParams, patches: &[f32], cls: &[f32], pos: &[f32], tokens: &mut [f32]) {
    let (dim, np) = (p.dim as usize, p.patches as usize);
    let per_sample = np + 1;
    for i in 0..p.batch as usize * per_sample * dim {
        let b = i / (per_sample * dim);
        let t = (i / dim) % per_sample;
        let d = i % dim;
        let v = if t == 0 {
            cls[d]
        } else {
            patches[(b * dim + d) * np + (t - 1)]
        };
        tokens[i] = v + pos[t * dim + d];
    }
}

/// CPU mirror of `shaders/embed.wgsl::vit_patch_map`.
pub fn vit_patch_map(p: &EmbedParams, tokens: &[f32], map: &mut [f32]) {
    let (dim, np) = (p.dim as usize, p.patches as usize);
    for i in 0..p.batch as usize * dim * np {
        let b = i / (dim * np);
        let d = (i / np) % dim;
        let q = i % np;
        map[i] = tokens[(b * (np + 1) + 1 + q) * dim + d];
    }
}

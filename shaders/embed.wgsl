// Token assembly for the ViT and back:
// - vit_tokens: tokens[b, 0, :] = cls + pos[0], tokens[b, 1 + p, :] = patches[b, :, p] +
//   pos[1 + p], where patches is the NCHW output of the patch-embedding convolution (so the
//   transpose to tokens is fused here);
// - vit_patch_map: the inverse layout without the CLS token, map[b, d, p] = tokens[b, 1 + p, d],
//   the backbone's feature map for the student.

struct EmbedParams { batch: u32, dim: u32, patches: u32, _pad: u32 }

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: EmbedParams;
@group(0) @binding(1) var<storage, read> patches: array<f32>;
@group(0) @binding(2) var<storage, read> cls: array<f32>;
@group(0) @binding(3) var<storage, read> pos: array<f32>;
@group(0) @binding(4) var<storage, read_write> tokens: array<f32>;
@group(0) @binding(5) var<storage, read_write> patches_out: array<f32>;

@compute @workgroup_size(WG)
fn vit_tokens(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * WG;
    let tokens_per_sample = p.patches + 1u;
    if (i >= p.batch * tokens_per_sample * p.dim) { return; }
    let b = i / (tokens_per_sample * p.dim);
    let t = (i / p.dim) % tokens_per_sample;
    let d = i % p.dim;
    var v: f32;
    if (t == 0u) {
        v = cls[d];
    } else {
        v = patches[(b * p.dim + d) * p.patches + (t - 1u)];
    }
    tokens[i] = v + pos[t * p.dim + d];
}

@compute @workgroup_size(WG)
fn vit_patch_map(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * WG;
    if (i >= p.batch * p.dim * p.patches) { return; }
    let b = i / (p.dim * p.patches);
    let d = (i / p.patches) % p.dim;
    let q = i % p.patches;
    patches_out[i] = patches[(b * (p.patches + 1u) + 1u + q) * p.dim + d];
}

// 2-D convolution over NCHW as an implicit GEMM: per sample, out[co, pixel] =
// sum over (ci, ky, kx) of weight[co, ci, ky, kx] * input[ci, iy, ix], where the input
// patch is gathered on the fly (no materialised im2col). Epilogue, in order:
// + bias[co], + channel_add[offset + b * stride + co] (a time embedding; stride 0 broadcasts
// one row of a per-step table), + residual[b * residual_batch_stride + co, pixel] (stride 0
// broadcasts one sample, e.g. conditioning shared by all candidates), then * out_scale
// (diffusers' output_scale_factor is applied as 1 / factor).
//
// GEMM rows are output channels, columns output pixels; the tiling (WG_X, WG_Y, TM, TN,
// TILE_K) is chosen per adapter as for matmul.wgsl, each output summed over k in order.

struct Conv2dParams {
    batch: u32, in_channels: u32, in_h: u32, in_w: u32,
    out_channels: u32, out_h: u32, out_w: u32, kernel_h: u32,
    kernel_w: u32, stride: u32, pad: u32, channel_add_stride: u32,
    out_scale: f32, residual_batch_stride: u32, channel_add_offset: u32, _pad0: u32,
}

override HAS_BIAS: bool = false;
override HAS_CHANNEL_ADD: bool = false;
override HAS_RESIDUAL: bool = false;
// The kernel's size and stride as pipeline constants: the patch gather divides by them for
// every element it loads, and constant divisors compile to multiplies and shifts.
override KERNEL_H: u32 = 3u;
override KERNEL_W: u32 = 3u;
override STRIDE: u32 = 1u;

override WG_X: u32 = 16u;
override WG_Y: u32 = 16u;
override TM: u32 = 4u;
override TN: u32 = 4u;
override TILE_K: u32 = 16u;

@group(0) @binding(0) var<uniform> p: Conv2dParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> channel_add: array<f32>;
@group(0) @binding(5) var<storage, read> residual: array<f32>;
@group(0) @binding(6) var<storage, read_write> y: array<f32>;

// [TILE_K][tile + 1], padded as in matmul.wgsl.
var<workgroup> w_tile: array<f32, TILE_K * (WG_Y * TM + 1u)>;
var<workgroup> x_tile: array<f32, TILE_K * (WG_X * TN + 1u)>;

fn load_weight(co: u32, kk: u32, k_total: u32) -> f32 {
    if (co >= p.out_channels || kk >= k_total) { return 0.0; }
    return weight[co * k_total + kk];
}

fn load_patch(b: u32, kk: u32, pixel: u32, k_total: u32) -> f32 {
    if (kk >= k_total || pixel >= p.out_h * p.out_w) { return 0.0; }
    let taps = KERNEL_H * KERNEL_W;
    let ci = kk / taps;
    let r = kk % taps;
    let ky = r / KERNEL_W;
    let kx = r % KERNEL_W;
    let oy = pixel / p.out_w;
    let ox = pixel % p.out_w;
    let iy = i32(oy * STRIDE + ky) - i32(p.pad);
    let ix = i32(ox * STRIDE + kx) - i32(p.pad);
    if (iy < 0 || ix < 0 || iy >= i32(p.in_h) || ix >= i32(p.in_w)) { return 0.0; }
    return x[((b * p.in_channels + ci) * p.in_h + u32(iy)) * p.in_w + u32(ix)];
}

// Row i of this thread's block at tile offset `base` (0 past TM: folded away).
fn w_at(base: u32, i: u32) -> f32 {
    if (i < TM) { return w_tile[base + i * WG_Y]; }
    return 0.0;
}

// Columns 4q .. 4q + 3 of this thread's block (0 past TN).
fn x_quad(base: u32, q: u32) -> vec4<f32> {
    if (4u * q >= TN) { return vec4<f32>(); }
    let o = base + 4u * q * WG_X;
    return vec4<f32>(x_tile[o], x_tile[o + WG_X], x_tile[o + 2u * WG_X], x_tile[o + 3u * WG_X]);
}

@compute @workgroup_size(WG_X, WG_Y, 1)
fn conv2d(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tile_m = WG_Y * TM;
    let tile_n = WG_X * TN;
    let threads = WG_X * WG_Y;
    let b = wg.z;
    let co0 = wg.y * tile_m;
    let px0 = wg.x * tile_n;
    let k_total = p.in_channels * KERNEL_H * KERNEL_W;
    let pixels = p.out_h * p.out_w;
    let tid = lid.y * WG_X + lid.x;

    var acc: GemmBlock; // zeroed

    for (var k0 = 0u; k0 < k_total; k0 += TILE_K) {
        // Weights are contiguous along k, the input along pixels: load along each.
        for (var idx = tid; idx < TILE_K * tile_m; idx += threads) {
            let kk = idx % TILE_K;
            let mm = idx / TILE_K;
            w_tile[kk * (tile_m + 1u) + mm] = load_weight(co0 + mm, k0 + kk, k_total);
        }
        for (var idx = tid; idx < TILE_K * tile_n; idx += threads) {
            let kk = idx / tile_n;
            let nn = idx % tile_n;
            x_tile[kk * (tile_n + 1u) + nn] = load_patch(b, k0 + kk, px0 + nn, k_total);
        }
        workgroupBarrier();
        for (var kk = 0u; kk < TILE_K; kk++) {
            let ab = kk * (tile_m + 1u) + lid.y;
            let bb = kk * (tile_n + 1u) + lid.x;
            gemm_block_step(&acc, TM, TN == 8u,
                w_at(ab, 0u), w_at(ab, 1u), w_at(ab, 2u), w_at(ab, 3u), w_at(ab, 4u), w_at(ab, 5u), w_at(ab, 6u), w_at(ab, 7u),
                x_quad(bb, 0u), x_quad(bb, 1u));
        }
        workgroupBarrier();
    }

    for (var i = 0u; i < TM; i++) {
        let co = co0 + lid.y + i * WG_Y;
        if (co >= p.out_channels) { continue; }
        for (var j = 0u; j < TN; j++) {
            let px = px0 + lid.x + j * WG_X;
            if (px >= pixels) { continue; }
            var v = gemm_block_value(&acc, i, j);
            if (HAS_BIAS) { v += bias[co]; }
            if (HAS_CHANNEL_ADD) { v += channel_add[p.channel_add_offset + b * p.channel_add_stride + co]; }
            let out_index = (b * p.out_channels + co) * pixels + px;
            if (HAS_RESIDUAL) { v += residual[b * p.residual_batch_stride + co * pixels + px]; }
            y[out_index] = v * p.out_scale;
        }
    }
}

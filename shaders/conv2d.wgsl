// 2-D convolution over NCHW as an implicit GEMM: per sample, out[co, pixel] =
// sum over (ci, ky, kx) of weight[co, ci, ky, kx] * input[ci, iy, ix], where the input
// patch is gathered on the fly (no materialised im2col). Epilogue, in order:
// + bias[co], + channel_add[offset + b * stride + co] (a time embedding; stride 0 broadcasts
// one row of a per-step table), + residual[b * residual_batch_stride + co, pixel] (stride 0
// broadcasts one sample, e.g. conditioning shared by all candidates), then * out_scale
// (diffusers' output_scale_factor is applied as 1 / factor).

struct Conv2dParams {
    batch: u32, in_channels: u32, in_h: u32, in_w: u32,
    out_channels: u32, out_h: u32, out_w: u32, kernel_h: u32,
    kernel_w: u32, stride: u32, pad: u32, channel_add_stride: u32,
    out_scale: f32, residual_batch_stride: u32, channel_add_offset: u32, _pad0: u32,
}

override HAS_BIAS: bool = false;
override HAS_CHANNEL_ADD: bool = false;
override HAS_RESIDUAL: bool = false;

const TILE_M: u32 = 64u;
const TILE_N: u32 = 64u;
const TILE_K: u32 = 16u;

@group(0) @binding(0) var<uniform> p: Conv2dParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> channel_add: array<f32>;
@group(0) @binding(5) var<storage, read> residual: array<f32>;
@group(0) @binding(6) var<storage, read_write> y: array<f32>;

var<workgroup> w_tile: array<f32, 1024>; // [TILE_K][TILE_M]
var<workgroup> x_tile: array<f32, 1024>; // [TILE_K][TILE_N]

fn load_weight(co: u32, kk: u32, k_total: u32) -> f32 {
    if (co >= p.out_channels || kk >= k_total) { return 0.0; }
    return weight[co * k_total + kk];
}

fn load_patch(b: u32, kk: u32, pixel: u32, k_total: u32) -> f32 {
    if (kk >= k_total || pixel >= p.out_h * p.out_w) { return 0.0; }
    let taps = p.kernel_h * p.kernel_w;
    let ci = kk / taps;
    let r = kk % taps;
    let ky = r / p.kernel_w;
    let kx = r % p.kernel_w;
    let oy = pixel / p.out_w;
    let ox = pixel % p.out_w;
    let iy = i32(oy * p.stride + ky) - i32(p.pad);
    let ix = i32(ox * p.stride + kx) - i32(p.pad);
    if (iy < 0 || ix < 0 || iy >= i32(p.in_h) || ix >= i32(p.in_w)) { return 0.0; }
    return x[((b * p.in_channels + ci) * p.in_h + u32(iy)) * p.in_w + u32(ix)];
}

@compute @workgroup_size(16, 16, 1)
fn conv2d(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let b = wg.z;
    let co0 = wg.y * TILE_M;
    let px0 = wg.x * TILE_N;
    let k_total = p.in_channels * p.kernel_h * p.kernel_w;
    let pixels = p.out_h * p.out_w;
    let tid = lid.y * 16u + lid.x;

    var acc: array<f32, 16>;
    for (var i = 0u; i < 16u; i++) { acc[i] = 0.0; }

    for (var k0 = 0u; k0 < k_total; k0 += TILE_K) {
        for (var e = 0u; e < 4u; e++) {
            let idx = tid + e * 256u;
            let kk = idx / TILE_M;
            let col = idx % TILE_M;
            w_tile[idx] = load_weight(co0 + col, k0 + kk, k_total);
            x_tile[idx] = load_patch(b, k0 + kk, px0 + col, k_total);
        }
        workgroupBarrier();
        for (var kk = 0u; kk < TILE_K; kk++) {
            var wv: array<f32, 4>;
            var xv: array<f32, 4>;
            for (var i = 0u; i < 4u; i++) {
                wv[i] = w_tile[kk * TILE_M + lid.y * 4u + i];
                xv[i] = x_tile[kk * TILE_N + lid.x * 4u + i];
            }
            for (var i = 0u; i < 4u; i++) {
                for (var j = 0u; j < 4u; j++) {
                    acc[i * 4u + j] = fma(wv[i], xv[j], acc[i * 4u + j]);
                }
            }
        }
        workgroupBarrier();
    }

    for (var i = 0u; i < 4u; i++) {
        let co = co0 + lid.y * 4u + i;
        if (co >= p.out_channels) { continue; }
        for (var j = 0u; j < 4u; j++) {
            let px = px0 + lid.x * 4u + j;
            if (px >= pixels) { continue; }
            var v = acc[i * 4u + j];
            if (HAS_BIAS) { v += bias[co]; }
            if (HAS_CHANNEL_ADD) { v += channel_add[p.channel_add_offset + b * p.channel_add_stride + co]; }
            let out_index = (b * p.out_channels + co) * pixels + px;
            if (HAS_RESIDUAL) { v += residual[b * p.residual_batch_stride + co * pixels + px]; }
            y[out_index] = v * p.out_scale;
        }
    }
}

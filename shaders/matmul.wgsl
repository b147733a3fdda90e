// Batched matmul C = epilogue(alpha * op(A) op(B)) with either operand transposed and
// either broadcast (batch stride 0). op(A) is M x K, op(B) is K x N. Epilogue, in order:
// + bias[n] (or bias[m] with BIAS_PER_ROW), activation,
// then residual[m, n] + scale[n] * value (LayerScale) when a residual is bound.
//
// Tiling is chosen per adapter at plan build (`gpu::tuning`): WG_X x WG_Y threads, each
// owning TM x TN outputs strided by the workgroup size (so that neighbouring threads read
// neighbouring tile entries and write neighbouring outputs); tiles of (WG_Y TM) x (WG_X TN),
// TILE_K deep. Each output sums over k in order, whatever the tiling: one CPU mirror.

struct MatmulParams {
    m: u32, n: u32, k: u32, batch: u32,
    lda: u32, ldb: u32, ldc: u32, ldr: u32,
    a_batch_stride: u32, b_batch_stride: u32, c_batch_stride: u32, r_batch_stride: u32,
    alpha: f32, _pad0: u32, _pad1: u32, _pad2: u32,
}

override TRANS_A: bool = false;
override TRANS_B: bool = false;
override ACT: u32 = 0u;
override HAS_BIAS: bool = false;
override BIAS_PER_ROW: bool = false;
override HAS_RESIDUAL: bool = false;
override HAS_SCALE: bool = false;

override WG_X: u32 = 16u;
override WG_Y: u32 = 16u;
override TM: u32 = 4u;
override TN: u32 = 4u;
override TILE_K: u32 = 16u;

@group(0) @binding(0) var<uniform> p: MatmulParams;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> scale: array<f32>;
@group(0) @binding(5) var<storage, read> residual: array<f32>;
@group(0) @binding(6) var<storage, read_write> c: array<f32>;

// [TILE_K][tile + 1]: the pad keeps k-major stores (below) off a single bank.
var<workgroup> a_tile: array<f32, TILE_K * (WG_Y * TM + 1u)>;
var<workgroup> b_tile: array<f32, TILE_K * (WG_X * TN + 1u)>;

fn load_a(base: u32, row: u32, col: u32) -> f32 {
    if (row >= p.m || col >= p.k) { return 0.0; }
    if (TRANS_A) { return a[base + col * p.lda + row]; }
    return a[base + row * p.lda + col];
}

fn load_b(base: u32, row: u32, col: u32) -> f32 {
    if (row >= p.k || col >= p.n) { return 0.0; }
    if (TRANS_B) { return b[base + col * p.ldb + row]; }
    return b[base + row * p.ldb + col];
}

// Row i of this thread's block at tile offset `base` (0 past TM: folded away).
fn a_at(base: u32, i: u32) -> f32 {
    if (i < TM) { return a_tile[base + i * WG_Y]; }
    return 0.0;
}

// Columns 4q .. 4q + 3 of this thread's block (0 past TN).
fn b_quad(base: u32, q: u32) -> vec4<f32> {
    if (4u * q >= TN) { return vec4<f32>(); }
    let o = base + 4u * q * WG_X;
    return vec4<f32>(b_tile[o], b_tile[o + WG_X], b_tile[o + 2u * WG_X], b_tile[o + 3u * WG_X]);
}

@compute @workgroup_size(WG_X, WG_Y, 1)
fn matmul(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tile_m = WG_Y * TM;
    let tile_n = WG_X * TN;
    let threads = WG_X * WG_Y;
    let batch = wg.z;
    let row0 = wg.y * tile_m;
    let col0 = wg.x * tile_n;
    let a_base = batch * p.a_batch_stride;
    let b_base = batch * p.b_batch_stride;
    let tid = lid.y * WG_X + lid.x;

    var acc: GemmBlock; // zeroed

    for (var k0 = 0u; k0 < p.k; k0 += TILE_K) {
        // Neighbouring threads load along each operand's contiguous dimension.
        for (var idx = tid; idx < TILE_K * tile_m; idx += threads) {
            var kk = idx / tile_m;
            var mm = idx % tile_m;
            if (!TRANS_A) { kk = idx % TILE_K; mm = idx / TILE_K; }
            a_tile[kk * (tile_m + 1u) + mm] = load_a(a_base, row0 + mm, k0 + kk);
        }
        for (var idx = tid; idx < TILE_K * tile_n; idx += threads) {
            var kk = idx / tile_n;
            var nn = idx % tile_n;
            if (TRANS_B) { kk = idx % TILE_K; nn = idx / TILE_K; }
            b_tile[kk * (tile_n + 1u) + nn] = load_b(b_base, k0 + kk, col0 + nn);
        }
        workgroupBarrier();
        for (var kk = 0u; kk < TILE_K; kk++) {
            let ab = kk * (tile_m + 1u) + lid.y;
            let bb = kk * (tile_n + 1u) + lid.x;
            gemm_block_step(&acc, TM, TN == 8u,
                a_at(ab, 0u), a_at(ab, 1u), a_at(ab, 2u), a_at(ab, 3u), a_at(ab, 4u), a_at(ab, 5u), a_at(ab, 6u), a_at(ab, 7u),
                b_quad(bb, 0u), b_quad(bb, 1u));
        }
        workgroupBarrier();
    }

    for (var i = 0u; i < TM; i++) {
        let row = row0 + lid.y + i * WG_Y;
        if (row >= p.m) { continue; }
        for (var j = 0u; j < TN; j++) {
            let col = col0 + lid.x + j * WG_X;
            if (col >= p.n) { continue; }
            var v = p.alpha * gemm_block_value(&acc, i, j);
            if (HAS_BIAS) { v += bias[select(col, row, BIAS_PER_ROW)]; }
            v = activate(v, ACT);
            if (HAS_RESIDUAL) {
                var s = 1.0;
                if (HAS_SCALE) { s = scale[col]; }
                v = residual[batch * p.r_batch_stride + row * p.ldr + col] + s * v;
            }
            c[batch * p.c_batch_stride + row * p.ldc + col] = v;
        }
    }
}

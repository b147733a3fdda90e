// Batched matmul C = epilogue(alpha * op(A) op(B)) with either operand transposed and
// either broadcast (batch stride 0). op(A) is M x K, op(B) is K x N. Epilogue, in order:
// + bias[n] (or bias[m] with BIAS_PER_ROW), activation,
// then residual[m, n] + scale[n] * value (LayerScale) when a residual is bound.
// Tiles of TILE_M x TILE_N per workgroup, TILE_K deep; each thread owns a 4x4 block.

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

const TILE_M: u32 = 64u;
const TILE_N: u32 = 64u;
const TILE_K: u32 = 16u;

@group(0) @binding(0) var<uniform> p: MatmulParams;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read> scale: array<f32>;
@group(0) @binding(5) var<storage, read> residual: array<f32>;
@group(0) @binding(6) var<storage, read_write> c: array<f32>;

var<workgroup> a_tile: array<f32, 1024>; // [TILE_K][TILE_M]
var<workgroup> b_tile: array<f32, 1024>; // [TILE_K][TILE_N]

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

@compute @workgroup_size(16, 16, 1)
fn matmul(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let batch = wg.z;
    let row0 = wg.y * TILE_M;
    let col0 = wg.x * TILE_N;
    let a_base = batch * p.a_batch_stride;
    let b_base = batch * p.b_batch_stride;
    let tid = lid.y * 16u + lid.x;

    var acc: array<f32, 16>;
    for (var i = 0u; i < 16u; i++) { acc[i] = 0.0; }

    for (var k0 = 0u; k0 < p.k; k0 += TILE_K) {
        // 256 threads load 1024 elements of each tile, 4 apiece.
        for (var e = 0u; e < 4u; e++) {
            let idx = tid + e * 256u;
            let kk = idx / TILE_M;
            let mm = idx % TILE_M;
            a_tile[idx] = load_a(a_base, row0 + mm, k0 + kk);
            let nn = idx % TILE_N;
            b_tile[idx] = load_b(b_base, k0 + kk, col0 + nn);
        }
        workgroupBarrier();
        for (var kk = 0u; kk < TILE_K; kk++) {
            var av: array<f32, 4>;
            var bv: array<f32, 4>;
            for (var i = 0u; i < 4u; i++) {
                av[i] = a_tile[kk * TILE_M + lid.y * 4u + i];
                bv[i] = b_tile[kk * TILE_N + lid.x * 4u + i];
            }
            for (var i = 0u; i < 4u; i++) {
                for (var j = 0u; j < 4u; j++) {
                    acc[i * 4u + j] = fma(av[i], bv[j], acc[i * 4u + j]);
                }
            }
        }
        workgroupBarrier();
    }

    for (var i = 0u; i < 4u; i++) {
        let row = row0 + lid.y * 4u + i;
        if (row >= p.m) { continue; }
        for (var j = 0u; j < 4u; j++) {
            let col = col0 + lid.x * 4u + j;
            if (col >= p.n) { continue; }
            var v = p.alpha * acc[i * 4u + j];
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

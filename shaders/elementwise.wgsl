// Elementwise ops, one thread per output element:
// - unary: y = act(x) (GELU exact erf, SiLU, sigmoid);
// - binary: y = a op b[i % b_len] (add or mul; b broadcasts when shorter);
// - geglu: diffusers' GEGLU, x = [hidden, gate] on the last dim, y = hidden * gelu(gate);
// - concat_channels: NCHW a [B, Ca, HW] and b [B, Cb, HW] -> [B, Ca + Cb, HW];
// - film: a [B, C, HW] -> a * (1 + gamma[b, c]) + beta[b, c], with b = [B, 2C] (gamma, beta);
// - transpose: a [B, R, C] -> [B, C, R] (NCHW <-> tokens).

struct ElementwiseParams {
    n: u32, b_len: u32, width: u32, hw: u32,
    channels_a: u32, channels_b: u32, rows: u32, _pad1: u32,
}

override WG: u32 = 256u;
override ACT: u32 = 0u;
override BINARY_MUL: bool = false;

@group(0) @binding(0) var<uniform> p: ElementwiseParams;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

fn flat_index(gid: vec3<u32>) -> u32 { return gid.x + gid.y * 65535u * WG; }

@compute @workgroup_size(WG)
fn unary(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    if (i >= p.n) { return; }
    y[i] = activate(a[i], ACT);
}

@compute @workgroup_size(WG)
fn binary(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    if (i >= p.n) { return; }
    let rhs = b[i % p.b_len];
    if (BINARY_MUL) { y[i] = a[i] * rhs; } else { y[i] = a[i] + rhs; }
}

@compute @workgroup_size(WG)
fn geglu(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    if (i >= p.n) { return; }
    let row = i / p.width;
    let col = i % p.width;
    let base = row * 2u * p.width;
    y[i] = a[base + col] * gelu_erf(a[base + p.width + col]);
}

@compute @workgroup_size(WG)
fn concat_channels(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    if (i >= p.n) { return; }
    let channels = p.channels_a + p.channels_b;
    let s = i / (channels * p.hw);
    let c = (i / p.hw) % channels;
    let px = i % p.hw;
    if (c < p.channels_a) {
        y[i] = a[(s * p.channels_a + c) * p.hw + px];
    } else {
        y[i] = b[(s * p.channels_b + (c - p.channels_a)) * p.hw + px];
    }
}

@compute @workgroup_size(WG)
fn film(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    if (i >= p.n) { return; }
    let c = (i / p.hw) % p.channels_a;
    let s = i / (p.hw * p.channels_a);
    let f = s * 2u * p.channels_a + c;
    y[i] = a[i] * (1.0 + b[f]) + b[f + p.channels_a];
}

@compute @workgroup_size(WG)
fn transpose(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    if (i >= p.n) { return; }
    // Output [B, C, R]: i = (s * C + c) * R + r, reading a[(s * R + r) * C + c].
    let r = i % p.rows;
    let c = (i / p.rows) % p.width;
    let s = i / (p.rows * p.width);
    y[i] = a[(s * p.rows + r) * p.width + c];
}

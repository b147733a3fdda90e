// Resampling over NCHW planes, with PyTorch's `interpolate` semantics:
// - resize_nearest: mode="nearest" (src = floor(dst * in / out)), covers Upsample2D's x2;
// - resize_bicubic: mode="bicubic", align_corners=False, A = -0.75, borders clamped;
// - preprocess_frame: a frame's bytes packed in u32 words (RGB8, BGR8, RGBA8 or BGRA8, any
//   row stride) -> bilinear (align_corners=False) resize ->
//   (v / 255 - mean) / std, NCHW float, the backbone's input.
// One thread per output element.

struct ResampleParams {
    planes: u32, in_h: u32, in_w: u32, out_h: u32,
    out_w: u32, row_stride: u32, pixel_bytes: u32, blue_first: u32,
    mean: vec4<f32>,
    inv_std: vec4<f32>,
}

override WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: ResampleParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(3) var<storage, read> rgb: array<u32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

fn flat_index(gid: vec3<u32>) -> u32 { return gid.x + gid.y * 65535u * WG; }

@compute @workgroup_size(WG)
fn resize_nearest(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    let per_plane = p.out_h * p.out_w;
    if (i >= p.planes * per_plane) { return; }
    let plane = i / per_plane;
    let oy = (i % per_plane) / p.out_w;
    let ox = i % p.out_w;
    let sy = min(u32(floor(f32(oy) * (f32(p.in_h) / f32(p.out_h)))), p.in_h - 1u);
    let sx = min(u32(floor(f32(ox) * (f32(p.in_w) / f32(p.out_w)))), p.in_w - 1u);
    y[i] = x[(plane * p.in_h + sy) * p.in_w + sx];
}

const CUBIC_A: f32 = -0.75;

fn cubic_inner(t: f32) -> f32 { return ((CUBIC_A + 2.0) * t - (CUBIC_A + 3.0)) * t * t + 1.0; }
fn cubic_outer(t: f32) -> f32 { return ((CUBIC_A * t - 5.0 * CUBIC_A) * t + 8.0 * CUBIC_A) * t - 4.0 * CUBIC_A; }

fn cubic_weights(t: f32) -> vec4<f32> {
    return vec4<f32>(cubic_outer(t + 1.0), cubic_inner(t), cubic_inner(1.0 - t), cubic_outer(2.0 - t));
}

fn bicubic_tap(plane: u32, yy: i32, xx: i32) -> f32 {
    let cy = u32(clamp(yy, 0, i32(p.in_h) - 1));
    let cx = u32(clamp(xx, 0, i32(p.in_w) - 1));
    return x[(plane * p.in_h + cy) * p.in_w + cx];
}

@compute @workgroup_size(WG)
fn resize_bicubic(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    let per_plane = p.out_h * p.out_w;
    if (i >= p.planes * per_plane) { return; }
    let plane = i / per_plane;
    let oy = (i % per_plane) / p.out_w;
    let ox = i % p.out_w;
    let real_y = (f32(p.in_h) / f32(p.out_h)) * (f32(oy) + 0.5) - 0.5;
    let real_x = (f32(p.in_w) / f32(p.out_w)) * (f32(ox) + 0.5) - 0.5;
    let iy = i32(floor(real_y));
    let ix = i32(floor(real_x));
    let wy = cubic_weights(real_y - f32(iy));
    let wx = cubic_weights(real_x - f32(ix));
    var rows: vec4<f32>;
    for (var r = 0; r < 4; r++) {
        let yy = iy - 1 + r;
        rows[r] = bicubic_tap(plane, yy, ix - 1) * wx[0] + bicubic_tap(plane, yy, ix) * wx[1]
            + bicubic_tap(plane, yy, ix + 1) * wx[2] + bicubic_tap(plane, yy, ix + 2) * wx[3];
    }
    y[i] = rows[0] * wy[0] + rows[1] * wy[1] + rows[2] * wy[2] + rows[3] * wy[3];
}

fn frame_byte(index: u32) -> f32 {
    return f32((rgb[index / 4u] >> (8u * (index % 4u))) & 0xffu);
}

// Byte of channel c (0 red, 1 green, 2 blue) of pixel (x, y): rows row_stride bytes apart,
// pixels pixel_bytes apart (3 or 4), blue first in BGR8 / BGRA8.
fn pixel_byte(x: u32, y: u32, c: u32) -> f32 {
    let channel = select(c, 2u - c, p.blue_first == 1u);
    return frame_byte(y * p.row_stride + x * p.pixel_bytes + channel);
}

// Source coordinate of bilinear resampling, align_corners=False, clamped at 0 as PyTorch does.
fn linear_source(dst: u32, in_size: u32, out_size: u32) -> f32 {
    return max((f32(in_size) / f32(out_size)) * (f32(dst) + 0.5) - 0.5, 0.0);
}

@compute @workgroup_size(WG)
fn preprocess_frame(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat_index(gid);
    let per_plane = p.out_h * p.out_w;
    if (i >= 3u * per_plane) { return; }
    let c = i / per_plane;
    let oy = (i % per_plane) / p.out_w;
    let ox = i % p.out_w;
    let sy = linear_source(oy, p.in_h, p.out_h);
    let sx = linear_source(ox, p.in_w, p.out_w);
    let y0 = min(u32(sy), p.in_h - 1u);
    let x0 = min(u32(sx), p.in_w - 1u);
    let y1 = min(y0 + 1u, p.in_h - 1u);
    let x1 = min(x0 + 1u, p.in_w - 1u);
    let ly = sy - f32(y0);
    let lx = sx - f32(x0);
    let v00 = pixel_byte(x0, y0, c);
    let v01 = pixel_byte(x1, y0, c);
    let v10 = pixel_byte(x0, y1, c);
    let v11 = pixel_byte(x1, y1, c);
    let v = (1.0 - ly) * ((1.0 - lx) * v00 + lx * v01) + ly * ((1.0 - lx) * v10 + lx * v11);
    y[i] = (v / 255.0 - p.mean[c]) * p.inv_std[c];
}

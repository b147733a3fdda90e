//! The uniform parameter blocks the kernels read, laid out as the WGSL structs of the same
//! name (`shaders/*.wgsl`); `tests::every_uniform_block_matches_its_wgsl_struct` checks each
//! pair's size and offsets with naga's reflection.

use bytemuck::{Pod, Zeroable};

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct MatmulParams {
    pub m: u32,
    pub n: u32,
    pub k: u32,
    pub batch: u32,
    pub lda: u32,
    pub ldb: u32,
    pub ldc: u32,
    pub ldr: u32,
    pub a_batch_stride: u32,
    pub b_batch_stride: u32,
    pub c_batch_stride: u32,
    pub r_batch_stride: u32,
    pub alpha: f32,
    pub _pad: [u32; 3],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct NormParams {
    pub batch: u32,
    pub channels: u32,
    pub hw: u32,
    pub groups: u32,
    pub eps: f32,
    pub film_stride: u32,
    pub film_beta_offset: u32,
    pub _pad: u32,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct AttentionParams {
    pub batch: u32,
    pub heads: u32,
    pub q_len: u32,
    pub kv_len: u32,
    pub head_dim: u32,
    pub scale: f32,
    pub keys_per_split: u32,
    pub splits: u32,
    pub q_offset: u32,
    pub q_row_stride: u32,
    pub q_batch_stride: u32,
    pub _pad1: u32,
    pub k_offset: u32,
    pub k_row_stride: u32,
    pub k_batch_stride: u32,
    pub _pad2: u32,
    pub v_offset: u32,
    pub v_row_stride: u32,
    pub v_batch_stride: u32,
    pub _pad3: u32,
    pub o_offset: u32,
    pub o_row_stride: u32,
    pub o_batch_stride: u32,
    pub _pad4: u32,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct Conv2dParams {
    pub batch: u32,
    pub in_channels: u32,
    pub in_h: u32,
    pub in_w: u32,
    pub out_channels: u32,
    pub out_h: u32,
    pub out_w: u32,
    pub kernel_h: u32,
    pub kernel_w: u32,
    pub stride: u32,
    pub pad: u32,
    pub channel_add_stride: u32,
    pub out_scale: f32,
    pub residual_batch_stride: u32,
    pub channel_add_offset: u32,
    pub _pad: u32,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct ResampleParams {
    pub planes: u32,
    pub in_h: u32,
    pub in_w: u32,
    pub out_h: u32,
    pub out_w: u32,
    /// Frame preprocessing only: bytes per row, bytes per pixel, 1 when blue comes first.
    pub row_stride: u32,
    pub pixel_bytes: u32,
    pub blue_first: u32,
    pub mean: [f32; 4],
    pub inv_std: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct ElementwiseParams {
    pub n: u32,
    pub b_len: u32,
    pub width: u32,
    pub hw: u32,
    pub channels_a: u32,
    pub channels_b: u32,
    pub rows: u32,
    pub _pad: u32,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct EmbedParams {
    pub batch: u32,
    pub dim: u32,
    pub patches: u32,
    pub _pad: u32,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct ReduceParams {
    pub maps: u32,
    pub height: u32,
    pub width: u32,
    pub inv_temperature: f32,
}

/// Parameters of the device-limit kernels (`shaders/peak.wgsl`); `n` and `x_len` count vec4s.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct PeakParams {
    pub n: u32,
    pub iterations: u32,
    pub x_len: u32,
    pub _pad: u32,
}

/// One sampler step as affine coefficients (see `shaders/sampler.wgsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default, PartialEq)]
pub struct StepCoefficients {
    pub x0_from_x: f32,
    pub x0_from_model: f32,
    pub clip: f32,
    pub c_x0: f32,
    pub c_x: f32,
    pub c_model: f32,
    pub sigma: f32,
    pub _pad: f32,
}

/// Floats per [`StepCoefficients`] row in a coefficient table tensor [steps, 8].
pub const STEP_COEFFICIENT_FLOATS: usize = 8;

/// The data of a coefficient table tensor [steps, 8].
pub fn coefficient_table(steps: &[StepCoefficients]) -> Vec<f32> {
    bytemuck::cast_slice(steps).to_vec()
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, Default)]
pub struct SamplerParams {
    pub n: u32,
    pub step: u32,
    pub model_offset: u32,
    pub noise_offset: u32,
    pub noise_stream: u32,
    pub _pad: [u32; 3],
}

/// Parameters of goal selection and the start-goal map (`shaders/planning.wgsl`), in cells:
/// what a plan fixes. What changes per inference (the start, the caller's goal, the blob
/// sigma, the conditioning gains) is the run input [`crate::ops::GoalRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, PartialEq)]
pub struct GoalParams {
    pub width: u32,
    pub height: u32,
    pub smooth_radius: u32,
    /// Cells fewer than this many rows ahead of the start are never picked as the goal.
    pub exclude_radius: f32,
    /// Weight of forward distance in the goal score: smoothed_T * (1 - w + w * ahead /
    /// start_y), ahead = start_y - y (see `cpu::planning::goal_score`).
    pub distance_weight: f32,
    /// Sigma (cells) of the Gaussian weight around a caller's goal hint.
    pub hint_sigma: f32,
    /// A goal the planner chooses itself lies on the robot's own floor: cells with T at
    /// least this, 4-connected to the traversable cells near the start (0: anywhere).
    pub floor_threshold: f32,
    /// Cells (rows behind and columns beside the start) whose traversable cells seed the
    /// robot's floor.
    pub floor_seed_radius: u32,
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::mem::{offset_of, size_of};

    use super::*;

    /// A Rust block's name, size and named fields (offset by `offset_of!`).
    struct RustLayout {
        name: &'static str,
        size: usize,
        fields: Vec<(&'static str, usize)>,
    }

    macro_rules! layout {
        ($t:ident { $($f:ident),* $(,)? }) => {
            RustLayout {
                name: stringify!($t),
                size: size_of::<$t>(),
                fields: vec![$((stringify!($f), offset_of!($t, $f))),*],
            }
        };
    }

    /// Every host-written block; padding fields are left out (only their effect on the
    /// offsets and the size is checked).
    fn rust_layouts() -> Vec<RustLayout> {
        vec![
            layout!(MatmulParams {
                m,
                n,
                k,
                batch,
                lda,
                ldb,
                ldc,
                ldr,
                a_batch_stride,
                b_batch_stride,
                c_batch_stride,
                r_batch_stride,
                alpha,
            }),
            layout!(NormParams {
                batch,
                channels,
                hw,
                groups,
                eps,
                film_stride,
                film_beta_offset
            }),
            layout!(AttentionParams {
                batch,
                heads,
                q_len,
                kv_len,
                head_dim,
                scale,
                keys_per_split,
                splits,
                q_offset,
                q_row_stride,
                q_batch_stride,
                k_offset,
                k_row_stride,
                k_batch_stride,
                v_offset,
                v_row_stride,
                v_batch_stride,
                o_offset,
                o_row_stride,
                o_batch_stride,
            }),
            layout!(Conv2dParams {
                batch,
                in_channels,
                in_h,
                in_w,
                out_channels,
                out_h,
                out_w,
                kernel_h,
                kernel_w,
                stride,
                pad,
                channel_add_stride,
                out_scale,
                residual_batch_stride,
                channel_add_offset,
            }),
            layout!(ResampleParams {
                planes,
                in_h,
                in_w,
                out_h,
                out_w,
                row_stride,
                pixel_bytes,
                blue_first,
                mean,
                inv_std
            }),
            layout!(ElementwiseParams {
                n,
                b_len,
                width,
                hw,
                channels_a,
                channels_b,
                rows
            }),
            layout!(EmbedParams {
                batch,
                dim,
                patches
            }),
            layout!(ReduceParams {
                maps,
                height,
                width,
                inv_temperature
            }),
            layout!(PeakParams {
                n,
                iterations,
                x_len
            }),
            layout!(StepCoefficients {
                x0_from_x,
                x0_from_model,
                clip,
                c_x0,
                c_x,
                c_model,
                sigma
            }),
            layout!(SamplerParams {
                n,
                step,
                model_offset,
                noise_offset,
                noise_stream
            }),
            layout!(GoalParams {
                width,
                height,
                smooth_radius,
                exclude_radius,
                distance_weight,
                hint_sigma,
                floor_threshold,
                floor_seed_radius,
            }),
        ]
    }

    /// (size, members as (name, offset)) of every struct that a shader family binds as a
    /// uniform or storage buffer (directly or as an array's element), by struct name.
    fn wgsl_layouts() -> BTreeMap<String, (u32, Vec<(String, u32)>)> {
        let mut out = BTreeMap::new();
        for (family, _) in crate::shaders::FAMILIES {
            let module = crate::shaders::validate(family).unwrap();
            for (_, var) in module.global_variables.iter() {
                if !matches!(
                    var.space,
                    naga::AddressSpace::Uniform | naga::AddressSpace::Storage { .. }
                ) {
                    continue;
                }
                let mut ty = &module.types[var.ty];
                if let naga::TypeInner::Array { base, .. } = ty.inner {
                    ty = &module.types[base];
                }
                if let naga::TypeInner::Struct { members, span } = &ty.inner {
                    let name = ty.name.clone().unwrap_or_default();
                    let members = members
                        .iter()
                        .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
                        .collect();
                    out.insert(name, (*span, members));
                }
            }
        }
        out
    }

    #[test]
    fn every_uniform_block_matches_its_wgsl_struct() {
        let wgsl = wgsl_layouts();
        let rust = rust_layouts();
        for (name, (span, members)) in &wgsl {
            let r = rust.iter().find(|r| r.name == name).unwrap_or_else(|| {
                panic!("shaders bind struct {name}, which has no host layout in uniforms.rs")
            });
            assert_eq!(r.size, *span as usize, "{name}: size (Rust vs WGSL)");
            let named: Vec<(&str, usize)> = members
                .iter()
                .filter(|(m, _)| !m.starts_with('_'))
                .map(|(m, o)| (m.as_str(), *o as usize))
                .collect();
            assert_eq!(r.fields, named, "{name}: fields and offsets (Rust vs WGSL)");
        }
        for r in &rust {
            assert!(
                wgsl.contains_key(r.name),
                "{} is not bound by any shader",
                r.name
            );
        }
    }
}

//! The student: adapter, state encoder, FiLM and state-modulated decoder. Specification
//! (names, shapes, computation): `STUDENT.md` beside this file.

use serde_json::{json, Value};

use super::config::Json;
use crate::error::{Error, Result};
use crate::ops::{Activation, Backend, Conv2dDesc};
use crate::weights::{HostTensor, TensorStore};

/// Width of the state vector (x, y, z, roll, pitch, yaw).
pub const STATE_DIM: usize = 6;

#[derive(Debug, Clone, PartialEq)]
pub struct StudentConfig {
    pub channels: usize,
    pub state_dim: usize,
    pub adapter_blocks: usize,
    pub decoder_channels: Vec<usize>,
    pub norm_groups: usize,
    pub norm_eps: f32,
    pub map_size: usize,
}

impl StudentConfig {
    pub fn tiny() -> Self {
        StudentConfig {
            channels: 64,
            state_dim: 64,
            adapter_blocks: 2,
            decoder_channels: vec![32, 16, 16],
            norm_groups: 8,
            norm_eps: 1e-5,
            map_size: 64,
        }
    }

    pub fn paper() -> Self {
        StudentConfig {
            channels: 128,
            state_dim: 128,
            adapter_blocks: 2,
            decoder_channels: vec![64, 32],
            norm_groups: 8,
            norm_eps: 1e-5,
            map_size: 64,
        }
    }

    pub fn from_json(v: &Value) -> Result<Self> {
        let j = Json::new("student config", v)?;
        let decoder_channels: Vec<usize> = serde_json::from_value(v["decoder_channels"].clone())
            .map_err(|_| Error::Format {
                file: "student config".into(),
                detail: "decoder_channels must be a list of integers".into(),
            })?;
        Ok(StudentConfig {
            channels: j.usize("channels")?,
            state_dim: j.usize("state_dim")?,
            adapter_blocks: j.usize_or("adapter_blocks", 1)?,
            decoder_channels,
            norm_groups: j.usize_or("norm_groups", 8)?,
            norm_eps: j.f32_or("norm_eps", 1e-5)?,
            map_size: j.usize_or("map_size", 64)?,
        })
    }

    pub fn to_json(&self) -> Value {
        json!({
            "channels": self.channels, "state_dim": self.state_dim, "adapter_blocks": self.adapter_blocks,
            "decoder_channels": self.decoder_channels, "norm_groups": self.norm_groups, "norm_eps": self.norm_eps,
            "map_size": self.map_size,
        })
    }

    /// Decoder stages for a backbone grid: the largest s with max(h, w) * 2^s <= map_size.
    pub fn stages_for(&self, gh: usize, gw: usize) -> usize {
        let g = gh.max(gw).max(1);
        let mut s = 0;
        while g << (s + 1) <= self.map_size {
            s += 1;
        }
        s
    }

    /// Checks the config against a backbone of width `d` and grid (gh, gw).
    pub fn validate(&self, d: usize, gh: usize, gw: usize) -> Result<()> {
        let bad = |option: &str, value: String| {
            Err(Error::Unsupported {
                option: format!("student.{option}"),
                value,
            })
        };
        let s = self.stages_for(gh, gw);
        if self.decoder_channels.len() != s {
            return bad(
                "decoder_channels",
                format!(
                    "{:?}: a {gh}x{gw} grid needs {s} stages to reach {}",
                    self.decoder_channels, self.map_size
                ),
            );
        }
        for &c in std::iter::once(&self.channels).chain(&self.decoder_channels) {
            if c == 0 || self.norm_groups == 0 || c % self.norm_groups != 0 {
                return bad(
                    "norm_groups",
                    format!("{} groups for {c} channels", self.norm_groups),
                );
            }
        }
        if d == 0 || self.state_dim == 0 || self.map_size == 0 {
            return bad("channels", "zero-sized".into());
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
struct Affine {
    weight: HostTensor,
    bias: HostTensor,
}

fn take(s: &mut TensorStore, name: &str, w: &[usize]) -> Result<Affine> {
    Ok(Affine {
        weight: s.take(&format!("{name}.weight"), w)?,
        bias: s.take(&format!("{name}.bias"), &[w[0]])?,
    })
}

#[derive(Debug, Clone)]
struct AdapterBlock {
    norm1: Affine,
    conv1: Affine,
    norm2: Affine,
    conv2: Affine,
}

#[derive(Debug, Clone)]
struct Stage {
    conv: Affine,
    film: Affine,
    norm: Affine,
}

/// Student weights on the host, for a backbone of width `d` on a fixed grid.
#[derive(Debug, Clone)]
pub struct Student {
    pub config: StudentConfig,
    pub grid: (usize, usize),
    proj: Affine,
    blocks: Vec<AdapterBlock>,
    fc1: Affine,
    fc2: Affine,
    film: Affine,
    stages: Vec<Stage>,
    out: Affine,
}

/// The student's outputs.
pub struct StudentOutput<T> {
    /// Traversability [B, 1, map, map] in [0, 1].
    pub traversability: T,
    /// Embodiment tokens [B, h*w, C]: the UNet's cross-attention context.
    pub z_film: T,
}

impl Student {
    pub fn from_store(
        config: StudentConfig,
        d: usize,
        grid: (usize, usize),
        s: &mut TensorStore,
    ) -> Result<Self> {
        config.validate(d, grid.0, grid.1)?;
        let c = config.channels;
        let e = config.state_dim;
        let proj = take(s, "adapter.proj", &[c, d, 1, 1])?;
        let mut blocks = Vec::new();
        for i in 0..config.adapter_blocks {
            let p = format!("adapter.blocks.{i}");
            blocks.push(AdapterBlock {
                norm1: take(s, &format!("{p}.norm1"), &[c])?,
                conv1: take(s, &format!("{p}.conv1"), &[c, c, 3, 3])?,
                norm2: take(s, &format!("{p}.norm2"), &[c])?,
                conv2: take(s, &format!("{p}.conv2"), &[c, c, 3, 3])?,
            });
        }
        let fc1 = take(s, "state.fc1", &[e, STATE_DIM])?;
        let fc2 = take(s, "state.fc2", &[e, e])?;
        let film = take(s, "film", &[2 * c, e])?;
        let mut stages = Vec::new();
        let mut cin = c;
        for (j, &cj) in config.decoder_channels.iter().enumerate() {
            let p = format!("decoder.stages.{j}");
            stages.push(Stage {
                conv: take(s, &format!("{p}.conv"), &[cj, cin, 3, 3])?,
                film: take(s, &format!("{p}.film"), &[2 * cj, e])?,
                norm: take(s, &format!("{p}.norm"), &[cj])?,
            });
            cin = cj;
        }
        let out = take(s, "decoder.out", &[1, cin, 1, 1])?;
        Ok(Student {
            config,
            grid,
            proj,
            blocks,
            fc1,
            fc2,
            film,
            stages,
            out,
        })
    }

    /// `features` [B, D, h, w], `state` [B, 6] (normalised).
    pub fn forward<B: Backend>(
        &self,
        be: &mut B,
        features: &B::Tensor,
        state: &B::Tensor,
    ) -> Result<StudentOutput<B::Tensor>> {
        let cfg = &self.config;
        let (groups, eps) = (cfg.norm_groups, cfg.norm_eps);
        let fs = be.shape(features);
        if fs.len() != 4 || (fs[2], fs[3]) != self.grid {
            return Err(Error::Shape {
                what: "student features".into(),
                expected: format!("[B, D, {}, {}]", self.grid.0, self.grid.1),
                got: format!("{fs:?}"),
            });
        }
        let ss = be.shape(state);
        if ss != [fs[0], STATE_DIM] {
            return Err(Error::Shape {
                what: "student state".into(),
                expected: format!("[{}, {STATE_DIM}]", fs[0]),
                got: format!("{ss:?}"),
            });
        }
        let up = |be: &mut B, name: &str, a: &Affine| -> Result<(B::Tensor, B::Tensor)> {
            Ok((
                be.constant(
                    &format!("student.{name}.weight"),
                    &a.weight.data,
                    &a.weight.shape,
                )?,
                be.constant(&format!("student.{name}.bias"), &a.bias.data, &a.bias.shape)?,
            ))
        };
        let (pw, pb) = up(be, "adapter.proj", &self.proj)?;
        let mut f = be.conv2d(
            features,
            &pw,
            Conv2dDesc {
                bias: Some(&pb),
                ..Default::default()
            },
        )?;
        for (i, b) in self.blocks.iter().enumerate() {
            let p = format!("adapter.blocks.{i}");
            let (n1w, n1b) = up(be, &format!("{p}.norm1"), &b.norm1)?;
            let h = be.group_norm(&f, &n1w, &n1b, groups, eps, None, true)?;
            let (c1w, c1b) = up(be, &format!("{p}.conv1"), &b.conv1)?;
            let h = be.conv2d(
                &h,
                &c1w,
                Conv2dDesc {
                    padding: 1,
                    bias: Some(&c1b),
                    ..Default::default()
                },
            )?;
            let (n2w, n2b) = up(be, &format!("{p}.norm2"), &b.norm2)?;
            let h = be.group_norm(&h, &n2w, &n2b, groups, eps, None, true)?;
            let (c2w, c2b) = up(be, &format!("{p}.conv2"), &b.conv2)?;
            f = be.conv2d(
                &h,
                &c2w,
                Conv2dDesc {
                    padding: 1,
                    bias: Some(&c2b),
                    residual: Some(&f),
                    ..Default::default()
                },
            )?;
        }
        let (w1, b1) = up(be, "state.fc1", &self.fc1)?;
        let e = be.linear(state, &w1, Some(&b1), Activation::Silu)?;
        let (w2, b2) = up(be, "state.fc2", &self.fc2)?;
        let e = be.linear(&e, &w2, Some(&b2), Activation::Silu)?;
        let (fw, fb) = up(be, "film", &self.film)?;
        let gamma_beta = be.linear(&e, &fw, Some(&fb), Activation::None)?;
        let modulated = be.film(&f, &gamma_beta)?;
        let (batch, c) = (fs[0], cfg.channels);
        let flat = be.reshape(&modulated, &[batch, c, self.grid.0 * self.grid.1])?;
        let z_film = be.transpose(&flat)?;

        let mut x = modulated;
        let mut size = (self.grid.0, self.grid.1);
        for (j, st) in self.stages.iter().enumerate() {
            let p = format!("decoder.stages.{j}");
            size = (size.0 * 2, size.1 * 2);
            x = be.resize_nearest(&x, size.0, size.1)?;
            let (cw, cb) = up(be, &format!("{p}.conv"), &st.conv)?;
            x = be.conv2d(
                &x,
                &cw,
                Conv2dDesc {
                    padding: 1,
                    bias: Some(&cb),
                    ..Default::default()
                },
            )?;
            let (hw, hb) = up(be, &format!("{p}.film"), &st.film)?;
            let stage_film = be.linear(&e, &hw, Some(&hb), Activation::None)?;
            let (nw, nb) = up(be, &format!("{p}.norm"), &st.norm)?;
            x = be.group_norm(&x, &nw, &nb, groups, eps, Some(&stage_film), true)?;
        }
        if size != (cfg.map_size, cfg.map_size) {
            x = be.resize_bicubic(&x, cfg.map_size, cfg.map_size)?;
        }
        let (ow, ob) = up(be, "decoder.out", &self.out)?;
        let logits = be.conv2d(
            &x,
            &ow,
            Conv2dDesc {
                bias: Some(&ob),
                ..Default::default()
            },
        )?;
        let traversability = be.unary(&logits, Activation::Sigmoid)?;
        Ok(StudentOutput {
            traversability,
            z_film,
        })
    }
}

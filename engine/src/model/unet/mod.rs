//! Conditional UNet with the semantics and tensor names of diffusers'
//! `UNet2DConditionModel`, for the subset the navigation model uses: down blocks
//! `CrossAttnDownBlock2D` / `DownBlock2D`, mid `UNetMidBlock2DCrossAttn` (or none), up blocks
//! `UpBlock2D` / `CrossAttnUpBlock2D`, `ResnetBlock2D` ("default" time embedding add),
//! `Transformer2DModel` with `BasicTransformerBlock` (LayerNorm, self-attention,
//! cross-attention, GEGLU), both `use_linear_projection` values, positional timestep
//! embedding. Any other option is refused by name.
//!
//! Mind diffusers' naming quirk: when `num_attention_heads` is unset (it must be, diffusers
//! refuses it), `attention_head_dim` is the number of heads of each block, and each head
//! has `channels / heads` dimensions.


mod blocks;
mod config;
mod forward;

pub use blocks::UNet;
pub use config::{DownBlockType, UNetConfig, UpBlockType};
pub use forward::{timestep_embedding, Denoising};

pub mod unet {}

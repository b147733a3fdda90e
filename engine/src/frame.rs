//! Camera frames as drivers deliver them: RGB8, BGR8, RGBA8 or BGRA8 (ROS `sensor_msgs/Image`
//! encodings `rgb8`, `bgr8`, `rgba8`, `bgra8`), rows `row_stride` bytes apart (padding
//! allowed). The engine converts them on the device where there is one: no host copy.

use crate::error::{Error, Result};

/// How a pixel's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum PixelFormat {
    #[default]
    /// Red, green, blue; 3 bytes per pixel.
    Rgb8,
    /// Blue, green, red (OpenCV's order); 3 bytes per pixel.
    Bgr8,
    /// Red, green, blue, then an ignored fourth byte (alpha or padding).
    Rgba8,
    /// Blue, green, red, alpha (alpha ignored); 4 bytes per pixel.
    Bgra8,
}

impl PixelFormat {
    /// Every format, in the order of their ROS names.
    pub const ALL: [PixelFormat; 4] = [
        PixelFormat::Rgb8,
        PixelFormat::Bgr8,
        PixelFormat::Rgba8,
        PixelFormat::Bgra8,
    ];

    /// 3 or 4.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
            PixelFormat::Rgba8 | PixelFormat::Bgra8 => 4,
        }
    }

    /// Blue is the first byte of a pixel (BGR8, BGRA8).
    pub fn blue_first(self) -> bool {
        matches!(self, PixelFormat::Bgr8 | PixelFormat::Bgra8)
    }

    /// The ROS encoding name (`sensor_msgs/image_encodings`).
    pub fn name(self) -> &'static str {
        match self {
            PixelFormat::Rgb8 => "rgb8",
            PixelFormat::Bgr8 => "bgr8",
            PixelFormat::Rgba8 => "rgba8",
            PixelFormat::Bgra8 => "bgra8",
        }
    }

    /// Parses a ROS encoding name; anything else is an error that lists the supported ones.
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|f| f.name() == name)
            .ok_or_else(|| Error::InvalidValue {
                what: "pixel format".into(),
                detail: format!(
                    "`{name}` is not supported; use one of {} (convert other encodings first)",
                    Self::ALL.map(|f| f.name()).join(", ")
                ),
            })
    }
}

/// A frame's geometry without its bytes: what a plan is built for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameLayout {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// How each pixel's bytes are ordered.
    pub format: PixelFormat,
    /// Bytes from the start of one row to the next (at least width x bytes per pixel).
    pub row_stride: usize,
}

impl FrameLayout {
    /// Tightly packed RGB8.
    pub fn rgb8(width: usize, height: usize) -> Self {
        FrameLayout {
            width,
            height,
            format: PixelFormat::Rgb8,
            row_stride: width * 3,
        }
    }

    /// Bytes a frame of this layout needs: every row but the last with its stride, the last
    /// without its padding.
    pub fn min_bytes(&self) -> usize {
        (self.height.saturating_sub(1)) * self.row_stride
            + self.width * self.format.bytes_per_pixel()
    }

    /// Checks the layout: a positive size and a stride that holds a row.
    pub fn check(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 {
            return Err(Error::InvalidValue {
                what: "frame".into(),
                detail: format!("empty size {}x{}", self.width, self.height),
            });
        }
        let row = self.width * self.format.bytes_per_pixel();
        if self.row_stride < row {
            return Err(Error::InvalidValue {
                what: "frame row stride".into(),
                detail: format!(
                    "{} bytes is shorter than a row of {} {} pixels ({row} bytes): pass the image's row step (ROS `step`)",
                    self.row_stride,
                    self.width,
                    self.format.name()
                ),
            });
        }
        crate::error::check_len("frame", self.min_bytes())
    }
}

/// One camera frame borrowed from the caller.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Size, format and row stride.
    pub layout: FrameLayout,
    /// The pixels, rows `layout.row_stride` bytes apart.
    pub data: &'a [u8],
}

impl<'a> Frame<'a> {
    /// Tightly packed RGB8 (`width * height * 3` bytes).
    pub fn rgb8(width: usize, height: usize, data: &'a [u8]) -> Self {
        Frame {
            layout: FrameLayout::rgb8(width, height),
            data,
        }
    }

    /// Any supported format, rows `row_stride` bytes apart: a camera's buffer as it
    /// arrives, converted on the device (or in the native backend's preprocessing).
    ///
    /// ```
    /// use embodied_diffusion::{Frame, PixelFormat};
    /// // A 640x480 BGRA8 image whose rows are padded to 2688 bytes (ROS `step`).
    /// let bytes = vec![0u8; 2688 * 480];
    /// let frame = Frame::new(640, 480, PixelFormat::Bgra8, 2688, &bytes);
    /// assert!(frame.checked_bytes().is_ok());
    /// // A stride shorter than a row is an error that says so.
    /// let e = Frame::new(640, 480, PixelFormat::Bgra8, 2000, &bytes).checked_bytes();
    /// assert!(e.unwrap_err().to_string().contains("stride"));
    /// ```
    pub fn new(
        width: usize,
        height: usize,
        format: PixelFormat,
        row_stride: usize,
        data: &'a [u8],
    ) -> Self {
        Frame {
            layout: FrameLayout {
                width,
                height,
                format,
                row_stride,
            },
            data,
        }
    }

    /// Checks the layout and that the bytes fit it (the last row's padding may be absent,
    /// nothing may follow it); returns the bytes the kernels read.
    pub fn checked_bytes(&self) -> Result<&'a [u8]> {
        self.layout.check()?;
        let l = &self.layout;
        let (need, most) = (l.min_bytes(), l.height * l.row_stride);
        if self.data.len() < need || self.data.len() > most {
            let range = if need == most {
                format!("{need} bytes")
            } else {
                format!("{need} to {most} bytes")
            };
            return Err(Error::InvalidValue {
                what: "frame".into(),
                detail: format!(
                    "{}x{} {} with a row stride of {} bytes needs {range}, got {}",
                    l.width,
                    l.height,
                    l.format.name(),
                    l.row_stride,
                    self.data.len()
                ),
            });
        }
        Ok(&self.data[..need])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_checked_with_errors_that_say_what_to_pass() {
        let data = vec![0u8; 100];
        let short = Frame::new(4, 3, PixelFormat::Rgba8, 15, &data);
        let e = short.checked_bytes().unwrap_err().to_string();
        assert!(
            e.contains("shorter than a row") && e.contains("16 bytes"),
            "{e}"
        );
        let padded = Frame::new(4, 3, PixelFormat::Bgr8, 16, &data[..44]);
        assert_eq!(padded.checked_bytes().unwrap().len(), 2 * 16 + 12);
        let e = Frame::new(4, 3, PixelFormat::Bgr8, 16, &data[..43])
            .checked_bytes()
            .unwrap_err()
            .to_string();
        assert!(e.contains("needs 44 to 48 bytes, got 43"), "{e}");
        assert!(Frame::new(4, 3, PixelFormat::Bgr8, 16, &data[..49])
            .checked_bytes()
            .is_err());
        let e = PixelFormat::parse("mono8").unwrap_err().to_string();
        assert!(e.contains("mono8") && e.contains("bgra8"), "{e}");
        assert!(Frame::rgb8(0, 3, &data).checked_bytes().is_err());
    }
}

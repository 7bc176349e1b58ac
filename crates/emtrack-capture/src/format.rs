//! What a live camera delivers and how it becomes an emtrack frame: pixel formats (V4L2 fourccs
//! and the raw layouts a pipe carries), row strides, and the conversion to a dense MONO8 or
//! MONO16 image. Pure functions: the V4L2 and pipe sources only move bytes.

use emtrack_msgs::pixel_format;
use serde::Deserialize;

/// A capture format: what the device or the pipe hands over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CaptureFormat {
    /// V4L2 `GREY`: 8-bit gray, one byte a pixel.
    Grey,
    /// V4L2 `Y10 `: 10-bit gray in the low bits of a little-endian 16-bit word.
    Y10,
    /// V4L2 `Y12 `: 12-bit gray in the low bits of a little-endian 16-bit word.
    Y12,
    /// V4L2 `Y16 `: 16-bit gray, little-endian.
    Y16,
    /// V4L2 `YUYV`: 4:2:2 `Y0 U Y1 V`; only the luma is kept.
    Yuyv,
    /// Planar 4:2:0 (`YU12`/I420, what `rpicam-vid --codec yuv420` writes): the luma plane,
    /// then two quarter-size chroma planes, which are skipped.
    Yuv420,
}

/// Why a buffer cannot be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FormatError {
    /// The buffer is shorter than the geometry needs.
    #[error(
        "{format:?} {width}×{height} with {bytes_per_line} bytes a line needs {needed} bytes, the buffer has {len}"
    )]
    Short {
        /// The format.
        format: CaptureFormat,
        /// Width, pixels.
        width: usize,
        /// Height, pixels.
        height: usize,
        /// Row stride, bytes.
        bytes_per_line: usize,
        /// Bytes needed.
        needed: usize,
        /// Bytes present.
        len: usize,
    },
    /// The row stride is shorter than a row.
    #[error(
        "{format:?} rows of {width} pixels need at least {min} bytes a line, not {bytes_per_line}"
    )]
    Stride {
        /// The format.
        format: CaptureFormat,
        /// Width, pixels.
        width: usize,
        /// Row stride, bytes.
        bytes_per_line: usize,
        /// Shortest possible stride.
        min: usize,
    },
    /// 4:2:2 and 4:2:0 need an even width (and 4:2:0 an even height).
    #[error("{format:?} needs an even width and height, not {width}×{height}")]
    Odd {
        /// The format.
        format: CaptureFormat,
        /// Width, pixels.
        width: usize,
        /// Height, pixels.
        height: usize,
    },
}

impl CaptureFormat {
    /// The V4L2 fourcc.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            Self::Grey => *b"GREY",
            Self::Y10 => *b"Y10 ",
            Self::Y12 => *b"Y12 ",
            Self::Y16 => *b"Y16 ",
            Self::Yuyv => *b"YUYV",
            Self::Yuv420 => *b"YU12",
        }
    }

    /// The format of a V4L2 fourcc, if emtrack reads it.
    pub fn from_fourcc(fourcc: [u8; 4]) -> Option<Self> {
        [
            Self::Grey,
            Self::Y10,
            Self::Y12,
            Self::Y16,
            Self::Yuyv,
            Self::Yuv420,
        ]
        .into_iter()
        .find(|f| f.fourcc() == fourcc)
    }

    /// The emtrack pixel format the frame is published in.
    pub fn pixel_format(self) -> u32 {
        match self {
            Self::Grey | Self::Yuyv | Self::Yuv420 => pixel_format::MONO8,
            Self::Y10 | Self::Y12 | Self::Y16 => pixel_format::MONO16,
        }
    }

    /// Bytes a pixel of the published frame takes.
    pub fn output_bytes_per_pixel(self) -> usize {
        match self.pixel_format() {
            pixel_format::MONO16 => 2,
            _ => 1,
        }
    }

    /// Bytes of a sample in the (luma) rows of the capture: 1 for 8-bit planes, 2 otherwise.
    fn input_bytes_per_pixel(self) -> usize {
        match self {
            Self::Grey | Self::Yuv420 => 1,
            Self::Y10 | Self::Y12 | Self::Y16 | Self::Yuyv => 2,
        }
    }

    /// The shortest row stride of a `width`-pixel row, bytes (what a pipe carries).
    pub fn min_bytes_per_line(self, width: usize) -> usize {
        width * self.input_bytes_per_pixel()
    }

    /// Bytes of one captured frame with rows `bytes_per_line` apart.
    pub fn frame_bytes(self, height: usize, bytes_per_line: usize) -> usize {
        match self {
            // The chroma planes have half the luma stride and half its rows.
            Self::Yuv420 => bytes_per_line * height + 2 * (bytes_per_line / 2) * (height / 2),
            _ => bytes_per_line * height,
        }
    }

    /// The largest value of a sample: a 10- or 12-bit sensor is scaled from it to full scale.
    fn full_scale(self) -> u32 {
        match self {
            Self::Y10 => 1023,
            Self::Y12 => 4095,
            Self::Y16 => 65535,
            Self::Grey | Self::Yuyv | Self::Yuv420 => 255,
        }
    }

    /// Checks that a buffer of `len` bytes holds `width × height` (luma) rows `bytes_per_line`
    /// apart.
    pub fn check(
        self,
        width: usize,
        height: usize,
        bytes_per_line: usize,
        len: usize,
    ) -> Result<(), FormatError> {
        let odd = match self {
            Self::Yuyv => !width.is_multiple_of(2),
            Self::Yuv420 => !width.is_multiple_of(2) || !height.is_multiple_of(2),
            _ => false,
        };
        if odd {
            return Err(FormatError::Odd {
                format: self,
                width,
                height,
            });
        }
        let min = self.min_bytes_per_line(width);
        if bytes_per_line < min {
            return Err(FormatError::Stride {
                format: self,
                width,
                bytes_per_line,
                min,
            });
        }
        // What the conversion reads: the luma rows, the last one without its padding (a driver
        // may leave that out of `bytesused`).
        let needed = bytes_per_line * height.saturating_sub(1) + min;
        if len < needed {
            return Err(FormatError::Short {
                format: self,
                width,
                height,
                bytes_per_line,
                needed,
                len,
            });
        }
        Ok(())
    }

    /// Writes the dense published image (`width × height`, rows packed, MONO16 little-endian)
    /// of the captured buffer `src` into `dst`, which holds `width × height ×`
    /// [`Self::output_bytes_per_pixel`] bytes.
    pub fn convert(
        self,
        src: &[u8],
        width: usize,
        height: usize,
        bytes_per_line: usize,
        dst: &mut [u8],
    ) -> Result<(), FormatError> {
        self.check(width, height, bytes_per_line, src.len())?;
        let out_row = width * self.output_bytes_per_pixel();
        assert_eq!(
            dst.len(),
            out_row * height,
            "destination sized for the frame"
        );
        for (y, out) in dst.chunks_exact_mut(out_row).enumerate() {
            let row = &src[y * bytes_per_line..y * bytes_per_line + self.min_bytes_per_line(width)];
            match self {
                Self::Grey | Self::Yuv420 => out.copy_from_slice(row),
                Self::Yuyv => out
                    .iter_mut()
                    .zip(row.chunks_exact(2))
                    .for_each(|(o, yu)| *o = yu[0]),
                Self::Y10 | Self::Y12 | Self::Y16 => {
                    let max = self.full_scale();
                    for (o, w) in out.chunks_exact_mut(2).zip(row.chunks_exact(2)) {
                        let v = u32::from(u16::from_le_bytes([w[0], w[1]])).min(max);
                        // Rounded linear scaling to full scale: 0 → 0, max → 65535.
                        let scaled = (v * 65535 + max / 2) / max;
                        o.copy_from_slice(&(scaled as u16).to_le_bytes());
                    }
                }
            }
        }
        Ok(())
    }
}

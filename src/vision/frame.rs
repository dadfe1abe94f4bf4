//! A grayscale camera frame with its exposure time.

use super::detector::PixelRect;
use super::error::VisionError;

/// One 8-bit grayscale frame (row-major, `width_px * height_px` bytes) and its exposure time.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Source's frame counter.
    pub frame_id: u64,
    /// Middle of the exposure, s of autopilot time.
    pub t_exposure_s: f64,
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// Pixels, row-major, one byte each, no padding.
    pub pixels: Vec<u8>,
}

impl Frame {
    /// A black frame of the given size (allocates its buffer once).
    pub fn new(width_px: u32, height_px: u32) -> Self {
        Self {
            frame_id: 0,
            t_exposure_s: 0.0,
            width_px,
            height_px,
            pixels: vec![0; width_px as usize * height_px as usize],
        }
    }

    /// Checks the frame against the expected size and its buffer length.
    pub fn check(&self, width_px: u32, height_px: u32) -> Result<(), VisionError> {
        if self.width_px != width_px || self.height_px != height_px {
            return Err(VisionError::FrameSize {
                frame_id: self.frame_id,
                expected_width_px: width_px,
                expected_height_px: height_px,
                got_width_px: self.width_px,
                got_height_px: self.height_px,
            });
        }
        let expected = width_px as usize * height_px as usize;
        if self.pixels.len() != expected {
            return Err(VisionError::FrameBuffer {
                frame_id: self.frame_id,
                expected_bytes: expected,
                got_bytes: self.pixels.len(),
            });
        }
        Ok(())
    }
}

/// A frame whose pixels may be produced on demand. The detector asks for the part it is about
/// to read (a crop, then maybe the whole frame) just before reading it, so a lockstep simulator
/// renders only what is searched; a camera frame has all its pixels already (`&Frame`).
pub trait FramePixels {
    /// Source's frame counter.
    fn frame_id(&self) -> u64;
    /// Middle of the exposure, s of autopilot time.
    fn t_exposure_s(&self) -> f64;
    /// The frame, with (at least) the pixels of `rect` valid, all of them for `None`.
    fn frame_with(&mut self, rect: Option<PixelRect>) -> Result<&Frame, VisionError>;
}

impl FramePixels for &Frame {
    fn frame_id(&self) -> u64 {
        self.frame_id
    }

    fn t_exposure_s(&self) -> f64 {
        self.t_exposure_s
    }

    fn frame_with(&mut self, _rect: Option<PixelRect>) -> Result<&Frame, VisionError> {
        Ok(self)
    }
}

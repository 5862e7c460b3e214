//! The depth image, the one measurement every stage starts from: a type of its own below the
//! readers that fill it and the stages that use it.

use anyhow::{Result, bail};

/// One depth image in millimetres, row-major; 0 means no reading.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    pub width: u32,
    pub height: u32,
    pub mm: Vec<f32>,
}

impl DepthFrame {
    /// A frame with no readings.
    pub fn zeros(width: u32, height: u32) -> Self {
        DepthFrame {
            width,
            height,
            mm: vec![0.0; width as usize * height as usize],
        }
    }

    /// A frame from row-major millimetres; the length must be width x height.
    pub fn new(width: u32, height: u32, mm: Vec<f32>) -> Result<Self> {
        if mm.len() as u64 != width as u64 * height as u64 {
            bail!(
                "depth frame of {width}x{height} needs {} values, got {}",
                width as u64 * height as u64,
                mm.len()
            );
        }
        Ok(DepthFrame { width, height, mm })
    }

    /// Depth (mm) at pixel (u, v); 0 (no reading) outside the image.
    pub fn at(&self, u: u32, v: u32) -> f32 {
        if u >= self.width || v >= self.height {
            return 0.0;
        }
        self.mm
            .get(v as usize * self.width as usize + u as usize)
            .copied()
            .unwrap_or(0.0)
    }

    /// Number of pixels with a reading.
    pub fn valid_count(&self) -> usize {
        self.mm
            .iter()
            .filter(|d| d.is_finite() && **d > 0.0)
            .count()
    }
}

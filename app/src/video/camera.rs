//! A camera through nokhwa (Video4Linux), as a [`FrameSource`]. MJPEG is
//! decoded with `image` (pure Rust), the rest by nokhwa.

use crate::video::feed::{CameraMode, FrameSource, RawFrame, VideoError};

/// Cameras the system offers (Video4Linux): (index, name). Empty with none.
#[must_use]
pub fn list_cameras() -> Vec<(u32, String)> {
    match nokhwa::query(nokhwa::utils::ApiBackend::Auto) {
        Ok(list) => list
            .into_iter()
            .filter_map(|c| match c.index() {
                nokhwa::utils::CameraIndex::Index(i) => Some((*i, c.human_name())),
                nokhwa::utils::CameraIndex::String(_) => None,
            })
            .collect(),
        Err(_) => Vec::new(),
    }
}

/// What format to ask a camera for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FormatRequest {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub fps: Option<u32>,
}

/// A camera through nokhwa (V4L2 on Linux).
pub struct CameraSource {
    index: u32,
    request: FormatRequest,
    camera: Option<nokhwa::Camera>,
}

impl CameraSource {
    #[must_use]
    pub fn new(index: u32, request: FormatRequest) -> Self {
        Self {
            index,
            request,
            camera: None,
        }
    }
}

impl FrameSource for CameraSource {
    fn open(&mut self) -> Result<(String, Vec<CameraMode>), VideoError> {
        use nokhwa::pixel_format::RgbFormat;
        use nokhwa::utils::{CameraFormat, CameraIndex, FrameFormat, RequestedFormat, RequestedFormatType, Resolution};
        self.camera = None;
        if !list_cameras().iter().any(|(i, _)| *i == self.index) {
            return Err(VideoError::NotFound(format!("{} (no such video device)", self.index)));
        }
        let want = match (self.request.width, self.request.height) {
            (Some(w), Some(h)) => RequestedFormatType::Closest(CameraFormat::new(
                Resolution::new(w, h),
                FrameFormat::MJPEG,
                self.request.fps.unwrap_or(30),
            )),
            _ => match self.request.fps {
                Some(f) => RequestedFormatType::HighestFrameRate(f),
                None => RequestedFormatType::AbsoluteHighestFrameRate,
            },
        };
        let mut cam = nokhwa::Camera::new(CameraIndex::Index(self.index), RequestedFormat::new::<RgbFormat>(want))
            .map_err(|e| VideoError::Open(e.to_string()))?;
        let formats = cam
            .compatible_camera_formats()
            .map(|v| {
                v.iter()
                    .map(|f| CameraMode {
                        width: f.width(),
                        height: f.height(),
                        fps: f.frame_rate(),
                        label: format!("{}x{} {} fps {}", f.width(), f.height(), f.frame_rate(), f.format()),
                    })
                    .collect()
            })
            .unwrap_or_default();
        cam.open_stream().map_err(|e| VideoError::Open(e.to_string()))?;
        let f = cam.camera_format();
        let name = format!("{}x{} {} fps {}", f.width(), f.height(), f.frame_rate(), f.format());
        self.camera = Some(cam);
        Ok((name, formats))
    }

    fn next_frame(&mut self) -> Result<RawFrame, VideoError> {
        use nokhwa::pixel_format::RgbFormat;
        let cam = self.camera.as_mut().ok_or_else(|| VideoError::Disconnected("not open".into()))?;
        let buf = cam.frame().map_err(|e| {
            self.camera = None;
            VideoError::Disconnected(e.to_string())
        })?;
        let res = buf.resolution();
        let rgba = if buf.source_frame_format() == nokhwa::utils::FrameFormat::MJPEG {
            // nokhwa's MJPEG decoder needs mozjpeg (C, nasm); image's pure-Rust one does the same job
            image::load_from_memory_with_format(buf.buffer(), image::ImageFormat::Jpeg)
                .map_err(|e| VideoError::Decode(e.to_string()))?
                .to_rgba8()
        } else {
            let rgb = buf.decode_image::<RgbFormat>().map_err(|e| VideoError::Decode(e.to_string()))?;
            image::DynamicImage::ImageRgb8(rgb).to_rgba8()
        };
        let (width, height) = rgba.dimensions();
        debug_assert!(width == res.width() || res.width() == 0);
        Ok(RawFrame {
            width,
            height,
            rgba: rgba.into_raw(),
            age_at_delivery_us: None,
        })
    }
}

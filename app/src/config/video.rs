//! The `[video]` section: where the endoscope image comes from, how it is
//! turned and zoomed, and the simulated endoscope's optics.

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

use crate::config::fields::field;
use serde::Deserialize;

/// Where the endoscope image comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoSourceKind {
    /// The simulated endoscope inside the phantom.
    Simulated,
    /// A camera through nokhwa.
    Camera,
}

/// The simulated camera's optics and image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndoscopeSettings {
    pub width_px: u32,
    pub height_px: u32,
    /// Vertical field of view, degrees.
    pub fov_deg: f64,
    /// Distance at which the tip light has fallen to half, mm.
    pub light_falloff_mm: f64,
}

impl Default for EndoscopeSettings {
    /// A 1.3 mm chip camera: 320 x 320 pixels, 90 degrees.
    fn default() -> Self {
        Self {
            width_px: 320,
            height_px: 320,
            fov_deg: 90.0,
            light_falloff_mm: 12.0,
        }
    }
}

impl EndoscopeSettings {
    /// The image direction of a camera-frame point, as a pixel (x right, y
    /// down), or `None` behind the camera.
    #[must_use]
    pub fn project(&self, p_in_camera: &nalgebra::Vector3<f64>) -> Option<(f64, f64)> {
        if p_in_camera.z <= 1e-9 {
            return None;
        }
        let tan_half = (self.fov_deg.to_radians() / 2.0).tan();
        let aspect = f64::from(self.width_px) / f64::from(self.height_px);
        // up = camera x, right = camera y
        let ndc_x = p_in_camera.y / p_in_camera.z / (tan_half * aspect);
        let ndc_y = p_in_camera.x / p_in_camera.z / tan_half;
        Some((
            (ndc_x + 1.0) * 0.5 * f64::from(self.width_px),
            (1.0 - ndc_y) * 0.5 * f64::from(self.height_px),
        ))
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct VideoConfig {
    /// `None`: the simulated endoscope in demo mode, the camera otherwise.
    pub source: Option<VideoSourceKind>,
    pub camera: u32,
    pub request: crate::video::camera::FormatRequest,
    pub rotation_deg: f64,
    pub zoom: f64,
    pub snapshot_dir: std::path::PathBuf,
    pub phantom: dissector_core::phantom::Phantom,
    pub simulated: EndoscopeSettings,
}

impl Default for VideoConfig {
    fn default() -> Self {
        Self {
            source: None,
            camera: 0,
            request: crate::video::camera::FormatRequest::default(),
            rotation_deg: 0.0,
            zoom: 1.0,
            snapshot_dir: "snapshots".into(),
            phantom: dissector_core::phantom::Phantom::default(),
            simulated: EndoscopeSettings::default(),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawVideo {
    #[serde(default)]
    source: Option<String>,
    #[serde(default)]
    camera: Option<u32>,
    #[serde(default)]
    width: Option<u32>,
    #[serde(default)]
    height: Option<u32>,
    #[serde(default)]
    fps: Option<u32>,
    #[serde(default)]
    rotation_deg: Option<f64>,
    #[serde(default)]
    zoom: Option<f64>,
    #[serde(default)]
    snapshot_dir: Option<String>,
    #[serde(default)]
    phantom: Option<String>,
    #[serde(default)]
    simulated: Option<RawSimulated>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimulated {
    #[serde(default)]
    width_px: Option<u32>,
    #[serde(default)]
    height_px: Option<u32>,
    #[serde(default)]
    fov_deg: Option<f64>,
    #[serde(default)]
    light_falloff_mm: Option<f64>,
}

pub(super) fn video(file: &str, raw: Option<RawVideo>) -> Result<VideoConfig, String> {
    let mut v = VideoConfig::default();
    let Some(r) = raw else { return Ok(v) };
    v.source = match r.source.as_deref() {
        None => None,
        Some("simulated") => Some(VideoSourceKind::Simulated),
        Some("camera") => Some(VideoSourceKind::Camera),
        Some(other) => return Err(field(file, "video.source", format!("{other:?}"), "\"simulated\" or \"camera\"")),
    };
    v.camera = r.camera.unwrap_or(0);
    for (name, value) in [("video.width", r.width), ("video.height", r.height)] {
        if let Some(x) = value
            && !(16..=8192).contains(&x)
        {
            return Err(field(file, name, x, "16 ... 8192 pixels"));
        }
    }
    if r.width.is_some() != r.height.is_some() {
        return Err(field(
            file,
            "video.width",
            "(one of width, height)",
            "both video.width and video.height, or neither",
        ));
    }
    if let Some(f) = r.fps
        && !(1..=240).contains(&f)
    {
        return Err(field(file, "video.fps", f, "1 ... 240"));
    }
    v.request = crate::video::camera::FormatRequest {
        width: r.width,
        height: r.height,
        fps: r.fps,
    };
    v.rotation_deg = r.rotation_deg.unwrap_or(0.0);
    if !(v.rotation_deg.is_finite() && (-360.0..=360.0).contains(&v.rotation_deg)) {
        return Err(field(file, "video.rotation_deg", v.rotation_deg, "-360 ... 360 degrees"));
    }
    v.zoom = r.zoom.unwrap_or(1.0);
    if !(v.zoom.is_finite() && (1.0..=4.0).contains(&v.zoom)) {
        return Err(field(file, "video.zoom", v.zoom, "1 ... 4"));
    }
    if let Some(d) = r.snapshot_dir {
        v.snapshot_dir = d.into();
    }
    if let Some(p) = r.phantom {
        let text = crate::limits::read_text(std::path::Path::new(&p), crate::limits::PHANTOM)
            .map_err(|e| format!("{file}: `video.phantom`: {e}"))?;
        v.phantom = dissector_core::phantom::Phantom::from_toml_str(&text).map_err(|e| format!("{p}: {e}"))?;
    }
    if let Some(s) = r.simulated {
        let d = EndoscopeSettings::default();
        let w = s.width_px.unwrap_or(d.width_px);
        let h = s.height_px.unwrap_or(d.height_px);
        for (name, x) in [("video.simulated.width_px", w), ("video.simulated.height_px", h)] {
            if !(32..=2048).contains(&x) {
                return Err(field(file, name, x, "32 ... 2048 pixels"));
            }
        }
        let fov = s.fov_deg.unwrap_or(d.fov_deg);
        if !(fov.is_finite() && (20.0..=170.0).contains(&fov)) {
            return Err(field(file, "video.simulated.fov_deg", fov, "20 ... 170 degrees"));
        }
        let fall = s.light_falloff_mm.unwrap_or(d.light_falloff_mm);
        if !(fall.is_finite() && (0.5..=500.0).contains(&fall)) {
            return Err(field(file, "video.simulated.light_falloff_mm", fall, "0.5 ... 500 mm"));
        }
        v.simulated = EndoscopeSettings {
            width_px: w,
            height_px: h,
            fov_deg: fov,
            light_falloff_mm: fall,
        };
    }
    Ok(v)
}

//! Rendering on demand: a begun frame rendered as the detector reads it ([`FramePixels`]), the
//! crop it asks for, then the whole frame if it asks for that. The same bytes as a whole render
//! (`Renderer::render_window`), less rendering.

use dynland::vision::{Frame, FramePixels, PixelRect, VisionError};
use dynland_sitl::camera::{
    BodyState, CameraError, FrameStamp, PixelWindow, PlatformPose, Renderer, SceneGeometry,
};

/// A frame being rendered as the detector reads it (module docs).
pub struct OnDemand<'a> {
    renderer: &'a mut Renderer,
    scene: &'a SceneGeometry,
    frame: &'a mut Frame,
    stamp: FrameStamp,
    body: BodyState,
    plat: PlatformPose,
    /// The window rendered so far.
    rendered: Option<PixelWindow>,
    /// The renderer's error, for the run to return after the detector gave up on the frame.
    error: Option<CameraError>,
}

impl<'a> OnDemand<'a> {
    /// The frame begun with `stamp` (`Renderer::begin_frame`), nothing rendered yet.
    pub fn new(
        renderer: &'a mut Renderer,
        scene: &'a SceneGeometry,
        frame: &'a mut Frame,
        stamp: FrameStamp,
        body: BodyState,
        plat: PlatformPose,
    ) -> Self {
        Self {
            renderer,
            scene,
            frame,
            stamp,
            body,
            plat,
            rendered: None,
            error: None,
        }
    }

    /// The renderer's error, if rendering failed.
    pub fn take_error(&mut self) -> Option<CameraError> {
        self.error.take()
    }
}

impl FramePixels for OnDemand<'_> {
    fn frame_id(&self) -> u64 {
        self.frame.frame_id
    }

    fn t_exposure_s(&self) -> f64 {
        self.frame.t_exposure_s
    }

    fn frame_with(&mut self, rect: Option<PixelRect>) -> Result<&Frame, VisionError> {
        let r = rect.unwrap_or(PixelRect {
            x0: 0,
            y0: 0,
            width: self.frame.width_px,
            height: self.frame.height_px,
        });
        let want = PixelWindow {
            x0: r.x0 as usize,
            x1: (r.x0 + r.width) as usize,
            y0: r.y0 as usize,
            y1: (r.y0 + r.height) as usize,
        };
        if !self.rendered.is_some_and(|done| done.contains(&want)) {
            let t_s = self.frame.t_exposure_s;
            match self.renderer.render_window(
                &self.stamp,
                &self.body,
                &self.plat,
                self.scene,
                t_s,
                Some(want),
                &mut self.frame.pixels,
            ) {
                Ok((_, done)) => self.rendered = Some(done),
                Err(e) => {
                    let reason = format!("rendering frame {}: {e}", self.frame.frame_id);
                    self.error = Some(e);
                    return Err(VisionError::Detector { reason });
                }
            }
        }
        Ok(self.frame)
    }
}

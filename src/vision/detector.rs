//! Tag detection with libapriltag (Debian's 3.3 through the `apriltag` crate): only the bundle's
//! tag36h11 ids are kept; everything else is counted and dropped.
//!
//! A search runs on the full frame or on a crop (region of interest, [`PixelRect`]) copied into
//! a cached libapriltag image of the crop's size; corners found in a crop are shifted back to
//! full-image coordinates. Crops start on a grid of whole libapriltag threshold tiles at every
//! decimation used, so away from the crop's edges libapriltag segments exactly the same pixels
//! as on the full frame.

use super::error::VisionError;
use super::frame::{Frame, FramePixels};
use crate::params::{CameraParams, VisionParams};
use apriltag::detector::QuadThresholds;
use apriltag::{Detector, DetectorBuilder, Family, Image};
use measurements::Angle;
use noisy_float::prelude::r32;
use serde::Serialize;

/// Offset from libapriltag's pixel coordinates (centre of pixel `i` at `i + 0.5`) to OpenCV's
/// (centre at `i`), px: OpenCV = libapriltag − this.
pub const APRILTAG_TO_OPENCV_OFFSET_PX: f64 = 0.5;

/// One detected bundle tag.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TagObservation {
    /// tag36h11 id.
    pub id: u32,
    /// Index of the tag in `vision.tag_ids`.
    pub bundle_index: usize,
    /// Corners as libapriltag reports them (its pixel convention), in its order: tag-frame
    /// (−1,+1), (+1,+1), (+1,−1), (−1,−1) with tag x = platform +y, tag y = platform +z.
    pub corners_apriltag_px: [[f64; 2]; 4],
    /// The same corners in OpenCV's pixel convention (what the PnP uses).
    pub corners_px: [[f64; 2]; 4],
    /// libapriltag decision margin.
    pub decision_margin: f32,
    /// Bits corrected by the decoder.
    pub hamming: u32,
}

/// A pixel rectangle of the image: columns `x0 .. x0 + width`, rows `y0 .. y0 + height`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PixelRect {
    /// First column, px.
    pub x0: u32,
    /// First row, px.
    pub y0: u32,
    /// Columns, px.
    pub width: u32,
    /// Rows, px.
    pub height: u32,
}

impl PixelRect {
    /// The pixels whose centres (OpenCV convention: pixel `i` centred at `i`) lie in
    /// `[u_min, u_max] x [v_min, v_max]`, clipped to a `width_px x height_px` image. `None` when
    /// a bound is not finite or nothing of the image is covered.
    pub fn covering(
        u_min: f64,
        v_min: f64,
        u_max: f64,
        v_max: f64,
        width_px: u32,
        height_px: u32,
    ) -> Option<Self> {
        if ![u_min, v_min, u_max, v_max].iter().all(|x| x.is_finite()) {
            return None;
        }
        let span = |lo: f64, hi: f64, n: u32| -> Option<(u32, u32)> {
            let first = lo.ceil().max(0.0);
            let last = hi.floor().min(f64::from(n) - 1.0);
            // Both are whole numbers in [0, n - 1] here: the casts are exact.
            (first <= last).then(|| (first as u32, (last - first) as u32 + 1))
        };
        let (x0, width) = span(u_min, u_max, width_px)?;
        let (y0, height) = span(v_min, v_max, height_px)?;
        Some(Self {
            x0,
            y0,
            width,
            height,
        })
    }

    /// Pixel count.
    pub fn area(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }
}

/// Crop widths and heights are rounded up to a multiple of this (fewer sizes to cache), px.
const CROP_SIZE_STEP_PX: u32 = 32;
/// Crop images kept (one per size, least recently used dropped first).
/// A crop grown around a cut tag larger than this fraction of the image is not searched: the
/// full frame is (libapriltag's time grows with the pixels; half the image costs about as much
/// as a full-frame search's fallback-free part).
const GROWN_MAX_FRACTION: f64 = 0.5;
const CROP_CACHE_LEN: usize = 16;

/// Counts of one detection run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DetectCounts {
    /// Every tag36h11 detection libapriltag returned.
    pub raw: u32,
    /// Bundle tags kept.
    pub bundle: u32,
    /// Ids that are not the bundle's (ignored).
    pub foreign_id: u32,
    /// Bundle ids dropped for a low decision margin.
    pub low_margin: u32,
    /// Bundle ids seen twice in one frame (all copies dropped: one is a false detection).
    pub duplicate: u32,
    /// Bundle ids dropped for a corner at the image border (tag cut by the border).
    pub at_border: u32,
    /// Whether the fallback decimation was used (no bundle tag at the normal one).
    pub fallback: bool,
    /// The crop searched first (after alignment), if any.
    pub roi: Option<PixelRect>,
    /// A bundle id was found in the crop with a corner near one of the crop's inner edges (the
    /// tag may be cut by the crop): the full frame was searched.
    pub roi_cut: bool,
    /// The crop's tags moved so far from where the last measurement predicted them that another
    /// bundle tag may lie outside the crop: the full frame was searched (set by
    /// [`crate::vision::VisionPipeline`]).
    pub roi_moved: bool,
    /// The full frame was searched (no crop, or the crop gave no usable bundle tag). The other
    /// counts are those of the search whose tags were returned.
    pub full_frame: bool,
    /// A tag cut by the first crop's edge was searched again in a crop grown around it (`roi`
    /// is then the grown crop), instead of the full frame.
    pub roi_grown: bool,
    /// The crop came from the view gate (the platform estimate): a miss there is final, the
    /// full frame is searched only when a tag may be cut by the crop's edge.
    pub gate_crop: bool,
}

/// Which search gave a frame's tags (for the log: the latency of a frame depends on it).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum SearchKind {
    /// The crop predicted from the last measurement.
    Crop,
    /// A crop grown around a tag the first one may have cut, or towards tags that moved from
    /// the track.
    GrownCrop,
    /// The view gate's crop (where the platform estimate puts the bundle).
    GateCrop,
    /// The full frame.
    FullFrame,
}

impl DetectCounts {
    /// The search whose tags were returned.
    pub fn search_kind(&self) -> SearchKind {
        if self.full_frame {
            SearchKind::FullFrame
        } else if self.roi_grown || self.roi_moved {
            SearchKind::GrownCrop
        } else if self.gate_crop {
            SearchKind::GateCrop
        } else {
            SearchKind::Crop
        }
    }
}

/// libapriltag detector configured from the params, with its image buffer.
pub struct TagDetector {
    detector: Detector,
    image: Image,
    width_px: u32,
    height_px: u32,
    ids: Vec<u32>,
    min_margin: f32,
    border_px: f64,
    decimation: f32,
    fallback_decimation: f32,
    kept: Vec<TagObservation>,
    /// Cached crop images, most recently used last.
    crops: Vec<Image>,
    /// Crop origins are multiples of this, px.
    crop_align_px: u32,
    /// A bundle corner closer than this to an inner crop edge marks the crop as cut, px.
    crop_edge_px: f64,
    /// The last search's bundle tags cut by the crop's edge: the box of their corners
    /// `[u_min, v_min, u_max, v_max]` (libapriltag px, full image).
    cut_box_px: Option<[f64; 4]>,
    /// Whether a search may go on to the full frame ([`Self::set_full_frame_allowed`]).
    full_frame_allowed: bool,
}

impl std::fmt::Debug for TagDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TagDetector")
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .field("ids", &self.ids)
            .finish_non_exhaustive()
    }
}

impl TagDetector {
    /// Builds the detector (tag36h11, decimation, sigma, refine-edges, sharpening, threads from
    /// `vision`) and its image buffer (size from `camera`).
    pub fn new(camera: &CameraParams, vision: &VisionParams) -> Result<Self, VisionError> {
        let bits = vision.max_bits_corrected as usize;
        let mut detector = DetectorBuilder::new()
            .add_family_bits(Family::tag_36h11(), bits)
            .build()
            .map_err(|e| VisionError::Detector {
                reason: e.to_string(),
            })?;
        detector.set_decimation(vision.decimation as f32);
        detector.set_sigma(vision.blur_sigma_px as f32);
        detector.set_refine_edges(vision.refine_edges);
        detector.set_shapening(vision.decode_sharpening);
        detector.set_thread_number(vision.threads.min(255) as u8);
        // libapriltag's defaults except min_white_black_diff. The crate writes
        // `min_opposite_angle` as is into `cos_critical_rad`, so it carries cos(10°) here.
        detector.set_thresholds(QuadThresholds {
            min_cluster_pixels: 5,
            max_maxima_number: 10,
            min_angle: Angle::from_radians(10f64.to_radians()),
            min_opposite_angle: Angle::from_radians(10f64.to_radians().cos()),
            max_mse: r32(10.0),
            min_white_black_diff: vision.min_white_black_diff.min(255) as u8,
            deglitch: false,
        });
        let (w, h) = (camera.width_px as usize, camera.height_px as usize);
        let image = Image::zeros_with_stride(w, h, w).map_err(|e| VisionError::Detector {
            reason: format!("image buffer {w}x{h}: {e}"),
        })?;
        let decimation = vision.decimation as f32;
        let fallback_decimation = vision.fallback_decimation as f32;
        let mut crop_align_px = tile_px(decimation);
        let mut largest = decimation;
        if fallback_enabled(decimation, fallback_decimation) {
            crop_align_px = lcm(crop_align_px, tile_px(fallback_decimation));
            largest = largest.max(fallback_decimation);
        }
        Ok(Self {
            detector,
            image,
            width_px: camera.width_px,
            height_px: camera.height_px,
            ids: vision.tag_ids.clone(),
            min_margin: vision.min_decision_margin as f32,
            border_px: vision.border_margin_px,
            decimation,
            fallback_decimation,
            kept: Vec::with_capacity(2 * vision.tag_ids.len() + 4),
            crops: Vec::with_capacity(CROP_CACHE_LEN),
            crop_align_px,
            // Two threshold tiles of the largest decimation: libapriltag's local threshold of
            // a pixel uses the tiles around its own, which a crop edge cuts off.
            crop_edge_px: 8.0 * f64::from(largest.max(1.0)),
            cut_box_px: None,
            full_frame_allowed: true,
        })
    }

    /// A bundle corner found in a crop closer than this to one of the crop's inner edges (not
    /// the image's) marks the crop as cut ([`DetectCounts::roi_cut`]), px.
    pub fn crop_edge_px(&self) -> f64 {
        self.crop_edge_px
    }

    /// The crop actually searched for `roi`: clipped to the image, its origin moved down to
    /// the tile grid ([`Self::new`]), its size rounded up to a multiple of 32 px within the
    /// image. `None` when `roi` covers no pixel of the image or the crop would be the whole
    /// image.
    pub fn aligned_roi(&self, roi: &PixelRect) -> Option<PixelRect> {
        let (w, h) = (self.width_px, self.height_px);
        let x1 = roi.x0.saturating_add(roi.width).min(w);
        let y1 = roi.y0.saturating_add(roi.height).min(h);
        if roi.x0 >= x1 || roi.y0 >= y1 {
            return None;
        }
        let a = self.crop_align_px.max(1);
        let (x0, y0) = (roi.x0 / a * a, roi.y0 / a * a);
        let q = CROP_SIZE_STEP_PX;
        let width = ((x1 - x0).div_ceil(q) * q).min(w - x0);
        let height = ((y1 - y0).div_ceil(q) * q).min(h - y0);
        if width == w && height == h {
            return None;
        }
        Some(PixelRect {
            x0,
            y0,
            width,
            height,
        })
    }

    /// Detects the bundle's tags in the whole of `frame` (which must have the camera's size).
    /// The returned slice is valid until the next call.
    pub fn detect(
        &mut self,
        frame: &Frame,
    ) -> Result<(&[TagObservation], DetectCounts), VisionError> {
        self.detect_in(frame, None)
    }

    /// Detects the bundle's tags in `frame`, first in the crop `roi` (see
    /// [`Self::aligned_roi`]; at the normal decimation, then at the fallback one), then, when
    /// the crop gives no bundle tag or one that may be cut by the crop's edge, in the full
    /// frame (normal, then fallback decimation). Corners are in full-image coordinates either
    /// way. An empty or outside `roi` means the full frame. The slice is valid until the next
    /// call.
    pub fn detect_in(
        &mut self,
        frame: &Frame,
        roi: Option<PixelRect>,
    ) -> Result<(&[TagObservation], DetectCounts), VisionError> {
        self.search_crop(&mut &*frame, roi, false)
    }

    /// Whether the searches that follow may go on to the full frame (the default) or answer
    /// with their crops alone, and nothing without a crop (the pipeline's
    /// `VisionDemand::Crops`).
    pub fn set_full_frame_allowed(&mut self, allowed: bool) {
        self.full_frame_allowed = allowed;
    }

    /// As [`Self::detect_in`] (`only` false) or [`Self::detect_in_only`] (`only` true), on a
    /// frame whose pixels are asked for as they are read ([`FramePixels`]).
    pub fn detect_pixels(
        &mut self,
        src: &mut dyn FramePixels,
        roi: Option<PixelRect>,
        only: bool,
    ) -> Result<(&[TagObservation], DetectCounts), VisionError> {
        self.search_crop(src, roi, only)
    }

    /// As [`Self::detect_in`], but a crop that gives no bundle tag is the answer: the bundle
    /// cannot be elsewhere (the view gate's crop). The full frame is still searched when a tag
    /// found may be cut by the crop's edge, or without a usable crop.
    pub fn detect_in_only(
        &mut self,
        frame: &Frame,
        roi: PixelRect,
    ) -> Result<(&[TagObservation], DetectCounts), VisionError> {
        self.search_crop(&mut &*frame, Some(roi), true)
    }

    fn search_crop(
        &mut self,
        src: &mut dyn FramePixels,
        roi: Option<PixelRect>,
        only: bool,
    ) -> Result<(&[TagObservation], DetectCounts), VisionError> {
        let crop = roi.and_then(|r| self.aligned_roi(&r));
        let mut roi_cut = false;
        if let Some(rect) = crop {
            let frame = src.frame_with(Some(rect))?;
            frame.check(self.width_px, self.height_px)?;
            self.copy_crop(frame, rect)?;
            let mut counts = DetectCounts {
                roi: Some(rect),
                ..DetectCounts::default()
            };
            self.run(Some(rect), &mut counts);
            if self.kept.is_empty()
                && !counts.roi_cut
                && fallback_enabled(self.decimation, self.fallback_decimation)
            {
                self.detector.set_decimation(self.fallback_decimation);
                counts = DetectCounts {
                    roi: Some(rect),
                    fallback: true,
                    ..DetectCounts::default()
                };
                self.run(Some(rect), &mut counts);
                self.detector.set_decimation(self.decimation);
            }
            counts.gate_crop = only;
            if (!self.kept.is_empty() || only) && !counts.roi_cut {
                return Ok((&self.kept, counts));
            }
            roi_cut = counts.roi_cut;
            // A tag cut by the crop's edge: once more in the crop grown around it (the same
            // tiles, so the same tags as the full frame there), before the full frame.
            if let Some(grown) = counts.roi_cut.then(|| self.grown_roi(&rect)).flatten() {
                let frame = src.frame_with(Some(grown))?;
                frame.check(self.width_px, self.height_px)?;
                self.copy_crop(frame, grown)?;
                let mut again = DetectCounts {
                    roi: Some(grown),
                    roi_grown: true,
                    gate_crop: only,
                    ..DetectCounts::default()
                };
                self.run(Some(grown), &mut again);
                if !self.kept.is_empty() && !again.roi_cut {
                    return Ok((&self.kept, again));
                }
            }
        }
        if !self.full_frame_allowed {
            // Crops only: what they gave is the answer (a cut tag is not kept).
            if crop.is_none() {
                self.kept.clear();
            }
            let counts = DetectCounts {
                roi: crop,
                roi_cut,
                gate_crop: only && crop.is_some(),
                ..DetectCounts::default()
            };
            return Ok((&self.kept, counts));
        }
        let frame = src.frame_with(None)?;
        frame.check(self.width_px, self.height_px)?;
        self.copy_full(frame);
        let mut counts = DetectCounts::default();
        self.run(None, &mut counts);
        if self.kept.is_empty() && fallback_enabled(self.decimation, self.fallback_decimation) {
            self.detector.set_decimation(self.fallback_decimation);
            counts = DetectCounts {
                fallback: true,
                ..DetectCounts::default()
            };
            self.run(None, &mut counts);
            self.detector.set_decimation(self.decimation);
        }
        counts.roi = crop;
        counts.roi_cut = roi_cut;
        counts.full_frame = true;
        counts.gate_crop = only && crop.is_some();
        Ok((&self.kept, counts))
    }

    /// The crop grown around the tags the last search found cut by the edge of `rect`: `rect`
    /// and their corners' box grown by twice [`Self::crop_edge_px`] and 8 px on each side (a
    /// found quad is whole; what the crop's edge may have spoilt is the threshold of the tiles
    /// around it), aligned ([`Self::aligned_roi`]). `None` without cut tags, or when it
    /// would cover more than [`GROWN_MAX_FRACTION`] of the image (the full frame is then
    /// searched).
    fn grown_roi(&self, rect: &PixelRect) -> Option<PixelRect> {
        let [u0, v0, u1, v1] = self.cut_box_px?;
        let m = 2.0 * self.crop_edge_px + 8.0;
        let (rx1, ry1) = (
            f64::from(rect.x0 + rect.width) - 1.0,
            f64::from(rect.y0 + rect.height) - 1.0,
        );
        let grown = PixelRect::covering(
            (u0 - m).min(f64::from(rect.x0)),
            (v0 - m).min(f64::from(rect.y0)),
            (u1 + m).max(rx1),
            (v1 + m).max(ry1),
            self.width_px,
            self.height_px,
        )?;
        let aligned = self.aligned_roi(&grown)?;
        let image_area = u64::from(self.width_px) * u64::from(self.height_px);
        (aligned.area() as f64 <= GROWN_MAX_FRACTION * image_area as f64).then_some(aligned)
    }

    fn copy_full(&mut self, frame: &Frame) {
        let w = self.width_px as usize;
        let stride = self.image.stride();
        let dst = self.image.as_slice_mut();
        for (row_dst, row_src) in dst
            .chunks_exact_mut(stride)
            .zip(frame.pixels.chunks_exact(w))
        {
            row_dst[..w].copy_from_slice(row_src);
        }
    }

    /// Copies `rect` of `frame` into the cached crop image of its size (the last of `crops`).
    fn copy_crop(&mut self, frame: &Frame, rect: PixelRect) -> Result<(), VisionError> {
        let (cw, ch) = (rect.width as usize, rect.height as usize);
        match self
            .crops
            .iter()
            .position(|im| im.width() == cw && im.height() == ch)
        {
            Some(i) => {
                let im = self.crops.remove(i);
                self.crops.push(im);
            }
            None => {
                if self.crops.len() >= CROP_CACHE_LEN {
                    self.crops.remove(0);
                }
                let im =
                    Image::zeros_with_stride(cw, ch, cw).map_err(|e| VisionError::Detector {
                        reason: format!("crop buffer {cw}x{ch}: {e}"),
                    })?;
                self.crops.push(im);
            }
        }
        let Some(im) = self.crops.last_mut() else {
            return Ok(());
        };
        let w = self.width_px as usize;
        let (x0, y0) = (rect.x0 as usize, rect.y0 as usize);
        let stride = im.stride();
        for (row_dst, row_src) in im
            .as_slice_mut()
            .chunks_exact_mut(stride)
            .zip(frame.pixels.chunks_exact(w).skip(y0))
        {
            row_dst[..cw].copy_from_slice(&row_src[x0..x0 + cw]);
        }
        Ok(())
    }

    /// One libapriltag search of the full image (`crop = None`) or of the crop image (the last
    /// of `crops`, cut from `crop`), into `kept` and `counts`.
    fn run(&mut self, crop: Option<PixelRect>, counts: &mut DetectCounts) {
        let detections = match crop {
            None => self.detector.detect(&self.image),
            Some(_) => match self.crops.last() {
                Some(im) => self.detector.detect(im),
                None => Vec::new(),
            },
        };
        counts.raw = detections.len() as u32;
        self.kept.clear();
        self.cut_box_px = None;
        let (w, h) = (f64::from(self.width_px), f64::from(self.height_px));
        // Crop offset, and the inner crop edges (libapriltag coordinates, full image) a bundle
        // corner must keep clear of; the image's own edges are left to the border test.
        let (ox, oy) = crop.map_or((0.0, 0.0), |r| (f64::from(r.x0), f64::from(r.y0)));
        let inner = crop.map(|r| {
            let e = self.crop_edge_px;
            let (x1, y1) = (f64::from(r.x0 + r.width), f64::from(r.y0 + r.height));
            [
                if r.x0 > 0 { ox + e } else { f64::NEG_INFINITY },
                if r.y0 > 0 { oy + e } else { f64::NEG_INFINITY },
                if x1 < w { x1 - e } else { f64::INFINITY },
                if y1 < h { y1 - e } else { f64::INFINITY },
            ]
        });
        for d in &detections {
            let id = d.id() as u32;
            let Some(bundle_index) = self.ids.iter().position(|&b| b == id) else {
                counts.foreign_id += 1;
                continue;
            };
            let raw = d.corners().map(|[u, v]| [u + ox, v + oy]);
            if let Some([l, t, r, b]) = inner {
                if raw.iter().any(|&[u, v]| u < l || v < t || u > r || v > b) {
                    counts.roi_cut = true;
                    let mut bx = self.cut_box_px.unwrap_or([
                        f64::INFINITY,
                        f64::INFINITY,
                        f64::NEG_INFINITY,
                        f64::NEG_INFINITY,
                    ]);
                    for &[u, v] in &raw {
                        bx = [bx[0].min(u), bx[1].min(v), bx[2].max(u), bx[3].max(v)];
                    }
                    self.cut_box_px = Some(bx);
                    continue;
                }
            }
            if d.decision_margin() < self.min_margin {
                counts.low_margin += 1;
                continue;
            }
            let o = APRILTAG_TO_OPENCV_OFFSET_PX;
            let m = self.border_px;
            // Image area in OpenCV coordinates: [-0.5, w - 0.5] x [-0.5, h - 0.5].
            let inside = raw.iter().all(|&[u, v]| {
                let (u, v) = (u - o, v - o);
                u >= m - 0.5 && v >= m - 0.5 && u <= w - 0.5 - m && v <= h - 0.5 - m
            });
            if !inside {
                counts.at_border += 1;
                continue;
            }
            self.kept.push(TagObservation {
                id,
                bundle_index,
                corners_apriltag_px: raw,
                corners_px: raw.map(|[u, v]| [u - o, v - o]),
                decision_margin: d.decision_margin(),
                hamming: d.hamming() as u32,
            });
        }
        // A bundle id seen twice: one copy is a false detection and we cannot tell which.
        let mut i = 0;
        while i < self.kept.len() {
            let id = self.kept[i].id;
            let n = self.kept.iter().filter(|t| t.id == id).count();
            if n > 1 {
                counts.duplicate += n as u32;
                self.kept.retain(|t| t.id != id);
            } else {
                i += 1;
            }
        }
        counts.bundle = self.kept.len() as u32;
    }
}

/// Whether a second search at `fallback` is configured.
fn fallback_enabled(decimation: f32, fallback: f32) -> bool {
    fallback > 0.0 && fallback != decimation
}

/// libapriltag's threshold tile (4 px of the decimated image) in full-image px at
/// `decimation`; a multiple of the decimation step too (1.5 works on 3 x 3 blocks, the integer
/// factors sample every `factor`-th pixel, other values are truncated to an integer).
fn tile_px(decimation: f32) -> u32 {
    if decimation == 1.5 {
        6
    } else {
        4 * (decimation.floor() as u32).max(1)
    }
}

fn lcm(a: u32, b: u32) -> u32 {
    let (mut x, mut y) = (a, b);
    while y != 0 {
        (x, y) = (y, x % y);
    }
    a.checked_div(x).map_or(0, |q| q * b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    #[test]
    fn given_decimations_then_crops_align_to_their_threshold_tiles() {
        assert_eq!(tile_px(2.0), 8);
        assert_eq!(tile_px(1.5), 6);
        assert_eq!(tile_px(1.0), 4);
        assert_eq!(tile_px(3.7), 12, "libapriltag truncates other factors");
        assert_eq!(lcm(8, 6), 24);
        assert_eq!(lcm(8, 8), 8);
        assert_eq!(lcm(0, 8), 0);
        assert!(fallback_enabled(2.0, 1.5));
        assert!(!fallback_enabled(2.0, 0.0) && !fallback_enabled(2.0, 2.0));
    }

    #[test]
    fn given_rois_when_aligned_then_on_the_grid_inside_the_image_and_covering_them() {
        let p = Params::defaults().unwrap();
        let d = TagDetector::new(&p.camera, &p.vision).unwrap();
        assert_eq!(d.crop_align_px, 24, "decimation 2 and fallback 1.5");
        let (w, h) = (p.camera.width_px, p.camera.height_px);
        let mut n = 0;
        for x0 in (0..w + 40).step_by(37) {
            for y0 in (0..h + 40).step_by(41) {
                for (cw, ch) in [(1, 1), (30, 70), (100, 33), (300, 250), (700, 600)] {
                    let roi = PixelRect {
                        x0,
                        y0,
                        width: cw,
                        height: ch,
                    };
                    let Some(a) = d.aligned_roi(&roi) else {
                        assert!(
                            x0 >= w || y0 >= h || (x0 == 0 && y0 == 0 && cw >= w && ch >= h),
                            "{roi:?} is searched"
                        );
                        continue;
                    };
                    n += 1;
                    assert!(a.x0 % 24 == 0 && a.y0 % 24 == 0, "{a:?}");
                    assert!(
                        a.x0 + a.width <= w && a.y0 + a.height <= h,
                        "{a:?} in the image"
                    );
                    assert!(a.x0 <= x0 && a.y0 <= y0, "{roi:?} -> {a:?}");
                    assert!(
                        a.x0 + a.width >= (x0 + cw).min(w) && a.y0 + a.height >= (y0 + ch).min(h),
                        "{roi:?} -> {a:?} covers it"
                    );
                    assert!(
                        a.width % CROP_SIZE_STEP_PX == 0 || a.x0 + a.width == w,
                        "{a:?}: width on the size step or to the image edge"
                    );
                    assert!(a.height % CROP_SIZE_STEP_PX == 0 || a.y0 + a.height == h);
                    assert!(a.width < w || a.height < h, "never the whole image");
                }
            }
        }
        assert!(n > 500, "{n} crops checked");
    }
}

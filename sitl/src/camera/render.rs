//! Per-pixel ray-casting renderer: ground (textured), sky, deck, plate and tags, with adaptive
//! 16-sample supersampling of the pixels that straddle a platform or tag-cell edge, optional motion
//! blur, and seeded Gaussian sensor noise.

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::config::{CameraConfig, CameraError};
use super::model::{CameraModel, CameraPose};
use super::noise::GaussTable;
use super::scene::{BodyState, PlatformPose, SceneGeometry, MAX_TAGS};
use super::tags::{tag36h11_cell_mask, TAG_TOTAL_CELLS};
use super::texture::{texel_index, GroundTexture, SKY_INDEX, TEXEL_M, TEX_LEN, TEX_LOG2};

/// Number of samples of an edge pixel.
const SS: usize = 16;
/// Sample positions in the pixel (fractions of its width and height): a rank-1 lattice
/// (x = (k + ½)/16, y = (5k mod 16 + ½)/16), so that every sample has its own column and row
/// and the coverage of an axis-aligned edge is resolved to 1/16 px, not 1/4 as on a 4 x 4 grid.
const SAMPLES: [(f32, f32); SS] = {
    let mut s = [(0.0f32, 0.0f32); SS];
    let mut k = 0;
    while k < SS {
        s[k] = (
            (k as f32 + 0.5) / SS as f32,
            (((5 * k) % SS) as f32 + 0.5) / SS as f32,
        );
        k += 1;
    }
    s
};
/// Adding 1.5 * 2^23 to a float leaves round(x) in the low mantissa bits (|x| < 2^22).
const ROUND_MAGIC: f32 = 12_582_912.0;

/// Key of a ray that hits neither deck nor plate (ground or sky).
const KEY_NONE: u32 = 0;
/// Key of the deck surface.
const KEY_DECK: u32 = 1;
/// Key of the plate outside the tags.
const KEY_PLATE: u32 = 2;
/// Key of a black tag cell.
const KEY_TAG_BLACK: u32 = 3;
/// Key of a white tag cell (including the outer border).
const KEY_TAG_WHITE: u32 = 4;

/// What a rendered frame carries besides its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameInfo {
    /// Time of the middle of the exposure (s), the frame's timestamp.
    pub t_exposure_mid_s: f64,
    /// Exposure duration (s).
    pub exposure_s: f64,
    /// Number of frames rendered by this renderer before this one.
    pub frame_index: u64,
}

/// A rectangle of pixels, columns `x0..x1` and rows `y0..y1` (half-open).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelWindow {
    /// First column.
    pub x0: usize,
    /// One past the last column.
    pub x1: usize,
    /// First row.
    pub y0: usize,
    /// One past the last row.
    pub y1: usize,
}

impl PixelWindow {
    /// Whether `other` lies inside this window.
    pub fn contains(&self, other: &PixelWindow) -> bool {
        self.x0 <= other.x0 && other.x1 <= self.x1 && self.y0 <= other.y0 && other.y1 <= self.y1
    }
}

/// A frame begun by [`Renderer::begin_frame`]: its index and noise seed, so that its pixels can
/// be rendered in parts ([`Renderer::render_window`]) and come out as one [`Renderer::render`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameStamp {
    index: u64,
    seed: u32,
}

/// Projected black-border corners of one tag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagCornersPx {
    /// tag36h11 id.
    pub id: u16,
    /// Corners `(u, v)` in libapriltag's order (see [`super::TagSpec::corners_platform_m`]),
    /// OpenCV pixel convention; `None` if a corner is behind the camera or outside the model's
    /// valid radius.
    pub corners_px: Option<[[f64; 2]; 4]>,
    /// Whether all 4 corners (and so, the plate being planar, the whole black square) lie in
    /// the image.
    pub fully_in_image: bool,
    /// Whether the camera is behind the plate (platform x < 0), on the side of the tag's face:
    /// from the front the plate hides it.
    pub facing_camera: bool,
}

impl TagCornersPx {
    /// In the image and facing the camera: the whole tag is seen.
    pub fn visible(&self) -> bool {
        self.fully_in_image && self.facing_camera
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct TagRaster {
    y0: f32,
    z0: f32,
    inv_cell: f32,
    mask: u128,
}

/// Per sub-exposure geometry in f32 for the inner loops.
#[derive(Debug, Clone, Copy, Default)]
struct FrameGeom {
    /// Rotation camera → NED, row-major.
    r_nc: [[f32; 3]; 3],
    /// Camera north/east (m) and height above ground (m).
    c_n: f32,
    c_e: f32,
    h: f32,
    /// Rotation camera → platform, row-major, and camera centre in the platform frame (m).
    r_pc: [[f32; 3]; 3],
    c_p: [f32; 3],
    /// Mip selection constant 1 / (fx² texel²).
    mip_k: f32,
    deck_x0: f32,
    deck_half_w: f32,
    plate_half_w: f32,
    plate_h: f32,
    sky: f32,
    ground_mean: f32,
    ground_contrast: f32,
    deck: f32,
    plate: f32,
    white: f32,
    black: f32,
    ntags: usize,
}

/// The camera renderer. All buffers are allocated in [`Renderer::new`]; rendering a frame
/// allocates nothing.
#[derive(Debug, Clone)]
pub struct Renderer {
    cfg: CameraConfig,
    model: CameraModel,
    w: usize,
    h: usize,
    /// Undistorted normalised ray `(x/z, y/z)` through each pixel centre; empty without
    /// distortion (the rays are then affine in the pixel coordinates).
    rays_centre: Vec<[f32; 2]>,
    /// Same through each pixel corner, `(w + 1) x (h + 1)`, always filled.
    rays_corner: Vec<[f32; 2]>,
    /// `(x/z)` step per column and origin, `(y/z)` step per row and origin, when undistorted.
    affine: [f32; 4],
    /// One row of grey levels before noise.
    row_buf: Vec<f32>,
    /// One row of ground texture indices.
    idx_buf: Vec<u32>,
    /// Motion-blur accumulator (`w * h`, allocated only when blur is on).
    accum: Vec<f32>,
    keys_top: Vec<u32>,
    keys_bot: Vec<u32>,
    /// Plate-plane coordinates of a row of corner rays.
    yz_buf: Vec<[f32; 2]>,
    tags: [TagRaster; MAX_TAGS],
    texture: GroundTexture,
    noise: GaussTable,
    rng: ChaCha8Rng,
    frame_index: u64,
    isa: Isa,
}

/// The instruction set the renderer's inner loops run on. Both give the same bytes; AVX2
/// (x86-64 CPUs since 2013, chosen at run time when the CPU has it) vectorises the ground,
/// hit-test and noise loops over 8 pixels instead of 4.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// The target's baseline (SSE2 on x86-64).
    Baseline,
    /// x86-64 with AVX2.
    Avx2,
}

impl Isa {
    /// The best one this CPU runs.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
        Isa::Baseline
    }
}

impl Renderer {
    /// Builds a renderer whose noise stream is seeded by `cfg.seed_offset` alone.
    pub fn new(cfg: &CameraConfig) -> Result<Self, CameraError> {
        Self::with_seed(cfg, 0)
    }

    /// Builds a renderer whose noise stream and ground texture are seeded by
    /// `run_seed + cfg.seed_offset`.
    pub fn with_seed(cfg: &CameraConfig, run_seed: u64) -> Result<Self, CameraError> {
        let model = CameraModel::new(cfg)?;
        let (w, h) = (cfg.width_px as usize, cfg.height_px as usize);
        let distorted = cfg.distortion.iter().any(|&k| k != 0.0);
        let mut rays_centre = Vec::with_capacity(if distorted { w * h } else { 0 });
        if distorted {
            for j in 0..h {
                for i in 0..w {
                    let (x, y) = model.undistort_px(i as f64, j as f64)?;
                    rays_centre.push([x as f32, y as f32]);
                }
            }
        }
        let affine = [
            (1.0 / cfg.fx_px) as f32,
            (-cfg.cx_px / cfg.fx_px) as f32,
            (1.0 / cfg.fy_px) as f32,
            (-cfg.cy_px / cfg.fy_px) as f32,
        ];
        let mut rays_corner = Vec::with_capacity((w + 1) * (h + 1));
        for j in 0..=h {
            for i in 0..=w {
                let (x, y) = model.undistort_px(i as f64 - 0.5, j as f64 - 0.5)?;
                rays_corner.push([x as f32, y as f32]);
            }
        }
        let seed = run_seed.wrapping_add(cfg.seed_offset);
        Ok(Self {
            cfg: cfg.clone(),
            model,
            w,
            h,
            rays_centre,
            rays_corner,
            affine,
            row_buf: vec![0.0; w],
            idx_buf: vec![0; w],
            accum: if cfg.motion_blur {
                vec![0.0; w * h]
            } else {
                Vec::new()
            },
            keys_top: vec![0; w + 1],
            keys_bot: vec![0; w + 1],
            yz_buf: vec![[0.0; 2]; w + 1],
            tags: [TagRaster::default(); MAX_TAGS],
            texture: GroundTexture::new(seed),
            noise: GaussTable::new(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            frame_index: 0,
            isa: Isa::detect(),
        })
    }

    /// The camera model (intrinsics, distortion, mount) used for rendering and projection.
    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// The instruction set the inner loops run on.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Runs the inner loops on `isa`, if this CPU has it (else the detected one stays); returns
    /// the one in use. The bytes do not depend on it: this is for tests and benchmarks.
    pub fn set_isa(&mut self, isa: Isa) -> Isa {
        if isa == Isa::Baseline || Isa::detect() == isa {
            self.isa = isa;
        }
        self.isa
    }

    /// The configuration this renderer was built from.
    pub fn config(&self) -> &CameraConfig {
        &self.cfg
    }

    /// Projects a NED point (m) into the image of the camera on `body`, with the same pinhole
    /// and distortion model the renderer inverts; OpenCV pixel-centre convention.
    pub fn project(&self, body: &BodyState, p_ned_m: &Vector3<f64>) -> Option<(f64, f64)> {
        self.model.project_ned(body, p_ned_m)
    }

    /// Projected black-border corners of every tag of `scene`, in libapriltag's corner order.
    pub fn tag_corners_px(
        &self,
        body: &BodyState,
        platform: &PlatformPose,
        scene: &SceneGeometry,
    ) -> Vec<TagCornersPx> {
        let c_ned_m = self.model.camera_pose(body).c_ned_m;
        let facing_camera = platform.to_platform(&c_ned_m).x < 0.0;
        scene
            .tags
            .iter()
            .map(|t| {
                let mut px = [[0.0; 2]; 4];
                let mut ok = true;
                let mut inside = true;
                for (k, c) in t.corners_platform_m().iter().enumerate() {
                    match self.project(body, &platform.to_ned(c)) {
                        Some((u, v)) => {
                            px[k] = [u, v];
                            inside &= self.model.in_image(u, v);
                        }
                        None => ok = false,
                    }
                }
                TagCornersPx {
                    id: t.id,
                    corners_px: ok.then_some(px),
                    fully_in_image: ok && inside,
                    facing_camera,
                }
            })
            .collect()
    }

    /// Renders one 8-bit grayscale frame (row-major, `width * height` bytes) into `out`, for
    /// the body and platform poses at the middle of the exposure, `t_s`. With motion blur on,
    /// `blur_samples` sub-exposures over `exposure_s` are averaged, the poses extrapolated with
    /// their velocities.
    pub fn render(
        &mut self,
        body: &BodyState,
        platform: &PlatformPose,
        scene: &SceneGeometry,
        t_s: f64,
        out: &mut [u8],
    ) -> Result<FrameInfo, CameraError> {
        let stamp = self.begin_frame();
        let (info, _) = self.render_window(&stamp, body, platform, scene, t_s, None, out)?;
        Ok(info)
    }

    /// Skips one frame without rendering it: the random stream and the frame index advance as
    /// [`Self::render`] would advance them, so the frames rendered afterwards are the same
    /// pixels as when every frame is rendered (a lockstep runner skips frames nobody searches).
    pub fn skip(&mut self) {
        let _ = self.begin_frame();
    }

    /// Begins the next frame: draws its noise seed and takes its index, as [`Self::render`]
    /// and [`Self::skip`] do. Its pixels are then rendered by [`Self::render_window`], in one
    /// go or in parts.
    pub fn begin_frame(&mut self) -> FrameStamp {
        let stamp = FrameStamp {
            index: self.frame_index,
            seed: self.rng.random(),
        };
        self.frame_index += 1;
        stamp
    }

    /// Renders the pixels of `window` (the whole frame for `None`) of the frame `stamp` into
    /// `out` (the whole frame's buffer) and leaves the others as they are. The window is first
    /// widened to whole runs of the ground texture's mip selection (16 columns) and clipped to
    /// the image; it is returned. Every pixel rendered is the one [`Self::render`] gives for
    /// that frame (same noise, same mip levels, same supersampling): a lockstep runner renders
    /// only what the detector reads.
    #[allow(clippy::too_many_arguments)]
    pub fn render_window(
        &mut self,
        stamp: &FrameStamp,
        body: &BodyState,
        platform: &PlatformPose,
        scene: &SceneGeometry,
        t_s: f64,
        window: Option<PixelWindow>,
        out: &mut [u8],
    ) -> Result<(FrameInfo, PixelWindow), CameraError> {
        if out.len() != self.w * self.h {
            return Err(CameraError::BufferSize {
                expected: self.w * self.h,
                got: out.len(),
            });
        }
        scene.validate()?;
        let win = self.widened(window);
        let blur = self.cfg.motion_blur && self.cfg.exposure_s > 0.0 && self.cfg.blur_samples > 1;
        let frame_seed = stamp.seed;
        if blur {
            let n = self.cfg.blur_samples;
            let w = self.w;
            for row in self.accum.chunks_exact_mut(w).take(win.y1).skip(win.y0) {
                row[win.x0..win.x1].fill(0.0);
            }
            let weight = 1.0 / n as f32;
            for k in 0..n {
                let dt = self.cfg.exposure_s * ((f64::from(k) + 0.5) / f64::from(n) - 0.5);
                let (b, p) = (body.extrapolated(dt), platform.extrapolated(dt));
                self.render_exposure(&b, &p, scene, Sink::Accum(weight), win);
            }
            let sigma = self.cfg.noise_sigma_grey as f32;
            for j in win.y0..win.y1 {
                let span = j * w + win.x0..j * w + win.x1;
                let first = span.start as u32;
                let idx = &mut self.idx_buf[..win.x1 - win.x0];
                let (row_in, row_out) = (&self.accum[span.clone()], &mut out[span]);
                quantize_row(&self.noise, sigma, frame_seed, first, row_in, idx, row_out);
            }
        } else {
            self.render_exposure(body, platform, scene, Sink::Out(out, frame_seed), win);
        }
        let info = FrameInfo {
            t_exposure_mid_s: t_s,
            exposure_s: self.cfg.exposure_s,
            frame_index: stamp.index,
        };
        Ok((info, win))
    }

    /// `window` (whole frame for `None`) clipped to the image, its columns widened to whole
    /// runs of [`GROUND_CHUNK`] counted from column 0 (the mip level is chosen per run).
    fn widened(&self, window: Option<PixelWindow>) -> PixelWindow {
        let Some(r) = window else {
            return PixelWindow {
                x0: 0,
                x1: self.w,
                y0: 0,
                y1: self.h,
            };
        };
        let x1 = r.x1.min(self.w);
        let y1 = r.y1.min(self.h);
        let x0 = (r.x0.min(x1) / GROUND_CHUNK) * GROUND_CHUNK;
        let x1 = x1
            .div_ceil(GROUND_CHUNK)
            .saturating_mul(GROUND_CHUNK)
            .min(self.w);
        PixelWindow {
            x0,
            x1,
            y0: r.y0.min(y1),
            y1,
        }
    }

    fn frame_geom(
        &mut self,
        body: &BodyState,
        platform: &PlatformPose,
        scene: &SceneGeometry,
    ) -> FrameGeom {
        let cam: CameraPose = self.model.camera_pose(body);
        let r_nc: Matrix3<f64> = cam.q_ned_cam.to_rotation_matrix().into_inner();
        let q_np = platform.q_ned_platform();
        let r_pc: Matrix3<f64> = (q_np.inverse() * cam.q_ned_cam)
            .to_rotation_matrix()
            .into_inner();
        let c_p = q_np.inverse() * (cam.c_ned_m - platform.p_ned_m);
        let m32 = |m: &Matrix3<f64>| {
            let mut a = [[0.0f32; 3]; 3];
            for (r, row) in a.iter_mut().enumerate() {
                for (c, v) in row.iter_mut().enumerate() {
                    *v = m[(r, c)] as f32;
                }
            }
            a
        };
        for (slot, t) in self.tags.iter_mut().zip(scene.tags.iter()) {
            let cell = t.size_m / 8.0;
            let half_outer = 0.5 * t.outer_size_m();
            *slot = TagRaster {
                y0: (t.centre_yz_platform_m[0] - half_outer) as f32,
                z0: (t.centre_yz_platform_m[1] - half_outer) as f32,
                inv_cell: (1.0 / cell) as f32,
                mask: tag36h11_cell_mask(t.id).unwrap_or(0),
            };
        }
        let s = &scene.shading;
        let fx = self.model.fx_px.min(self.model.fy_px) as f32;
        let h = (-cam.c_ned_m.z).max(1e-3) as f32;
        FrameGeom {
            r_nc: m32(&r_nc),
            c_n: cam.c_ned_m.x as f32,
            c_e: cam.c_ned_m.y as f32,
            h,
            r_pc: m32(&r_pc),
            c_p: [c_p.x as f32, c_p.y as f32, c_p.z as f32],
            mip_k: h * h / (fx * fx * TEXEL_M * TEXEL_M),
            deck_x0: -scene.deck_length_m as f32,
            deck_half_w: (0.5 * scene.deck_width_m) as f32,
            plate_half_w: (0.5 * scene.plate_width_m) as f32,
            plate_h: scene.plate_height_m as f32,
            sky: s.sky_grey as f32,
            ground_mean: s.ground_mean_grey as f32,
            ground_contrast: s.ground_contrast_grey as f32,
            deck: s.deck_grey as f32,
            plate: s.plate_grey as f32,
            white: s.tag_white_grey as f32,
            black: s.tag_black_grey as f32,
            ntags: scene.tags.len().min(MAX_TAGS),
        }
    }

    /// Renders one exposure of `win` into `sink`, with the instruction set chosen in
    /// [`Self::with_seed`] (see [`Isa`]): the same code, compiled twice.
    fn render_exposure(
        &mut self,
        body: &BodyState,
        platform: &PlatformPose,
        scene: &SceneGeometry,
        sink: Sink<'_>,
        win: PixelWindow,
    ) {
        #[cfg(target_arch = "x86_64")]
        if self.isa == Isa::Avx2 {
            // SAFETY: `isa` is `Avx2` only when `Isa::detect` found AVX2 on this CPU at
            // construction, or `set_isa` checked it; `render_exposure_avx2` enables nothing more.
            #[allow(unsafe_code)]
            unsafe {
                self.render_exposure_avx2(body, platform, scene, sink, win);
            }
            return;
        }
        self.render_exposure_body(body, platform, scene, sink, win);
    }

    /// [`Self::render_exposure_body`] compiled for AVX2. Rust never contracts a multiply and
    /// an add into an FMA, and every vector lane rounds as the scalar code does, so the pixels
    /// are the bytes of the baseline build (`sitl/tests/camera.rs` compares them).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn render_exposure_avx2(
        &mut self,
        body: &BodyState,
        platform: &PlatformPose,
        scene: &SceneGeometry,
        sink: Sink<'_>,
        win: PixelWindow,
    ) {
        self.render_exposure_body(body, platform, scene, sink, win);
    }

    #[inline(always)]
    fn render_exposure_body(
        &mut self,
        body: &BodyState,
        platform: &PlatformPose,
        scene: &SceneGeometry,
        mut sink: Sink<'_>,
        win: PixelWindow,
    ) {
        let g = self.frame_geom(body, platform, scene);
        self.texture
            .set_shading(g.sky, g.ground_mean, g.ground_contrast);
        let tex = self.texture.grey();
        let w = self.w;
        let sigma = self.cfg.noise_sigma_grey as f32;
        // Deck, plate and tags are looked for only inside the platform's bounding box; there a
        // pixel whose 4 corners see the same surface / tag colour takes that surface's grey,
        // the others are supersampled (16 samples). Everything else is ground or sky.
        let (i0, i1, j0, j1) = self
            .platform_bbox(body, platform, scene)
            .map(|(i0, i1, j0, j1)| {
                let (i0, i1) = (i0.max(win.x0), i1.min(win.x1));
                let (j0, j1) = (j0.max(win.y0), j1.min(win.y1));
                if i0 < i1 && j0 < j1 {
                    (i0, i1, j0, j1)
                } else {
                    (0, 0, 0, 0)
                }
            })
            .unwrap_or((0, 0, 0, 0));
        let stride = w + 1;
        let cols = win.x1 - win.x0;
        let tags = &self.tags[..g.ntags];
        if j0 < j1 {
            let rays = &self.rays_corner[j0 * stride + i0..=j0 * stride + i1];
            let keys = &mut self.keys_top[..=i1 - i0];
            platform_keys(&g, tags, rays, keys, &mut self.yz_buf[..=i1 - i0]);
        }
        let [ax, bx, ay, by] = self.affine;
        for j in win.y0..win.y1 {
            let row = &mut self.row_buf[..cols];
            let idx = &mut self.idx_buf[..cols];
            let in_rows = j >= j0 && j < j1;
            // Ground and sky for the whole row (vectorised); the platform overwrites its pixels.
            if self.rays_centre.is_empty() {
                let y = ay * j as f32 + by;
                let ray = |i: usize| (ax * (i as i32) as f32 + bx, y);
                ground_row(&g, tex, row, idx, win.x0, ray);
            } else {
                let rays = &self.rays_centre[j * w..(j + 1) * w];
                ground_row(&g, tex, row, idx, win.x0, |i| (rays[i][0], rays[i][1]));
            }
            if in_rows {
                let rays = &self.rays_corner[(j + 1) * stride + i0..=(j + 1) * stride + i1];
                let keys = &mut self.keys_bot[..=i1 - i0];
                platform_keys(&g, tags, rays, keys, &mut self.yz_buf[..=i1 - i0]);
                for (k, px) in row[i0 - win.x0..i1 - win.x0].iter_mut().enumerate() {
                    let i = i0 + k;
                    let key = self.keys_top[k];
                    let uniform = key == self.keys_top[k + 1]
                        && key == self.keys_bot[k]
                        && key == self.keys_bot[k + 1];
                    if uniform {
                        if key != KEY_NONE {
                            *px = key_value(&g, key);
                        }
                        continue;
                    }
                    let c00 = self.rays_corner[j * stride + i];
                    let c10 = self.rays_corner[j * stride + i + 1];
                    let c01 = self.rays_corner[(j + 1) * stride + i];
                    let c11 = self.rays_corner[(j + 1) * stride + i + 1];
                    let mut sum = 0.0f32;
                    for &(a, b) in &SAMPLES {
                        let mut d = [0.0f32; 2];
                        for (c, dc) in d.iter_mut().enumerate() {
                            let top = c00[c] + a * (c10[c] - c00[c]);
                            let bot = c01[c] + a * (c11[c] - c01[c]);
                            *dc = top + b * (bot - top);
                        }
                        let key = platform_key(&g, tags, d[0], d[1]);
                        sum += if key == KEY_NONE {
                            ground_or_sky(&g, tex, d[0], d[1])
                        } else {
                            key_value(&g, key)
                        };
                    }
                    *px = sum / SS as f32;
                }
                std::mem::swap(&mut self.keys_top, &mut self.keys_bot);
            }
            let span = j * w + win.x0..j * w + win.x1;
            match &mut sink {
                Sink::Out(out, seed) => {
                    let first = span.start as u32;
                    quantize_row(&self.noise, sigma, *seed, first, row, idx, &mut out[span]);
                }
                Sink::Accum(weight) => {
                    for (a, v) in self.accum[span].iter_mut().zip(row.iter()) {
                        *a += *weight * v;
                    }
                }
            }
        }
    }

    /// Pixel box `[i0, i1) x [j0, j1)` that contains the visible deck and plate (their
    /// outlines clipped to the camera's near plane, then projected), `None` when out of view.
    fn platform_bbox(
        &self,
        body: &BodyState,
        platform: &PlatformPose,
        scene: &SceneGeometry,
    ) -> Option<(usize, usize, usize, usize)> {
        const Z_NEAR_M: f64 = 0.01;
        const N: usize = 16;
        let (l, hw, pw, ph) = (
            scene.deck_length_m,
            0.5 * scene.deck_width_m,
            0.5 * scene.plate_width_m,
            scene.plate_height_m,
        );
        let cam = self.model.camera_pose(body);
        let q_cn = cam.q_ned_cam.inverse();
        let to_cam =
            |x: f64, y: f64, z: f64| q_cn * (platform.to_ned(&Vector3::new(x, y, z)) - cam.c_ned_m);
        let deck = [
            to_cam(-l, -hw, 0.0),
            to_cam(0.0, -hw, 0.0),
            to_cam(0.0, hw, 0.0),
            to_cam(-l, hw, 0.0),
        ];
        let plate = [
            to_cam(0.0, -pw, 0.0),
            to_cam(0.0, pw, 0.0),
            to_cam(0.0, pw, -ph),
            to_cam(0.0, -pw, -ph),
        ];
        let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        let rv = self.model.valid_radius;
        for poly in [deck, plate] {
            // Sutherland-Hodgman against z >= Z_NEAR_M (at most 5 vertices out of 4).
            let mut clipped = [Vector3::zeros(); 5];
            let mut n = 0;
            for e in 0..4 {
                let (a, b) = (poly[e], poly[(e + 1) % 4]);
                let (ina, inb) = (a.z >= Z_NEAR_M, b.z >= Z_NEAR_M);
                if ina {
                    clipped[n] = a;
                    n += 1;
                }
                if ina != inb && n < 5 {
                    let s = (Z_NEAR_M - a.z) / (b.z - a.z);
                    clipped[n] = a + (b - a) * s;
                    n += 1;
                }
            }
            for e in 0..n {
                let (a, b) = (clipped[e], clipped[(e + 1) % n]);
                for k in 0..N {
                    let p = a + (b - a) * (k as f64 / N as f64);
                    let (mut x, mut y) = (p.x / p.z, p.y / p.z);
                    // Beyond the valid radius the point is outside the image: keep it there, in
                    // its direction, without letting the polynomial fold it back in.
                    let r = x.hypot(y);
                    if r > rv {
                        x *= rv / r;
                        y *= rv / r;
                    }
                    let (xd, yd) = self.model.distort(x, y);
                    let u = self.model.fx_px * xd + self.model.cx_px;
                    let v = self.model.fy_px * yd + self.model.cy_px;
                    umin = umin.min(u);
                    umax = umax.max(u);
                    vmin = vmin.min(v);
                    vmax = vmax.max(v);
                }
            }
        }
        let margin = 3.0;
        let clip = |x: f64, n: usize| x.clamp(0.0, n as f64) as usize;
        let i0 = clip((umin - margin).floor(), self.w);
        let i1 = clip((umax + margin).ceil(), self.w);
        let j0 = clip((vmin - margin).floor(), self.h);
        let j1 = clip((vmax + margin).ceil(), self.h);
        (i0 < i1 && j0 < j1).then_some((i0, i1, j0, j1))
    }
}

/// Where a rendered row goes.
enum Sink<'a> {
    /// Quantise with noise (frame seed) into the output frame.
    Out(&'a mut [u8], u32),
    /// Add, weighted, into the motion-blur accumulator.
    Accum(f32),
}

/// Ground or sky for a run of pixels starting at column `first`; `ray(i)` gives the
/// normalised ray of column `i`.
#[inline(always)]
fn ground_row(
    g: &FrameGeom,
    tex: &[u8; TEX_LEN],
    row: &mut [f32],
    idx: &mut [u32],
    first: usize,
    ray: impl Fn(usize) -> (f32, f32),
) {
    // The mip level is taken per run of GROUND_CHUNK pixels (the coarser of its two ends), so
    // that the per-pixel index computation has uniform shifts and vectorises; the table
    // gather is a second, scalar loop.
    for (c, chunk) in idx.chunks_mut(GROUND_CHUNK).enumerate() {
        let base = first + c * GROUND_CHUNK;
        let (x0, y0) = ray(base);
        let (x1, y1) = ray(base + chunk.len() - 1);
        let level = ground_level(g, x0, y0).max(ground_level(g, x1, y1));
        for (k, o) in chunk.iter_mut().enumerate() {
            let (x, y) = ray(base + k);
            *o = ground_index_at(g, x, y, level);
        }
    }
    for (f, &i) in row.iter_mut().zip(idx.iter()) {
        *f = f32::from(tex[i as usize & (TEX_LEN - 1)]);
    }
}

/// Adds noise and rounds a row to 8 bits; `first_index` is the row's first pixel index.
#[inline(always)]
fn quantize_row(
    noise: &GaussTable,
    sigma: f32,
    seed: u32,
    first_index: u32,
    row: &[f32],
    idx: &mut [u32],
    out: &mut [u8],
) {
    if sigma == 0.0 {
        for (o, &v) in out.iter_mut().zip(row) {
            *o = to_u8(v);
        }
        return;
    }
    // Two loops: the hash vectorises, the table gather stays scalar.
    for (k, i) in idx.iter_mut().enumerate() {
        *i = GaussTable::index(seed, first_index + k as u32);
    }
    for ((o, &v), &i) in out.iter_mut().zip(row).zip(idx.iter()) {
        *o = to_u8(v + sigma * noise.at(i));
    }
}

#[inline(always)]
fn rotate(m: &[[f32; 3]; 3], x: f32, y: f32) -> [f32; 3] {
    [
        m[0][0] * x + m[0][1] * y + m[0][2],
        m[1][0] * x + m[1][1] * y + m[1][2],
        m[2][0] * x + m[2][1] * y + m[2][2],
    ]
}

/// Pixels that share one texture mip level in [`ground_row`].
const GROUND_CHUNK: usize = 16;

/// Mip level of the ground texture for the pixel footprint along camera ray `(x, y, 1)`
/// (`TEX_LOG2` for rays that miss the ground).
#[inline(always)]
fn ground_level(g: &FrameGeom, x: f32, y: f32) -> u32 {
    let rz = g.r_nc[2][0] * x + g.r_nc[2][1] * y + g.r_nc[2][2];
    let inv_rz = 1.0 / rz.max(1e-6);
    // Footprint² in texels² ≈ (distance / f)² / cos(incidence), distance = t |r|, cos = rz/|r|:
    // h² |r|³ / rz³ / (f² texel²); `mip_k` holds h² / (f² texel²); |r|³ = n2^1.5 is
    // approximated by n2 (1 + n2) / 2 (exact at the axis, +5% at the image corner).
    let n2 = x * x + y * y + 1.0;
    let q = g.mip_k * (0.5 * n2 * (1.0 + n2)) * inv_rz * inv_rz * inv_rz;
    // floor(log2(q)) / 2 from the float's exponent, clamped to [0, TEX_LOG2].
    let e = ((q.to_bits() >> 23) & 0xff) as i32 - 127;
    (e >> 1).clamp(0, TEX_LOG2 as i32) as u32
}

/// Index into the ground texture's grey table (texel at mip `level`, or the sky entry) for the
/// camera ray `(x, y, 1)`. Branch-free with shifts uniform over a run of pixels, so a loop
/// over pixels at one level auto-vectorises on baseline x86-64 (SSE2).
#[inline(always)]
fn ground_index_at(g: &FrameGeom, x: f32, y: f32, level: u32) -> u32 {
    let r = rotate(&g.r_nc, x, y);
    let sky = r[2] <= 1e-6;
    let t = g.h / r[2].max(1e-6);
    let gn = (g.c_n + t * r[0]) * (1.0 / TEXEL_M);
    let ge = (g.c_e + t * r[1]) * (1.0 / TEXEL_M);
    // Texel coordinates: round() in the low mantissa bits; the tile wraps.
    let ix = (gn + ROUND_MAGIC).to_bits();
    let iy = (ge + ROUND_MAGIC).to_bits();
    let level = level.min(TEX_LOG2);
    let mask = (1u32 << (TEX_LOG2 - level)) - 1;
    let idx = texel_index(level, (ix >> level) & mask, (iy >> level) & mask);
    if sky {
        SKY_INDEX
    } else {
        idx
    }
}

/// [`ground_index_at`] at the pixel's own mip level.
#[inline(always)]
fn ground_index(g: &FrameGeom, x: f32, y: f32) -> u32 {
    ground_index_at(g, x, y, ground_level(g, x, y))
}

/// Rounds and saturates a grey level to 0..=255 (NaN gives 0) without a float-to-int
/// conversion.
#[inline(always)]
fn to_u8(v: f32) -> u8 {
    // A NaN stays NaN through `clamp` and its quiet-NaN mantissa masks to 0.
    int_of(v.clamp(0.0, 255.0)) as u8
}

/// round(v) for 0 <= v < 2^22 without a float-to-int conversion (vectorises on SSE2).
#[inline(always)]
fn int_of(v: f32) -> u32 {
    (v + ROUND_MAGIC).to_bits() & 0x3f_ffff
}

/// Grey level of the ground or sky along the camera ray `(x, y, 1)`.
#[inline(always)]
fn ground_or_sky(g: &FrameGeom, tex: &[u8; TEX_LEN], x: f32, y: f32) -> f32 {
    f32::from(tex[ground_index(g, x, y) as usize & (TEX_LEN - 1)])
}

/// Deck or plate hit of the camera ray `(x, y, 1)`: `(key, y, z)` with key `KEY_NONE`,
/// `KEY_DECK` or `KEY_PLATE`, and the plate-plane coordinates of the hit (m, platform frame;
/// meaningful for `KEY_PLATE`). Branch-free (divisions by zero give infinities or NaNs that
/// fail the comparisons), so that a loop over rays vectorises.
#[inline(always)]
fn platform_hit(g: &FrameGeom, x: f32, y: f32) -> (u32, f32, f32) {
    let r = rotate(&g.r_pc, x, y);
    let c = g.c_p;
    // Deck: plane z = 0.
    let td = -c[2] / r[2];
    let dx = c[0] + td * r[0];
    let dy = c[1] + td * r[1];
    let deck = td > 0.0 && dx >= g.deck_x0 && dx <= 0.0 && dy.abs() <= g.deck_half_w;
    // Plate: plane x = 0.
    let tp = -c[0] / r[0];
    let py = c[1] + tp * r[1];
    let pz = c[2] + tp * r[2];
    let plate = tp > 0.0 && py.abs() <= g.plate_half_w && pz >= -g.plate_h && pz <= 0.0;
    let plate_first = plate && !(deck && td <= tp);
    let key = if plate_first {
        KEY_PLATE
    } else if deck {
        KEY_DECK
    } else {
        KEY_NONE
    };
    (key, py, pz)
}

/// Tag cell colour key at plate coordinates `(y, z)` of the back face, or `KEY_PLATE`.
#[inline(always)]
fn tag_key(tags: &[TagRaster], py: f32, pz: f32) -> u32 {
    for tag in tags {
        let col = (py - tag.y0) * tag.inv_cell;
        let row = (pz - tag.z0) * tag.inv_cell;
        let lim = TAG_TOTAL_CELLS as f32;
        if col >= 0.0 && row >= 0.0 && col < lim && row < lim {
            let cell = row as u32 * TAG_TOTAL_CELLS as u32 + col as u32;
            return if (tag.mask >> cell) & 1 == 1 {
                KEY_TAG_WHITE
            } else {
                KEY_TAG_BLACK
            };
        }
    }
    KEY_PLATE
}

/// Which platform surface (or tag cell colour) the camera ray `(x, y, 1)` hits first.
#[inline(always)]
fn platform_key(g: &FrameGeom, tags: &[TagRaster], x: f32, y: f32) -> u32 {
    let (key, py, pz) = platform_hit(g, x, y);
    if key == KEY_PLATE && g.c_p[0] < 0.0 {
        tag_key(tags, py, pz)
    } else {
        key
    }
}

/// [`platform_key`] for a run of rays: the hit test vectorises (plate coordinates kept in
/// `yz`), the tag lookup runs only on the back-face plate hits.
#[inline(always)]
fn platform_keys(
    g: &FrameGeom,
    tags: &[TagRaster],
    rays: &[[f32; 2]],
    keys: &mut [u32],
    yz: &mut [[f32; 2]],
) {
    for ((k, d), p) in keys.iter_mut().zip(rays).zip(yz.iter_mut()) {
        let (key, py, pz) = platform_hit(g, d[0], d[1]);
        *k = key;
        *p = [py, pz];
    }
    if g.c_p[0] < 0.0 && !tags.is_empty() {
        for (k, p) in keys.iter_mut().zip(yz.iter()) {
            if *k == KEY_PLATE {
                *k = tag_key(tags, p[0], p[1]);
            }
        }
    }
}

/// Grey level of a platform key (not `KEY_NONE`).
#[inline(always)]
fn key_value(g: &FrameGeom, key: u32) -> f32 {
    match key {
        KEY_DECK => g.deck,
        KEY_PLATE => g.plate,
        KEY_TAG_WHITE => g.white,
        _ => g.black,
    }
}

/// Writes an 8-bit grayscale image as binary PGM (P5), for debugging.
pub fn write_pgm(
    path: &std::path::Path,
    width_px: usize,
    height_px: usize,
    pixels: &[u8],
) -> Result<(), CameraError> {
    let io = |e: std::io::Error| CameraError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    if pixels.len() != width_px * height_px {
        return Err(CameraError::BufferSize {
            expected: width_px * height_px,
            got: pixels.len(),
        });
    }
    let mut data = format!("P5\n{width_px} {height_px}\n255\n").into_bytes();
    data.extend_from_slice(pixels);
    std::fs::write(path, data).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vectorisable float index math agrees with the texture's storage layout.
    #[test]
    fn ground_index_matches_texel_index() {
        // Camera 1 m above ground looking straight down: ray (0, 0, 1) hits (c_n, c_e).
        let mut g = FrameGeom {
            r_nc: [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            h: 1.0,
            ..FrameGeom::default()
        };
        for level in 0..=TEX_LOG2 {
            // q = mip_k for this ray: pick it in the middle of the level's range.
            g.mip_k = 2f32.powi(2 * level as i32) * 1.5;
            for (n, e) in [
                (0.0f32, 0.0f32),
                (1.234, 5.678),
                (-3.217, 0.773),
                (40.013, -7.509),
            ] {
                g.c_n = n;
                g.c_e = e;
                let size = 1i64 << (TEX_LOG2 - level);
                // Rounded to level-0 texels, then floored to the level, wrapped to the tile.
                let wrap = |v: f32| {
                    let t0 = (f64::from(v) / f64::from(TEXEL_M)).round() as i64;
                    (t0 >> level).rem_euclid(size) as u32
                };
                let want = texel_index(level, wrap(n), wrap(e));
                assert_eq!(
                    ground_index(&g, 0.0, 0.0),
                    want,
                    "level {level} at ({n}, {e})"
                );
            }
        }
    }
}

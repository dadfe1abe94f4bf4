//! Bundle PnP: one OpenCV `solvePnP` over the corners of every detected bundle tag, with the
//! planar-ambiguity alternative (IPPE), the RMS reprojection error and the pose covariance
//! from the reprojection Jacobian.

use super::detector::TagObservation;
use super::error::VisionError;
use crate::params::{CameraParams, PnpMethod, VisionParams};
use nalgebra::{Matrix6, Rotation3, Vector3};
use opencv::calib3d::{self, SolvePnPMethod};
use opencv::core::{Mat, MatTraitConst, Point2d, Point3d, Vector};
use opencv::prelude::*;

/// Object points of the bundle: the black-border corners of every tag in the platform frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BundleModel {
    /// Per tag (in `vision.tag_ids` order): corners in libapriltag's detection order, m.
    pub corners_platform_m: Vec<[Vector3<f64>; 4]>,
    /// Largest tag size, m.
    pub largest_tag_m: f64,
}

impl BundleModel {
    /// Corners from the tag sizes and centres of `vision`. Tag frame x = platform +y (image
    /// right when seen from behind), tag y = platform +z (image down); libapriltag's order is
    /// (−1,+1), (+1,+1), (+1,−1), (−1,−1) in the tag frame; the plate is the plane x = 0.
    pub fn new(vision: &VisionParams) -> Self {
        let corners_platform_m = vision
            .tag_sizes_m
            .iter()
            .zip(&vision.tag_centres_yz_m)
            .map(|(&s, &[y, z])| {
                let h = 0.5 * s;
                [(-1.0, 1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)]
                    .map(|(tx, ty)| Vector3::new(0.0, y + tx * h, z + ty * h))
            })
            .collect();
        Self {
            corners_platform_m,
            largest_tag_m: vision.tag_sizes_m.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// One pose of the platform in the camera optical frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Rodrigues vector of the rotation platform → camera (OpenCV's rvec).
    pub rvec: Vector3<f64>,
    /// Platform origin P in the camera frame (OpenCV's tvec), m.
    pub t_cam_platform_m: Vector3<f64>,
    /// RMS reprojection error of this pose over all corners (per point, Euclidean), px.
    pub reproj_rms_px: f64,
}

impl CameraPose {
    /// Rotation of platform-frame vectors into the camera frame.
    pub fn r_cam_platform(&self) -> Rotation3<f64> {
        Rotation3::new(self.rvec)
    }
}

/// Result of the bundle PnP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpResult {
    /// Candidate poses, best reprojection first (IPPE gives the two planar solutions; the other
    /// methods one). `candidates[1]` is meaningful only if `n_candidates == 2`.
    pub candidates: [CameraPose; 2],
    /// Number of valid candidates (1 or 2).
    pub n_candidates: usize,
    /// Corners used.
    pub n_points: usize,
}

/// The PnP solver with its OpenCV buffers (allocated once, reused every frame).
pub struct BundlePnp {
    method: PnpMethod,
    model: BundleModel,
    k: Mat,
    dist: Mat,
    obj: Vector<Point3d>,
    img: Vector<Point2d>,
    rvecs: Vector<Mat>,
    tvecs: Vector<Mat>,
    errs: Mat,
    rvec: Mat,
    tvec: Mat,
    proj: Vector<Point2d>,
    jac: Mat,
    empty: Mat,
    /// Every corner of the model, for [`BundlePnp::project_bundle`].
    obj_all: Vector<Point3d>,
    proj_all: Vector<Point2d>,
}

impl std::fmt::Debug for BundlePnp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BundlePnp")
            .field("method", &self.method)
            .field("model", &self.model)
            .finish_non_exhaustive()
    }
}

fn mat3(m: &Mat) -> Result<Vector3<f64>, VisionError> {
    let d = m
        .data_typed::<f64>()
        .map_err(VisionError::opencv("Mat::data_typed"))?;
    match d {
        [a, b, c, ..] => Ok(Vector3::new(*a, *b, *c)),
        _ => Err(VisionError::OpenCv {
            op: "solvePnP",
            message: format!("expected a 3-vector, got {} values", d.len()),
        }),
    }
}

fn set3(m: &mut Mat, v: &Vector3<f64>) -> Result<(), VisionError> {
    let d = m
        .data_typed_mut::<f64>()
        .map_err(VisionError::opencv("Mat::data_typed_mut"))?;
    d[..3].copy_from_slice(v.as_slice());
    Ok(())
}

impl BundlePnp {
    /// Builds the solver: camera matrix and distortion from `camera`, object points from
    /// `vision`.
    pub fn new(camera: &CameraParams, vision: &VisionParams) -> Result<Self, VisionError> {
        let k = Mat::from_slice_2d(&[
            [camera.fx_px, 0.0, camera.cx_px],
            [0.0, camera.fy_px, camera.cy_px],
            [0.0, 0.0, 1.0],
        ])
        .map_err(VisionError::opencv("Mat::from_slice_2d"))?;
        let dist = Mat::from_slice_2d(&[camera.distortion])
            .map_err(VisionError::opencv("Mat::from_slice_2d"))?;
        let zeros3 = || Mat::from_slice_2d(&[[0.0f64], [0.0], [0.0]]);
        let n = 4 * vision.tag_ids.len();
        let model = BundleModel::new(vision);
        let obj_all: Vector<Point3d> = model
            .corners_platform_m
            .iter()
            .flatten()
            .map(|o| Point3d::new(o.x, o.y, o.z))
            .collect();
        Ok(Self {
            method: vision.pnp_method,
            model,
            k,
            dist,
            obj: Vector::with_capacity(n),
            img: Vector::with_capacity(n),
            rvecs: Vector::with_capacity(2),
            tvecs: Vector::with_capacity(2),
            errs: Mat::default(),
            rvec: zeros3().map_err(VisionError::opencv("Mat::from_slice_2d"))?,
            tvec: zeros3().map_err(VisionError::opencv("Mat::from_slice_2d"))?,
            proj: Vector::with_capacity(n),
            jac: Mat::default(),
            empty: Mat::default(),
            obj_all,
            proj_all: Vector::with_capacity(n),
        })
    }

    /// The bundle's object points.
    pub fn model(&self) -> &BundleModel {
        &self.model
    }

    /// Solves the bundle pose from the detected tags (at least one). `None` when OpenCV finds
    /// no solution.
    pub fn solve(&mut self, tags: &[TagObservation]) -> Result<Option<PnpResult>, VisionError> {
        self.obj.clear();
        self.img.clear();
        for t in tags {
            let Some(obj) = self.model.corners_platform_m.get(t.bundle_index) else {
                continue;
            };
            for (o, p) in obj.iter().zip(&t.corners_px) {
                self.obj.push(Point3d::new(o.x, o.y, o.z));
                self.img.push(Point2d::new(p[0], p[1]));
            }
        }
        let n_points = self.obj.len();
        if n_points < 4 {
            return Ok(None);
        }
        let mut cands = [CameraPose {
            rvec: Vector3::zeros(),
            t_cam_platform_m: Vector3::zeros(),
            reproj_rms_px: f64::INFINITY,
        }; 2];
        let mut n_cand = 0;
        match self.method {
            PnpMethod::IppeLm | PnpMethod::Ippe => {
                let n = calib3d::solve_pnp_generic(
                    &self.obj,
                    &self.img,
                    &self.k,
                    &self.dist,
                    &mut self.rvecs,
                    &mut self.tvecs,
                    false,
                    SolvePnPMethod::SOLVEPNP_IPPE,
                    &self.empty,
                    &self.empty,
                    &mut self.errs,
                )
                .map_err(VisionError::opencv("solvePnPGeneric"))?;
                for i in 0..(n.max(0) as usize).min(2) {
                    let r = self
                        .rvecs
                        .get(i)
                        .map_err(VisionError::opencv("Vector::get"))?;
                    let t = self
                        .tvecs
                        .get(i)
                        .map_err(VisionError::opencv("Vector::get"))?;
                    cands[n_cand] = CameraPose {
                        rvec: mat3(&r)?,
                        t_cam_platform_m: mat3(&t)?,
                        reproj_rms_px: f64::INFINITY,
                    };
                    n_cand += 1;
                }
            }
            PnpMethod::Sqpnp | PnpMethod::Iterative => {
                let flags = if self.method == PnpMethod::Sqpnp {
                    SolvePnPMethod::SOLVEPNP_SQPNP
                } else {
                    SolvePnPMethod::SOLVEPNP_ITERATIVE
                };
                let ok = calib3d::solve_pnp(
                    &self.obj,
                    &self.img,
                    &self.k,
                    &self.dist,
                    &mut self.rvec,
                    &mut self.tvec,
                    false,
                    flags as i32,
                )
                .map_err(VisionError::opencv("solvePnP"))?;
                if ok {
                    cands[0] = CameraPose {
                        rvec: mat3(&self.rvec)?,
                        t_cam_platform_m: mat3(&self.tvec)?,
                        reproj_rms_px: f64::INFINITY,
                    };
                    n_cand = 1;
                }
            }
        }
        if n_cand == 0 {
            return Ok(None);
        }
        for c in cands.iter_mut().take(n_cand) {
            c.reproj_rms_px = self.reprojection_rms(c)?;
        }
        if n_cand == 2 && cands[1].reproj_rms_px < cands[0].reproj_rms_px {
            cands.swap(0, 1);
        }
        Ok(Some(PnpResult {
            candidates: cands,
            n_candidates: n_cand,
            n_points,
        }))
    }

    /// Levenberg-Marquardt refinement of `pose` on the points of the last [`Self::solve`]
    /// (only for `pnp_method = "ippe_lm"`; otherwise returns `pose` unchanged).
    pub fn refine(&mut self, pose: &CameraPose) -> Result<CameraPose, VisionError> {
        if self.method != PnpMethod::IppeLm {
            return Ok(*pose);
        }
        set3(&mut self.rvec, &pose.rvec)?;
        set3(&mut self.tvec, &pose.t_cam_platform_m)?;
        calib3d::solve_pnp_refine_lm_def(
            &self.obj,
            &self.img,
            &self.k,
            &self.dist,
            &mut self.rvec,
            &mut self.tvec,
        )
        .map_err(VisionError::opencv("solvePnPRefineLM"))?;
        let mut out = CameraPose {
            rvec: mat3(&self.rvec)?,
            t_cam_platform_m: mat3(&self.tvec)?,
            reproj_rms_px: 0.0,
        };
        out.reproj_rms_px = self.reprojection_rms(&out)?;
        // LM must not make it worse (it can, far from the basin): keep the better one.
        Ok(if out.reproj_rms_px <= pose.reproj_rms_px {
            out
        } else {
            *pose
        })
    }

    /// Projects every corner of the bundle model (every tag, detected or not) with `pose` into
    /// `out` (OpenCV pixel convention, tag by tag in `vision.tag_ids` order). Returns `false`,
    /// with `out` empty, when a corner is not at least 1 cm in front of the camera.
    pub fn project_bundle(
        &mut self,
        pose: &CameraPose,
        out: &mut Vec<[f64; 2]>,
    ) -> Result<bool, VisionError> {
        out.clear();
        let r = pose.r_cam_platform();
        let in_front = self.model.corners_platform_m.iter().flatten().all(|o| {
            let z = (r * o + pose.t_cam_platform_m).z;
            z >= 0.01
        });
        if !in_front {
            return Ok(false);
        }
        set3(&mut self.rvec, &pose.rvec)?;
        set3(&mut self.tvec, &pose.t_cam_platform_m)?;
        calib3d::project_points_def(
            &self.obj_all,
            &self.rvec,
            &self.tvec,
            &self.k,
            &self.dist,
            &mut self.proj_all,
        )
        .map_err(VisionError::opencv("projectPoints"))?;
        out.extend(self.proj_all.iter().map(|p| [p.x, p.y]));
        Ok(true)
    }

    fn project(&mut self, pose: &CameraPose, jacobian: bool) -> Result<(), VisionError> {
        set3(&mut self.rvec, &pose.rvec)?;
        set3(&mut self.tvec, &pose.t_cam_platform_m)?;
        let r = if jacobian {
            calib3d::project_points(
                &self.obj,
                &self.rvec,
                &self.tvec,
                &self.k,
                &self.dist,
                &mut self.proj,
                &mut self.jac,
                0.0,
            )
        } else {
            calib3d::project_points_def(
                &self.obj,
                &self.rvec,
                &self.tvec,
                &self.k,
                &self.dist,
                &mut self.proj,
            )
        };
        r.map_err(VisionError::opencv("projectPoints"))
    }

    fn residual_sq_sum(&self) -> f64 {
        self.proj
            .iter()
            .zip(self.img.iter())
            .map(|(p, q)| (p.x - q.x).powi(2) + (p.y - q.y).powi(2))
            .sum()
    }

    /// RMS reprojection error of `pose` for each tag of the last solve (4 corners each, in the
    /// order of the tags given to [`Self::solve`]), px, into `out`.
    pub fn per_tag_rms(
        &mut self,
        pose: &CameraPose,
        out: &mut Vec<f64>,
    ) -> Result<(), VisionError> {
        self.project(pose, false)?;
        out.clear();
        let n = self.img.len() / 4;
        for t in 0..n {
            let mut s = 0.0;
            for k in 4 * t..4 * t + 4 {
                let (p, q) = (
                    self.proj
                        .get(k)
                        .map_err(VisionError::opencv("Vector::get"))?,
                    self.img
                        .get(k)
                        .map_err(VisionError::opencv("Vector::get"))?,
                );
                s += (p.x - q.x).powi(2) + (p.y - q.y).powi(2);
            }
            out.push((s / 4.0).sqrt());
        }
        Ok(())
    }

    /// RMS reprojection error of `pose` over the points of the last solve (per point), px.
    pub fn reprojection_rms(&mut self, pose: &CameraPose) -> Result<f64, VisionError> {
        self.project(pose, false)?;
        let n = self.img.len().max(1) as f64;
        Ok((self.residual_sq_sum() / n).sqrt())
    }

    /// Covariance of `[rvec, tvec]` of `pose` (rad², m²), from the reprojection Jacobian J of the
    /// last solve's points: `Σ = σ² (JᵀJ)⁻¹`, with σ the corner noise (px, per coordinate),
    /// estimated as the larger of `sigma_floor_px` and the residual's unbiased RMS
    /// `sqrt(Σr² / (2N − 6))`. `None` if JᵀJ is singular.
    pub fn covariance(
        &mut self,
        pose: &CameraPose,
        sigma_floor_px: f64,
    ) -> Result<Option<(Matrix6<f64>, f64)>, VisionError> {
        self.project(pose, true)?;
        let n = self.img.len();
        let dof = (2 * n).saturating_sub(6).max(1) as f64;
        let sigma = (self.residual_sq_sum() / dof).sqrt().max(sigma_floor_px);
        let rows = self.jac.rows();
        let cols = self.jac.cols();
        if rows != 2 * n as i32 || cols < 6 {
            return Err(VisionError::OpenCv {
                op: "projectPoints",
                message: format!("jacobian is {rows}x{cols}, expected {}x(>=6)", 2 * n),
            });
        }
        let j = self
            .jac
            .data_typed::<f64>()
            .map_err(VisionError::opencv("Mat::data_typed"))?;
        let cols = cols as usize;
        let mut jtj = Matrix6::<f64>::zeros();
        for r in 0..2 * n {
            let row = &j[r * cols..r * cols + 6];
            for a in 0..6 {
                for b in 0..6 {
                    jtj[(a, b)] += row[a] * row[b];
                }
            }
        }
        Ok(jtj.try_inverse().map(|inv| (inv * sigma * sigma, sigma)))
    }
}

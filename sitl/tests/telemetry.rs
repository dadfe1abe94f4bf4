//! The autopilot's telemetry is an EKF-like estimate of the truth, while the camera renders from
//! the truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod common;

use dynland_sitl::{StepOutput, StepperConfig, WorldStepper};
use mavlink::dialects::common::MavMessage;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

struct Sample {
    p_err: Vector3<f64>,
    v_err: Vector3<f64>,
    att_err_rad: f64,
}

/// Runs the moving scenario's stepper (the quad on the ground, disarmed) for `secs` and returns
/// the LOCAL_POSITION_NED / ATTITUDE_QUATERNION errors against the world's truth, and the
/// largest difference between a camera frame's pose and the truth at its exposure.
fn run(seed: u64, secs: f64) -> (Vec<Sample>, f64) {
    let s = common::scenario("moving");
    let mut st = WorldStepper::new(&s, seed, &StepperConfig::default()).unwrap();
    let mut out = StepOutput::default();
    let mut samples = Vec::new();
    let mut q_err: Option<f64> = None;
    let mut cam_err: f64 = 0.0;
    let dt = 0.002;
    for _ in 0..(secs / dt) as usize {
        st.step(dt, &mut out).unwrap();
        let truth = st.world().quad_state();
        for (_, m) in &out.autopilot {
            match m {
                MavMessage::LOCAL_POSITION_NED(l) => {
                    let p = Vector3::new(f64::from(l.x), f64::from(l.y), f64::from(l.z));
                    let v = Vector3::new(f64::from(l.vx), f64::from(l.vy), f64::from(l.vz));
                    samples.push(Sample {
                        p_err: p - truth.p_ned_m,
                        v_err: v - truth.v_ned_mps,
                        att_err_rad: q_err.unwrap_or(0.0),
                    });
                }
                MavMessage::ATTITUDE_QUATERNION(a) => {
                    let q = UnitQuaternion::from_quaternion(Quaternion::new(
                        f64::from(a.q1),
                        f64::from(a.q2),
                        f64::from(a.q3),
                        f64::from(a.q4),
                    ));
                    q_err = Some(q.angle_to(&truth.q_ned_frd));
                }
                _ => {}
            }
        }
        if let Some(f) = &out.frame {
            cam_err = cam_err
                .max((f.body.p_ned_m - truth.p_ned_m).norm())
                .max(f.body.q_ned_frd.angle_to(&truth.q_ned_frd));
        }
    }
    (samples, cam_err)
}

fn rms(v: impl Iterator<Item = f64> + Clone) -> f64 {
    let n = v.clone().count() as f64;
    (v.map(|x| x * x).sum::<f64>() / n).sqrt()
}

/// Given the moving scenario's [telemetry] errors, when its stepper runs 60 s, then the streamed
/// position is off the truth by a few cm to a few dm horizontally (a bias plus noise), the
/// vertical error is within the baro offset, its drift and 3 sigma of the smooth error
/// (0.3 + 3 x 0.38 m, PX4 SIH's EKF2 height) and not zero, the velocity error is a few cm/s
/// and smooth (consecutive messages' errors correlate), the attitude error is under 3 deg (a
/// bias up to 2 deg and 0.8 deg of noise, as PX4 SIH's), and the camera's frames carry the
/// exact truth.
#[test]
fn telemetry_is_an_ekf_like_estimate_and_the_camera_sees_the_truth() {
    let (s, cam_err) = run(11, 60.0);
    assert!(s.len() > 1000, "{} samples", s.len());
    let horiz = rms(s.iter().map(|x| x.p_err.xy().norm()));
    assert!(horiz > 0.02 && horiz < 0.4, "horizontal rms {horiz}");
    let max_z = s.iter().map(|x| x.p_err.z.abs()).fold(0.0, f64::max);
    assert!(max_z > 0.01 && max_z < 0.3 + 3.0 * 0.38, "vertical {max_z}");
    let ve = rms(s.iter().map(|x| x.v_err.x));
    assert!(ve > 0.02 && ve < 0.07, "velocity rms {ve}");
    // Lag-one correlation of the north velocity error.
    let pairs: Vec<(f64, f64)> = s.windows(2).map(|w| (w[0].v_err.x, w[1].v_err.x)).collect();
    let num: f64 = pairs.iter().map(|(a, b)| a * b).sum();
    let den: f64 = pairs.iter().map(|(a, _)| a * a).sum();
    assert!(num / den > 0.8, "velocity error correlation {}", num / den);
    let att = rms(s.iter().map(|x| x.att_err_rad)).to_degrees();
    assert!(att > 0.1 && att < 3.0, "attitude rms {att} deg");
    assert!(cam_err < 1e-9, "the camera saw {cam_err} off the truth");
}

/// Given one seed, when the stepper runs twice, then the telemetry errors are the same; another
/// seed gives other errors.
#[test]
fn telemetry_errors_are_seeded() {
    let (a, _) = run(3, 2.0);
    let (b, _) = run(3, 2.0);
    let (c, _) = run(4, 2.0);
    let key = |s: &[Sample]| -> Vec<u64> {
        s.iter()
            .flat_map(|x| [x.p_err.x.to_bits(), x.v_err.z.to_bits()])
            .collect()
    };
    assert_eq!(key(&a), key(&b));
    assert_ne!(key(&a), key(&c));
}
